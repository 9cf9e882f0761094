//! Where an installed `careful` finds its parts (`scripts/install.sh` lays them out): ONNX
//! Runtime and the shipped models beside the binary, under the same prefix, as a Unix tool
//! keeps them (`PREFIX/bin/careful`, `PREFIX/lib/careful/`, `PREFIX/share/careful/models/`).
//!
//! The lookups are pure (the executable's path and the environment passed in) so the order is
//! tested without touching the process; [`runtime_candidates`] and [`models_dir`] are what the
//! rest of the crate calls.

use std::ffi::OsStr;
use std::path::{Path, PathBuf};

/// The ONNX Runtime library this build's `ort` crate speaks to (the `onnxruntime==1.31.1` wheel's).
pub const ORT_LIBRARY: &str = "libonnxruntime.so.1.31.1";

/// The prefix of an installed binary: `PREFIX` of `PREFIX/bin/careful`.
fn prefix_of(exe: &Path) -> Option<&Path> {
    exe.parent()?.parent()
}

/// Where to look for ONNX Runtime when `ORT_DYLIB_PATH` is not set, in order: beside the
/// binary (`PREFIX/lib/careful/`), then the cache `scripts/setup.sh` fills
/// (`$CAREFUL_CACHE/lib/`, else `$HOME/.cache/careful/lib/`).
pub fn runtime_places(
    exe: Option<&Path>,
    careful_cache: Option<&OsStr>,
    home: Option<&OsStr>,
) -> Vec<PathBuf> {
    let mut places = Vec::new();
    if let Some(prefix) = exe.and_then(prefix_of) {
        places.push(prefix.join("lib/careful").join(ORT_LIBRARY));
    }
    match careful_cache.filter(|c| !c.is_empty()) {
        Some(cache) => places.push(Path::new(cache).join("lib").join(ORT_LIBRARY)),
        None => {
            if let Some(home) = home.filter(|h| !h.is_empty()) {
                places.push(Path::new(home).join(".cache/careful/lib").join(ORT_LIBRARY));
            }
        }
    }
    places
}

/// [`runtime_places`] for this process.
pub fn runtime_candidates() -> Vec<PathBuf> {
    let exe = std::env::current_exe().ok();
    runtime_places(
        exe.as_deref(),
        std::env::var_os("CAREFUL_CACHE").as_deref(),
        std::env::var_os("HOME").as_deref(),
    )
}

/// Where to look for a relative models folder that is not in the working directory, in order:
/// beside the binary (`PREFIX/share/careful/`), then the source tree it was built from (`cargo
/// run` from another folder).
pub fn models_places(arg: &Path, exe: Option<&Path>) -> Vec<PathBuf> {
    let mut places = Vec::new();
    if let Some(prefix) = exe.and_then(prefix_of) {
        places.push(prefix.join("share/careful").join(arg));
    }
    places.push(Path::new(env!("CARGO_MANIFEST_DIR")).join(arg));
    places
}

/// The models folder for `--models ARG`: as given when it is absolute or exists; a relative one
/// that is not here is looked for by [`models_places`]; the first that exists wins, else `ARG`
/// as given (so the error names what the user typed).
pub fn models_dir(arg: &Path) -> PathBuf {
    if arg.is_absolute() || arg.exists() {
        return arg.to_path_buf();
    }
    let exe = std::env::current_exe().ok();
    models_places(arg, exe.as_deref())
        .into_iter()
        .find(|p| p.is_dir())
        .unwrap_or_else(|| arg.to_path_buf())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_runtime_is_looked_for_beside_the_binary_then_in_the_cache() {
        let exe = Path::new("/opt/lab/bin/careful");
        let places = runtime_places(Some(exe), None, Some(OsStr::new("/home/ann")));
        assert_eq!(
            places,
            [
                PathBuf::from("/opt/lab/lib/careful/libonnxruntime.so.1.31.1"),
                PathBuf::from("/home/ann/.cache/careful/lib/libonnxruntime.so.1.31.1"),
            ]
        );
        // CAREFUL_CACHE moves the cache, as it does for scripts/setup.sh.
        let places = runtime_places(
            Some(exe),
            Some(OsStr::new("/data/cache")),
            Some(OsStr::new("/home/ann")),
        );
        assert_eq!(
            places[1],
            PathBuf::from("/data/cache/lib/libonnxruntime.so.1.31.1")
        );
        assert_eq!(places.len(), 2);
        // No binary path, no HOME: nowhere to look.
        assert!(runtime_places(None, None, None).is_empty());
        assert!(runtime_places(None, Some(OsStr::new("")), Some(OsStr::new(""))).is_empty());
    }

    #[test]
    fn models_are_looked_for_under_the_prefix_then_in_the_source_tree() {
        let places = models_places(Path::new("models"), Some(Path::new("/opt/lab/bin/careful")));
        assert_eq!(places[0], PathBuf::from("/opt/lab/share/careful/models"));
        assert_eq!(
            places[1],
            Path::new(env!("CARGO_MANIFEST_DIR")).join("models")
        );
    }

    #[test]
    fn an_absolute_or_present_models_folder_is_taken_as_given() {
        let tmp = tempfile::tempdir().unwrap();
        assert_eq!(models_dir(tmp.path()), tmp.path());
        let missing = Path::new("/nonexistent/models");
        assert_eq!(models_dir(missing), missing);
    }
}
