//! The distributions `careful segment-report` prints: online vs offline bounds, offline vs
//! truth, announcement delays, over every trial of a session, per source.

use super::run::TrialResult;
use crate::pipeline::Source;
use crate::segment::Distribution;
use serde::Serialize;

/// Count, median, 90th percentile and maximum of a set of values, seconds (NaN when empty).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stats {
    /// Number of values.
    pub n: usize,
    /// Median.
    pub median: f64,
    /// 90th percentile.
    pub p90: f64,
    /// Maximum.
    pub max: f64,
}

impl From<Distribution> for Stats {
    fn from(d: Distribution) -> Stats {
        Stats {
            n: d.n,
            median: d.median,
            p90: d.p90,
            max: d.max,
        }
    }
}

fn stats(v: &[f64]) -> Stats {
    Distribution::of(v).into()
}

/// A trial left out of the distributions, with the reason.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Excluded {
    /// Subject.
    pub subject: u32,
    /// Trial.
    pub trial: u32,
    /// Why.
    pub reason: String,
}

/// The distributions for one source over all trials.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SourceSummary {
    /// Which source.
    pub source: Source,
    /// Trials looked at.
    pub trials: usize,
    /// Trials the offline rule segmented.
    pub segmented: usize,
    /// Trials refused offline (or before), with the reason.
    pub refused: Vec<Excluded>,
    /// Segmented trials where the online detector missed the start or the end.
    pub online_missed: Vec<Excluded>,
    /// |announced online start − offline start|.
    pub online_start_error: Stats,
    /// |re-dated online start (given with the end) − offline start|.
    pub online_redated_start_error: Stats,
    /// |online end − offline end|.
    pub online_end_error: Stats,
    /// Announcement of the start − offline start (signed).
    pub start_delay: Stats,
    /// Announcement of the end − offline end (signed).
    pub end_delay: Stats,
    /// |offline start − true start (5 % of the transport peak)|.
    pub offline_start_vs_truth: Stats,
    /// |offline end − true end|.
    pub offline_end_vs_truth: Stats,
    /// Signed offline start − true start (the bias).
    pub offline_start_bias: Stats,
    /// Signed offline end − true end.
    pub offline_end_bias: Stats,
    /// |re-dated online start − true start|, over every trial with truth and an online end
    /// (also those the offline rule refused).
    pub online_start_vs_truth: Stats,
    /// |online end − true end|, the same trials.
    pub online_end_vs_truth: Stats,
    /// Announcement of the end − true end (signed), the same trials.
    pub end_delay_vs_truth: Stats,
}

/// The evaluation of a whole session folder.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionEvaluation {
    /// Every trial.
    pub trials: Vec<TrialResult>,
    /// MoCap distributions.
    pub mocap: SourceSummary,
    /// Flow distributions, when any trial had a camera stream.
    pub flow: Option<SourceSummary>,
}

/// Builds the distributions from per-trial results.
pub fn summarise(trials: Vec<TrialResult>) -> SessionEvaluation {
    let mocap = summarise_source(&trials, Source::Mocap);
    let flow = trials
        .iter()
        .any(|t| t.flow.is_some())
        .then(|| summarise_source(&trials, Source::Flow));
    SessionEvaluation {
        trials,
        mocap,
        flow,
    }
}

fn summarise_source(trials: &[TrialResult], kind: Source) -> SourceSummary {
    let (mut count, mut segmented) = (0, 0);
    let (mut refused, mut online_missed) = (Vec::new(), Vec::new());
    let mut v: [Vec<f64>; 12] = Default::default();
    for t in trials {
        let r = match kind {
            Source::Mocap => &t.mocap,
            Source::Flow => match &t.flow {
                Some(r) => r,
                None => continue,
            },
        };
        count += 1;
        let excluded = |reason: String| Excluded {
            subject: t.subject,
            trial: t.trial,
            reason,
        };
        if let (Some(g), Some((te, redated, at))) = (&t.truth, r.online.end) {
            v[9].push((redated - g.transport_start_5pc).abs());
            v[10].push((te - g.transport_end_5pc).abs());
            v[11].push(at - g.transport_end_5pc);
        }
        let off = match &r.offline {
            Ok(p) => *p,
            Err(why) => {
                refused.push(excluded(why.to_string()));
                continue;
            }
        };
        segmented += 1;
        if let Some(g) = &t.truth {
            v[5].push((off.start - g.transport_start_5pc).abs());
            v[6].push((off.end - g.transport_end_5pc).abs());
            v[7].push(off.start - g.transport_start_5pc);
            v[8].push(off.end - g.transport_end_5pc);
        }
        match r.online.start {
            Some((ts, at)) => {
                v[0].push((ts - off.start).abs());
                v[3].push(at - off.start);
            }
            None => online_missed.push(excluded("no online start".into())),
        }
        match r.online.end {
            Some((te, redated, at)) => {
                v[1].push((redated - off.start).abs());
                v[2].push((te - off.end).abs());
                v[4].push(at - off.end);
            }
            None => online_missed.push(excluded("no online end".into())),
        }
    }
    SourceSummary {
        source: kind,
        trials: count,
        segmented,
        refused,
        online_missed,
        online_start_error: stats(&v[0]),
        online_redated_start_error: stats(&v[1]),
        online_end_error: stats(&v[2]),
        start_delay: stats(&v[3]),
        end_delay: stats(&v[4]),
        offline_start_vs_truth: stats(&v[5]),
        offline_end_vs_truth: stats(&v[6]),
        offline_start_bias: stats(&v[7]),
        offline_end_bias: stats(&v[8]),
        online_start_vs_truth: stats(&v[9]),
        online_end_vs_truth: stats(&v[10]),
        end_delay_vs_truth: stats(&v[11]),
    }
}
