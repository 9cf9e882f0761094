//! What a format-2 card says about its answers beyond the graph (`docs/models.md`, "Calibration"
//! and "Early answers"): the Platt scaling per bucket of k (the frames the model has been given)
//! that makes a raw `P(positive)` a calibrated one, and the early rule, a confidence threshold
//! per bucket of k. Pure arithmetic on the card's numbers; the service applies it (`infer`
//! calibrates, `service::answers` rules).
//!
//! Buckets are listed in increasing `frames_max`, the last one `null` (no upper bound); an answer
//! after k frames uses the first bucket with `k <= frames_max`.

use serde::Deserialize;

/// Where `logit(p)` clips `p` (the contract's 1e-6).
pub const LOGIT_CLIP: f64 = 1e-6;

/// One Platt scaling, `p' = σ(a · logit(p) + b)`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct Platt {
    /// Slope on the logit.
    pub a: f64,
    /// Offset (0 for temperature scaling).
    #[serde(default)]
    pub b: f64,
}

impl Platt {
    /// No change.
    pub const IDENTITY: Platt = Platt { a: 1.0, b: 0.0 };

    /// The calibrated probability of a raw one.
    pub fn apply(self, p: f64) -> f64 {
        let p = p.clamp(LOGIT_CLIP, 1.0 - LOGIT_CLIP);
        let z = self.a * (p / (1.0 - p)).ln() + self.b;
        1.0 / (1.0 + (-z).exp())
    }
}

/// A Platt scaling for the answers after at most `frames_max` frames (`None`: any number).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct PlattBucket {
    /// The bucket's last k; `None` for the last bucket.
    pub frames_max: Option<u32>,
    /// Slope on the logit.
    pub a: f64,
    /// Offset.
    #[serde(default)]
    pub b: f64,
}

/// An early threshold for the answers after at most `frames_max` frames.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct ThresholdBucket {
    /// The bucket's last k; `None` for the last bucket.
    pub frames_max: Option<u32>,
    /// Calibrated confidence max(p', 1 − p') that answers early; `None`: no early answer here.
    pub threshold: Option<f64>,
}

/// The first of `limits` (increasing, the last `None`) that holds `k`.
fn bucket_of(limits: impl Iterator<Item = Option<u32>>, k: usize) -> Option<usize> {
    limits
        .enumerate()
        .find(|(_, m)| m.is_none_or(|m| k <= m as usize))
        .map(|(i, _)| i)
}

/// Why a list of buckets is not one (the caller names the field).
pub fn check_buckets(limits: &[Option<u32>]) -> Result<(), String> {
    if limits.is_empty() {
        return Err("no buckets".into());
    }
    for (i, pair) in limits.windows(2).enumerate() {
        match pair {
            [None, _] => return Err(format!("bucket {i} has frames_max null before the last")),
            [Some(a), Some(b)] if b <= a => {
                return Err(format!(
                    "bucket {} has frames_max {b} after {a} (they must increase)",
                    i + 1
                ))
            }
            _ => {}
        }
    }
    if limits.last().is_some_and(Option::is_some) {
        return Err("the last bucket's frames_max is not null (k has no upper bound)".into());
    }
    if limits.first().is_some_and(|m| *m == Some(0)) {
        return Err("bucket 0 has frames_max 0 (k counts from 1)".into());
    }
    Ok(())
}

/// How a model's raw probabilities become the published ones.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Calibrator {
    /// Per bucket of k, for partial answers (empty: identity).
    partial: Vec<PlattBucket>,
    /// For the answer to the whole transport (`None`: identity).
    final_: Option<Platt>,
}

impl Calibrator {
    /// No calibration (a format-1 card).
    pub fn identity() -> Calibrator {
        Calibrator::default()
    }

    /// The card's scalings (already checked by the card).
    pub fn new(partial: Vec<PlattBucket>, final_: Option<Platt>) -> Calibrator {
        Calibrator { partial, final_ }
    }

    /// Whether it changes nothing.
    pub fn is_identity(&self) -> bool {
        self.partial.is_empty() && self.final_.is_none()
    }

    /// The scaling of a partial answer after `k` frames.
    pub fn partial_platt(&self, k: usize) -> Platt {
        bucket_of(self.partial.iter().map(|b| b.frames_max), k).map_or(Platt::IDENTITY, |i| Platt {
            a: self.partial[i].a,
            b: self.partial[i].b,
        })
    }

    /// A partial answer after `k` frames, calibrated.
    pub fn partial(&self, p: f64, k: usize) -> f64 {
        if self.partial.is_empty() {
            return p;
        }
        self.partial_platt(k).apply(p)
    }

    /// The answer to the whole transport, calibrated.
    pub fn final_answer(&self, p: f64) -> f64 {
        self.final_.map_or(p, |c| c.apply(p))
    }
}

/// When a partial answer is republished as `early`: a threshold per bucket of k on the
/// calibrated confidence.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EarlyRule {
    buckets: Vec<ThresholdBucket>,
}

impl EarlyRule {
    /// Never early.
    pub fn never() -> EarlyRule {
        EarlyRule::default()
    }

    /// One threshold for every k (a format-1 card's `early.threshold`).
    pub fn constant(threshold: f64) -> EarlyRule {
        EarlyRule {
            buckets: vec![ThresholdBucket {
                frames_max: None,
                threshold: Some(threshold),
            }],
        }
    }

    /// The card's buckets (already checked by the card).
    pub fn by_frames(buckets: Vec<ThresholdBucket>) -> EarlyRule {
        EarlyRule { buckets }
    }

    /// Whether it can ever answer early.
    pub fn answers(&self) -> bool {
        self.buckets.iter().any(|b| b.threshold.is_some())
    }

    /// The threshold after `k` frames (`None`: no early answer there).
    pub fn threshold(&self, k: usize) -> Option<f64> {
        bucket_of(self.buckets.iter().map(|b| b.frames_max), k)
            .and_then(|i| self.buckets[i].threshold)
    }

    /// Whether a partial after `k` frames with calibrated P(positive) `p` answers early.
    pub fn fires(&self, p: f64, k: usize) -> bool {
        self.threshold(k)
            .is_some_and(|th| p.is_finite() && p.max(1.0 - p) >= th)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The contract's formula written out another way: σ(z) = e^z / (1 + e^z) on the odds.
    fn by_odds(p: f64, a: f64, b: f64) -> f64 {
        let p = p.clamp(1e-6, 1.0 - 1e-6);
        let odds = (p / (1.0 - p)).powf(a) * b.exp();
        odds / (1.0 + odds)
    }

    #[test]
    fn platt_is_the_logistic_of_the_scaled_logit() {
        for &(p, a, b) in &[
            (0.83, 0.9, 0.1),
            (0.5, 2.0, 0.0),
            (0.01, 0.7, -0.3),
            (0.999, 1.3, 0.4),
        ] {
            let got = Platt { a, b }.apply(p);
            assert!((got - by_odds(p, a, b)).abs() < 1e-12, "{p} {a} {b}: {got}");
        }
        // Clipped at 1e-6: 0 and 1 give finite logits.
        let c = Platt { a: 1.0, b: 0.0 };
        assert!((c.apply(0.0) - 1e-6).abs() < 1e-15);
        assert!((c.apply(1.0) - (1.0 - 1e-6)).abs() < 1e-15);
        assert!((Platt::IDENTITY.apply(0.3) - 0.3).abs() < 1e-15);
    }

    #[test]
    fn a_partial_uses_the_first_bucket_that_holds_its_k() {
        let cal = Calibrator::new(
            vec![
                PlattBucket {
                    frames_max: Some(2),
                    a: 2.0,
                    b: 0.0,
                },
                PlattBucket {
                    frames_max: Some(5),
                    a: 1.0,
                    b: 1.0,
                },
                PlattBucket {
                    frames_max: None,
                    a: 0.5,
                    b: 0.0,
                },
            ],
            None,
        );
        let p = 0.7;
        assert!((cal.partial(p, 1) - by_odds(p, 2.0, 0.0)).abs() < 1e-12);
        assert!((cal.partial(p, 2) - by_odds(p, 2.0, 0.0)).abs() < 1e-12);
        assert!((cal.partial(p, 3) - by_odds(p, 1.0, 1.0)).abs() < 1e-12);
        assert!((cal.partial(p, 5) - by_odds(p, 1.0, 1.0)).abs() < 1e-12);
        assert!((cal.partial(p, 6) - by_odds(p, 0.5, 0.0)).abs() < 1e-12);
        assert!((cal.partial(p, 500) - by_odds(p, 0.5, 0.0)).abs() < 1e-12);
        // No final scaling: the final answer is the raw one.
        assert_eq!(cal.final_answer(p), p);
        assert_eq!(Calibrator::identity().partial(p, 3), p);
    }

    #[test]
    fn the_early_rule_fires_on_the_bucket_threshold_of_the_confidence() {
        let rule = EarlyRule::by_frames(vec![
            ThresholdBucket {
                frames_max: Some(3),
                threshold: None,
            },
            ThresholdBucket {
                frames_max: Some(10),
                threshold: Some(0.9),
            },
            ThresholdBucket {
                frames_max: None,
                threshold: Some(0.8),
            },
        ]);
        assert!(rule.answers());
        assert!(!rule.fires(0.999, 3));
        assert!(rule.fires(0.95, 4));
        assert!(rule.fires(0.05, 10));
        assert!(!rule.fires(0.85, 10));
        assert!(rule.fires(0.85, 11));
        assert!(rule.fires(0.15, 11));
        assert!(!rule.fires(f64::NAN, 11));
        assert!(!EarlyRule::never().answers());
        assert!(EarlyRule::constant(0.9).fires(0.9, 1));
    }

    #[test]
    fn buckets_must_increase_and_end_unbounded() {
        assert!(check_buckets(&[Some(1), Some(4), None]).is_ok());
        assert!(check_buckets(&[None]).is_ok());
        assert!(check_buckets(&[]).unwrap_err().contains("no buckets"));
        assert!(check_buckets(&[Some(4), Some(4), None])
            .unwrap_err()
            .contains("increase"));
        assert!(check_buckets(&[Some(4), None, None])
            .unwrap_err()
            .contains("before the last"));
        assert!(check_buckets(&[Some(4)]).unwrap_err().contains("not null"));
        assert!(check_buckets(&[Some(0), None])
            .unwrap_err()
            .contains("from 1"));
    }
}
