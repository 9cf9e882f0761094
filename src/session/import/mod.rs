//! Import of the published *Multi-modal Objects Manipulation Dataset* (Lastrico et al., IIT) into
//! sessions.
//!
//! # What the dataset's own loaders say
//!
//! The dataset's repository, `github.com/lindalastrico/objectsManipulationDataset` (read at commit
//! `76aa49a`, 2021-11-11), holds no data, only MATLAB loaders and the trial table. What they
//! establish about the files a user downloads:
//!
//! - `loadMocap.m`: `folder` (example `'../mocap/'`) holds one folder per participant, each with
//!   one `*.csv` per trial (`readmatrix`, so a header line is skipped and empty cells are NaN). It
//!   names the 62 columns itself: `ID, timestamp_yarp, mkr1_x, mkr1_y, mkr1_z, mkr1_visibility, …,
//!   mkr15_visibility`, and reads them by position: columns 6, 10, …, 62 are the flags, 0 when the
//!   marker was seen, 1 when not (it then sets that marker's x, y, z to NaN). Participants and
//!   trials are numbered by listing order (`data{k,i}`: k-th folder, i-th file). Coordinates are
//!   millimetres (`animatedPlot.m` divides them by 1000 before plotting); `timestamp_yarp` is the
//!   YARP time in seconds, the clock every sensor shares (the README: "a common timestamp is given,
//!   thanks to the middleware YARP"). A commented-out older version built it from per-trial start
//!   and end stamps with `linspace`.
//! - `createVideo.m (participant, trial, sensor, inputDir, …)`: images are under
//!   `<inputDir>/cam_<sensor>/<participant folder>/<trial folder>/`, found as the first folder
//!   whose name contains the participant's (the trial's) number as text (`contains`, so trial 3
//!   would also match `P013_Trial_001`: we parse the numbers instead); the frames are that folder's
//!   `*.jpg` in name order (its comment: names need not start at 1, e.g. `0000583.jpg`); `data.txt`
//!   in the same folder is read with `importdata`, column 1 is the YARP timestamp of each frame
//!   (used for the frame rate, `median(1./diff(t))`). Sensor 0 is the robot (iCub) camera, 1 the
//!   lateral and 2 the back high-resolution camera (`loadTimestampsCameras.m` calls cam_2
//!   "frontal"). `animatedPlot.m`'s example names the resulting video `P013_Trial_062.avi` after
//!   the trial folder, so trial folders are named like `P013_Trial_062`, and it pairs the camera
//!   timestamps with the video's frames in order ("~22 Hz if robot's, ~30 Hz if high res"; MoCap
//!   "~100 Hz").
//! - `loadTimestampsCameras.m (rootFolder)` (example `'../data/'`): the first three entries of
//!   `rootFolder` are the cameras (`cam_0`, `cam_1`, `cam_2`), each with one folder per participant
//!   holding a `data.log` whose column 1 (`importdata`) is the YARP time of each of the
//!   participant's frames. A deleted predecessor, `loadCameras.m` (commit `206cedd`), has
//!   commented-out code that reads such a log as dumper lines (`SEQ TIME 00000583.jpg …`) and
//!   writes it back as `TIME FRAME` (`%.6f %08d`).
//! - `trialSequence.xlsx`: the 80 trials; its first sheet is the table embedded here
//!   ([`Protocol::standard`]; compared cell by cell with that commit's file), so `--trials` may
//!   be left out.
//!
//! Not in the repository (assumptions, each checked where it can be): the exact names of the
//! participant, trial and CSV files (we take the first number of a participant folder's name as the
//! subject and the last number of a trial folder's or CSV file's name as the trial, so `P013`,
//! `P013_Trial_062` and `P013_Trial_062.csv` all work; CSV files whose names hold no number are
//! numbered in name order as `loadMocap.m` does); whether the CSV has a header (both are read; a
//! header must name the columns as above, so a file with another column order is refused, not
//! misread); `data.txt`'s further columns (not used); the `data.log` forms (see
//! [`parse_participant_log`]). Whether column 1 of `data.txt` really is on the MoCap clock is
//! checked per trial: frames that do not overlap their MoCap trial are a warning.
//!
//! # Input layouts
//!
//! - `--mocap DIR`: `DIR/<participant>/*.csv`, one file per trial (or `DIR/*.csv`: one subject).
//! - `--cameras DIR` (optional; `--data` is the dataset's name for it), detected from its contents:
//!   - **camera first**, the dataset's: `DIR/cam_<K>/<participant>/<trial>/` with `*.jpg` frames
//!     and a `data.txt` (n-th line ↔ n-th frame), or, without `data.txt`, the participant folder's
//!     `data.log` (looked up by the frame's number); a participant folder that is itself a dumper
//!     folder (`info.log`, `data.log`, frames) is also accepted;
//!   - **subject first**: `DIR/<subject>/…/cam_<K>/` dumper folders (`info.log`, `data.log`,
//!     frames), several of one camera merged in time order.
//! - `--trials FILE` (optional): the trial table, else the embedded one.
//!
//! # Output
//!
//! One session per subject, `<out>/subject_NN/`, written under a temporary name and renamed when
//! complete (a failed subject leaves nothing): `mocap/` (one Bottle of 60 values per CSV row,
//! envelope Stamp(ID, timestamp_yarp), `Stamp: tx;`), `camera/` from `cam_0`, `cam_K/` for the
//! other cameras, `keys/` (one press at the first sample of each trial file and one after the last:
//! the dataset has no key stream, so presses are reconstructed from the trial files) and
//! `session.toml` (trial table from the trial files present, labels known).
//!
//! JPEG frames are copied unchanged into an `image_jpg` dumper folder (`Type: Image:jpg;`, `Stamp:
//! tx;`, `%08d.jpg`, envelope count = frame index in the stream, time = the stamp), which
//! `yarpdatadumper --type image_jpg` writes and `yarpdataplayer` and our readers play: a conversion
//! to PPM would be ~10× the disk (320×240×3 bytes a frame against ~15 kB) and re-encode nothing
//! better. Each trial's first frame is decoded (size and pixel code; a camera whose frame size
//! changes is refused), every frame's JPEG signature is checked.
//!
//! # Errors and warnings
//!
//! Anything malformed stops the import with an [`ImportError`] naming the file, the line and the
//! column or field: a bad cell, times going back, a trial or subject number used twice, a trial not
//! in the table, frames and `data.txt` lines that do not pair one to one, a frame with no stamp, a
//! file that is not a JPEG, a camera whose frame size changes, a trial starting before the previous
//! one ended, a `cam_<K>` that is a dumper folder itself, neither layout, a session already in
//! `--out`. Whatever is merely absent is left out and counted as an [`ImportWarning`] (the CLI
//! prints them grouped and writes all to `<out>/import-warnings.log`): a folder without a number, a
//! participant or trial the other source does not have, a trial folder without frames, an
//! unexpected file, frames that do not overlap their MoCap trial in time, a gap of more than
//! [`TRIAL_GAP_S`] between consecutive trial files (the key presses are reconstructed at each
//! file's first sample, so such a gap ends the previous trial late).

mod cameras;
mod mocap_csv;

pub use self::cameras::{
    find_camera_folders, parse_data_txt, parse_participant_log, CameraIndex, CameraSource,
    FrameTimes, StampLine,
};
pub use self::mocap_csv::{expected_header, find_mocap_files, parse_mocap_csv, MocapRow, COLUMNS};
pub use super::format::CameraLayout;

use super::dumper::{DumpError, DumpOptions, DumpType, DumpWriter};
use super::format::{SessionError, SessionFile, Source, StreamEntry, StreamKind, FORMAT_VERSION};
use crate::experiment::markers::MarkerLayout;
use crate::experiment::ports::{KEYS_PORT, MOCAP_PORT};
use crate::experiment::protocol::{Protocol, ProtocolError, Trial};
use std::collections::BTreeMap;
use std::fmt;
use std::fs;
use std::path::{Path, PathBuf};
use yarp_proto::bottle::{Bottle, Value};
use yarp_proto::stamp::Stamp;

/// Why an import failed.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    /// A file or folder could not be read or written.
    #[error("{}: {detail}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What went wrong.
        detail: String,
    },
    /// A cell or line of a CSV or text table that does not follow the layout.
    #[error("{} line {line}: {detail}", path.display())]
    Csv {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What is wrong, naming the column or field.
        detail: String,
    },
    /// Files that do not fit together (missing trial, time going back, …).
    #[error("{}: {detail}", path.display())]
    Layout {
        /// The file or folder concerned.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// The trial table.
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
    /// A dumper folder or an image file.
    #[error(transparent)]
    Dump(#[from] DumpError),
    /// Writing `session.toml`.
    #[error(transparent)]
    Session(#[from] SessionError),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ImportError + '_ {
    move |e| ImportError::Io {
        path: path.to_path_buf(),
        detail: e.to_string(),
    }
}

/// Something left out of an import, and why.
#[derive(Clone, Debug, PartialEq)]
pub enum WarningKind {
    /// A folder whose name has no participant or trial number (or a hidden one), not read.
    UnnumberedFolder,
    /// A folder beside `cam_<K>` in the camera-first layout that is not a camera, not read.
    NotACameraFolder,
    /// A MoCap participant folder without CSV files.
    NoMocapFiles {
        /// Subject number.
        subject: u32,
    },
    /// A subject folder (subject-first layout) without `cam_<K>` dumper folders.
    NoCameraFolders {
        /// Subject number.
        subject: u32,
    },
    /// A camera's participant folder without trial folders.
    NoTrialFolders {
        /// Camera number.
        camera: u32,
        /// Subject number.
        subject: u32,
    },
    /// Camera data of a participant with no MoCap folder, not imported.
    NoMocapSubject {
        /// Camera number (camera-first layout).
        camera: Option<u32>,
        /// Subject number.
        subject: u32,
    },
    /// A MoCap subject that a camera (or, subject-first, the cameras' folder) has no folder for.
    NoCameraSubject {
        /// Camera number (camera-first layout).
        camera: Option<u32>,
        /// Subject number.
        subject: u32,
    },
    /// A camera trial folder of a trial with no MoCap file, not imported.
    NoMocapTrial {
        /// Camera number.
        camera: u32,
        /// Subject number.
        subject: u32,
        /// Trial number.
        trial: u32,
    },
    /// A MoCap trial that a camera has no trial folder for.
    NoCameraTrial {
        /// Camera number.
        camera: u32,
        /// Subject number.
        subject: u32,
        /// Trial number.
        trial: u32,
    },
    /// A camera trial folder without `.jpg` frames.
    NoFrames {
        /// Camera number.
        camera: u32,
        /// Subject number.
        subject: u32,
        /// Trial number.
        trial: u32,
    },
    /// A trial's frames whose stamps do not overlap its MoCap samples in time (imported; the
    /// stamps may not be YARP times on the MoCap clock).
    NoOverlap {
        /// Camera number.
        camera: u32,
        /// Subject number.
        subject: u32,
        /// Trial number.
        trial: u32,
        /// First and last frame time.
        frames: (f64, f64),
        /// First and last MoCap time.
        mocap: (f64, f64),
    },
    /// A file in a trial folder that is neither a `.jpg` frame nor `data.txt`, not read.
    UnexpectedFile,
    /// A MoCap trial file that starts more than [`TRIAL_GAP_S`] after the previous one ends:
    /// the reconstructed key press that ends the previous trial comes that long after its last
    /// sample (the evaluation then finds that trial's MoCap cut).
    TrialGap {
        /// Subject number.
        subject: u32,
        /// The previous trial.
        previous: u32,
        /// This trial.
        trial: u32,
        /// Seconds between the previous trial's last sample and this one's first.
        gap_s: f64,
    },
}

/// Largest gap between consecutive MoCap trial files that is not reported, seconds (the
/// evaluation's default tolerance for a stream that does not reach a trial's end).
pub const TRIAL_GAP_S: f64 = 0.1;

impl WarningKind {
    /// A short name of the kind, for grouping.
    pub fn name(&self) -> &'static str {
        match self {
            WarningKind::UnnumberedFolder => "folder without a number",
            WarningKind::NotACameraFolder => "not a cam_<K> folder",
            WarningKind::NoMocapFiles { .. } => "participant without MoCap files",
            WarningKind::NoCameraFolders { .. } => "subject without camera folders",
            WarningKind::NoTrialFolders { .. } => "participant without trial folders",
            WarningKind::NoMocapSubject { .. } => "camera participant without MoCap",
            WarningKind::NoCameraSubject { .. } => "MoCap subject without this camera",
            WarningKind::NoMocapTrial { .. } => "camera trial without MoCap",
            WarningKind::NoCameraTrial { .. } => "MoCap trial without camera frames",
            WarningKind::NoFrames { .. } => "trial folder without frames",
            WarningKind::NoOverlap { .. } => "frames not overlapping their MoCap trial",
            WarningKind::UnexpectedFile => "unexpected file",
            WarningKind::TrialGap { .. } => "gap between MoCap trial files",
        }
    }
}

/// One thing left out of an import: where, and why.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportWarning {
    /// The file or folder concerned.
    pub path: PathBuf,
    /// What was left out.
    pub kind: WarningKind,
}

impl fmt::Display for ImportWarning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: ", self.path.display())?;
        match &self.kind {
            WarningKind::UnnumberedFolder => write!(f, "no number in the name, not read"),
            WarningKind::NotACameraFolder => write!(f, "not a cam_<K> folder, not read"),
            WarningKind::NoMocapFiles { subject } => {
                write!(f, "subject {subject}: no CSV files")
            }
            WarningKind::NoCameraFolders { subject } => {
                write!(f, "subject {subject}: no cam_<K> dumper folders")
            }
            WarningKind::NoTrialFolders { camera, subject } => {
                write!(f, "cam_{camera} subject {subject}: no trial folders")
            }
            WarningKind::NoMocapSubject { camera, subject } => {
                let cam = camera.map(|k| format!("cam_{k} ")).unwrap_or_default();
                write!(
                    f,
                    "{cam}subject {subject} has no MoCap folder, not imported"
                )
            }
            WarningKind::NoCameraSubject {
                camera: Some(k),
                subject,
            } => write!(f, "cam_{k} has no folder for subject {subject}"),
            WarningKind::NoCameraSubject {
                camera: None,
                subject,
            } => write!(f, "no camera folder for subject {subject}"),
            WarningKind::NoMocapTrial {
                camera,
                subject,
                trial,
            } => write!(
                f,
                "cam_{camera} subject {subject} trial {trial} has no MoCap file, not imported"
            ),
            WarningKind::NoCameraTrial {
                camera,
                subject,
                trial,
            } => write!(
                f,
                "cam_{camera} subject {subject}: no folder for MoCap trial {trial}"
            ),
            WarningKind::NoFrames {
                camera,
                subject,
                trial,
            } => write!(
                f,
                "cam_{camera} subject {subject} trial {trial}: no .jpg frames"
            ),
            WarningKind::NoOverlap {
                camera,
                subject,
                trial,
                frames,
                mocap,
            } => write!(
                f,
                "cam_{camera} subject {subject} trial {trial}: frames at [{:.3}, {:.3}] s do \
                 not overlap the MoCap trial at [{:.3}, {:.3}] s (are the stamps YARP times?)",
                frames.0, frames.1, mocap.0, mocap.1
            ),
            WarningKind::UnexpectedFile => write!(f, "not a .jpg frame or data.txt, not read"),
            WarningKind::TrialGap {
                subject,
                previous,
                trial,
                gap_s,
            } => write!(
                f,
                "subject {subject} trial {trial} starts {gap_s:.3} s after trial {previous}'s \
                 last sample: the key press reconstructed at its start ends trial {previous} \
                 that long after its data"
            ),
        }
    }
}

/// The numbers in a name, in order (`P013_Trial_062` → 13, 62).
fn numbers_in(name: &str) -> Vec<u32> {
    let mut out = Vec::new();
    let mut cur: Option<u64> = None;
    for c in name.chars().chain(std::iter::once(' ')) {
        match (c.to_digit(10), cur) {
            (Some(d), Some(v)) => cur = Some((v * 10 + d as u64).min(u32::MAX as u64)),
            (Some(d), None) => cur = Some(d as u64),
            (None, Some(v)) => {
                out.push(v as u32);
                cur = None;
            }
            (None, None) => {}
        }
    }
    out
}

fn sorted_entries(dir: &Path) -> Result<Vec<PathBuf>, ImportError> {
    let mut v: Vec<PathBuf> = fs::read_dir(dir)
        .map_err(io(dir))?
        .map(|e| e.map(|e| e.path()).map_err(io(dir)))
        .collect::<Result<_, _>>()?;
    v.sort();
    Ok(v)
}

/// What to import.
#[derive(Clone, Debug)]
pub struct ImportPlan {
    /// The MoCap CSV folder.
    pub mocap: PathBuf,
    /// The cameras' folder, if any (either layout).
    pub cameras: Option<PathBuf>,
    /// Camera numbers to import (`None`: every camera found).
    pub only_cameras: Option<Vec<u32>>,
    /// The trial table file (`None`: the embedded table, the dataset's `trialSequence.xlsx`).
    pub trials: Option<PathBuf>,
    /// Where the sessions go.
    pub out: PathBuf,
}

/// What was written for one subject.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportReport {
    /// Subject number.
    pub subject: u32,
    /// The session folder.
    pub dir: PathBuf,
    /// Trials imported.
    pub trials: usize,
    /// MoCap samples written.
    pub mocap_frames: usize,
    /// Camera frames per camera number.
    pub camera_frames: BTreeMap<u32, usize>,
}

/// What an import wrote and what it left out.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportSummary {
    /// One report per subject, by subject number.
    pub subjects: Vec<ImportReport>,
    /// The cameras' layout, when cameras were imported.
    pub camera_layout: Option<CameraLayout>,
    /// Everything left out, in the order found.
    pub warnings: Vec<ImportWarning>,
}

impl ImportSummary {
    /// Warning counts by kind name, for a summary line.
    pub fn warning_counts(&self) -> BTreeMap<&'static str, usize> {
        let mut m = BTreeMap::new();
        for w in &self.warnings {
            *m.entry(w.kind.name()).or_insert(0) += 1;
        }
        m
    }
}

/// Imports every subject found under `plan.mocap` (see the module docs). Everything that can be
/// checked without reading the trial files (layouts, numbers, trial table, existing sessions)
/// is checked before anything is written.
pub fn import(plan: &ImportPlan) -> Result<ImportSummary, ImportError> {
    let (protocol, trials_name) = match &plan.trials {
        Some(p) => (Protocol::read(p)?, p.display().to_string()),
        None => (Protocol::standard(), "<embedded trial-sequence.csv>".into()),
    };
    let mut warnings = Vec::new();
    let subjects = find_mocap_files(&plan.mocap, &mut warnings)?;
    let cameras = match &plan.cameras {
        Some(c) => Some(cameras::discover(
            c,
            plan.only_cameras.as_deref(),
            &mut warnings,
        )?),
        None => None,
    };
    let rows = subject_rows(plan, &protocol, &trials_name, &subjects)?;
    if let Some(index) = &cameras {
        for (s, folders) in &index.folders {
            if !subjects.contains_key(s) {
                for (camera, path) in folders {
                    warnings.push(ImportWarning {
                        path: path.clone(),
                        kind: WarningKind::NoMocapSubject {
                            camera: *camera,
                            subject: *s,
                        },
                    });
                }
            }
        }
    }
    fs::create_dir_all(&plan.out).map_err(io(&plan.out))?;
    let source = Source::Import {
        mocap: plan.mocap.display().to_string(),
        cameras: plan.cameras.as_ref().map(|c| c.display().to_string()),
        camera_layout: cameras.as_ref().map(|c| c.layout),
        trials: trials_name,
    };
    let mut reports = Vec::new();
    for (s, trials) in &rows {
        let dir = subject_dir(&plan.out, *s);
        let partial = plan.out.join(format!(".subject_{s:02}.partial"));
        if partial.exists() {
            fs::remove_dir_all(&partial).map_err(io(&partial))?;
        }
        let done = import_subject(
            &partial,
            &source,
            *s,
            trials,
            cameras.as_ref(),
            &mut warnings,
        )
        .and_then(|r| fs::rename(&partial, &dir).map_err(io(&dir)).map(|()| r));
        match done {
            Ok(mut r) => {
                r.dir = dir;
                reports.push(r);
            }
            Err(e) => {
                // Best effort: the error says what went wrong; a half-written folder would only
                // be refused by the next run.
                let _ = fs::remove_dir_all(&partial);
                return Err(e);
            }
        }
    }
    Ok(ImportSummary {
        subjects: reports,
        camera_layout: cameras.map(|c| c.layout),
        warnings,
    })
}

/// Each subject's trials with their rows of the trial table; refused when a trial is not in the
/// table or the subject's session folder exists already.
#[allow(clippy::type_complexity)] // subject → (trial row, MoCap file), as import_subject takes
fn subject_rows(
    plan: &ImportPlan,
    protocol: &Protocol,
    trials_name: &str,
    subjects: &BTreeMap<u32, BTreeMap<u32, PathBuf>>,
) -> Result<BTreeMap<u32, Vec<(Trial, PathBuf)>>, ImportError> {
    let mut rows: BTreeMap<u32, Vec<(Trial, PathBuf)>> = BTreeMap::new();
    for (&s, files) in subjects {
        let mut v = Vec::new();
        for (&n, path) in files {
            let Some(t) = protocol.trials.iter().find(|t| t.trial == n) else {
                return Err(ImportError::Layout {
                    path: path.clone(),
                    detail: format!("trial {n} is not in the trial table {trials_name}"),
                });
            };
            v.push((t.clone(), path.clone()));
        }
        rows.insert(s, v);
        let dir = subject_dir(&plan.out, s);
        if dir.join(super::format::FILE_NAME).exists() {
            return Err(ImportError::Layout {
                path: dir,
                detail: "already holds a session; choose another --out".into(),
            });
        }
        if dir.exists() {
            return Err(ImportError::Layout {
                path: dir,
                detail: "exists but is not a finished session; remove it or choose another --out"
                    .into(),
            });
        }
    }
    Ok(rows)
}

fn subject_dir(out: &Path, subject: u32) -> PathBuf {
    out.join(format!("subject_{subject:02}"))
}

fn import_subject(
    dir: &Path,
    source: &Source,
    subject: u32,
    files: &[(Trial, PathBuf)],
    cameras: Option<&CameraIndex>,
    warnings: &mut Vec<ImportWarning>,
) -> Result<ImportReport, ImportError> {
    fs::create_dir_all(dir).map_err(io(dir))?;
    let (spans, frames, end) = write_mocap(dir, subject, files, warnings)?;
    write_keys(dir, &spans, end)?;
    let mut streams = vec![
        StreamEntry {
            port: MOCAP_PORT.into(),
            folder: "mocap".into(),
            kind: StreamKind::Mocap,
            layout: Some(MarkerLayout::XyzVisible),
            rate_hz: Some(crate::experiment::ports::MOCAP_RATE_HZ),
        },
        StreamEntry {
            port: KEYS_PORT.into(),
            folder: "keys".into(),
            kind: StreamKind::Keys,
            layout: None,
            rate_hz: None,
        },
    ];
    let camera_frames = match cameras {
        Some(index) => write_cameras(dir, subject, index, &spans, warnings, &mut streams)?,
        None => BTreeMap::new(),
    };
    let file = SessionFile {
        format: FORMAT_VERSION,
        subject: Some(subject),
        labels_known: true,
        source: source.clone(),
        streams,
        trials: files.iter().map(|(t, _)| t.clone()).collect(),
    };
    file.write(dir)?;
    Ok(ImportReport {
        subject,
        dir: dir.to_path_buf(),
        trials: files.len(),
        mocap_frames: frames,
        camera_frames,
    })
}

/// Writes the subject's MoCap dump from its trial files, trial by trial (so only one file's
/// rows are in memory at a time); the time span of each trial, the frames written and the end.
#[allow(clippy::type_complexity)] // a span per trial, a count and a time: named at the call
fn write_mocap(
    dir: &Path,
    subject: u32,
    files: &[(Trial, PathBuf)],
    warnings: &mut Vec<ImportWarning>,
) -> Result<(BTreeMap<u32, (f64, f64)>, usize, f64), ImportError> {
    let opts = DumpOptions {
        kind: DumpType::Bottle,
        tx_time: true,
        rx_time: false,
        overwrite: true,
    };
    let mut mocap = DumpWriter::create_at(&dir.join("mocap"), opts)?;
    // Trial by trial, so only one file's rows are in memory at a time.
    let mut spans: BTreeMap<u32, (f64, f64)> = BTreeMap::new();
    let mut frames = 0usize;
    let mut prev_end = f64::NEG_INFINITY;
    for (t, path) in files {
        let text = fs::read_to_string(path).map_err(io(path))?;
        let rows = parse_mocap_csv(&text, path)?;
        let (Some(first), Some(last)) = (rows.first(), rows.last()) else {
            return Err(ImportError::Layout {
                path: path.clone(),
                detail: "no samples".into(),
            });
        };
        if first.time < prev_end {
            return Err(ImportError::Layout {
                path: path.clone(),
                detail: format!(
                    "trial {} starts at {} before the previous trial ends ({prev_end})",
                    t.trial, first.time
                ),
            });
        }
        match spans.last_key_value() {
            None => mocap.connection(first.time, MOCAP_PORT, true)?,
            Some((&previous, _)) if first.time - prev_end > TRIAL_GAP_S => {
                warnings.push(ImportWarning {
                    path: path.clone(),
                    kind: WarningKind::TrialGap {
                        subject,
                        previous,
                        trial: t.trial,
                        gap_s: first.time - prev_end,
                    },
                })
            }
            Some(_) => {}
        }
        spans.insert(t.trial, (first.time, last.time));
        prev_end = last.time;
        for r in &rows {
            let seq = r.id.clamp(0, i32::MAX as i64) as i32;
            mocap.write_values(Some(Stamp::new(seq, r.time)), r.time, &r.values)?;
            frames += 1;
        }
    }
    mocap.connection(prev_end, MOCAP_PORT, false)?;
    mocap.finish()?;
    Ok((spans, frames, prev_end))
}

/// Writes the key presses, reconstructed from the trials' spans: one at each trial's start and
/// one at the end.
fn write_keys(
    dir: &Path,
    spans: &BTreeMap<u32, (f64, f64)>,
    prev_end: f64,
) -> Result<(), ImportError> {
    let first_time = spans.values().next().map_or(prev_end, |s| s.0);
    let mut keys = DumpWriter::create_at(
        &dir.join("keys"),
        DumpOptions {
            overwrite: true,
            ..DumpOptions::bottles()
        },
    )?;
    keys.connection(first_time, KEYS_PORT, true)?;
    let mut presses: Vec<f64> = spans.values().map(|s| s.0).collect();
    presses.push(prev_end);
    for (n, &t) in presses.iter().enumerate() {
        let b = Bottle(vec![
            Value::String("key".into()),
            Value::Int32(n as i32 + 1),
        ]);
        keys.write_bottle(Some(Stamp::new(n as i32, t)), t, &b)?;
    }
    keys.connection(prev_end, KEYS_PORT, false)?;
    keys.finish()?;
    Ok(())
}

/// Writes the subject's camera streams from the index, adding each to `streams`; the frames
/// written per camera.
fn write_cameras(
    dir: &Path,
    subject: u32,
    index: &CameraIndex,
    spans: &BTreeMap<u32, (f64, f64)>,
    warnings: &mut Vec<ImportWarning>,
    streams: &mut Vec<StreamEntry>,
) -> Result<BTreeMap<u32, usize>, ImportError> {
    let mut camera_frames = BTreeMap::new();
    let empty = BTreeMap::new();
    let mine = index.subjects.get(&subject).unwrap_or(&empty);
    if index.layout == CameraLayout::SubjectFirst && !index.folders.contains_key(&subject) {
        warnings.push(ImportWarning {
            path: index.root.clone(),
            kind: WarningKind::NoCameraSubject {
                camera: None,
                subject,
            },
        });
    }
    for &k in &index.cameras {
        let (folder, default_port) = cameras::stream_names(k);
        let target = dir.join(&folder);
        let written = match mine.get(&k) {
            None => {
                // Subject-first: warned once per subject above (or when its folder was found).
                let has_folder = index
                    .folders
                    .get(&subject)
                    .is_some_and(|v| v.iter().any(|(c, _)| *c == Some(k)));
                // (A folder without trial folders was warned about when it was found.)
                if let Some(cdir) = index.camera_dirs.get(&k).filter(|_| !has_folder) {
                    warnings.push(ImportWarning {
                        path: cdir.clone(),
                        kind: WarningKind::NoCameraSubject {
                            camera: Some(k),
                            subject,
                        },
                    });
                }
                None
            }
            Some(CameraSource::Dumps(folders)) => {
                let (n, port) = cameras::merge_dumps(folders, &target)?;
                Some((n, port.unwrap_or(default_port)))
            }
            Some(CameraSource::Trials { dir: pdir, trials }) => {
                cameras::write_trial_frames(k, subject, pdir, trials, spans, &target, warnings)?
            }
        };
        let Some((n, port)) = written else {
            continue;
        };
        camera_frames.insert(k, n);
        streams.push(StreamEntry {
            port,
            folder,
            kind: if k == 0 {
                StreamKind::Camera
            } else {
                StreamKind::Other
            },
            layout: None,
            rate_hz: None,
        });
    }
    Ok(camera_frames)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_in_names() {
        assert_eq!(numbers_in("subject_03"), vec![3]);
        assert_eq!(numbers_in("P013_Trial_062"), vec![13, 62]);
        assert!(numbers_in("cam").is_empty());
    }
}
