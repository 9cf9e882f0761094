//! A private network namespace for a test: the test binary runs itself again under
//! `unshare -n`, where loopback is the only interface, is brought up with multicast on, and
//! routes 224.0.0.0/4. Multicast then stays inside the namespace: nothing reaches the
//! machine's own interfaces, and tests cannot see each other's groups.
//!
//! Needs root (CI runs as root) and util-linux's `unshare`; without them the test reports
//! itself skipped, saying why.
#![allow(dead_code)]

use std::process::Command;

/// Set in the re-run child to the name of the test it is to run.
const CHILD: &str = "CAREFUL_NETNS_CHILD";

/// The name the test harness knows a test by: its module path without the crate's name
/// (`interop_mcast::name` in the test binary `it`), from the caller's `module_path!()`.
pub fn test_path(module_path: &str, test: &str) -> String {
    match module_path.split_once("::") {
        Some((_, module)) => format!("{module}::{test}"),
        None => test.to_string(),
    }
}

/// `true` when the caller is inside the private namespace and runs the test's body there.
/// Otherwise runs `test` (the test function's name, in the caller's `module_path!()`) again in
/// one, asserts that it passed, and returns `false`; or prints SKIPPED and returns `false` when
/// no namespace can be made.
pub fn in_private_net(module_path: &str, test: &str) -> bool {
    let test = &test_path(module_path, test);
    if std::env::var(CHILD).as_deref() == Ok(test) {
        for args in [
            &["link", "set", "lo", "up"][..],
            &["link", "set", "lo", "multicast", "on"],
            &["route", "add", "224.0.0.0/4", "dev", "lo"],
        ] {
            let st = Command::new("ip").args(args).status().expect("run ip");
            assert!(st.success(), "ip {args:?} failed in the private namespace");
        }
        return true;
    }
    let probe = Command::new("unshare").args(["-n", "true"]).output();
    match probe {
        Ok(o) if o.status.success() => {}
        Ok(o) => {
            let why = String::from_utf8_lossy(&o.stderr).trim().to_string();
            println!(
                "SKIPPED {test}: cannot make a network namespace (unshare -n: {why}; needs root)"
            );
            return false;
        }
        Err(e) => {
            println!("SKIPPED {test}: cannot make a network namespace (unshare: {e}; install util-linux)");
            return false;
        }
    }
    let exe = std::env::current_exe().expect("test binary path");
    let out = Command::new("unshare")
        .arg("-n")
        .arg(exe)
        .args([test, "--exact", "--nocapture", "--test-threads=1"])
        .env(CHILD, test)
        .output()
        .expect("run the test in a private network namespace");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success() && text.contains("1 passed"),
        "{test} in a private network namespace failed:\n{text}"
    );
    print!("{text}");
    false
}
