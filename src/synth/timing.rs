//! YARP-like timing of a synthetic stream: samples taken on one session clock at a nominal rate,
//! each sent with an envelope Stamp (its acquisition time plus a small per-stream jitter and an
//! optional per-stream clock offset) and received by the dumper a few milliseconds later; some
//! frames may be lost on the way (their envelope count is skipped, as a real sender counts them).

use rand::Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

/// How one stream is timed.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StreamTiming {
    /// Nominal sample rate in Hz.
    pub rate_hz: f64,
    /// Scale of the delay from acquisition to the envelope stamp (half-normal), in seconds.
    pub jitter_s: f64,
    /// Constant offset of this stream's clock from the session clock, in seconds.
    pub clock_offset_s: f64,
    /// Mean delay from acquisition to reception by the dumper, in seconds.
    pub latency_s: f64,
    /// Probability that a sample is lost before the dumper stores it.
    pub drop_probability: f64,
}

/// One sample of a stream.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tick {
    /// Envelope count (counts lost samples too).
    pub count: i32,
    /// When the sample was really taken, on the session clock (what the scene is rendered at).
    pub acquired: f64,
    /// The envelope time the sender stamps (its own clock, with jitter).
    pub stamp: f64,
    /// When the dumper received it (session clock).
    pub received: f64,
    /// Whether the sample was lost (not stored).
    pub dropped: bool,
}

/// Generates the ticks of a stream in `[start, end)` with a deterministic random source.
pub struct TickSource<'a, R: Rng> {
    timing: StreamTiming,
    rng: &'a mut R,
    next_index: u64,
    start: f64,
    end: f64,
    jitter: Normal<f64>,
}

impl<'a, R: Rng> TickSource<'a, R> {
    /// Ticks from `start` to `end` (seconds on the session clock).
    pub fn new(timing: StreamTiming, start: f64, end: f64, rng: &'a mut R) -> Self {
        let jitter = Normal::new(0.0, timing.jitter_s.max(0.0))
            .unwrap_or_else(|_| Normal::new(0.0, 0.0).expect("zero sd is valid"));
        TickSource {
            timing,
            rng,
            next_index: 0,
            start,
            end,
            jitter,
        }
    }
}

impl<R: Rng> Iterator for TickSource<'_, R> {
    type Item = Tick;

    fn next(&mut self) -> Option<Tick> {
        if self.timing.rate_hz <= 0.0 {
            return None;
        }
        let acquired = self.start + self.next_index as f64 / self.timing.rate_hz;
        if acquired >= self.end {
            return None;
        }
        let count = (self.next_index % (i32::MAX as u64 + 1)) as i32;
        self.next_index += 1;
        // The sender stamps a little after acquisition (never before), on its own clock; the
        // dumper receives after a positive, skewed latency (exponential, at least 0.2 ms).
        let sent = acquired + self.jitter.sample(self.rng).abs();
        let stamp = sent + self.timing.clock_offset_s;
        let u: f64 = self.rng.gen_range(1e-9..1.0);
        let received = sent + 2e-4 + (-u.ln()) * (self.timing.latency_s - 2e-4).max(0.0);
        let dropped = self.timing.drop_probability > 0.0
            && self.rng.gen_bool(self.timing.drop_probability.min(1.0));
        Some(Tick {
            count,
            acquired,
            stamp,
            received,
            dropped,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn ticks_follow_the_rate_and_count_drops() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let t = StreamTiming {
            rate_hz: 100.0,
            jitter_s: 0.0002,
            clock_offset_s: 0.5,
            latency_s: 0.002,
            drop_probability: 0.1,
        };
        let ticks: Vec<Tick> = TickSource::new(t, 10.0, 20.0, &mut rng).collect();
        assert_eq!(ticks.len(), 1000);
        assert!(ticks.iter().enumerate().all(|(i, k)| k.count == i as i32));
        assert!(ticks
            .iter()
            .all(|k| (k.stamp - k.acquired - 0.5).abs() < 0.002));
        assert!(ticks.iter().all(|k| k.received > k.acquired));
        let dropped = ticks.iter().filter(|k| k.dropped).count();
        assert!((50..150).contains(&dropped), "{dropped}");
    }
}
