//! Offline segmentation of a whole trial (the paper's rule, generalised to movement bouts): the
//! speed norm through a zero-phase 4th-order 5 Hz Butterworth low-pass, its three movement bouts
//! (reach, transport, depart), the transport bounded where the filtered speed crosses 5 % of the
//! transport bout's peak on each side.
//!
//! Peaks are local maxima whose *prominence* (height above the higher of the two lowest points
//! separating it from any higher sample, as `scipy.signal.find_peaks` defines it) is at least
//! [`OfflineParams::min_prominence`] of the trial's highest filtered speed: sensor noise and
//! small corrections during a pause make maxima, but not prominent ones.
//!
//! A *bout* is a run of consecutive significant peaks whose separating valleys all stay at or
//! above the pause level, [`OfflineParams::pause_fraction`] of the trial's highest filtered speed
//! (the online detector's pause rule); a valley below it is a pause and starts a new bout. A
//! MoCap hand speed has one peak per phase, so there a bout is a peak and this is the paper's
//! three-peak rule unchanged. The optical-flow speed of a camera has more: the lift-off and the
//! carry of a transport, or the two bumps of a depart, show as separate peaks with a dip between
//! them that never comes near rest. Exactly three bouts are required; each phase's peak is its
//! bout's highest peak (the "second peak" of the paper is the transport bout's maximum).
//!
//! The phases partition the movement: reach from where the speed first rises above 5 % of the
//! reach peak to the transport start (so the grasp pause belongs to the reach), transport, then
//! depart from the transport end to where the speed falls below 5 % of the depart peak (the
//! release pause belongs to the depart). Every crossing time is linearly interpolated between
//! the two samples around it. Inside a bout the speed stays above the pause level, which is
//! above 5 % of any of its peaks, so these crossings always lie in the pauses between bouts.

use super::crossing_time;
use crate::dsp::{butter_lowpass, sosfiltfilt, DspError};
use std::ops::Range;

/// Parameters of the offline rule; the defaults are the paper's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OfflineParams {
    /// Order of the Butterworth low-pass on the speed norm.
    pub lowpass_order: usize,
    /// Cut-off of that low-pass, Hz.
    pub lowpass_cutoff_hz: f64,
    /// Phase bounds sit where the speed crosses this fraction of the phase's peak.
    pub bound_fraction: f64,
    /// A maximum counts as a peak when its prominence is at least this fraction of the trial's
    /// highest filtered speed. 0.1: a pause-time correction of the grip is well under it, a
    /// slow reach (typically ≥ 30 % of the transport peak) well over.
    pub min_prominence: f64,
    /// Between two significant peaks, a valley below this fraction of the trial's highest filtered
    /// speed is a pause separating two movement bouts; a higher one keeps them in one bout. 0.07,
    /// as the online detector's pause: above the 5 % bound level, well under the 15–25 % dip
    /// between the lift-off and the carry of a transport in the optical-flow speed.
    pub pause_fraction: f64,
    /// A peak must also reach this speed, in the input's units (0 = no absolute floor).
    pub min_peak_speed: f64,
    /// A time step larger than this many times the reference step is a gap: the trial is refused.
    pub max_gap_steps: f64,
    /// The stream's nominal sample interval, seconds. The reference step of `max_gap_steps` is
    /// the larger of this and the median step, so a camera that grabs faster than it delivers
    /// (30 Hz grabs, a quarter lost: a median step of 1/30 s) is held to the gaps its nominal
    /// rate allows, not to five of its shortest steps. 0: the median step alone.
    pub nominal_step_s: f64,
}

impl Default for OfflineParams {
    fn default() -> Self {
        OfflineParams {
            lowpass_order: 4,
            lowpass_cutoff_hz: 5.0,
            bound_fraction: 0.05,
            min_prominence: 0.1,
            pause_fraction: 0.07,
            min_peak_speed: 0.0,
            max_gap_steps: 5.0,
            nominal_step_s: 0.0,
        }
    }
}

/// Why a trial could not be segmented into reach, transport and depart.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Unsegmentable {
    /// Too few samples to filter (zero-phase padding) or to hold three phases.
    #[error("trial too short: {samples} samples, at least {needed} needed")]
    TooShort {
        /// Samples given.
        samples: usize,
        /// Samples needed.
        needed: usize,
    },
    /// Times and speeds of different lengths.
    #[error("{times} times but {speeds} speeds")]
    LengthMismatch {
        /// Number of times.
        times: usize,
        /// Number of speeds.
        speeds: usize,
    },
    /// A time or a speed that is NaN or infinite.
    #[error("sample {index} is not finite")]
    NonFinite {
        /// Index of the sample.
        index: usize,
    },
    /// A time not after the previous one.
    #[error("time at sample {index} does not increase")]
    TimeNotIncreasing {
        /// Index of the sample.
        index: usize,
    },
    /// A hole in the sampling (lost samples) that the filter would smear over.
    #[error("gap of {dt} s before sample {index} (median step {median_dt} s)")]
    Gap {
        /// Index of the sample after the gap.
        index: usize,
        /// Length of the step.
        dt: f64,
        /// The median step.
        median_dt: f64,
    },
    /// The low-pass cannot be designed for this sample rate.
    #[error("speed low-pass: {0}")]
    Filter(DspError),
    /// The filtered speed never rises (all at rest).
    #[error("no movement: the filtered speed never exceeds {max}")]
    NoMotion {
        /// The highest filtered speed.
        max: f64,
    },
    /// Fewer than three movement bouts: a phase is missing or two ran together without a pause.
    #[error(
        "{peaks} significant speed peaks in {bouts} movement bouts (split where the speed pauses \
         under {pause_level:.3}), 3 bouts needed (reach, transport, depart): a phase is missing \
         or two run together without a pause"
    )]
    TooFewBouts {
        /// Bouts found.
        bouts: usize,
        /// Significant peaks found in them.
        peaks: usize,
        /// The speed under which the hand is pausing.
        pause_level: f64,
    },
    /// More than three movement bouts: which is the transport would be a guess.
    #[error(
        "{peaks} significant speed peaks in {bouts} movement bouts (split where the speed pauses \
         under {pause_level:.3}), 3 bouts expected (reach, transport, depart)"
    )]
    TooManyBouts {
        /// Bouts found.
        bouts: usize,
        /// Significant peaks found in them.
        peaks: usize,
        /// The speed under which the hand is pausing.
        pause_level: f64,
    },
    /// The speed already exceeds 5 % of the reach peak when the trial starts.
    #[error("already moving at the start of the trial")]
    MovingAtStart,
    /// Between the reach and transport bouts the speed never drops under 5 % of the transport
    /// peak (it paused under the pause level, but not that far).
    #[error("no pause before the transport: the speed stays above {min_fraction:.3} of its peak")]
    NoPauseBeforeTransport {
        /// Lowest speed between the two bouts as a fraction of the transport peak.
        min_fraction: f64,
    },
    /// Between the transport and depart bouts the speed never drops under 5 % of the transport
    /// peak (it paused under the pause level, but not that far).
    #[error("no pause after the transport: the speed stays above {min_fraction:.3} of its peak")]
    NoPauseAfterTransport {
        /// Lowest speed between the two bouts as a fraction of the transport peak.
        min_fraction: f64,
    },
    /// The trial ends before the hand is back at rest (speed above 5 % of the depart peak).
    #[error("no return to rest: the trial ends while the hand still moves")]
    NoReturnToRest,
}

/// A time interval in seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Phase {
    /// Start, seconds.
    pub start: f64,
    /// End, seconds.
    pub end: f64,
}

impl Phase {
    /// End minus start, seconds.
    pub fn duration(&self) -> f64 {
        self.end - self.start
    }
}

/// A speed peak.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Peak {
    /// Sample index.
    pub index: usize,
    /// Time, seconds.
    pub t: f64,
    /// Filtered speed at the peak.
    pub speed: f64,
    /// Its prominence.
    pub prominence: f64,
}

/// A trial cut into its three phases.
#[derive(Debug, Clone, PartialEq)]
pub struct Segmentation {
    /// Reach (including the grasp pause).
    pub reach: Phase,
    /// Transport: the part the classifiers see.
    pub transport: Phase,
    /// Depart (including the release pause).
    pub depart: Phase,
    /// The reach, transport and depart peaks: the highest peak of each bout.
    pub peaks: [Peak; 3],
    /// Every significant peak of the reach, transport and depart bouts, in time order.
    pub bouts: [Vec<Peak>; 3],
    /// The speed level bounding the transport (5 % of its peak).
    pub transport_threshold: f64,
    /// Indices of the samples inside the transport.
    pub transport_samples: Range<usize>,
    /// The sample rate used for the filter, Hz (from the median time step).
    pub sample_rate_hz: f64,
}

/// Checks the samples and returns the sample rate (1 / median step).
pub fn check_samples(
    t: &[f64],
    speed: &[f64],
    params: &OfflineParams,
) -> Result<f64, Unsegmentable> {
    if t.len() != speed.len() {
        return Err(Unsegmentable::LengthMismatch {
            times: t.len(),
            speeds: speed.len(),
        });
    }
    if t.len() < 3 {
        return Err(Unsegmentable::TooShort {
            samples: t.len(),
            needed: 3,
        });
    }
    for (index, (ti, si)) in t.iter().zip(speed).enumerate() {
        if !ti.is_finite() || !si.is_finite() {
            return Err(Unsegmentable::NonFinite { index });
        }
        if index > 0 && *ti <= t[index - 1] {
            return Err(Unsegmentable::TimeNotIncreasing { index });
        }
    }
    let mut steps: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    steps.sort_by(f64::total_cmp);
    let median_dt = steps[steps.len() / 2];
    let reference = median_dt.max(params.nominal_step_s);
    if let Some(i) = t
        .windows(2)
        .position(|w| w[1] - w[0] > params.max_gap_steps * reference)
    {
        return Err(Unsegmentable::Gap {
            index: i + 1,
            dt: t[i + 1] - t[i],
            median_dt,
        });
    }
    Ok(1.0 / median_dt)
}

/// The speed norm through the zero-phase low-pass of `params`, with the sample rate used.
pub fn filter_speed(
    t: &[f64],
    speed: &[f64],
    params: &OfflineParams,
) -> Result<(Vec<f64>, f64), Unsegmentable> {
    let fs = check_samples(t, speed, params)?;
    let sos = butter_lowpass(params.lowpass_order, params.lowpass_cutoff_hz, fs)
        .map_err(Unsegmentable::Filter)?;
    let needed = sos.default_padlen() + 1;
    if speed.len() < needed {
        return Err(Unsegmentable::TooShort {
            samples: speed.len(),
            needed,
        });
    }
    let filtered = sosfiltfilt(&sos, speed).map_err(Unsegmentable::Filter)?;
    Ok((filtered, fs))
}

/// Segments a trial given as sample times (seconds, increasing, about uniform) and raw speed
/// norms (any unit).
pub fn segment_offline(
    t: &[f64],
    speed: &[f64],
    params: &OfflineParams,
) -> Result<Segmentation, Unsegmentable> {
    let (filtered, fs) = filter_speed(t, speed, params)?;
    segment_filtered(t, &filtered, fs, params)
}

/// The zero-phase low-passed speed and the segmentation of it: what a plot draws. When the
/// speed cannot be filtered, the raw speed comes back with the reason.
pub fn filter_and_segment(
    t: &[f64],
    speed: &[f64],
    params: &OfflineParams,
) -> (Vec<f64>, Result<Segmentation, Unsegmentable>) {
    match filter_speed(t, speed, params) {
        Ok((filtered, fs)) => {
            let seg = segment_filtered(t, &filtered, fs, params);
            (filtered, seg)
        }
        Err(e) => (speed.to_vec(), Err(e)),
    }
}

/// Local maxima of `s` with their prominence (plateaus count once, at their middle).
pub fn peaks_with_prominence(s: &[f64]) -> Vec<(usize, f64)> {
    let n = s.len();
    let mut out = Vec::new();
    let mut i = 1;
    while i + 1 < n {
        if s[i] > s[i - 1] {
            // Walk over a plateau.
            let mut j = i;
            while j + 1 < n && s[j + 1] == s[i] {
                j += 1;
            }
            if j + 1 < n && s[j + 1] < s[i] {
                let mid = (i + j) / 2;
                out.push((mid, prominence(s, i, j)));
            }
            i = j + 1;
        } else {
            i += 1;
        }
    }
    out
}

/// SciPy's prominence of the plateau s[first..=last].
fn prominence(s: &[f64], first: usize, last: usize) -> f64 {
    let h = s[first];
    let mut left_min = h;
    for &v in s[..first].iter().rev() {
        if v > h {
            break;
        }
        left_min = left_min.min(v);
    }
    let mut right_min = h;
    for &v in &s[last + 1..] {
        if v > h {
            break;
        }
        right_min = right_min.min(v);
    }
    h - left_min.max(right_min)
}

/// Segments an already filtered speed profile sampled at `fs` Hz.
pub fn segment_filtered(
    t: &[f64],
    s: &[f64],
    fs: f64,
    params: &OfflineParams,
) -> Result<Segmentation, Unsegmentable> {
    let max = s.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if max.is_nan() || max <= 0.0 || max < params.min_peak_speed {
        return Err(Unsegmentable::NoMotion { max });
    }
    let peaks: Vec<Peak> = peaks_with_prominence(s)
        .into_iter()
        .filter(|&(i, p)| p >= params.min_prominence * max && s[i] >= params.min_peak_speed)
        .map(|(index, prominence)| Peak {
            index,
            t: t[index],
            speed: s[index],
            prominence,
        })
        .collect();
    let pause_level = params.pause_fraction * max;
    let bouts = group_into_bouts(s, &peaks, pause_level);
    let bouts: [Vec<Peak>; 3] = match bouts.try_into() {
        Ok(three) => three,
        Err(other) => {
            let (bouts, peaks) = (other.len(), peaks.len());
            return Err(if bouts < 3 {
                Unsegmentable::TooFewBouts {
                    bouts,
                    peaks,
                    pause_level,
                }
            } else {
                Unsegmentable::TooManyBouts {
                    bouts,
                    peaks,
                    pause_level,
                }
            });
        }
    };
    let [p1, p2, p3] = [0, 1, 2].map(|k| highest(&bouts[k]));
    // The searches for the bounds run from a bout's peak across the pause to the neighbouring
    // bout; inside the bout the speed stays above the pause level, so they cross nothing there.
    let (reach_last, depart_first) = (bouts[0][bouts[0].len() - 1], bouts[2][0]);
    let bf = params.bound_fraction;

    let level2 = bf * p2.speed;
    let (ts, first_in) = match (reach_last.index..p2.index).rev().find(|&k| s[k] < level2) {
        Some(k) => (crossing_time(t[k], s[k], t[k + 1], s[k + 1], level2), k + 1),
        None => {
            let min = s[reach_last.index..p2.index]
                .iter()
                .copied()
                .fold(f64::INFINITY, f64::min);
            return Err(Unsegmentable::NoPauseBeforeTransport {
                min_fraction: min / p2.speed,
            });
        }
    };
    let (te, end_out) = match (p2.index + 1..=depart_first.index).find(|&k| s[k] < level2) {
        Some(k) => (crossing_time(t[k - 1], s[k - 1], t[k], s[k], level2), k),
        None => {
            let min = s[p2.index..=depart_first.index]
                .iter()
                .copied()
                .fold(f64::INFINITY, f64::min);
            return Err(Unsegmentable::NoPauseAfterTransport {
                min_fraction: min / p2.speed,
            });
        }
    };
    let level1 = bf * p1.speed;
    let reach_start = match (0..p1.index).rev().find(|&k| s[k] < level1) {
        Some(k) => crossing_time(t[k], s[k], t[k + 1], s[k + 1], level1),
        None => return Err(Unsegmentable::MovingAtStart),
    };
    let level3 = bf * p3.speed;
    let depart_end = match (p3.index + 1..s.len()).find(|&k| s[k] < level3) {
        Some(k) => crossing_time(t[k - 1], s[k - 1], t[k], s[k], level3),
        None => return Err(Unsegmentable::NoReturnToRest),
    };
    Ok(Segmentation {
        reach: Phase {
            start: reach_start,
            end: ts,
        },
        transport: Phase { start: ts, end: te },
        depart: Phase {
            start: te,
            end: depart_end,
        },
        peaks: [p1, p2, p3],
        bouts,
        transport_threshold: level2,
        transport_samples: first_in..end_out,
        sample_rate_hz: fs,
    })
}

/// Groups time-ordered peaks into movement bouts: a new bout starts after a valley (the lowest
/// speed between two consecutive peaks) below `pause_level`.
fn group_into_bouts(s: &[f64], peaks: &[Peak], pause_level: f64) -> Vec<Vec<Peak>> {
    let mut bouts: Vec<Vec<Peak>> = Vec::new();
    for (k, &p) in peaks.iter().enumerate() {
        let paused = k == 0 || {
            let prev = peaks[k - 1].index;
            let valley = s[prev..=p.index]
                .iter()
                .copied()
                .fold(f64::INFINITY, f64::min);
            valley < pause_level
        };
        match bouts.last_mut() {
            Some(bout) if !paused => bout.push(p),
            _ => bouts.push(vec![p]),
        }
    }
    bouts
}

/// The highest peak of a bout (the first of equals); a bout starts with one peak, so is never
/// empty.
fn highest(bout: &[Peak]) -> Peak {
    bout[1..].iter().fold(
        bout[0],
        |best, &p| if p.speed > best.speed { p } else { best },
    )
}
