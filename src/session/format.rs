//! `session.toml`: what a session folder holds besides the dumper folders — the subject, the
//! trial table (with the labels where known and, for synthetic sessions, the ground truth of
//! each trial's phases), the streams (port → sub-folder, kind) and where the session came from.
//!
//! ```toml
//! format = 1
//! subject = 3
//! labels_known = true
//!
//! [source]
//! kind = "synth"
//! seed = 42
//! [source.params]            # every synthetic effect size (`SynthParams`)
//! not_careful_median_s = 1.47
//!
//! [[streams]]
//! port = "/optotrak/markers:o"
//! folder = "mocap"
//! kind = "mocap"
//! layout = "xyz_visible"
//!
//! [[trials]]
//! trial = 17
//! block = "Block 1 - repetition 1"
//! weight = "W1"
//! carefulness = "NC"
//! start = "shelf"
//! shelf_level = "high"
//! shelf_position = "far_left"
//! position_label = "H"
//! position_number = 1
//! [trials.truth]             # synthetic sessions only
//! key_press = 1600000012.3
//! ```

use crate::experiment::markers::MarkerLayout;
use crate::experiment::protocol::{Carefulness, Trial};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// File name of the session description inside a session folder.
pub const FILE_NAME: &str = "session.toml";

/// The version of the layout this code writes and reads.
pub const FORMAT_VERSION: u32 = 1;

/// The kind of data a stream carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StreamKind {
    /// Optotrak marker frames (Bottles).
    Mocap,
    /// Camera images.
    Camera,
    /// Key presses, one Bottle per trial start.
    Keys,
    /// Anything else (kept, not interpreted).
    Other,
}

/// One recorded port.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StreamEntry {
    /// The port the data came from.
    pub port: String,
    /// Sub-folder (relative to the session folder) in the dumper layout.
    pub folder: String,
    /// What it carries.
    pub kind: StreamKind,
    /// Marker layout, for mocap streams.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub layout: Option<MarkerLayout>,
    /// Nominal rate in Hz, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate_hz: Option<f64>,
}

/// How the published dataset's camera folders are laid out (`careful import`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraLayout {
    /// The dataset's own: `cam_<K>/<participant>/<trial>/` with `.jpg` frames and `data.txt`.
    CameraFirst,
    /// `<subject>/…/cam_<K>/` dumper folders.
    SubjectFirst,
}

/// Where a session came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Source {
    /// `careful synth`.
    Synth {
        /// The seed of the whole experiment.
        seed: u64,
        /// Subjects in the experiment.
        subjects: u32,
        /// Every effect size, as `synth::params::SynthParams` writes them (kept as a table
        /// here: the session layer stores them, the synthesiser reads them).
        params: toml::Table,
    },
    /// `careful import` of the published dataset.
    Import {
        /// The MoCap CSV folder it was read from.
        mocap: String,
        /// The cameras' folder, if any.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        cameras: Option<String>,
        /// How the cameras' folder was laid out, if any.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        camera_layout: Option<CameraLayout>,
        /// The trial table file.
        trials: String,
    },
    /// `careful record` from live ports.
    Record {
        /// Session clock time when recording began.
        started: f64,
    },
}

/// The contents of `session.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionFile {
    /// Layout version ([`FORMAT_VERSION`]).
    pub format: u32,
    /// Subject number (1-based), when the session is one subject's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub subject: Option<u32>,
    /// Whether the trial table's weight and carefulness are the true labels.
    pub labels_known: bool,
    /// Where it came from.
    pub source: Source,
    /// The recorded ports.
    #[serde(default)]
    pub streams: Vec<StreamEntry>,
    /// The trial table, in execution order.
    #[serde(default)]
    pub trials: Vec<Trial>,
}

/// Why `session.toml` could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// The file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating-system error.
        source: std::io::Error,
    },
    /// Not valid TOML for this layout (the message names line and column).
    #[error("{}: {detail}", path.display())]
    Syntax {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        detail: String,
    },
    /// Valid TOML describing an impossible session.
    #[error("{}: {detail}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong, naming the entry.
        detail: String,
    },
}

impl SessionFile {
    /// Median transport duration, in seconds, of one carefulness level's experimental trials
    /// (familiarisation left out, as the training set leaves it out), measured as the paper
    /// measures it: between the ground truth's 5 %-of-peak-speed bounds, which the offline
    /// segmentation finds again within about 10 ms. `None` when no such trial carries a truth.
    pub fn median_transport_s(&self, carefulness: Carefulness) -> Option<f64> {
        let mut d: Vec<f64> = self
            .trials
            .iter()
            .filter(|t| t.carefulness == carefulness && !t.is_familiarization())
            .filter_map(|t| t.truth.map(|g| g.transport_duration()))
            .collect();
        if d.is_empty() {
            return None;
        }
        d.sort_by(f64::total_cmp);
        let n = d.len();
        Some(if n % 2 == 1 {
            d[n / 2]
        } else {
            0.5 * (d[n / 2 - 1] + d[n / 2])
        })
    }

    /// The stream of a kind (the first one, when there are several).
    pub fn stream(&self, kind: StreamKind) -> Option<&StreamEntry> {
        self.streams.iter().find(|s| s.kind == kind)
    }

    /// Parses the text of a `session.toml`; `path` only names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<SessionFile, SessionError> {
        let file: SessionFile = toml::from_str(text).map_err(|e| SessionError::Syntax {
            path: path.to_path_buf(),
            detail: e.to_string().trim_end().to_string(),
        })?;
        file.validate().map_err(|detail| SessionError::Invalid {
            path: path.to_path_buf(),
            detail,
        })?;
        Ok(file)
    }

    /// Reads `<dir>/session.toml`.
    pub fn read(dir: &Path) -> Result<SessionFile, SessionError> {
        let path = dir.join(FILE_NAME);
        let text = std::fs::read_to_string(&path).map_err(|source| SessionError::Io {
            path: path.clone(),
            source,
        })?;
        SessionFile::parse(&text, &path)
    }

    /// The TOML text.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a SessionFile always serialises")
    }

    /// Writes `<dir>/session.toml` (under a temporary name, renamed when complete).
    pub fn write(&self, dir: &Path) -> Result<PathBuf, SessionError> {
        let path = dir.join(FILE_NAME);
        super::fsutil::write_atomic(
            &path,
            self.to_toml().as_bytes(),
            super::fsutil::Durability::Process,
        )
        .map_err(|source| SessionError::Io {
            path: path.clone(),
            source,
        })?;
        Ok(path)
    }

    /// Checks the things TOML cannot: version, unique names, ordered trials, sane truth.
    pub fn validate(&self) -> Result<(), String> {
        if self.format != FORMAT_VERSION {
            return Err(format!(
                "format {} is not supported (this build reads {FORMAT_VERSION})",
                self.format
            ));
        }
        for (i, s) in self.streams.iter().enumerate() {
            if s.folder.is_empty() || s.folder.contains("..") || s.folder.starts_with('/') {
                return Err(format!(
                    "streams[{i}].folder {:?} must be a relative sub-folder",
                    s.folder
                ));
            }
            if !s.port.starts_with('/') {
                return Err(format!(
                    "streams[{i}].port {:?} must start with '/'",
                    s.port
                ));
            }
            if self.streams[..i].iter().any(|o| o.folder == s.folder) {
                return Err(format!("streams[{i}].folder {:?} is used twice", s.folder));
            }
        }
        for (i, t) in self.trials.iter().enumerate() {
            if i > 0 && t.trial <= self.trials[i - 1].trial {
                return Err(format!(
                    "trials[{i}].trial {} does not follow {}",
                    t.trial,
                    self.trials[i - 1].trial
                ));
            }
            if let Some(g) = &t.truth {
                let seq = [
                    ("key_press", g.key_press),
                    ("reach_start", g.reach_start),
                    ("reach_end", g.reach_end),
                    ("transport_start", g.transport_start),
                    ("transport_start_5pc", g.transport_start_5pc),
                    ("transport_end_5pc", g.transport_end_5pc),
                    ("transport_end", g.transport_end),
                    ("return_start", g.return_start),
                    ("return_end", g.return_end),
                    ("next_key_press", g.next_key_press),
                ];
                for w in seq.windows(2) {
                    if !(w[0].1.is_finite() && w[1].1.is_finite() && w[0].1 <= w[1].1) {
                        return Err(format!(
                            "trials[{i}] (trial {}) truth.{} = {} comes after {} = {}",
                            t.trial, w[0].0, w[0].1, w[1].0, w[1].1
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    /// Checks that every stream's folder exists under `dir` with both dumper logs.
    pub fn check_folders(&self, dir: &Path) -> Result<(), SessionError> {
        for s in &self.streams {
            for f in ["info.log", "data.log"] {
                let p = dir.join(&s.folder).join(f);
                if !p.is_file() {
                    return Err(SessionError::Invalid {
                        path: dir.join(FILE_NAME),
                        detail: format!("stream {} (folder {:?}) has no {f}", s.port, s.folder),
                    });
                }
            }
        }
        Ok(())
    }
}
