//! Recorded sessions through the pipeline, trial by trial: the live paths' events (the very code
//! the service runs) and the offline rule on what they recorded, with the ground truth of
//! synthetic sessions beside them.
//!
//! A subject's streams are read from its dumper folders and fed to the paths in time order, key
//! presses first on equal times (what the aligner does live). The MoCap path gets keys + MoCap,
//! the camera path keys + images, each on its own (a MoCap answer never waits for the camera),
//! and subjects run in parallel. A trial runs from its key press to the next; trial `k` of the
//! session's table is the `k`-th press. Frames that do not decode, and images that do not load,
//! are skipped and counted, as live; the hole they leave is the offline rule's to judge.

use crate::experiment::protocol::{Trial, TrialTruth};
use crate::mocap::MarkerFrame;
use crate::pipeline::aligned::Path as LivePath;
use crate::pipeline::offline::{flow_offline, mocap_offline, OfflineRule, OfflineSegmentation};
use crate::pipeline::{
    CameraParams, CameraPath, Event, FeatureFrame, MocapParams, MocapPath, Recording, SetupError,
    SkipReason, Source, Transport, TrialOutcome,
};
use crate::segment::Phase;
use crate::session::dumper::{DumpFolder, Payload};
use crate::session::format::{SessionFile, StreamKind};
use rayon::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};

pub use crate::pipeline::offline::Refusal;

/// Everything a session is run with.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EvalParams {
    /// The live MoCap path (recording is switched on by the evaluation).
    pub mocap: MocapParams,
    /// The live camera path.
    pub camera: CameraParams,
    /// The offline rule.
    pub rule: OfflineRule,
    /// Keep every trial's feature frames in the results (for the dataset builder).
    pub keep_frames: bool,
    /// Skip the camera even when the session has one.
    pub skip_camera: bool,
}

/// Why a session could not be run at all.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// `session.toml` unreadable.
    #[error(transparent)]
    Session(#[from] crate::session::format::SessionError),
    /// A dumper folder unreadable.
    #[error(transparent)]
    Dump(#[from] crate::session::dumper::DumpError),
    /// A session without a stream the evaluation needs.
    #[error("{}: no {what} stream", path.display())]
    NoStream {
        /// The session file.
        path: PathBuf,
        /// Which.
        what: &'static str,
    },
    /// A folder that is not a session.
    #[error("{}: neither session.toml nor subject_*/session.toml", path.display())]
    NotASession {
        /// The folder.
        path: PathBuf,
    },
    /// A folder that cannot be listed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The folder.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The trial asked for is not in the session.
    #[error("{}: {detail}", path.display())]
    NoSuchTrial {
        /// The session folder.
        path: PathBuf,
        /// Which and why.
        detail: String,
    },
    /// The pipeline refused its parameters.
    #[error("pipeline: {0}")]
    Setup(#[from] SetupError),
}

/// What the live detector announced in a trial (session clock, seconds).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct OnlineBounds {
    /// Announced transport start and when it was announced.
    pub start: Option<(f64, f64)>,
    /// Transport end, the re-dated start, and when the end was announced.
    pub end: Option<(f64, f64, f64)>,
}

/// One source's result for one trial.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceResult {
    /// Offline transport bounds, or why there are none.
    pub offline: Result<Phase, Refusal>,
    /// The live detector's announcements.
    pub online: OnlineBounds,
    /// The transport the live path found, or why it found none.
    pub outcome: TrialOutcome,
    /// Every feature frame of the trial ([`EvalParams::keep_frames`]; else empty).
    pub frames: Vec<FeatureFrame>,
    /// What the offline rule saw (only for the trial asked for by [`trial_series`]).
    pub detail: Option<Box<OfflineSegmentation>>,
    /// Samples skipped in the trial (undecodable frames, unreadable images).
    pub skipped_samples: usize,
}

impl SourceResult {
    fn refused(why: Refusal) -> SourceResult {
        SourceResult {
            offline: Err(why),
            online: OnlineBounds::default(),
            outcome: TrialOutcome::Skipped(SkipReason::InputEnded),
            frames: Vec::new(),
            detail: None,
            skipped_samples: 0,
        }
    }

    /// The transport the live path found.
    pub fn online_transport(&self) -> Option<&Transport> {
        match &self.outcome {
            TrialOutcome::Transport(t) => Some(t),
            TrialOutcome::Skipped(_) => None,
        }
    }
}

/// One trial of one subject.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialResult {
    /// Subject number (from `session.toml`, else the folder's position).
    pub subject: u32,
    /// Trial number.
    pub trial: u32,
    /// The session's row for the trial (labels, shelf slot, truth).
    pub entry: Trial,
    /// Key press starting the trial, session clock (NaN when the session has none for it).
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

/// The subject session folders under `dir`: `dir` itself when it holds `session.toml`, else its
/// `subject_*` sub-folders that do, in name order.
pub fn subject_folders(dir: &Path) -> Result<Vec<PathBuf>, EvalError> {
    if dir.join(crate::session::format::FILE_NAME).is_file() {
        return Ok(vec![dir.to_path_buf()]);
    }
    let read = std::fs::read_dir(dir).map_err(|source| EvalError::Io {
        path: dir.to_path_buf(),
        source,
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
        return Err(EvalError::NotASession {
            path: dir.to_path_buf(),
        });
    }
    Ok(out)
}

/// Runs every subject folder of `dir`, subjects in parallel; trials in (subject folder, trial)
/// order.
pub fn run_session(dir: &Path, params: &EvalParams) -> Result<Vec<TrialResult>, EvalError> {
    let folders = subject_folders(dir)?;
    let runs: Vec<Result<Vec<TrialResult>, EvalError>> = folders
        .par_iter()
        .enumerate()
        .map(|(k, folder)| evaluate_subject(folder, k as u32 + 1, params))
        .collect();
    let mut trials = Vec::new();
    for r in runs {
        trials.extend(r?);
    }
    Ok(trials)
}

/// A subject's streams read from disk.
struct SubjectData {
    file: SessionFile,
    /// Marker frames with their times; `None` where a frame did not decode.
    mocap: Vec<(f64, Option<MarkerFrame>)>,
    keys: Vec<f64>,
    camera: Option<DumpFolder>,
}

fn read_subject(dir: &Path, skip_camera: bool) -> Result<SubjectData, EvalError> {
    let file = SessionFile::read(dir)?;
    let no = |what| EvalError::NoStream {
        path: dir.join(crate::session::format::FILE_NAME),
        what,
    };
    let folder = |kind| file.stream(kind).map(|s| dir.join(&s.folder));
    let mocap_dir = folder(StreamKind::Mocap).ok_or_else(|| no("mocap"))?;
    let keys_dir = folder(StreamKind::Keys).ok_or_else(|| no("keys"))?;
    let mocap_folder = DumpFolder::read(&mocap_dir)?;
    let mut logged = false;
    let mocap = mocap_folder
        .entries
        .iter()
        .map(|e| {
            let frame = match &e.payload {
                Payload::Bottle(b) => MarkerFrame::from_bottle(b).map_err(|err| err.to_string()),
                Payload::Image { .. } => Err("an image, not a marker frame".to_string()),
            };
            match frame {
                Ok(f) => (e.time, Some(f)),
                Err(why) => {
                    if !logged {
                        tracing::warn!(
                            "{} line {}: {why}; skipping such frames (counted per trial; each \
                             trial is evaluated on the frames that remain)",
                            mocap_dir.join("data.log").display(),
                            e.line
                        );
                        logged = true;
                    }
                    (e.time, None)
                }
            }
        })
        .collect();
    let keys = DumpFolder::read(&keys_dir)?
        .entries
        .iter()
        .map(|e| e.time)
        .collect();
    let camera = match folder(StreamKind::Camera) {
        Some(d) if d.is_dir() && !skip_camera => Some(DumpFolder::read(&d)?),
        _ => None,
    };
    Ok(SubjectData {
        file,
        mocap,
        keys,
        camera,
    })
}

/// One source's result for one trial with the trial's key presses: (index, key press, next).
type SourceRun = (u32, f64, Option<f64>, SourceResult);

/// Builds one source's per-trial results from a path's events.
struct Collector<'a> {
    source: Source,
    rule: &'a OfflineRule,
    keep_frames: bool,
    /// Trial index (in the path) whose offline detail to keep.
    detail_for: Option<u32>,
    online: OnlineBounds,
    skipped: usize,
    done: Vec<SourceRun>,
}

impl<'a> Collector<'a> {
    fn new(source: Source, params: &'a EvalParams, detail_for: Option<u32>) -> Collector<'a> {
        Collector {
            source,
            rule: &params.rule,
            keep_frames: params.keep_frames,
            detail_for,
            online: OnlineBounds::default(),
            skipped: 0,
            done: Vec::new(),
        }
    }

    fn take(&mut self, events: &mut Vec<Event>) {
        for ev in events.drain(..) {
            match ev {
                Event::TrialStarted { .. } | Event::Frame { .. } => {}
                Event::TransportStarted { start, at, .. } => self.online.start = Some((start, at)),
                Event::TransportEnded { transport: t, .. } => {
                    self.online.end = Some((t.end, t.start, t.end_announced_at));
                }
                Event::TrialEnded {
                    trial,
                    key_press,
                    next_key_press,
                    outcome,
                    recording,
                } => {
                    let rec = recording.map(|r| *r).unwrap_or_else(Recording::default);
                    let offline = match self.source {
                        Source::Mocap => mocap_offline(&rec, key_press, next_key_press, self.rule),
                        Source::Flow => flow_offline(&rec, key_press, next_key_press, self.rule),
                    };
                    let (offline, detail) = match offline {
                        Ok(seg) => {
                            let phase = seg
                                .segmentation
                                .as_ref()
                                .map(|s| s.transport)
                                .map_err(|e| Refusal::Rule(e.clone()));
                            let keep = self.detail_for == Some(trial);
                            (phase, keep.then(|| Box::new(seg)))
                        }
                        Err(why) => (Err(why), None),
                    };
                    let result = SourceResult {
                        offline,
                        online: std::mem::take(&mut self.online),
                        outcome,
                        frames: if self.keep_frames {
                            rec.frames
                        } else {
                            Vec::new()
                        },
                        detail,
                        skipped_samples: std::mem::take(&mut self.skipped),
                    };
                    self.done.push((trial, key_press, next_key_press, result));
                }
            }
        }
    }
}

/// The part of a subject's recording one run covers: key presses `keys[first..last]`, samples
/// from `from` on (for the marker choice before the first press) until the press after `last`.
#[derive(Clone, Copy)]
struct Span {
    first_key: usize,
    end_key: usize,
    from: f64,
    to: f64,
}

fn span(keys: &[f64], only: Option<usize>) -> Span {
    match only {
        None => Span {
            first_key: 0,
            end_key: keys.len(),
            from: f64::NEG_INFINITY,
            to: f64::INFINITY,
        },
        Some(k) => Span {
            first_key: k,
            // The closing press ends the trial.
            end_key: (k + 2).min(keys.len()),
            from: if k > 0 {
                keys[k - 1]
            } else {
                f64::NEG_INFINITY
            },
            to: keys.get(k + 1).copied().unwrap_or(f64::INFINITY),
        },
    }
}

/// The driver both sources share, on one path: each input in time order, the key presses at or
/// before its time first, then the input (`feed` gives it to the path and says whether it was
/// skipped, counted for its trial), then the presses after the last input and the end of input;
/// the path's events go to `c` after each step.
fn drive<P: LivePath, T>(
    mut path: P,
    mut c: Collector<'_>,
    keys: &[f64],
    inputs: impl IntoIterator<Item = (f64, T)>,
    mut feed: impl FnMut(&mut P, f64, T, &mut Vec<Event>) -> bool,
) -> Result<Vec<SourceRun>, EvalError> {
    let mut ev = Vec::new();
    let mut k = 0;
    for (t, input) in inputs {
        while k < keys.len() && keys[k] <= t {
            path.key_press(keys[k], &mut ev)?;
            k += 1;
        }
        if feed(&mut path, t, input, &mut ev) {
            c.skipped += 1;
        }
        c.take(&mut ev);
    }
    for &key in &keys[k..] {
        path.key_press(key, &mut ev)?;
    }
    path.finish(&mut ev);
    c.take(&mut ev);
    Ok(c.done)
}

fn run_mocap(
    data: &SubjectData,
    params: &EvalParams,
    span: Span,
    detail_for: Option<u32>,
) -> Result<Vec<SourceRun>, EvalError> {
    let path = MocapPath::new(MocapParams {
        record: true,
        ..params.mocap
    })?;
    let frames = data
        .mocap
        .iter()
        .filter(|(t, _)| *t >= span.from && *t <= span.to)
        .map(|(t, frame)| (*t, frame.as_ref()));
    drive(
        path,
        Collector::new(Source::Mocap, params, detail_for),
        &data.keys[span.first_key..span.end_key],
        frames,
        // A frame that did not decode, or that the path refuses, is skipped.
        |path, t, frame, ev| frame.is_none_or(|f| path.frame(t, f, ev).is_err()),
    )
}

fn run_camera(
    data: &SubjectData,
    cam: &DumpFolder,
    params: &EvalParams,
    span: Span,
    detail_for: Option<u32>,
) -> Result<Vec<SourceRun>, EvalError> {
    let path = CameraPath::new(CameraParams {
        record: true,
        ..params.camera
    })?;
    let images = cam
        .entries
        .iter()
        .filter(|e| e.time >= span.from && e.time <= span.to)
        .map(|e| (e.time, e));
    let mut logged = false;
    drive(
        path,
        Collector::new(Source::Flow, params, detail_for),
        &data.keys[span.first_key..span.end_key],
        images,
        |path, t, e, ev| match cam.load_image(e) {
            Ok(img) => match path.image(t, &img, ev) {
                Ok(()) => false,
                Err(why) => {
                    if !logged {
                        tracing::warn!(
                            "{} line {}: {why}; image skipped (counted per trial; the trial is \
                             evaluated on the images that remain)",
                            cam.dir.display(),
                            e.line
                        );
                        logged = true;
                    }
                    true
                }
            },
            Err(why) => {
                if !logged {
                    tracing::warn!(
                        "{why}; image skipped (counted per trial; the trial is evaluated on the \
                         images that remain; check the camera folder if many are)"
                    );
                    logged = true;
                }
                true
            }
        },
    )
}

/// Runs one subject folder; `fallback_subject` numbers it when `session.toml` does not.
pub fn evaluate_subject(
    dir: &Path,
    fallback_subject: u32,
    params: &EvalParams,
) -> Result<Vec<TrialResult>, EvalError> {
    let data = read_subject(dir, params.skip_camera)?;
    run_subject(&data, fallback_subject, params, None)
}

fn run_subject(
    data: &SubjectData,
    fallback_subject: u32,
    params: &EvalParams,
    only: Option<usize>,
) -> Result<Vec<TrialResult>, EvalError> {
    let subject = data.file.subject.unwrap_or(fallback_subject);
    let span = span(&data.keys, only);
    let detail_for = only.map(|_| 0);
    let (mocap, flow) = rayon::join(
        || run_mocap(data, params, span, detail_for),
        || {
            data.camera
                .as_ref()
                .map(|cam| run_camera(data, cam, params, span, detail_for))
                .transpose()
        },
    );
    let (mut mocap, mut flow) = (mocap?.into_iter(), flow?.map(|f| f.into_iter()));
    let rows: Vec<(usize, &Trial)> = match only {
        None => data.file.trials.iter().enumerate().collect(),
        Some(k) => vec![(k, &data.file.trials[k])],
    };
    let mut out = Vec::with_capacity(rows.len());
    for (k, entry) in rows {
        let (m, f) = if k < data.keys.len() {
            (mocap.next(), flow.as_mut().and_then(|f| f.next()))
        } else {
            (None, None)
        };
        let missing = || SourceResult::refused(Refusal::NoKeyPress);
        let (key_press, next_key_press) = m
            .as_ref()
            .map_or((f64::NAN, None), |(_, kp, next, _)| (*kp, *next));
        out.push(TrialResult {
            subject,
            trial: entry.trial,
            entry: entry.clone(),
            key_press,
            next_key_press,
            truth: entry.truth,
            mocap: m.map_or_else(missing, |m| m.3),
            flow: data
                .camera
                .as_ref()
                .map(|_| f.map_or_else(missing, |f| f.3)),
        });
    }
    Ok(out)
}

/// One trial of a session as the offline rule saw it (for drawing), with what identifies it.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialView {
    /// Subject number, if the session names one.
    pub subject: Option<u32>,
    /// Trial number.
    pub trial: u32,
    /// Key press (session clock).
    pub key_press: f64,
    /// The hand marker used offline (1–4).
    pub marker: Option<usize>,
    /// Ground truth, for synthetic sessions.
    pub truth: Option<TrialTruth>,
    /// The MoCap speed, its filtered form and segmentation.
    pub mocap: OfflineSegmentation,
    /// The same for the flow, when the session has a camera.
    pub flow: Option<Result<OfflineSegmentation, Refusal>>,
}

/// Runs one trial of a session through the pipeline and returns what the offline rule saw.
/// `dir` is a subject folder or a folder of them; `subject` picks one (by the number in its
/// `session.toml`; required when there are several).
pub fn trial_series(
    dir: &Path,
    subject: Option<u32>,
    trial: u32,
    params: &EvalParams,
) -> Result<TrialView, EvalError> {
    let folders = subject_folders(dir)?;
    let no_trial = |detail: String| EvalError::NoSuchTrial {
        path: dir.to_path_buf(),
        detail,
    };
    let folder = match (subject, folders.len()) {
        (None, 1) => folders[0].clone(),
        (None, n) => {
            return Err(no_trial(format!(
                "{n} subject folders: choose one with --subject"
            )))
        }
        (Some(s), _) => {
            let mut found = None;
            for f in &folders {
                if SessionFile::read(f)?.subject == Some(s) {
                    found = Some(f.clone());
                    break;
                }
            }
            found.ok_or_else(|| no_trial(format!("no subject {s}")))?
        }
    };
    let data = read_subject(&folder, params.skip_camera)?;
    let k = data
        .file
        .trials
        .iter()
        .position(|t| t.trial == trial)
        .ok_or_else(|| no_trial(format!("no trial {trial}")))?;
    if k + 1 >= data.keys.len() {
        return Err(no_trial(format!(
            "trial {trial} has no key presses on both sides"
        )));
    }
    let mut r = run_subject(&data, 1, params, Some(k))?;
    let r = r
        .pop()
        .ok_or_else(|| no_trial(format!("no trial {trial}")))?;
    let refusal = |s: &SourceResult| {
        s.offline
            .clone()
            .err()
            .unwrap_or(Refusal::NoSamples(Source::Mocap))
    };
    let mocap = match r.mocap.detail {
        Some(d) => *d,
        None => return Err(no_trial(format!("trial {trial}: {}", refusal(&r.mocap)))),
    };
    let flow = r.flow.map(|f| match f.detail {
        Some(d) => Ok(*d),
        None => Err(refusal(&f)),
    });
    Ok(TrialView {
        subject: data.file.subject,
        trial,
        key_press: r.key_press,
        marker: mocap.marker.map(|m| m + 1),
        truth: r.truth,
        mocap,
        flow,
    })
}
