//! An installed `careful` (scripts/install.sh's layout: PREFIX/bin, PREFIX/lib/careful,
//! PREFIX/share/careful/models) runs from any folder with nothing sourced: it finds ONNX
//! Runtime and the models beside itself, and says where it looked when the library is not there.
//! The layout is made by hand here (a link to the test build's binary), not by `cargo install`,
//! which would rebuild everything in release.

use std::path::{Path, PathBuf};
use std::process::Command;

fn models_src() -> PathBuf {
    std::env::var_os("CAREFUL_MODELS_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("models"))
}

/// PREFIX with bin/careful and share/careful/models; with lib/careful/ONNX Runtime if `with_ort`.
fn layout(prefix: &Path, ort: &Path, with_ort: bool) -> PathBuf {
    std::fs::create_dir_all(prefix.join("bin")).unwrap();
    std::fs::create_dir_all(prefix.join("share/careful")).unwrap();
    let bin = prefix.join("bin/careful");
    if std::fs::hard_link(env!("CARGO_BIN_EXE_careful"), &bin).is_err() {
        std::fs::copy(env!("CARGO_BIN_EXE_careful"), &bin).unwrap();
    }
    std::os::unix::fs::symlink(models_src(), prefix.join("share/careful/models")).unwrap();
    if with_ort {
        std::fs::create_dir_all(prefix.join("lib/careful")).unwrap();
        std::os::unix::fs::symlink(ort, prefix.join("lib/careful/libonnxruntime.so.1.31.1"))
            .unwrap();
    }
    bin
}

/// Runs `bin demo ARGS` from an empty folder with an empty HOME and none of setup's variables.
fn run_demo(bin: &Path, args: &[&str]) -> (bool, String, String) {
    let cwd = tempfile::tempdir().unwrap();
    let home = tempfile::tempdir().unwrap();
    let out = Command::new(bin)
        .arg("demo")
        .args(args)
        .current_dir(cwd.path())
        .env("HOME", home.path())
        .env("YARP_CONFIG_HOME", home.path())
        .env("TMPDIR", home.path())
        .env_remove("ORT_DYLIB_PATH")
        .env_remove("CAREFUL_CACHE")
        .env_remove("YARP_NAMESPACE")
        .output()
        .expect("run the installed careful");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn an_installed_careful_finds_onnx_runtime_and_its_models_beside_itself() {
    let Some(ort) = std::env::var_os("ORT_DYLIB_PATH") else {
        println!("SKIPPED: ORT_DYLIB_PATH unset (run scripts/setup.sh), no library to install");
        return;
    };
    let ort = std::fs::canonicalize(ort).unwrap();
    let root = tempfile::tempdir_in(env!("CARGO_TARGET_TMPDIR")).unwrap();

    let prefix = root.path().join("lab");
    let bin = layout(&prefix, &ort, true);
    let (ok, out, err) = run_demo(
        &bin,
        &["--bottles", "10", "--images", "1", "--trials", "17"],
    );
    assert!(ok, "the installed demo failed:\n{out}\n{err}");
    let models = prefix.join("share/careful/models");
    assert!(
        out.contains(&format!("models from {}", models.display())),
        "not the installed models:\n{out}"
    );
    assert!(out.contains("mocap finals  1: careful "), "{out}");

    // Without the library beside it (and no cache, no ORT_DYLIB_PATH): a plain error naming
    // where it looked and what to run.
    let bare = root.path().join("bare");
    let bin = layout(&bare, &ort, false);
    let (ok, out, err) = run_demo(
        &bin,
        &["--bottles", "10", "--images", "1", "--trials", "17"],
    );
    assert!(!ok, "ran without ONNX Runtime:\n{out}\n{err}");
    let looked = bare.join("lib/careful/libonnxruntime.so.1.31.1");
    assert!(err.contains(&looked.display().to_string()), "{err}");
    assert!(
        err.contains("scripts/install.sh") && err.contains("ORT_DYLIB_PATH"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}
