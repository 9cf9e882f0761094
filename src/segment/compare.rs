//! Online against offline over a set of trials: how far the online transport bounds land from
//! the offline ones, and how long after the offline bound each online announcement comes.

use super::offline::{segment_offline, OfflineParams, Unsegmentable};
use super::online::{OnlineDetector, OnlineError, OnlineEvent, OnlineParams};

/// One trial's speed profile: sample times (seconds) and speed norms.
#[derive(Debug, Clone, Copy)]
pub struct TrialSpeed<'a> {
    /// Sample times, seconds, increasing.
    pub t: &'a [f64],
    /// Speed norm at each time, as the offline rule gets it.
    pub speed: &'a [f64],
    /// The speed the online detector gets at the same times, when it differs (flow: the causal
    /// [`crate::flow::FlowStage`] output, where offline uses the zero-phase track); `None` =
    /// the same as `speed`.
    pub online: Option<&'a [f64]>,
}

/// The `p` quantile (0–1) of ascending `sorted` values, interpolating linearly between order
/// statistics as NumPy's default does; NaN when empty.
pub fn quantile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let x = p.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let (lo, hi) = (x.floor() as usize, x.ceil() as usize);
    sorted[lo] + (x - lo as f64) * (sorted[hi] - sorted[lo])
}

/// Summary of a set of values: count, median, 90th percentile, maximum.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Distribution {
    /// Number of values.
    pub n: usize,
    /// Median (linear interpolation between order statistics, as NumPy's default).
    pub median: f64,
    /// 90th percentile (same interpolation).
    pub p90: f64,
    /// Largest value.
    pub max: f64,
}

impl Distribution {
    /// Summarises `values` (NaN for all fields but `n` when empty).
    pub fn of(values: &[f64]) -> Distribution {
        let mut v: Vec<f64> = values.to_vec();
        v.sort_by(f64::total_cmp);
        let q = |p: f64| quantile(&v, p);
        Distribution {
            n: v.len(),
            median: q(0.5),
            p90: q(0.9),
            max: v.last().copied().unwrap_or(f64::NAN),
        }
    }
}

/// The comparison over a set of trials. Errors are absolute (seconds); delays are signed
/// (announcement time minus offline bound, seconds; negative = announced before the bound).
#[derive(Debug, Clone, PartialEq)]
pub struct OnlineVsOffline {
    /// Trials given.
    pub trials: usize,
    /// Trials the offline rule refused, with the reason (trial index, reason); also trials whose
    /// online speed has a different length than their times.
    pub offline_refused: Vec<(usize, Unsegmentable)>,
    /// Trials the offline rule segmented where the online detector announced no start.
    pub online_missed_start: Vec<usize>,
    /// Trials the offline rule segmented where the online detector announced no end.
    pub online_missed_end: Vec<usize>,
    /// Trials whose samples the online detector refused (trial index, error).
    pub online_refused: Vec<(usize, OnlineError)>,
    /// |announced start − offline start|.
    pub start_error: Distribution,
    /// |re-dated start (given with the end) − offline start|.
    pub redated_start_error: Distribution,
    /// |online end − offline end|.
    pub end_error: Distribution,
    /// Announcement of the start minus offline start.
    pub start_delay: Distribution,
    /// Announcement of the end minus offline end.
    pub end_delay: Distribution,
}

/// Runs every trial through the offline rule and, sample by sample, through a fresh online
/// detector, and summarises the differences over the trials both segmented.
pub fn compare_online_offline(
    trials: &[TrialSpeed<'_>],
    offline: &OfflineParams,
    online: &OnlineParams,
) -> Result<OnlineVsOffline, OnlineError> {
    let mut detector = OnlineDetector::new(*online)?;
    let mut out = OnlineVsOffline {
        trials: trials.len(),
        offline_refused: Vec::new(),
        online_missed_start: Vec::new(),
        online_missed_end: Vec::new(),
        online_refused: Vec::new(),
        start_error: Distribution::of(&[]),
        redated_start_error: Distribution::of(&[]),
        end_error: Distribution::of(&[]),
        start_delay: Distribution::of(&[]),
        end_delay: Distribution::of(&[]),
    };
    let (mut se, mut rse, mut ee, mut sd, mut ed) = (vec![], vec![], vec![], vec![], vec![]);
    'trials: for (n, trial) in trials.iter().enumerate() {
        let online_speed = trial.online.unwrap_or(trial.speed);
        if online_speed.len() != trial.t.len() {
            let why = Unsegmentable::LengthMismatch {
                times: trial.t.len(),
                speeds: online_speed.len(),
            };
            out.offline_refused.push((n, why));
            continue;
        }
        let seg = match segment_offline(trial.t, trial.speed, offline) {
            Ok(seg) => seg,
            Err(why) => {
                out.offline_refused.push((n, why));
                continue;
            }
        };
        detector.reset();
        let (mut start, mut end) = (None, None);
        for (&t, &s) in trial.t.iter().zip(online_speed) {
            match detector.push(t, s) {
                Ok(Some(d)) => match d.event {
                    OnlineEvent::TransportStart { t } => start = Some((t, d.at)),
                    OnlineEvent::TransportEnd { t, start, peak: _ } => {
                        end = Some((t, start, d.at));
                        break;
                    }
                    OnlineEvent::Reach { .. } => {}
                },
                Ok(None) => {}
                Err(e) => {
                    out.online_refused.push((n, e));
                    continue 'trials;
                }
            }
        }
        let (ts, te) = (seg.transport.start, seg.transport.end);
        match start {
            Some((t, at)) => {
                se.push((t - ts).abs());
                sd.push(at - ts);
            }
            None => out.online_missed_start.push(n),
        }
        match end {
            Some((t, redated, at)) => {
                ee.push((t - te).abs());
                rse.push((redated - ts).abs());
                ed.push(at - te);
            }
            None => out.online_missed_end.push(n),
        }
    }
    out.start_error = Distribution::of(&se);
    out.redated_start_error = Distribution::of(&rse);
    out.end_error = Distribution::of(&ee);
    out.start_delay = Distribution::of(&sd);
    out.end_delay = Distribution::of(&ed);
    Ok(out)
}
