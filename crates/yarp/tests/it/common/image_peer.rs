//! The real YARP image peer (`tests/peers/yarp_image_peer.py`, run with the YARP venv's python)
//! and what the interop tests around it share: its pixel pattern, a FIFO reader's options, a
//! bounded wait.
#![allow(dead_code)]

use super::real_yarp::YarpWorld;
use std::time::{Duration, Instant};
use yarp::port::{InputPolicy, PortOptions};

/// How long [`eventually`] waits.
pub const WAIT: Duration = Duration::from_secs(10);

/// Waits (bounded by [`WAIT`]) until `f` holds; false if it never did.
pub fn eventually(mut f: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + WAIT;
    while Instant::now() < deadline {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    f()
}

/// A reader that keeps every message (up to 64 waiting).
pub fn fifo() -> PortOptions {
    PortOptions {
        input_policy: InputPolicy::Fifo { bound: 64 },
        ..PortOptions::default()
    }
}

/// Pixel (x, y) of rgb image k, as the peer draws it.
pub fn peer_rgb(x: u32, y: u32, k: u32) -> [u8; 3] {
    [
        ((x + k) % 256) as u8,
        (y % 256) as u8,
        ((x * y + k) % 256) as u8,
    ]
}

/// Starts the peer in `w` with `args` (`write …` or `read …`, see the script); its index.
pub fn peer(w: &mut YarpWorld, args: &[&str]) -> usize {
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/peers/yarp_image_peer.py"
    );
    let mut full = vec![script];
    full.extend_from_slice(args);
    w.spawn("python", &full)
}
