//! `careful dataset`: the training set, built from session folders by running the pipeline the
//! service runs ([`crate::eval`] over [`crate::pipeline`]), so a model is trained on exactly the
//! numbers it sees live (the contract: `docs/models.md`).
//!
//! Per transport and source: the 32-frame and the 132-frame-with-mask inputs
//! ([`crate::features::ModelInput`]), the bounds they were cut at, the labels, subject, trial,
//! direction and shelf slot. The features always come from the live, causal chain; only where the
//! transport is cut differs: the paper's offline rule by default, or the live detector's bounds
//! ([`Bounds::Online`], to train on what the service will see).
//!
//! A row is kept when every source asked for has a usable transport; otherwise it is refused
//! with the reason per source (no bounds, frames missing inside the transport because every
//! hand marker was lost, longer than 132 frames, …). Familiarisation trials are left out unless
//! asked for. The classes weight × carefulness are then balanced to the smallest with a seeded
//! choice, as the paper did (235 per class).

use crate::eval::{run_session, EvalError, EvalParams, Refusal, SourceResult, TrialResult};
use crate::experiment::protocol::{Direction, ShelfLevel, ShelfPosition};
use crate::features::{FeatureError, ModelInput, FEATURES, FEATURE_NAMES, FRAME_RATE_HZ};
use crate::pipeline::grid::FrameGrid;
use crate::pipeline::offline::frames_within;
use crate::pipeline::{FeatureFrame, SkipReason, Source, TrialOutcome};
use crate::resample::{FIXED_FRAMES, PADDED_FRAMES};
use crate::session::fsutil::{self, Durability};
use ndarray::{Array1, Array2, Array3};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rayon::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

/// Where transports are cut.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Bounds {
    /// The paper's whole-trial rule.
    #[default]
    Offline,
    /// The live detector's bounds (re-dated start, end).
    Online,
}

/// How the dataset is built.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetParams {
    /// Where transports are cut.
    pub bounds: Bounds,
    /// Keep the familiarisation trials (1–16).
    pub include_familiarization: bool,
    /// Balance the classes weight × carefulness to the smallest.
    pub balance: bool,
    /// Seed of the balancing choice.
    pub seed: u64,
    /// The sources each row must have; `None`: every source all sessions have.
    pub sources: Option<Vec<Source>>,
    /// The pipeline and offline rule.
    pub eval: EvalParams,
}

impl Default for DatasetParams {
    fn default() -> Self {
        DatasetParams {
            bounds: Bounds::Offline,
            include_familiarization: false,
            balance: true,
            seed: 1,
            sources: None,
            eval: EvalParams::default(),
        }
    }
}

/// Why a source of a trial gave no row.
#[derive(Debug, Clone, PartialEq)]
pub enum Refused {
    /// The session has no such stream.
    NoStream,
    /// The offline rule refused the trial.
    Offline(Refusal),
    /// The live detector found no transport.
    Online(SkipReason),
    /// Grid points inside the transport without a frame (every hand marker lost, or images
    /// missing).
    MissingFrames(usize),
    /// The frames do not make a model input.
    Input(FeatureError),
}

impl fmt::Display for Refused {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Refused::NoStream => f.write_str("the session has no such stream"),
            Refused::Offline(r) => write!(f, "{r}"),
            Refused::Online(r) => write!(f, "online: {r}"),
            Refused::MissingFrames(n) => write!(
                f,
                "{n} frames inside the transport have no data (the hand or the image was lost)"
            ),
            Refused::Input(e) => write!(f, "{e}"),
        }
    }
}

/// One source of one row.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceRow {
    /// Transport start, session clock.
    pub start: f64,
    /// Transport end.
    pub end: f64,
    /// The 32-frame input.
    pub fixed: ModelInput,
    /// The 132-frame input with its mask.
    pub padded: ModelInput,
}

/// One transport.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Subject number.
    pub subject: u32,
    /// Trial number.
    pub trial: u32,
    /// The glass was full.
    pub careful: bool,
    /// The heavy glass.
    pub heavy: bool,
    /// Which way the glass went.
    pub direction: Direction,
    /// Shelf level of the slot.
    pub shelf_level: ShelfLevel,
    /// Shelf position of the slot.
    pub shelf_position: ShelfPosition,
    /// MoCap and flow, in [`Source::ALL`] order.
    pub sources: [Option<SourceRow>; 2],
}

/// A source of a trial that gave no row, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct RefusedSource {
    /// Subject.
    pub subject: u32,
    /// Trial.
    pub trial: u32,
    /// Source.
    pub source: Source,
    /// Why.
    pub reason: Refused,
}

/// The training set.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    /// Rows in (subject, trial) order.
    pub rows: Vec<Row>,
    /// The sources every row has.
    pub sources: Vec<Source>,
    /// Sources of trials that gave no row, with the reasons.
    pub refused: Vec<RefusedSource>,
    /// Usable rows left out by the balancing.
    pub balanced_out: usize,
    /// The rows per class before balancing.
    pub before_balance: BTreeMap<String, usize>,
    /// What it was built with.
    pub params: DatasetParams,
    /// The session folders.
    pub sessions: Vec<PathBuf>,
}

/// Why a dataset could not be built or written.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A session could not be run.
    #[error(transparent)]
    Eval(#[from] EvalError),
    /// Two session folders hold the same subject.
    #[error("subject {subject} is in {} and in {}; give each subject once", first.display(), second.display())]
    DuplicateSubject {
        /// The subject.
        subject: u32,
        /// One folder.
        first: PathBuf,
        /// The other.
        second: PathBuf,
    },
    /// A source asked for that some session lacks.
    #[error("{} has no {source_name} stream; leave --sources {source_name} out", session.display())]
    MissingSource {
        /// The session folder.
        session: PathBuf,
        /// The source.
        source_name: Source,
    },
    /// No row at all.
    #[error(
        "no usable transport in the sessions ({refused} refused); see the reasons with --verbose"
    )]
    Empty {
        /// How many were refused.
        refused: usize,
    },
    /// Writing the output failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// Writing the `.npz` failed.
    #[error("{}: {detail}", path.display())]
    Npz {
        /// The file.
        path: PathBuf,
        /// What failed.
        detail: String,
    },
}

/// The class name of a row: `light_not_careful`, `heavy_careful`, …
pub fn class_name(heavy: bool, careful: bool) -> String {
    format!(
        "{}_{}",
        if heavy { "heavy" } else { "light" },
        if careful { "careful" } else { "not_careful" }
    )
}

fn source_row(
    t: &TrialResult,
    r: &SourceResult,
    source: Source,
    bounds: Bounds,
) -> Result<SourceRow, Refused> {
    let (start, end, frames, missing): (f64, f64, Vec<FeatureFrame>, usize) = match bounds {
        Bounds::Offline => {
            let phase = r.offline.clone().map_err(Refused::Offline)?;
            let grid_points = match source {
                Source::Mocap => FrameGrid::new(t.key_press, FRAME_RATE_HZ, f64::INFINITY)
                    .points_within(phase.start, phase.end),
                Source::Flow => 0,
            };
            let (frames, missing) = frames_within(&r.frames, phase.start, phase.end, grid_points);
            (phase.start, phase.end, frames, missing)
        }
        Bounds::Online => match &r.outcome {
            TrialOutcome::Transport(tr) => (tr.start, tr.end, tr.frames.clone(), tr.missing_frames),
            TrialOutcome::Skipped(why) => return Err(Refused::Online(why.clone())),
        },
    };
    if missing > 0 {
        return Err(Refused::MissingFrames(missing));
    }
    Ok(SourceRow {
        start,
        end,
        fixed: ModelInput::fixed(&frames).map_err(Refused::Input)?,
        padded: ModelInput::padded(&frames).map_err(Refused::Input)?,
    })
}

/// Builds the dataset from session folders (each a subject folder or a folder of them).
pub fn build(sessions: &[PathBuf], params: &DatasetParams) -> Result<Dataset, DatasetError> {
    let (mut trials, has_flow) = run_sessions(sessions, params)?;
    let sources: Vec<Source> = params.sources.clone().unwrap_or_else(|| {
        if has_flow {
            vec![Source::Mocap, Source::Flow]
        } else {
            vec![Source::Mocap]
        }
    });
    trials.sort_by_key(|t| (t.subject, t.trial));
    let mut rows = Vec::new();
    let mut refused = Vec::new();
    for t in &trials {
        if t.entry.is_familiarization() && !params.include_familiarization {
            continue;
        }
        if let Some(row) = trial_row(t, &sources, params, &mut refused) {
            rows.push(row);
        }
    }
    let mut before_balance = BTreeMap::new();
    for r in &rows {
        *before_balance
            .entry(class_name(r.heavy, r.careful))
            .or_insert(0) += 1;
    }
    let balanced_out = if params.balance && !rows.is_empty() {
        balance(&mut rows, params.seed)
    } else {
        0
    };
    if rows.is_empty() {
        return Err(DatasetError::Empty {
            refused: refused.len(),
        });
    }
    Ok(Dataset {
        rows,
        sources,
        refused,
        balanced_out,
        before_balance,
        params: params.clone(),
        sessions: sessions.to_vec(),
    })
}

/// Runs every session folder's trials; the trials, and whether every folder had the flow.
fn run_sessions(
    sessions: &[PathBuf],
    params: &DatasetParams,
) -> Result<(Vec<TrialResult>, bool), DatasetError> {
    let eval = EvalParams {
        keep_frames: true,
        ..params.eval
    };
    let mut trials: Vec<TrialResult> = Vec::new();
    let mut seen: BTreeMap<u32, PathBuf> = BTreeMap::new();
    let mut has_flow = true;
    // Folders in parallel (each also runs its subjects in parallel): the camera path's flow costs
    // milliseconds of CPU a frame, so a folder per subject one after the other left a core idle.
    let runs: Vec<Result<Vec<TrialResult>, EvalError>> = sessions
        .par_iter()
        .map(|dir| run_session(dir, &eval))
        .collect();
    for (dir, run) in sessions.iter().zip(runs) {
        let run = run?;
        for t in &run {
            if let Some(first) = seen.get(&t.subject) {
                if first != dir {
                    return Err(DatasetError::DuplicateSubject {
                        subject: t.subject,
                        first: first.clone(),
                        second: dir.clone(),
                    });
                }
            }
            seen.insert(t.subject, dir.clone());
        }
        let flow_here = run.iter().any(|t| t.flow.is_some());
        if !flow_here {
            if let Some(wanted) = &params.sources {
                if wanted.contains(&Source::Flow) {
                    return Err(DatasetError::MissingSource {
                        session: dir.clone(),
                        source_name: Source::Flow,
                    });
                }
            }
        }
        has_flow &= flow_here;
        trials.extend(run);
    }
    Ok((trials, has_flow))
}

/// The row of one trial, or `None` (with the reasons added to `refused`) when a source asked
/// for is refused.
fn trial_row(
    t: &TrialResult,
    sources: &[Source],
    params: &DatasetParams,
    refused: &mut Vec<RefusedSource>,
) -> Option<Row> {
    let trial = &t.entry;
    let mut row = Row {
        subject: t.subject,
        trial: t.trial,
        careful: trial.careful(),
        heavy: trial.heavy(),
        direction: trial.direction(),
        shelf_level: trial.shelf_level,
        shelf_position: trial.shelf_position,
        sources: [None, None],
    };
    let mut ok = true;
    for (k, source) in Source::ALL.into_iter().enumerate() {
        if !sources.contains(&source) {
            continue;
        }
        let result = match source {
            Source::Mocap => Some(&t.mocap),
            Source::Flow => t.flow.as_ref(),
        };
        let r = match result {
            Some(r) => source_row(t, r, source, params.bounds),
            None => Err(Refused::NoStream),
        };
        match r {
            Ok(s) => row.sources[k] = Some(s),
            Err(reason) => {
                ok = false;
                refused.push(RefusedSource {
                    subject: t.subject,
                    trial: t.trial,
                    source,
                    reason,
                });
            }
        }
    }
    ok.then_some(row)
}

/// Keeps as many rows of each class as the smallest class has, drawn with `seed`; how many
/// rows were left out. A class with no row at all leaves nothing to balance against: all kept.
fn balance(rows: &mut Vec<Row>, seed: u64) -> usize {
    let mut by_class: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    for (i, r) in rows.iter().enumerate() {
        by_class
            .entry(class_name(r.heavy, r.careful))
            .or_default()
            .push(i);
    }
    let smallest = if by_class.len() == 4 {
        by_class.values().map(Vec::len).min().unwrap_or(0)
    } else {
        usize::MAX
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut keep = vec![false; rows.len()];
    for idx in by_class.values_mut() {
        idx.shuffle(&mut rng);
        for &i in idx.iter().take(smallest) {
            keep[i] = true;
        }
    }
    let before = rows.len();
    let mut k = 0;
    rows.retain(|_| {
        k += 1;
        keep[k - 1]
    });
    before - rows.len()
}

/// Counts of one group of rows.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Counts {
    /// Rows.
    pub rows: usize,
    /// Careful rows.
    pub careful: usize,
    /// Heavy rows.
    pub heavy: usize,
    /// Scale → shelf rows.
    pub scale_to_shelf: usize,
}

/// What `dataset.json` holds besides the refusals.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Rows.
    pub rows: usize,
    /// Rows per class after balancing.
    pub classes: BTreeMap<String, usize>,
    /// Rows per class before balancing.
    pub classes_before_balance: BTreeMap<String, usize>,
    /// Per subject.
    pub subjects: BTreeMap<u32, Counts>,
    /// Median transport length in 22 Hz frames per source and class.
    pub median_frames: BTreeMap<String, BTreeMap<String, f64>>,
}

impl Dataset {
    /// Counts per class and subject.
    pub fn summary(&self) -> Summary {
        let mut classes = BTreeMap::new();
        let mut subjects: BTreeMap<u32, Counts> = BTreeMap::new();
        let mut lengths: BTreeMap<(String, String), Vec<f64>> = BTreeMap::new();
        for r in &self.rows {
            let class = class_name(r.heavy, r.careful);
            *classes.entry(class.clone()).or_insert(0) += 1;
            let c = subjects.entry(r.subject).or_default();
            c.rows += 1;
            c.careful += usize::from(r.careful);
            c.heavy += usize::from(r.heavy);
            c.scale_to_shelf += usize::from(r.direction == Direction::ScaleToShelf);
            for (k, s) in r.sources.iter().enumerate() {
                if let Some(s) = s {
                    lengths
                        .entry((Source::ALL[k].name().to_string(), class.clone()))
                        .or_default()
                        .push(s.padded.length() as f64);
                }
            }
        }
        let mut median_frames: BTreeMap<String, BTreeMap<String, f64>> = BTreeMap::new();
        for ((source, class), mut v) in lengths {
            v.sort_by(f64::total_cmp);
            median_frames
                .entry(source)
                .or_default()
                .insert(class, crate::segment::compare::quantile(&v, 0.5));
        }
        Summary {
            rows: self.rows.len(),
            classes,
            classes_before_balance: self.before_balance.clone(),
            subjects,
            median_frames,
        }
    }

    /// Writes `dir/dataset.npz` and `dir/dataset.json` (each to a temporary name, renamed
    /// when complete); returns the `.npz`'s SHA-256.
    pub fn write(&self, dir: &Path) -> Result<String, DatasetError> {
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| DatasetError::Io { path, source }
        };
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let npz = dir.join("dataset.npz");
        let tmp = fsutil::partial_path(&npz);
        self.write_npz(&tmp)?;
        let bytes = std::fs::read(&tmp).map_err(io(&tmp))?;
        let sha = {
            use sha2::Digest;
            let d = sha2::Sha256::digest(&bytes);
            d.iter().map(|b| format!("{b:02x}")).collect::<String>()
        };
        // Hours of extraction: worth surviving a power cut too.
        fsutil::commit(&tmp, &npz, Durability::PowerLoss).map_err(io(&npz))?;
        let json = dir.join("dataset.json");
        let text =
            serde_json::to_string_pretty(&self.json(&sha)).map_err(|e| DatasetError::Io {
                path: json.clone(),
                source: std::io::Error::other(e),
            })?;
        fsutil::write_atomic(&json, (text + "\n").as_bytes(), Durability::PowerLoss)
            .map_err(io(&json))?;
        Ok(sha)
    }

    fn json(&self, sha: &str) -> serde_json::Value {
        let refused: Vec<serde_json::Value> = self
            .refused
            .iter()
            .map(|r| {
                serde_json::json!({
                    "subject": r.subject,
                    "trial": r.trial,
                    "source": r.source,
                    "reason": r.reason.to_string(),
                })
            })
            .collect();
        serde_json::json!({
            "format": 1,
            "npz": "dataset.npz",
            "npz_sha256": sha,
            "sessions": self.sessions.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
            "sources": self.sources,
            "bounds": self.params.bounds,
            "flow_method": self.params.eval.camera.flow.method,
            "familiarization_included": self.params.include_familiarization,
            "balanced": self.params.balance,
            "balance_seed": self.params.seed,
            "balanced_out": self.balanced_out,
            "features": FEATURE_NAMES,
            "frame_rate_hz": FRAME_RATE_HZ,
            "fixed_frames": FIXED_FRAMES,
            "padded_frames": PADDED_FRAMES,
            "summary": self.summary(),
            "refused": refused,
        })
    }

    /// Adds the arrays of `source` (the `k`-th of [`Source::ALL`]): the fixed and padded
    /// features, the mask, frame counts, which rows have it, and the bounds.
    fn write_source<W: std::io::Write + std::io::Seek>(
        &self,
        npz: &mut ndarray_npy::NpzWriter<W>,
        k: usize,
        source: Source,
    ) -> Result<(), ndarray_npy::WriteNpzError> {
        let name = source.name();
        let n = self.rows.len();
        let mut fixed = Array3::<f32>::zeros((n, FIXED_FRAMES, FEATURES));
        let mut padded = Array3::<f32>::zeros((n, PADDED_FRAMES, FEATURES));
        let mut mask = Array2::<bool>::from_elem((n, PADDED_FRAMES), false);
        let mut frames = Array1::<i32>::zeros(n);
        let mut ok = Array1::<bool>::from_elem(n, false);
        let mut start = Array1::<f64>::from_elem(n, f64::NAN);
        let mut end = Array1::<f64>::from_elem(n, f64::NAN);
        for (i, r) in self.rows.iter().enumerate() {
            let Some(s) = &r.sources[k] else { continue };
            for (j, v) in s.fixed.values().iter().enumerate() {
                fixed[[i, j / FEATURES, j % FEATURES]] = *v;
            }
            for (j, v) in s.padded.values().iter().enumerate() {
                padded[[i, j / FEATURES, j % FEATURES]] = *v;
            }
            if let Some(m) = s.padded.mask() {
                for (j, v) in m.iter().enumerate() {
                    mask[[i, j]] = *v > 0.5;
                }
            }
            frames[i] = i32::try_from(s.padded.length()).unwrap_or(i32::MAX);
            ok[i] = true;
            start[i] = s.start;
            end[i] = s.end;
        }
        npz.add_array(format!("{name}_fixed"), &fixed)?;
        npz.add_array(format!("{name}_padded"), &padded)?;
        npz.add_array(format!("{name}_mask"), &mask)?;
        npz.add_array(format!("{name}_frames"), &frames)?;
        npz.add_array(format!("{name}_ok"), &ok)?;
        npz.add_array(format!("{name}_start"), &start)?;
        npz.add_array(format!("{name}_end"), &end)?;
        Ok(())
    }

    fn write_npz(&self, path: &Path) -> Result<(), DatasetError> {
        let npz_err = |e: &dyn fmt::Display| DatasetError::Npz {
            path: path.to_path_buf(),
            detail: e.to_string(),
        };
        let file = std::fs::File::create(path).map_err(|source| DatasetError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut npz = ndarray_npy::NpzWriter::new(std::io::BufWriter::new(file));
        for (k, source) in Source::ALL.into_iter().enumerate() {
            self.write_source(&mut npz, k, source)
                .map_err(|e| npz_err(&e))?;
        }
        let col_i8 = |f: &dyn Fn(&Row) -> i8| -> Array1<i8> { self.rows.iter().map(f).collect() };
        let col_i32 =
            |f: &dyn Fn(&Row) -> i32| -> Array1<i32> { self.rows.iter().map(f).collect() };
        let labels: [(&str, Array1<i8>); 5] = [
            ("careful", col_i8(&|r| i8::from(r.careful))),
            ("heavy", col_i8(&|r| i8::from(r.heavy))),
            (
                "direction",
                col_i8(&|r| match r.direction {
                    Direction::ScaleToShelf => 0,
                    Direction::ShelfToScale => 1,
                }),
            ),
            (
                "shelf_level",
                col_i8(&|r| match r.shelf_level {
                    ShelfLevel::Low => 0,
                    ShelfLevel::High => 1,
                }),
            ),
            (
                "shelf_position",
                col_i8(&|r| r.shelf_position.index() as i8),
            ),
        ];
        for (name, a) in labels {
            npz.add_array(name, &a).map_err(|e| npz_err(&e))?;
        }
        npz.add_array("subject", &col_i32(&|r| r.subject as i32))
            .map_err(|e| npz_err(&e))?;
        npz.add_array("trial", &col_i32(&|r| r.trial as i32))
            .map_err(|e| npz_err(&e))?;
        let mut w = npz.finish().map_err(|e| npz_err(&e))?;
        std::io::Write::flush(&mut w).map_err(|source| DatasetError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Ok(())
    }
}
