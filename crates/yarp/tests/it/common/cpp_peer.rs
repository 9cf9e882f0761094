//! Builds `tests/peers/udp_peer.cpp`, a C++ program linked against the pip YARP 3.5 build's
//! static libraries (`site-packages/yarp/{include,lib}` next to `CAREFUL_YARP_BIN`), once per
//! source and install: the udp interop tests and the throughput bench's C++ column use it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// The pip package's `yarp/include` and `yarp/lib` next to the binaries in `bin`.
pub fn yarp_dev(bin: &Path) -> Result<(PathBuf, PathBuf), String> {
    let lib = bin
        .parent()
        .ok_or("CAREFUL_YARP_BIN has no parent")?
        .join("lib");
    for py in std::fs::read_dir(&lib).map_err(|e| format!("{}: {e}", lib.display()))? {
        let yarp = py
            .map_err(|e| e.to_string())?
            .path()
            .join("site-packages/yarp");
        if yarp.join("include/yarp/os/Port.h").is_file() {
            return Ok((yarp.join("include"), yarp.join("lib")));
        }
    }
    Err(format!(
        "no site-packages/yarp/include/yarp/os/Port.h under {}",
        lib.display()
    ))
}

/// FNV-1a, to name the build after its inputs.
fn fnv(parts: &[&[u8]]) -> u64 {
    let mut h: u64 = 0xcbf29ce484222325;
    for p in parts {
        for &b in *p {
            h = (h ^ b as u64).wrapping_mul(0x100000001b3);
        }
        h = (h ^ 0xff).wrapping_mul(0x100000001b3);
    }
    h
}

/// The built `udp_peer` (compiled with g++ when its source or the YARP install changed).
pub fn udp_peer(bin: &Path) -> Result<PathBuf, String> {
    let source = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers/udp_peer.cpp");
    let (inc, lib) = yarp_dev(bin)?;
    let text = std::fs::read(&source).map_err(|e| format!("{}: {e}", source.display()))?;
    let key = fnv(&[&text, bin.as_os_str().as_encoded_bytes()]);
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("udp_peer-{key:016x}"));
    let exe = dir.join("udp_peer");
    if exe.is_file() {
        return Ok(exe);
    }
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    let tmp = dir.join(format!("udp_peer.{}", std::process::id()));
    let a = |name: &str| lib.join(name);
    let out = Command::new("g++")
        .args(["-std=c++17", "-O2", "-w"])
        .arg(&source)
        .arg("-I")
        .arg(&inc)
        .arg("-o")
        .arg(&tmp)
        .arg("-Wl,--start-group")
        .arg(a("libYARP_os.a"))
        .arg(a("libYARP_init.a"))
        .arg(a("libYARP_sig.a"))
        .arg(a("libYARP_priv_hmac.a"))
        .arg("-Wl,--end-group")
        .args(["-lACE", "-lpthread", "-ldl"])
        .output()
        .map_err(|e| format!("g++ (install it: apt-get install g++): {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "g++ udp_peer failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    std::fs::rename(&tmp, &exe).map_err(|e| e.to_string())?;
    Ok(exe)
}

/// What `udp_peer recv` printed: images received of those expected, wrong ones, first and last
/// envelope counts, seconds from the first arrival to the last.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Received {
    pub received: u64,
    pub expected: u64,
    pub bad: u64,
    pub first: i64,
    pub last: i64,
    pub seconds: f64,
}

impl Received {
    /// Parses `received R of N bad B first F last L seconds S`.
    pub fn parse(line: &str) -> Option<Received> {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() != 12 || f[0] != "received" {
            return None;
        }
        Some(Received {
            received: f[1].parse().ok()?,
            expected: f[3].parse().ok()?,
            bad: f[5].parse().ok()?,
            first: f[7].parse().ok()?,
            last: f[9].parse().ok()?,
            seconds: f[11].parse().ok()?,
        })
    }
}
