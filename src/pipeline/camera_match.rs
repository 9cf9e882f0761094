//! Matching the camera that arrives to the one the flow models were trained at (their card's
//! `input.camera`, [`CameraFormat`]), pure, time passed in: which size to bring images to, which
//! images to take so that the flow sees the card's rate, and what cannot be matched.
//!
//! The rule (`docs/design.md`, "Cameras"):
//! - another size of the same aspect ratio (within [`ASPECT_TOLERANCE`]): resized to the card's;
//! - another aspect ratio: [`Mismatch::Aspect`], the flow answers are refused (the trials end
//!   skipped, [`super::SkipReason::CameraUnmatched`]): resizing would stretch the motion on one
//!   axis and cropping would guess what the training camera saw;
//! - a faster camera: thinned to the card's rate on a grid of the card's period, which gives the
//!   same mix of one- and two-frame intervals the paper's camera had (30 Hz grabs, 27 % lost);
//! - a slower camera (below [`SLOW_FRACTION`] of the card's rate): [`Mismatch::SlowRate`], a
//!   warning; its flow per frame is larger than the models saw, the answers are given.

use crate::flow::CameraFormat;
use std::collections::VecDeque;

/// Aspect ratios within 2 % are the same (640×480 and 320×240 are; 352×288 and 320×240 not).
pub const ASPECT_TOLERANCE: f64 = 0.02;

/// A camera slower than this fraction of the card's rate is warned about.
pub const SLOW_FRACTION: f64 = 0.85;

/// A camera faster than this multiple of the card's rate is thinned to it; up to it, every
/// image is taken (a camera at the card's rate with jitter loses nothing).
pub const THIN_ABOVE: f64 = 1.15;

/// Image intervals the rate is measured over.
const RATE_WINDOW: usize = 16;

/// Intervals needed before the rate is trusted (and thinning or the slow warning begin).
const RATE_MIN_INTERVALS: usize = 8;

/// What about the camera cannot be matched to the card's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mismatch {
    /// Another aspect ratio: flow answers refused.
    Aspect {
        /// The camera's (width, height).
        camera: (u32, u32),
        /// The card's.
        card: (u32, u32),
    },
    /// Slower than the card's rate: a warning.
    SlowRate {
        /// The camera's measured rate, Hz.
        camera_hz: f64,
        /// The card's, Hz.
        card_hz: f64,
    },
}

impl Mismatch {
    /// Whether the flow answers are refused (else only warned about).
    pub fn refuses(&self) -> bool {
        matches!(self, Mismatch::Aspect { .. })
    }
}

impl std::fmt::Display for Mismatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Mismatch::Aspect { camera, card } => write!(
                f,
                "the camera's {}x{} images have another aspect ratio than the flow models' \
                 {}x{}; flow answers are refused (trials skipped)",
                camera.0, camera.1, card.0, card.1
            ),
            Mismatch::SlowRate { camera_hz, card_hz } => write!(
                f,
                "the camera delivers {camera_hz:.1} images/s, the flow models were trained at \
                 {card_hz:.1}; its flow per frame is larger than theirs, flow answers may be off"
            ),
        }
    }
}

/// Whether images of `size` can be brought to the card's size: `Ok(None)` as they are,
/// `Ok(Some(card size))` resized, `Err` another aspect ratio.
pub fn match_size(size: (u32, u32), card: &CameraFormat) -> Result<Option<(u32, u32)>, Mismatch> {
    let want = (card.width, card.height);
    if size == want {
        return Ok(None);
    }
    let aspect = |(w, h): (u32, u32)| w as f64 / h.max(1) as f64;
    if (aspect(size) / aspect(want) - 1.0).abs() <= ASPECT_TOLERANCE {
        Ok(Some(want))
    } else {
        Err(Mismatch::Aspect {
            camera: size,
            card: want,
        })
    }
}

/// Measures the camera's rate from its image times and decides which images the flow takes.
#[derive(Debug, Clone)]
pub struct RateMatch {
    card_hz: f64,
    times: VecDeque<f64>,
    /// The next slot of the card's grid, while thinning.
    next_slot: Option<f64>,
    /// Images left out by thinning.
    pub thinned: u64,
}

impl RateMatch {
    /// For a card trained at `card_hz`.
    pub fn new(card_hz: f64) -> RateMatch {
        RateMatch {
            card_hz,
            times: VecDeque::with_capacity(RATE_WINDOW + 1),
            next_slot: None,
            thinned: 0,
        }
    }

    /// Forgets the times seen (the images start again, e.g. after a rewind).
    pub fn reset(&mut self) {
        self.times.clear();
        self.next_slot = None;
    }

    /// The camera's rate over the last images (images per second of the window), once enough
    /// have come.
    pub fn rate_hz(&self) -> Option<f64> {
        if self.times.len() <= RATE_MIN_INTERVALS {
            return None;
        }
        let span = self.times.back()? - self.times.front()?;
        (span > 0.0).then(|| (self.times.len() - 1) as f64 / span)
    }

    /// The camera's rate, when below [`SLOW_FRACTION`] of the card's.
    pub fn slow(&self) -> Option<Mismatch> {
        let camera_hz = self.rate_hz()?;
        (camera_hz < SLOW_FRACTION * self.card_hz).then_some(Mismatch::SlowRate {
            camera_hz,
            card_hz: self.card_hz,
        })
    }

    /// An image taken at `t` (increasing): whether the flow takes it.
    pub fn take(&mut self, t: f64) -> bool {
        if self.times.back().is_some_and(|&b| t <= b) {
            // Not after the last one: the flow stage refuses it with its own error.
            return true;
        }
        self.times.push_back(t);
        if self.times.len() > RATE_WINDOW + 1 {
            self.times.pop_front();
        }
        let fast = self
            .rate_hz()
            .is_some_and(|r| r > THIN_ABOVE * self.card_hz);
        if !fast {
            self.next_slot = None;
            return true;
        }
        let period = 1.0 / self.card_hz;
        // A tenth of a period early still counts for a slot: the camera's jitter.
        let slot = self.next_slot.unwrap_or(t);
        if t + 0.1 * period < slot {
            self.thinned += 1;
            return false;
        }
        // After a gap the grid starts again from this image rather than catching up.
        let next = if t > slot + period { t } else { slot };
        self.next_slot = Some(next + period);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CARD: CameraFormat = CameraFormat::ICUB_PAPER;

    #[test]
    fn sizes_of_the_cards_aspect_are_resized_others_refused() {
        assert_eq!(match_size((320, 240), &CARD), Ok(None));
        assert_eq!(match_size((640, 480), &CARD), Ok(Some((320, 240))));
        assert_eq!(match_size((1280, 960), &CARD), Ok(Some((320, 240))));
        let e = match_size((640, 360), &CARD).unwrap_err();
        assert!(e.refuses());
        assert_eq!(
            e,
            Mismatch::Aspect {
                camera: (640, 360),
                card: (320, 240)
            }
        );
        assert!(e.to_string().contains("640x360"), "{e}");
        assert!(match_size((352, 288), &CARD).is_err());
    }

    fn taken(rate: f64, jitter: f64, n: usize) -> (usize, RateMatch) {
        let mut m = RateMatch::new(CARD.rate_hz);
        let mut kept = 0;
        for i in 0..n {
            // Deterministic jitter, alternating sign.
            let j = if i % 2 == 0 { jitter } else { -jitter };
            kept += usize::from(m.take(i as f64 / rate + j));
        }
        (kept, m)
    }

    #[test]
    fn a_camera_at_the_cards_rate_loses_no_image_even_with_jitter() {
        let (kept, m) = taken(22.0, 0.004, 660);
        assert_eq!((kept, m.thinned), (660, 0));
        assert!(m.slow().is_none());
        assert!((m.rate_hz().unwrap() - 22.0).abs() < 3.0);
    }

    #[test]
    fn a_faster_camera_is_thinned_to_the_cards_rate() {
        // 30 s at 30 Hz: about 22 a second kept, after the first RATE_MIN_INTERVALS.
        let (kept, m) = taken(30.0, 0.002, 900);
        let rate = kept as f64 / 30.0;
        assert!((rate - 22.0).abs() < 0.5, "{rate} Hz kept");
        assert_eq!(m.thinned as usize + kept, 900);
        assert!(m.slow().is_none());
        // 60 Hz too.
        let (kept, _) = taken(60.0, 0.0, 1800);
        assert!((kept as f64 / 30.0 - 22.0).abs() < 0.5, "{kept}");
    }

    #[test]
    fn a_slower_camera_is_warned_about_and_keeps_every_image() {
        let (kept, m) = taken(15.0, 0.0, 150);
        assert_eq!(kept, 150);
        match m.slow() {
            Some(Mismatch::SlowRate { camera_hz, card_hz }) => {
                assert!((camera_hz - 15.0).abs() < 0.01 && card_hz == 22.0)
            }
            other => panic!("{other:?}"),
        }
        assert!(!m.slow().unwrap().refuses());
        // Too few images to say.
        assert!(taken(15.0, 0.0, 5).1.slow().is_none());
    }

    #[test]
    fn after_a_gap_the_first_image_is_taken_and_thinning_resumes() {
        let mut m = RateMatch::new(22.0);
        for i in 0..60 {
            m.take(i as f64 / 30.0);
        }
        // Two seconds of nothing, then 30 Hz again for two seconds.
        assert!(m.take(4.0));
        let kept: Vec<bool> = (1..60).map(|i| m.take(4.0 + i as f64 / 30.0)).collect();
        let last_second = kept[29..].iter().filter(|k| **k).count();
        assert!((21..=23).contains(&last_second), "{last_second}");
    }
}
