//! Rate-limited warnings about peers: what a port or the name server logs when a connection
//! misbehaves, at most a few lines per peer and per kind of fault in each window, with the
//! count of what was left out, so a flood of bad connections cannot fill the log.
//!
//! [`WarnLimiter`] is the sans-IO decision (peer, kind and the time in; log or count out);
//! [`PeerWarnings`] wraps it for the tokio layer and writes the `tracing` lines.

use std::collections::HashMap;
use std::hash::Hash;
use std::net::IpAddr;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Default length of a rate-limit window.
pub const DEFAULT_WINDOW: Duration = Duration::from_secs(10);

/// Default warnings logged per peer and kind in one window.
pub const DEFAULT_BURST: u32 = 3;

/// Default most (peer, kind) pairs tracked; past it, the rest share one slot.
pub const DEFAULT_MAX_KEYS: usize = 1024;

/// What to do with one warning.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Log it; `suppressed` warnings of this peer and kind were counted, not logged, in the
    /// window before, and `last` says whether this is the last one logged in this window.
    Log {
        /// Warnings left out since the previous logged one of this peer and kind.
        suppressed: u64,
        /// Whether further warnings in this window will be counted instead.
        last: bool,
    },
    /// Count it, do not log it.
    Quiet,
}

#[derive(Clone, Debug)]
struct Slot {
    window_start: Instant,
    logged: u32,
    suppressed: u64,
}

/// Decides, per peer and kind of fault, which warnings are logged: the first `burst` in each
/// `window`, then only counted; the count is reported with the next one logged. At most
/// `max_keys` pairs are remembered (expired ones are forgotten first; past that the other
/// peers share one slot), so many peers cannot grow it without bound. A peer is its address
/// for the ports and the name server; anything hashable (a sender's port name) elsewhere.
#[derive(Clone, Debug)]
pub struct WarnLimiter<K = IpAddr> {
    window: Duration,
    burst: u32,
    max_keys: usize,
    /// `None`: the slot the peers past `max_keys` share.
    slots: HashMap<(Option<K>, &'static str), Slot>,
}

impl<K: Eq + Hash> Default for WarnLimiter<K> {
    fn default() -> Self {
        WarnLimiter::new(DEFAULT_WINDOW, DEFAULT_BURST, DEFAULT_MAX_KEYS)
    }
}

impl<K: Eq + Hash> WarnLimiter<K> {
    /// A limiter logging `burst` warnings per peer and kind in each `window`, remembering at
    /// most `max_keys` (peer, kind) pairs.
    pub fn new(window: Duration, burst: u32, max_keys: usize) -> WarnLimiter<K> {
        WarnLimiter {
            window,
            burst: burst.max(1),
            max_keys: max_keys.max(1),
            slots: HashMap::new(),
        }
    }

    /// A limiter that logs each peer and kind once for its whole life (a window that never
    /// ends), remembering at most `max_keys` of them.
    pub fn once_each(max_keys: usize) -> WarnLimiter<K> {
        WarnLimiter::new(Duration::MAX, 1, max_keys)
    }

    /// Decides about one warning of `kind` from `peer` at `now`.
    pub fn check(&mut self, peer: K, kind: &'static str, now: Instant) -> Verdict {
        let mut key = (Some(peer), kind);
        if !self.slots.contains_key(&key) && self.slots.len() >= self.max_keys {
            let window = self.window;
            self.slots
                .retain(|_, s| now.saturating_duration_since(s.window_start) < window);
            if self.slots.len() >= self.max_keys {
                key = (None, kind);
            }
        }
        let slot = self.slots.entry(key).or_insert(Slot {
            window_start: now,
            logged: 0,
            suppressed: 0,
        });
        if now.saturating_duration_since(slot.window_start) >= self.window {
            slot.window_start = now;
            slot.logged = 0;
        }
        if slot.logged < self.burst {
            slot.logged += 1;
            let suppressed = std::mem::take(&mut slot.suppressed);
            Verdict::Log {
                suppressed,
                last: slot.logged == self.burst,
            }
        } else {
            slot.suppressed += 1;
            Verdict::Quiet
        }
    }

    /// How many (peer, kind) pairs are remembered.
    pub fn tracked(&self) -> usize {
        self.slots.len()
    }
}

/// A [`WarnLimiter`] shared by a port's or the name server's connection tasks, writing the
/// lines with `tracing::warn!`.
#[derive(Debug, Default)]
pub struct PeerWarnings {
    limiter: Mutex<WarnLimiter>,
}

impl PeerWarnings {
    /// Shared warnings with the given limiter.
    pub fn new(limiter: WarnLimiter) -> PeerWarnings {
        PeerWarnings {
            limiter: Mutex::new(limiter),
        }
    }

    /// Logs `message` about `peer` (as `who: message`) unless this peer has had enough
    /// warnings of `kind` lately; returns whether it was logged.
    pub fn warn(&self, who: &str, peer: IpAddr, kind: &'static str, message: &str) -> bool {
        let verdict = self
            .limiter
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .check(peer, kind, Instant::now());
        match verdict {
            Verdict::Quiet => false,
            Verdict::Log { suppressed, last } => {
                let before = if suppressed > 0 {
                    format!(" ({suppressed} more like it from {peer} were not logged)")
                } else {
                    String::new()
                };
                let after = if last {
                    format!(
                        "; further {kind} warnings from {peer} are counted, not logged, for {}s",
                        DEFAULT_WINDOW.as_secs()
                    )
                } else {
                    String::new()
                };
                tracing::warn!(%peer, kind, "{who}: {message}{before}{after}");
                true
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ip(k: u8) -> IpAddr {
        IpAddr::V4(std::net::Ipv4Addr::new(10, 0, 0, k))
    }

    #[test]
    fn burst_then_counted_then_reported() {
        let mut l = WarnLimiter::new(Duration::from_secs(10), 2, 16);
        let t0 = Instant::now();
        assert_eq!(
            l.check(ip(1), "framing", t0),
            Verdict::Log {
                suppressed: 0,
                last: false
            }
        );
        assert_eq!(
            l.check(ip(1), "framing", t0),
            Verdict::Log {
                suppressed: 0,
                last: true
            }
        );
        for _ in 0..5 {
            assert_eq!(l.check(ip(1), "framing", t0), Verdict::Quiet);
        }
        // Another kind and another peer have their own allowance.
        assert!(matches!(l.check(ip(1), "timeout", t0), Verdict::Log { .. }));
        assert!(matches!(l.check(ip(2), "framing", t0), Verdict::Log { .. }));
        // The next window reports what was counted.
        let t1 = t0 + Duration::from_secs(10);
        assert_eq!(
            l.check(ip(1), "framing", t1),
            Verdict::Log {
                suppressed: 5,
                last: false
            }
        );
    }

    #[test]
    fn once_each_logs_every_sender_once_for_ever_and_stays_bounded() {
        let mut l = WarnLimiter::<String>::once_each(3);
        let t0 = Instant::now();
        let years = t0 + Duration::from_secs(100 * 365 * 86_400);
        for t in [t0, years] {
            let logged: Vec<bool> = ["/a", "/b", "/a", "/c", "/d", "/e"]
                .iter()
                .map(|s| {
                    matches!(
                        l.check(s.to_string(), "undecodable", t),
                        Verdict::Log { .. }
                    )
                })
                .collect();
            if t == t0 {
                // /a, /b, /c each once; /d and /e past the limit share one line.
                assert_eq!(logged, [true, true, false, true, true, false]);
            } else {
                assert_eq!(logged, [false; 6], "the window never ends");
            }
        }
        assert!(l.tracked() <= 4);
    }

    #[test]
    fn many_peers_share_one_slot_past_the_key_limit() {
        let mut l = WarnLimiter::new(Duration::from_secs(10), 1, 4);
        let t0 = Instant::now();
        let logged = (0..100)
            .filter(|&k| matches!(l.check(ip(k), "framing", t0), Verdict::Log { .. }))
            .count();
        // Four peers get their own line, the other 96 share one.
        assert_eq!(logged, 5);
        assert!(l.tracked() <= 5);
        // Expired slots are forgotten to make room.
        let later = t0 + Duration::from_secs(11);
        assert!(matches!(
            l.check(ip(200), "framing", later),
            Verdict::Log { .. }
        ));
        assert!(l.tracked() <= 5);
    }
}
