//! A test that reads process-wide state (the threads in `/proc/self/task`) runs its body in a
//! fresh process of this test binary, so that no other module's test, running beside it in the
//! same process under `cargo test`, adds to what it counts. Under nextest, where every test has
//! its own process already, it costs one more start of the binary.
#![allow(dead_code)]

use std::process::Command;

/// Set in the re-run child to the name of the test it is to run.
const CHILD: &str = "CAREFUL_ALONE_CHILD";

/// `true` in the fresh process, where the caller runs the test's body. Otherwise runs `test`
/// (the test function's name, in the caller's `module_path!()`) again in a process of its own,
/// asserts that it passed, and returns `false`.
pub fn in_own_process(module_path: &str, test: &str) -> bool {
    let test = &super::netns::test_path(module_path, test);
    if std::env::var(CHILD).as_deref() == Ok(test) {
        return true;
    }
    let exe = std::env::current_exe().expect("test binary path");
    let out = Command::new(exe)
        .args([test, "--exact", "--nocapture", "--test-threads=1"])
        .env(CHILD, test)
        .output()
        .expect("run the test in a process of its own");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success() && text.contains("1 passed"),
        "{test} in a process of its own failed:\n{text}"
    );
    print!("{text}");
    false
}
