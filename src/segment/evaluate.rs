//! Segmentation of recorded sessions, trial by trial, offline and online, against the ground
//! truth of synthetic sessions: how far the online transport bounds land from the offline ones,
//! how far the offline ones land from the truth, and how late the online announcements come.
//!
//! A trial runs from its key press to the next (DESIGN "Method"). Per trial:
//!
//! - **MoCap, offline**: the hand marker (of 1–4) seen in most frames of the trial, occlusion
//!   gaps filled linearly (edges held), each coordinate through a zero-phase 2nd-order 10 Hz
//!   Butterworth low-pass, speed by backward difference at the nominal rate, then
//!   [`segment_offline`].
//! - **MoCap, online**: the same marker, frames through [`OnlineGapFiller`], a causal 2nd-order
//!   10 Hz low-pass per coordinate, backward-difference speed, then [`OnlineDetector`] with
//!   `upstream_delay_s` set to that low-pass's DC group delay. Past a gap longer than the filler
//!   bridges, the position filter restarts at the next seen sample (nothing is invented). The
//!   marker choice is the offline one (it needs the whole trial): the online path is causal from
//!   the gap filler on.
//! - **Flow** (when the session has a camera stream): [`FlowStage`] frame by frame into
//!   [`OnlineDetector`] with [`OnlineParams::flow`], and [`flow_offline`] into
//!   [`segment_offline`].
//!
//! A trial whose data does not cover it (the stream starts late or ends early, or has a hole),
//! or that the offline rule refuses (e.g. a key press in the middle of a movement makes the
//! trial start moving), is reported with the reason, never guessed.

use super::compare::Distribution;
use super::offline::{check_samples, segment_offline, OfflineParams, Phase, Unsegmentable};
use super::online::{dc_group_delay_samples, OnlineDetector, OnlineEvent, OnlineParams};
use crate::dsp::{butter_lowpass, sosfiltfilt, CausalFilter, Sos};
use crate::flow::{flow_offline, FlowParams, FlowStage};
use crate::kinematics::{velocities, VelocityStream};
use crate::mocap::{
    choose_hand_marker, fill_track_linear, marker_track, EdgeGaps, MarkerFrame, OnlineGapFiller,
    DEFAULT_MAX_GAP_S,
};
use crate::plot::{SpeedSeries, TrialSeries};
use crate::session::dumper::{DumpFolder, Payload};
use crate::session::format::{SessionFile, StreamKind, TrialTruth};
use crate::yarp::image::Image;
use serde::Serialize;
use std::fmt;
use std::path::{Path, PathBuf};

/// Everything the evaluation runs with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalParams {
    /// The offline rule for MoCap speed.
    pub offline: OfflineParams,
    /// The offline rule for flow speed (see [`EvalParams::default`] for its prominence).
    pub offline_flow: OfflineParams,
    /// Order of the low-pass on marker positions.
    pub position_order: usize,
    /// Its cut-off, Hz (the method's 10 Hz).
    pub position_cutoff_hz: f64,
    /// Longest occlusion the online gap filler bridges, seconds.
    pub online_max_gap_s: f64,
    /// Online detector for MoCap speed in mm/s (`sample_rate_hz` and `upstream_delay_s` are set
    /// from the stream and the position low-pass).
    pub online_mocap: OnlineParams,
    /// Online detector for flow speed in px/frame.
    pub online_flow: OnlineParams,
    /// The flow stage.
    pub flow: FlowParams,
    /// A stream whose first (last) sample is more than this after (before) the trial's start
    /// (end) does not cover the trial: refused as cut, seconds.
    pub cut_tolerance_s: f64,
}

impl Default for EvalParams {
    fn default() -> Self {
        EvalParams {
            offline: OfflineParams::default(),
            offline_flow: OfflineParams::default(),
            position_order: 2,
            position_cutoff_hz: 10.0,
            online_max_gap_s: DEFAULT_MAX_GAP_S,
            online_mocap: OnlineParams::mocap_mm(),
            online_flow: OnlineParams::flow(),
            flow: FlowParams::default(),
            cut_tolerance_s: 0.1,
        }
    }
}

/// Why a session could not be evaluated at all.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// `session.toml` unreadable.
    #[error(transparent)]
    Session(#[from] crate::session::format::SessionError),
    /// A dumper folder unreadable.
    #[error(transparent)]
    Dump(#[from] crate::session::dumper::DumpError),
    /// Something in the session that the evaluation cannot use.
    #[error("{}: {detail}", path.display())]
    Bad {
        /// The file or folder.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// Bad parameters.
    #[error("evaluation parameters: {0}")]
    Params(String),
}

/// The two speed sources.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SourceKind {
    /// Optotrak hand marker.
    Mocap,
    /// Optical flow of the camera.
    Flow,
}

impl fmt::Display for SourceKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            SourceKind::Mocap => "mocap",
            SourceKind::Flow => "flow",
        })
    }
}

/// Why a trial was not segmented by a source.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    /// The stream has no sample in the trial.
    #[error("no {0} samples between the key presses")]
    NoSamples(&'static str),
    /// The stream starts after the trial start or ends before its end.
    #[error(
        "{stream} data cut: covers {first:.3} .. {last:.3} s of the trial's 0 .. {length:.3} s"
    )]
    Cut {
        /// Which stream.
        stream: &'static str,
        /// First sample, seconds after the key press.
        first: f64,
        /// Last sample, seconds after the key press.
        last: f64,
        /// Trial length, seconds.
        length: f64,
    },
    /// None of the hand markers 1–4 is seen in the trial.
    #[error("no hand marker (1-4) seen in the trial")]
    NoHandMarker,
    /// A Bottle that is not a marker frame, or another decoding problem.
    #[error("{0}")]
    Decode(String),
    /// The offline rule refused the trial.
    #[error("offline: {0}")]
    Offline(#[from] Unsegmentable),
    /// The flow could not be computed.
    #[error("flow: {0}")]
    Flow(String),
    /// No key press closes the trial.
    #[error("no key press ends the trial")]
    NoEndKey,
}

/// What the online detector announced in a trial (times in seconds on the session clock).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct OnlineBounds {
    /// Announced transport start and when it was announced.
    pub start: Option<(f64, f64)>,
    /// Transport end, the re-dated start, and when the end was announced.
    pub end: Option<(f64, f64, f64)>,
    /// Samples the gap filler released as missing (not fed to the detector).
    pub missing_samples: usize,
}

/// One source's result for one trial.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceResult {
    /// Offline transport bounds (session clock), or why there are none.
    pub offline: Result<Phase, Refusal>,
    /// Online announcements (also when the offline rule refused the trial; empty when the data
    /// did not cover the trial and the detector did not run).
    pub online: OnlineBounds,
}

/// One trial of one subject.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialResult {
    /// Subject number (from `session.toml`, else the folder's position).
    pub subject: u32,
    /// Trial number.
    pub trial: u32,
    /// Key press starting the trial, session clock.
    pub key_press: f64,
    /// Key press ending it (`None` for a last trial without one).
    pub next_key_press: Option<f64>,
    /// Ground truth, for synthetic sessions.
    pub truth: Option<TrialTruth>,
    /// MoCap path.
    pub mocap: SourceResult,
    /// Flow path, when the session has a camera stream.
    pub flow: Option<SourceResult>,
}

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
    pub source: SourceKind,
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

/// The subject session folders under `dir`: `dir` itself when it holds `session.toml`, else its
/// `subject_*` sub-folders that do, in name order.
pub fn subject_folders(dir: &Path) -> Result<Vec<PathBuf>, EvalError> {
    if dir.join(crate::session::format::FILE_NAME).is_file() {
        return Ok(vec![dir.to_path_buf()]);
    }
    let read = std::fs::read_dir(dir).map_err(|e| EvalError::Bad {
        path: dir.to_path_buf(),
        detail: e.to_string(),
    })?;
    let mut out: Vec<PathBuf> = read
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("subject_"))
                && p.join(crate::session::format::FILE_NAME).is_file()
        })
        .collect();
    out.sort();
    if out.is_empty() {
        return Err(EvalError::Bad {
            path: dir.to_path_buf(),
            detail: "neither session.toml nor subject_*/session.toml".into(),
        });
    }
    Ok(out)
}

/// Evaluates every subject folder of `dir` (see [`subject_folders`]), subjects in parallel.
pub fn evaluate_session(dir: &Path, params: &EvalParams) -> Result<SessionEvaluation, EvalError> {
    let folders = subject_folders(dir)?;
    let workers = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .min(folders.len());
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut done: Vec<(usize, Result<Vec<TrialResult>, EvalError>)> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..workers)
            .map(|_| {
                s.spawn(|| {
                    let mut out = Vec::new();
                    loop {
                        let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some(folder) = folders.get(k) else {
                            break out;
                        };
                        out.push((k, evaluate_subject(folder, k as u32 + 1, params)));
                    }
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("an evaluation worker panicked"))
            .collect()
    });
    done.sort_by_key(|d| d.0);
    let mut trials = Vec::new();
    for (_, r) in done {
        trials.extend(r?);
    }
    Ok(summarise(trials))
}

/// Builds the distributions from per-trial results.
pub fn summarise(trials: Vec<TrialResult>) -> SessionEvaluation {
    let mocap = summarise_source(&trials, SourceKind::Mocap);
    let flow = trials
        .iter()
        .any(|t| t.flow.is_some())
        .then(|| summarise_source(&trials, SourceKind::Flow));
    SessionEvaluation {
        trials,
        mocap,
        flow,
    }
}

fn summarise_source(trials: &[TrialResult], kind: SourceKind) -> SourceSummary {
    let mut s = SourceSummary {
        source: kind,
        trials: 0,
        segmented: 0,
        refused: Vec::new(),
        online_missed: Vec::new(),
        online_start_error: stats(&[]),
        online_redated_start_error: stats(&[]),
        online_end_error: stats(&[]),
        start_delay: stats(&[]),
        end_delay: stats(&[]),
        offline_start_vs_truth: stats(&[]),
        offline_end_vs_truth: stats(&[]),
        offline_start_bias: stats(&[]),
        offline_end_bias: stats(&[]),
        online_start_vs_truth: stats(&[]),
        online_end_vs_truth: stats(&[]),
        end_delay_vs_truth: stats(&[]),
    };
    let mut v: [Vec<f64>; 12] = Default::default();
    for t in trials {
        let r = match kind {
            SourceKind::Mocap => &t.mocap,
            SourceKind::Flow => match &t.flow {
                Some(r) => r,
                None => continue,
            },
        };
        s.trials += 1;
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
                s.refused.push(excluded(why.to_string()));
                continue;
            }
        };
        s.segmented += 1;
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
            None => s.online_missed.push(excluded("no online start".into())),
        }
        match r.online.end {
            Some((te, redated, at)) => {
                v[1].push((redated - off.start).abs());
                v[2].push((te - off.end).abs());
                v[4].push(at - off.end);
            }
            None => s.online_missed.push(excluded("no online end".into())),
        }
    }
    s.online_start_error = stats(&v[0]);
    s.online_redated_start_error = stats(&v[1]);
    s.online_end_error = stats(&v[2]);
    s.start_delay = stats(&v[3]);
    s.end_delay = stats(&v[4]);
    s.offline_start_vs_truth = stats(&v[5]);
    s.offline_end_vs_truth = stats(&v[6]);
    s.offline_start_bias = stats(&v[7]);
    s.offline_end_bias = stats(&v[8]);
    s.online_start_vs_truth = stats(&v[9]);
    s.online_end_vs_truth = stats(&v[10]);
    s.end_delay_vs_truth = stats(&v[11]);
    s
}

/// A subject's streams read from disk.
struct SubjectData {
    file: SessionFile,
    /// Marker frames with their times (decode errors kept per frame).
    mocap: Vec<(f64, Result<MarkerFrame, String>)>,
    mocap_rate_hz: f64,
    keys: Vec<f64>,
    camera: Option<DumpFolder>,
}

fn stream_folder(dir: &Path, file: &SessionFile, kind: StreamKind) -> Option<PathBuf> {
    file.stream(kind).map(|s| dir.join(&s.folder))
}

fn read_subject(dir: &Path) -> Result<SubjectData, EvalError> {
    let file = SessionFile::read(dir)?;
    let bad = |detail: &str| EvalError::Bad {
        path: dir.join(crate::session::format::FILE_NAME),
        detail: detail.into(),
    };
    let mocap_dir =
        stream_folder(dir, &file, StreamKind::Mocap).ok_or_else(|| bad("no mocap stream"))?;
    let keys_dir =
        stream_folder(dir, &file, StreamKind::Keys).ok_or_else(|| bad("no keys stream"))?;
    let mocap_rate_hz = file
        .stream(StreamKind::Mocap)
        .and_then(|s| s.rate_hz)
        .unwrap_or(100.0);
    let folder = DumpFolder::read(&mocap_dir)?;
    let mocap = folder
        .entries
        .iter()
        .map(|e| {
            let frame = match &e.payload {
                Payload::Bottle(b) => MarkerFrame::from_bottle(b).map_err(|err| {
                    format!(
                        "{} line {}: {err}",
                        mocap_dir.join("data.log").display(),
                        e.line
                    )
                }),
                Payload::Image { .. } => {
                    Err(format!("line {}: an image, not a marker frame", e.line))
                }
            };
            (e.time, frame)
        })
        .collect();
    let keys = DumpFolder::read(&keys_dir)?
        .entries
        .iter()
        .map(|e| e.time)
        .collect();
    let camera = match stream_folder(dir, &file, StreamKind::Camera) {
        Some(d) if d.is_dir() => Some(DumpFolder::read(&d)?),
        _ => None,
    };
    Ok(SubjectData {
        file,
        mocap,
        mocap_rate_hz,
        keys,
        camera,
    })
}

/// The `[from, to)` sample range of increasing `times` (by time).
fn window(times: impl Fn(usize) -> f64, len: usize, from: f64, to: f64) -> std::ops::Range<usize> {
    let lo = partition(len, |i| times(i) < from);
    let hi = partition(len, |i| times(i) < to);
    lo..hi.max(lo)
}

/// First index in `0..len` where `pred` is false (pred true then false).
fn partition(len: usize, pred: impl Fn(usize) -> bool) -> usize {
    let (mut lo, mut hi) = (0, len);
    while lo < hi {
        let mid = (lo + hi) / 2;
        if pred(mid) {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    lo
}

fn check_cover(
    stream: &'static str,
    t: &[f64],
    from: f64,
    to: f64,
    tolerance: f64,
) -> Result<(), Refusal> {
    let (Some(&first), Some(&last)) = (t.first(), t.last()) else {
        return Err(Refusal::NoSamples(stream));
    };
    if first - from > tolerance || to - last > tolerance {
        return Err(Refusal::Cut {
            stream,
            first: first - from,
            last: last - from,
            length: to - from,
        });
    }
    // Holes: the offline rule's gap check on the sample times.
    check_samples(t, &vec![0.0; t.len()], &OfflineParams::default())?;
    Ok(())
}

/// Evaluates one subject folder; `fallback_subject` numbers it when `session.toml` does not.
pub fn evaluate_subject(
    dir: &Path,
    fallback_subject: u32,
    params: &EvalParams,
) -> Result<Vec<TrialResult>, EvalError> {
    let data = read_subject(dir)?;
    let subject = data.file.subject.unwrap_or(fallback_subject);
    let mut out = Vec::with_capacity(data.file.trials.len());
    for (k, entry) in data.file.trials.iter().enumerate() {
        let Some(&key_press) = data.keys.get(k) else {
            out.push(TrialResult {
                subject,
                trial: entry.trial,
                key_press: f64::NAN,
                next_key_press: None,
                truth: entry.truth,
                mocap: refused(Refusal::NoSamples("key press")),
                flow: data
                    .camera
                    .as_ref()
                    .map(|_| refused(Refusal::NoSamples("key press"))),
            });
            continue;
        };
        let next = data.keys.get(k + 1).copied();
        let (mocap, flow) = match next {
            None => (
                refused(Refusal::NoEndKey),
                data.camera.as_ref().map(|_| refused(Refusal::NoEndKey)),
            ),
            Some(end) => (
                mocap_trial(&data, key_press, end, params),
                data.camera
                    .as_ref()
                    .map(|cam| flow_trial(cam, key_press, end, params)),
            ),
        };
        out.push(TrialResult {
            subject,
            trial: entry.trial,
            key_press,
            next_key_press: next,
            truth: entry.truth,
            mocap,
            flow,
        });
    }
    Ok(out)
}

fn refused(why: Refusal) -> SourceResult {
    SourceResult {
        offline: Err(why),
        online: OnlineBounds::default(),
    }
}

/// The MoCap speed of one trial as the offline rule gets it: times and speed (mm/s).
struct MocapSpeed {
    t: Vec<f64>,
    speed: Vec<f64>,
}

/// Frames and times of one trial, checked for cover and decoding.
fn mocap_frames(
    data: &SubjectData,
    from: f64,
    to: f64,
    params: &EvalParams,
) -> Result<(Vec<f64>, Vec<MarkerFrame>), Refusal> {
    let r = window(|i| data.mocap[i].0, data.mocap.len(), from, to);
    let rows = &data.mocap[r];
    let t: Vec<f64> = rows.iter().map(|r| r.0).collect();
    check_cover("mocap", &t, from, to, params.cut_tolerance_s)?;
    let frames = rows
        .iter()
        .map(|r| r.1.clone().map_err(Refusal::Decode))
        .collect::<Result<Vec<_>, _>>()?;
    Ok((t, frames))
}

fn position_lowpass(params: &EvalParams, rate_hz: f64) -> Result<Sos, Refusal> {
    butter_lowpass(params.position_order, params.position_cutoff_hz, rate_hz)
        .map_err(|e| Refusal::Offline(Unsegmentable::Filter(e)))
}

fn offline_mocap_speed(
    t: &[f64],
    frames: &[MarkerFrame],
    marker: usize,
    sos: &Sos,
    rate_hz: f64,
) -> Result<MocapSpeed, Refusal> {
    let track = marker_track(frames, marker);
    let filled = fill_track_linear(t, &track, EdgeGaps::default())
        .map_err(|e| Refusal::Decode(e.to_string()))?;
    let mut cols: Vec<Vec<f64>> = Vec::with_capacity(3);
    for d in 0..3 {
        let x: Vec<f64> = filled.iter().map(|p| p[d]).collect();
        let needed = sos.default_padlen() + 1;
        if x.len() < needed {
            return Err(Unsegmentable::TooShort {
                samples: x.len(),
                needed,
            }
            .into());
        }
        cols.push(sosfiltfilt(sos, &x).map_err(|e| Refusal::Offline(Unsegmentable::Filter(e)))?);
    }
    let positions: Vec<[f64; 3]> = (0..t.len())
        .map(|i| [cols[0][i], cols[1][i], cols[2][i]])
        .collect();
    let speed = velocities(&positions, 1.0 / rate_hz)
        .iter()
        .map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt())
        .collect();
    Ok(MocapSpeed {
        t: t[1..].to_vec(),
        speed,
    })
}

/// The online MoCap path over one trial's frames.
fn online_mocap(
    t: &[f64],
    frames: &[MarkerFrame],
    marker: usize,
    sos: &Sos,
    rate_hz: f64,
    params: &EvalParams,
) -> Result<OnlineBounds, Refusal> {
    let detector_params = OnlineParams {
        sample_rate_hz: rate_hz,
        upstream_delay_s: dc_group_delay_samples(sos) / rate_hz,
        ..params.online_mocap
    };
    let mut detector =
        OnlineDetector::new(detector_params).map_err(|e| Refusal::Decode(e.to_string()))?;
    let mut filler = OnlineGapFiller::new(params.online_max_gap_s);
    let mut filters: Option<[CausalFilter; 3]> = None;
    let mut velocity = VelocityStream::new();
    let mut bounds = OnlineBounds::default();
    let mut released = Vec::new();
    let dt = 1.0 / rate_hz;
    for (k, (&now, frame)) in t.iter().zip(frames).enumerate() {
        released.clear();
        filler
            .push(now, frame.position(marker), &mut released)
            .map_err(|e| Refusal::Decode(e.to_string()))?;
        if k + 1 == t.len() {
            filler.flush(&mut released);
        }
        for s in &released {
            let Some(p) = s.sample.position() else {
                // Beyond the bridged gap: restart the position filter at the next seen sample.
                bounds.missing_samples += 1;
                filters = None;
                velocity.reset();
                continue;
            };
            let f =
                filters.get_or_insert_with(|| p.map(|x| CausalFilter::with_steady_state(sos, x)));
            let q = [f[0].step(p[0]), f[1].step(p[1]), f[2].step(p[2])];
            let Some(v) = velocity.push(q, dt) else {
                continue;
            };
            let speed = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            let d = detector
                .push(s.t, speed)
                .map_err(|e| Refusal::Decode(format!("online detector: {e}")))?;
            // A bridged sample is decided when the gap closes: announce at the newest frame.
            if let Some(d) = d {
                record(&mut bounds, d.event, d.at.max(now));
            }
        }
        if bounds.end.is_some() {
            break;
        }
    }
    Ok(bounds)
}

fn record(bounds: &mut OnlineBounds, event: OnlineEvent, at: f64) {
    match event {
        OnlineEvent::TransportStart { t } => bounds.start = Some((t, at)),
        OnlineEvent::TransportEnd { t, start, .. } => bounds.end = Some((t, start, at)),
        OnlineEvent::Reach { .. } => {}
    }
}

fn mocap_trial(data: &SubjectData, from: f64, to: f64, params: &EvalParams) -> SourceResult {
    let run = || -> Result<SourceResult, Refusal> {
        let (t, frames) = mocap_frames(data, from, to, params)?;
        let marker = choose_hand_marker(&frames).ok_or(Refusal::NoHandMarker)?;
        let sos = position_lowpass(params, data.mocap_rate_hz)?;
        let speed = offline_mocap_speed(&t, &frames, marker, &sos, data.mocap_rate_hz)?;
        // The online path runs even when the offline rule refuses: it cannot know.
        let online = online_mocap(&t, &frames, marker, &sos, data.mocap_rate_hz, params)?;
        Ok(SourceResult {
            offline: segment_offline(&speed.t, &speed.speed, &params.offline)
                .map(|seg| seg.transport)
                .map_err(Refusal::from),
            online,
        })
    };
    run().unwrap_or_else(refused)
}

/// Camera frames of one trial, loaded, with their times.
fn camera_frames(
    cam: &DumpFolder,
    from: f64,
    to: f64,
    params: &EvalParams,
) -> Result<(Vec<f64>, Vec<Image>), Refusal> {
    let r = window(|i| cam.entries[i].time, cam.entries.len(), from, to);
    let entries = &cam.entries[r];
    let t: Vec<f64> = entries.iter().map(|e| e.time).collect();
    check_cover("camera", &t, from, to, params.cut_tolerance_s)?;
    let images = entries
        .iter()
        .map(|e| cam.load_image(e).map_err(|e| Refusal::Flow(e.to_string())))
        .collect::<Result<Vec<_>, _>>()?;
    Ok((t, images))
}

fn flow_trial(cam: &DumpFolder, from: f64, to: f64, params: &EvalParams) -> SourceResult {
    let run = || -> Result<SourceResult, Refusal> {
        let (t, images) = camera_frames(cam, from, to, params)?;
        let flow = |e: crate::flow::FlowError| Refusal::Flow(e.to_string());
        let track =
            flow_offline(images.iter().zip(t.iter().copied()), &params.flow).map_err(flow)?;
        let offline = segment_offline(&track.t, &track.speed(), &params.offline_flow)
            .map(|seg| seg.transport)
            .map_err(Refusal::from);
        let mut stage = FlowStage::new(params.flow).map_err(flow)?;
        let mut detector = OnlineDetector::new(params.online_flow)
            .map_err(|e| Refusal::Flow(format!("online detector: {e}")))?;
        let mut bounds = OnlineBounds::default();
        for (image, &ti) in images.iter().zip(&t) {
            let Some(sample) = stage.push(image, ti).map_err(flow)? else {
                continue;
            };
            if let Some(d) = detector
                .push(sample.t, sample.speed())
                .map_err(|e| Refusal::Flow(format!("online detector: {e}")))?
            {
                record(&mut bounds, d.event, d.at);
            }
            if bounds.end.is_some() {
                break;
            }
        }
        Ok(SourceResult {
            offline,
            online: bounds,
        })
    };
    run().unwrap_or_else(refused)
}

/// The speed profiles of one trial for drawing: MoCap speed (mm/s, after the 10 Hz position
/// low-pass, as the offline rule gets it) and, when the session has a camera, the zero-phase
/// flow speed (px/frame). `dir` is a subject folder or a folder of them; `subject` picks one
/// (by the number in its `session.toml`; required when there are several).
pub fn trial_series(
    dir: &Path,
    subject: Option<u32>,
    trial: u32,
    params: &EvalParams,
) -> Result<(TrialSeries, TrialInfo), EvalError> {
    let folders = subject_folders(dir)?;
    let folder = match (subject, folders.len()) {
        (None, 1) => folders[0].clone(),
        (None, n) => {
            return Err(EvalError::Bad {
                path: dir.to_path_buf(),
                detail: format!("{n} subject folders: choose one with --subject"),
            })
        }
        (Some(s), _) => {
            let mut found = None;
            for f in &folders {
                if SessionFile::read(f)?.subject == Some(s) {
                    found = Some(f.clone());
                    break;
                }
            }
            found.ok_or_else(|| EvalError::Bad {
                path: dir.to_path_buf(),
                detail: format!("no subject {s}"),
            })?
        }
    };
    let data = read_subject(&folder)?;
    let k = data
        .file
        .trials
        .iter()
        .position(|t| t.trial == trial)
        .ok_or_else(|| EvalError::Bad {
            path: folder.join(crate::session::format::FILE_NAME),
            detail: format!("no trial {trial}"),
        })?;
    let (Some(&from), Some(&to)) = (data.keys.get(k), data.keys.get(k + 1)) else {
        return Err(EvalError::Bad {
            path: folder.clone(),
            detail: format!("trial {trial} has no key presses on both sides"),
        });
    };
    let bad = |why: Refusal| EvalError::Bad {
        path: folder.clone(),
        detail: format!("trial {trial}: {why}"),
    };
    let mut series = TrialSeries::default();
    let (t, frames) = mocap_frames(&data, from, to, params).map_err(bad)?;
    let marker = choose_hand_marker(&frames)
        .ok_or(Refusal::NoHandMarker)
        .map_err(bad)?;
    let sos = position_lowpass(params, data.mocap_rate_hz).map_err(bad)?;
    let speed = offline_mocap_speed(&t, &frames, marker, &sos, data.mocap_rate_hz).map_err(bad)?;
    series.mocap = SpeedSeries {
        t: speed.t.iter().map(|x| x - from).collect(),
        speed: speed.speed,
    };
    if let Some(cam) = &data.camera {
        let (t, images) = camera_frames(cam, from, to, params).map_err(bad)?;
        let track = flow_offline(images.iter().zip(t.iter().copied()), &params.flow)
            .map_err(|e| bad(Refusal::Flow(e.to_string())))?;
        series.flow = SpeedSeries {
            t: track.t.iter().map(|x| x - from).collect(),
            speed: track.speed(),
        };
    }
    let entry = &data.file.trials[k];
    Ok((
        series,
        TrialInfo {
            subject: data.file.subject,
            trial,
            key_press: from,
            marker: marker + 1,
            truth: entry.truth,
        },
    ))
}

/// What [`trial_series`] found besides the speeds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialInfo {
    /// Subject number, if the session names one.
    pub subject: Option<u32>,
    /// Trial number.
    pub trial: u32,
    /// Key press (session clock); the series count from it.
    pub key_press: f64,
    /// The hand marker used (1–4).
    pub marker: usize,
    /// Ground truth, for synthetic sessions.
    pub truth: Option<TrialTruth>,
}
