//! `careful demo` end to end, as a person runs it: the binary, the embedded name server, real
//! loopback ports; it must finish, lose nothing and report what crossed.

use std::process::Command;

fn demo(args: &[&str]) -> (bool, String, String) {
    let home = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_careful"))
        .arg("demo")
        .args(args)
        // No conf file here: the demo must fall back to its embedded name server.
        .env("YARP_CONFIG_HOME", home.path())
        .env_remove("YARP_NAMESPACE")
        .output()
        .expect("run careful demo");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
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
    let (ok, out, err) = demo(&[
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
    // One row per trial, each with live bounds (not "missed").
    for trial in ["17", "18", "19"] {
        let row = out
            .lines()
            .find(|l| l.trim_start().starts_with(&format!("{trial} ")))
            .unwrap_or_else(|| panic!("no row for trial {trial}:\n{out}"));
        assert!(!row.contains("missed"), "trial {trial}: {row}");
    }
    assert!(
        out.contains("live segmentation: 3 of 3 trials found"),
        "{out}"
    );
    assert!(out.contains("dropped 0; undecodable frames 0"), "{out}");
}

#[test]
fn demo_refuses_an_unknown_carrier_plainly() {
    let (ok, _, err) = demo(&["--carrier", "udp"]);
    assert!(!ok);
    assert!(err.contains("carrier \"udp\" is not supported"), "{err}");
}
