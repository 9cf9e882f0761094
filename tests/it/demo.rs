//! `careful demo` end to end, as a person runs it: the binary, the embedded name server, real
//! loopback ports; it must finish, lose nothing and report what crossed.

use std::process::Command;

/// Runs the demo; returns success, stdout, stderr and the log file it wrote.
fn demo(args: &[&str]) -> (bool, String, String) {
    let (ok, out, err, _log) = demo_with_log(args);
    (ok, out, err)
}

fn demo_with_log(args: &[&str]) -> (bool, String, String, String) {
    let home = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_careful"))
        .arg("demo")
        .args(args)
        // No conf file here: the demo must fall back to its embedded name server.
        .env("YARP_CONFIG_HOME", home.path())
        // Models: the repository's, or those CAREFUL_MODELS_DIR names.
        .args(
            std::env::var("CAREFUL_MODELS_DIR")
                .ok()
                .map(|d| vec!["--models".to_string(), d])
                .unwrap_or_default(),
        )
        .env_remove("YARP_NAMESPACE")
        // The demo's log goes to the temporary folder: this test's own.
        .env("TMPDIR", home.path())
        .output()
        .expect("run careful demo");
    let log = std::fs::read_to_string(home.path().join("careful-demo.log")).unwrap_or_default();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
        log,
    )
}

#[test]
fn demo_exchanges_bottles_and_images_over_every_carrier() {
    for carrier in ["tcp", "fast_tcp", "text_ack"] {
        let (ok, out, err) = demo(&[
            "--bottles",
            "300",
            "--images",
            "5",
            "--carrier",
            carrier,
            "--trials",
            "none",
        ]);
        assert!(ok, "{carrier}: demo failed:\n{out}\n{err}");
        assert!(out.contains("name server: embedded"), "{out}");
        assert!(out.contains(&format!("over {carrier}")), "{out}");
        assert!(
            out.contains("Bottles, as fast as they go: 300 crossed"),
            "{out}"
        );
        assert!(
            out.contains("Bottles, paced at 1 kHz: 300 crossed"),
            "{out}"
        );
        assert!(
            out.contains("images: 5 of 320×240 rgb (230460 bytes each)"),
            "{out}"
        );
        assert!(out.contains("first Bottle: envelope 0 "), "{out}");
        assert!(out.contains("dropped: 0"), "{out}");
    }
}

#[test]
fn demo_segments_a_replayed_synthetic_session_live() {
    let (ok, out, err, log) = demo_with_log(&[
        "--bottles",
        "100",
        "--images",
        "2",
        "--trials",
        "17-19",
        "--speed",
        "8",
    ]);
    assert!(ok, "demo failed:\n{out}\n{err}");
    assert!(
        out.contains("session: 3 trials of subject 1 synthesised"),
        "{out}"
    );
    // Per trial: the truth, then answers read back from /careful/prediction:o, ending with a final.
    // Partials may all be dropped as stale in a trial when the machine is loaded (the service
    // keeps the newest, by design), so they must show in some trial, not in each.
    let lines: Vec<&str> = out.lines().collect();
    let mut trials_with_partials = 0;
    for trial in ["17", "18", "19"] {
        let at = lines
            .iter()
            .position(|l| l.starts_with(&format!("trial {trial}  truth: ")))
            .unwrap_or_else(|| panic!("no truth line for trial {trial}:\n{out}"));
        let block: Vec<&&str> = lines[at + 1..]
            .iter()
            .take_while(|l| l.starts_with("   "))
            .collect();
        trials_with_partials += usize::from(
            block
                .iter()
                .any(|l| l.trim_start().starts_with("partial  mocap")),
        );
        assert!(
            block
                .iter()
                .any(|l| l.trim_start().starts_with("final    mocap")),
            "trial {trial}: no final answer: {block:?}"
        );
    }
    assert!(
        trials_with_partials > 0,
        "no partial answer in any trial:\n{out}"
    );
    assert!(out.contains("mocap finals  3: careful "), "{out}");
    assert!(out.contains("dropped 0; undecodable answers 0"), "{out}");
    assert!(out.contains("`quit` over rpc: [bye]"), "{out}");
    // A readable terminal: no log line and no colour code inside the view; the log is in its file.
    for level in [" INFO ", " WARN ", " ERROR ", " DEBUG "] {
        assert!(
            !out.contains(level),
            "a log line in the demo's view:\n{out}"
        );
    }
    assert!(
        !out.contains('\x1b') && !err.contains('\x1b'),
        "colour codes off a terminal"
    );
    assert!(
        err.contains("careful-demo.log"),
        "the demo does not say where its log goes: {err}"
    );
    assert!(
        log.contains("INFO"),
        "the demo's log file is empty or missing: {log:?}"
    );
    assert!(!log.contains('\x1b'), "colour codes in the log file");
}

#[test]
fn demo_refuses_an_unknown_carrier_plainly() {
    // mcast is a carrier YARP has and our ports do not take (yet): refused, naming the ones they do.
    let (ok, _, err) = demo(&["--carrier", "mcast"]);
    assert!(!ok);
    assert!(err.contains("carrier \"mcast\" is not supported"), "{err}");
    assert!(err.contains("udp)"), "{err}");
}
