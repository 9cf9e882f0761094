//! The model card (`models/NAME.json`, `docs/models.md` "Model card"): what a model is for, what
//! it takes and how well it did. [`ModelCard::check`] holds a card against the input the Rust
//! feature code makes ([`ModelInput`](crate::features::ModelInput)): a model trained on other
//! numbers than the ones it would be fed is refused, naming the field, before it ever runs.
//!
//! Two formats load: `1` (before issue 16: partials from the `lstm`, finals from the better LOSO
//! score, no calibration, one early threshold) and `2` (`role`, `calibration` per bucket of k and
//! the early rule per bucket: [`calibration`](super::calibration)). A format-2 card is checked
//! for those fields too, each error naming its field.
//!
//! Readers ignore fields they do not know (the contract lets `train.py` add some); the task,
//! source and kind stay strings in the card so that an unknown one is a [`CardError`] naming its
//! field rather than a parse failure.

use super::calibration::{
    check_buckets, Calibrator, EarlyRule, Platt, PlattBucket, ThresholdBucket,
};
use crate::features::{InputLayout, FEATURES, FEATURE_NAMES, FRAME_RATE_HZ};
use crate::flow::FlowMethod;
use crate::pipeline::Source;
use serde::Deserialize;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::fmt;

/// The card formats this build reads (1: before issue 16; 2: roles, calibration, early rule
/// per bucket).
pub const CARD_FORMATS: [u32; 2] = [1, 2];

/// The newest card format.
pub const CARD_FORMAT: u32 = 2;

/// The early rule a format-2 card names.
pub const EARLY_RULE: &str = "confidence_by_frames";

/// The input names of each kind, in the contract's order.
const FIXED_NAMES: [&str; 1] = ["features"];
const PADDED_NAMES: [&str; 2] = ["features", "mask"];
/// The LSTM with its recurrent state as inputs (`docs/models.md`, "ONNX contract").
const STATEFUL_NAMES: [&str; 4] = ["features", "mask", "state_h", "state_c"];

/// The LSTM's state after the last frame given, outputs of a graph with state inputs.
pub const STATE_OUTPUTS: [&str; 2] = ["state_h_out", "state_c_out"];

/// The output tensor's name.
pub const OUTPUT_NAME: &str = "probabilities";

/// A classification task.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Task {
    /// Does the object need care (a glass full to the brim)?
    Careful,
    /// Is it heavy?
    Heavy,
}

impl Task {
    /// Both tasks.
    pub const ALL: [Task; 2] = [Task::Careful, Task::Heavy];

    /// The name in cards and files (`careful`, `heavy`).
    pub fn name(self) -> &'static str {
        match self {
            Task::Careful => "careful",
            Task::Heavy => "heavy",
        }
    }

    /// The card's `output.classes` for the task (negative, positive).
    pub fn classes(self) -> [&'static str; 2] {
        match self {
            Task::Careful => ["not_careful", "careful"],
            Task::Heavy => ["light", "heavy"],
        }
    }

    /// The task named `s` in a card.
    pub fn parse(s: &str) -> Option<Task> {
        Task::ALL.into_iter().find(|t| t.name() == s)
    }
}

impl fmt::Display for Task {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A model kind (the paper's two networks).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Kind {
    /// CNN-LSTM-DNN on the 32-frame form.
    CnnLstm,
    /// LSTM-DNN on the masked variable-length form.
    Lstm,
}

impl Kind {
    /// Both kinds.
    pub const ALL: [Kind; 2] = [Kind::CnnLstm, Kind::Lstm];

    /// The name in cards and files (`cnn_lstm`, `lstm`).
    pub fn name(self) -> &'static str {
        match self {
            Kind::CnnLstm => "cnn_lstm",
            Kind::Lstm => "lstm",
        }
    }

    /// The input form the kind takes.
    pub fn layout(self) -> InputLayout {
        match self {
            Kind::CnnLstm => InputLayout::Fixed32,
            Kind::Lstm => InputLayout::Padded132,
        }
    }

    /// The kind that takes `layout`.
    pub fn for_layout(layout: InputLayout) -> Kind {
        match layout {
            InputLayout::Fixed32 => Kind::CnnLstm,
            InputLayout::Padded132 => Kind::Lstm,
        }
    }

    /// The graph's input names, in order, of each form the kind may take (the LSTM's with its
    /// state as inputs first).
    pub fn input_forms(self) -> &'static [&'static [&'static str]] {
        match self {
            Kind::CnnLstm => &[&FIXED_NAMES],
            Kind::Lstm => &[&STATEFUL_NAMES, &PADDED_NAMES],
        }
    }

    fn parse(s: &str) -> Option<Kind> {
        Kind::ALL.into_iter().find(|k| k.name() == s)
    }
}

impl fmt::Display for Kind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The source named `s` in a card.
pub fn parse_source(s: &str) -> Option<Source> {
    Source::ALL.into_iter().find(|x| x.name() == s)
}

/// A model card as `train.py` writes it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct ModelCard {
    /// Card format (1 or 2).
    pub format: u32,
    /// The model's name, `<task>-<source>-<kind>`.
    pub name: String,
    /// `careful` or `heavy`.
    pub task: String,
    /// `mocap` or `flow`.
    pub source: String,
    /// `cnn_lstm` or `lstm`.
    pub kind: String,
    /// The ONNX file, next to the card.
    pub file: String,
    /// SHA-256 of the ONNX file, hex.
    pub onnx_sha256: String,
    /// The ONNX opset of the graph.
    pub opset: u32,
    /// What the graph takes.
    pub input: CardInput,
    /// What the graph gives.
    pub output: CardOutput,
    /// The normalisation the graph does first.
    pub normalisation: Normalisation,
    /// How the model was trained.
    pub training: Training,
    /// Leave-one-subject-out scores.
    pub scores: Scores,
    /// Early answers (`null` for `cnn_lstm`).
    #[serde(default)]
    pub early: Option<Early>,
    /// Format 2: which answers the model gives.
    #[serde(default)]
    pub role: Option<Role>,
    /// Format 2: how its probabilities are calibrated (`null` for a card with neither role).
    #[serde(default)]
    pub calibration: Option<CardCalibration>,
}

/// The card's `role` (format 2).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct Role {
    /// The model gives the partial answers of its task and source.
    pub partials: bool,
    /// The model gives the final answer of its task and source.
    #[serde(rename = "final")]
    pub final_: bool,
    /// Why it is (or is not) the final model.
    #[serde(default)]
    pub final_reason: String,
}

/// The card's `calibration` (format 2).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct CardCalibration {
    /// `platt` (a and b) or `temperature` (b = 0).
    pub method: String,
    /// What it was fitted on.
    #[serde(default)]
    pub fitted_on: String,
    /// Per bucket of k, for the partial answers (partial models).
    #[serde(default)]
    pub partial: Vec<PlattBucket>,
    /// For the answer to the whole transport (final models).
    #[serde(default, rename = "final")]
    pub final_: Option<Platt>,
    /// Expected calibration error by fraction of the transport.
    #[serde(default)]
    pub ece: Option<Ece>,
}

/// Expected calibration error, (fraction of the transport, ECE) on validation and LOSO test.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct Ece {
    /// On the validation answers (the fit's).
    #[serde(default)]
    pub validation: Vec<(f64, f64)>,
    /// On LOSO test (nested).
    #[serde(default)]
    pub test: Vec<(f64, f64)>,
}

/// The card's `input`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct CardInput {
    /// `fixed32` or `padded132`.
    pub layout: String,
    /// Frames of the training form (32 or 132).
    pub frames: usize,
    /// Feature names in order.
    pub features: Vec<String>,
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// The graph's input names in order.
    pub names: Vec<String>,
    /// Whether the time axis is dynamic (the LSTM).
    pub dynamic_time: bool,
    /// Flow models: the optical flow their features come from (`farneback` or `dis`; absent on
    /// cards written before the field, which were all Farneback's). MoCap models: absent.
    #[serde(default)]
    pub flow_method: Option<String>,
    /// Flow models: the image size and frame rate the training flow was computed at (absent on
    /// cards written before the field: see [`ModelCard::camera`]). MoCap models: absent.
    #[serde(default)]
    pub camera: Option<CardCamera>,
}

/// The card's `input.camera`: the images a flow model's training flow came from.
pub type CardCamera = crate::flow::CameraFormat;

/// The card's `output`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct CardOutput {
    /// The output tensor (`probabilities`).
    pub name: String,
    /// Class names, negative then positive.
    pub classes: Vec<String>,
    /// Column of the positive class (1).
    pub positive: usize,
}

/// The card's `normalisation` (what the graph holds; Rust never applies it).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct Normalisation {
    /// Must be true: Rust feeds raw features.
    pub baked_into_graph: bool,
    /// Per feature: `identity`, `log1p` or `signed_log1p`.
    #[serde(default)]
    pub transform: Vec<String>,
    /// Per feature mean after the transform.
    #[serde(default)]
    pub mean: Vec<f64>,
    /// Per feature standard deviation after the transform.
    #[serde(default)]
    pub std: Vec<f64>,
}

/// The card's `training`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct Training {
    /// `synthetic` or `recorded`.
    pub data: String,
    /// What the data is (the synthetic note).
    #[serde(default)]
    pub note: String,
    /// The dataset file's name.
    #[serde(default)]
    pub dataset: String,
    /// SHA-256 of the dataset file.
    #[serde(default)]
    pub dataset_sha256: String,
    /// Subjects in the dataset.
    #[serde(default)]
    pub subjects: u32,
    /// Rows the shipped model was fitted on.
    #[serde(default)]
    pub rows: u64,
    /// Run seed.
    #[serde(default)]
    pub seed: i64,
    /// Most epochs allowed.
    #[serde(default)]
    pub epochs_max: u32,
    /// Epochs run.
    #[serde(default)]
    pub epochs_trained: u32,
    /// The epoch whose weights were kept.
    #[serde(default)]
    pub best_epoch: u32,
    /// A `--quick` smoke run (not a model to trust).
    #[serde(default)]
    pub quick: bool,
    /// PyTorch threads.
    #[serde(default)]
    pub threads: u32,
    /// PyTorch version.
    #[serde(default)]
    pub torch: String,
    /// Hyper-parameters, as written.
    #[serde(default)]
    pub hyperparameters: BTreeMap<String, serde_json::Value>,
}

/// A mean and standard deviation over folds (`null` when there were none).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct MeanStd {
    /// Mean.
    pub mean: Option<f64>,
    /// Population standard deviation.
    pub std: Option<f64>,
}

/// The paper's number for the same model.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct PaperScore {
    /// Test accuracy, percent.
    pub test_mean: f64,
    /// Its standard deviation, percent.
    pub test_std: f64,
    /// Which table.
    pub table: String,
}

/// The card's `scores`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct Scores {
    /// LOSO test accuracy, fraction.
    pub loso_test_accuracy: MeanStd,
    /// LOSO train accuracy, fraction.
    pub loso_train_accuracy: MeanStd,
    /// Folds.
    pub folds: u32,
    /// The paper's number, `null` where it gives none.
    #[serde(default)]
    pub paper: Option<PaperScore>,
}

/// The early-answer measures on the held-out subjects (format 1) or on validation and test
/// (format 2: `answered` and the `mean_*` of the contract).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct EarlyTest {
    /// Share of early answers that were right.
    #[serde(default)]
    pub precision: Option<f64>,
    /// Format 1: share of transports that reach the threshold before they end.
    #[serde(default)]
    pub reached_fraction: Option<f64>,
    /// Format 1: mean time to the threshold, s.
    #[serde(default)]
    pub mean_time_to_threshold_s: Option<f64>,
    /// Format 1: mean fraction of the transport to the threshold.
    #[serde(default)]
    pub mean_fraction_to_threshold: Option<f64>,
    /// Format 2: share of transports answered early.
    #[serde(default)]
    pub answered: Option<f64>,
    /// Format 2: mean fraction of the transport at the early answer.
    #[serde(default)]
    pub mean_fraction: Option<f64>,
    /// Format 2: mean seconds from the transport's start to the early answer.
    #[serde(default)]
    pub mean_s_after_start: Option<f64>,
    /// Format 2: mean seconds from the early answer to the transport's end.
    #[serde(default)]
    pub mean_s_before_end: Option<f64>,
    /// Format 2: transports measured.
    #[serde(default)]
    pub transports: Option<u64>,
}

/// The card's `early` (`lstm` only).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct Early {
    /// The precision the threshold was chosen for.
    pub target_precision: f64,
    /// Format 1: confidence `max(p, 1 − p)` at which the service emits `early`; `None`: never.
    #[serde(default)]
    pub threshold: Option<f64>,
    /// Format 2: the rule's name (`confidence_by_frames`).
    #[serde(default)]
    pub rule: Option<String>,
    /// Format 2: the threshold per bucket of k, on the calibrated confidence.
    #[serde(default)]
    pub thresholds: Vec<ThresholdBucket>,
    /// Format 2: the rule on the validation answers.
    #[serde(default)]
    pub validation: Option<EarlyTest>,
    /// Precision at the threshold on the validation folds.
    #[serde(default)]
    pub precision_at_threshold: Option<f64>,
    /// Share of validation transports reaching it.
    #[serde(default)]
    pub reached_fraction: Option<f64>,
    /// Mean time to it, s.
    #[serde(default)]
    pub mean_time_to_threshold_s: Option<f64>,
    /// Mean fraction of the transport to it.
    #[serde(default)]
    pub mean_fraction_to_threshold: Option<f64>,
    /// Validation transports used.
    #[serde(default)]
    pub validation_answers: u64,
    /// The same measures on the held-out subjects.
    #[serde(default)]
    pub test: Option<EarlyTest>,
    /// Fusion cards: whose frame count the buckets' k is (`mocap`).
    #[serde(default)]
    pub frames_of: Option<String>,
    /// (fraction of the transport, LOSO test accuracy).
    #[serde(default)]
    pub accuracy_by_fraction: Vec<(f64, Option<f64>)>,
    /// (ms from the start, LOSO test accuracy).
    #[serde(default)]
    pub accuracy_by_ms: Vec<(f64, Option<f64>)>,
}

/// A card that does not describe a model this build can feed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CardError {
    /// A field holds something other than what the Rust side makes or expects.
    #[error("field `{field}` is {found}, expected {expected}")]
    Mismatch {
        /// The card field, dotted (`input.layout`).
        field: &'static str,
        /// What the card says.
        found: String,
        /// What this build needs.
        expected: String,
    },
    /// The ONNX file is not the one the card was written for.
    #[error("field `onnx_sha256`: the file {file} has SHA-256 {found}, the card says {expected}")]
    Checksum {
        /// The ONNX file.
        file: String,
        /// Its hash.
        found: String,
        /// The card's.
        expected: String,
    },
}

impl CardError {
    /// The card field the error is about.
    pub fn field(&self) -> &'static str {
        match self {
            CardError::Mismatch { field, .. } => field,
            CardError::Checksum { .. } => "onnx_sha256",
        }
    }
}

/// What a checked card says the model is, in this build's types.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ModelSpec {
    /// The task.
    pub task: Task,
    /// The source.
    pub source: Source,
    /// The kind.
    pub kind: Kind,
}

impl ModelSpec {
    /// The input form.
    pub fn layout(&self) -> InputLayout {
        self.kind.layout()
    }
}

impl fmt::Display for ModelSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}-{}-{}", self.task, self.source, self.kind)
    }
}

fn mismatch(field: &'static str, found: impl fmt::Debug, expected: impl Into<String>) -> CardError {
    CardError::Mismatch {
        field,
        found: format!("{found:?}"),
        expected: expected.into(),
    }
}

fn one_of<T>(
    field: &'static str,
    value: &str,
    parse: fn(&str) -> Option<T>,
    names: &[&str],
) -> Result<T, CardError> {
    parse(value).ok_or_else(|| mismatch(field, value, format!("one of {names:?}")))
}

impl ModelCard {
    /// Whether the graph takes the LSTM's state as inputs and gives it as outputs.
    pub fn carries_state(&self) -> bool {
        self.input.names.len() == STATEFUL_NAMES.len()
            && self
                .input
                .names
                .iter()
                .zip(STATEFUL_NAMES)
                .all(|(a, b)| a == b)
    }

    /// Parses a card (unknown fields are ignored).
    pub fn from_json(text: &[u8]) -> Result<ModelCard, serde_json::Error> {
        serde_json::from_slice(text)
    }

    /// Holds the card against this build's model input ([`ModelInput`](crate::features::ModelInput)):
    /// format, task, source, kind, layout, frames, feature order, rate, input and output names,
    /// classes and the normalisation being in the graph. The first mismatch is the error.
    pub fn check(&self) -> Result<ModelSpec, CardError> {
        if !CARD_FORMATS.contains(&self.format) {
            return Err(mismatch(
                "format",
                self.format,
                format!("one of {CARD_FORMATS:?}"),
            ));
        }
        let task = one_of("task", &self.task, Task::parse, &["careful", "heavy"])?;
        let source = one_of("source", &self.source, parse_source, &["mocap", "flow"])?;
        let kind = one_of("kind", &self.kind, Kind::parse, &["cnn_lstm", "lstm"])?;
        self.check_input(kind)?;
        self.check_output(task)?;
        if !self.normalisation.baked_into_graph {
            return Err(mismatch(
                "normalisation.baked_into_graph",
                false,
                "true (the service feeds raw features)",
            ));
        }
        let plain = !self.file.is_empty()
            && !self.file.contains(['/', '\\'])
            && self.file != "."
            && self.file != "..";
        if !plain {
            return Err(mismatch("file", &self.file, "a file name next to the card"));
        }
        self.checked_flow_method(source)?;
        self.checked_camera(source)?;
        if self.format == 1 {
            if let Some(t) = self.early.as_ref().and_then(|e| e.threshold) {
                if !(0.5..=1.0).contains(&t) {
                    return Err(mismatch("early.threshold", t, "a confidence in [0.5, 1]"));
                }
            }
        } else {
            self.check_format2(kind)?;
        }
        Ok(ModelSpec { task, source, kind })
    }

    /// The input fields against what a model of `kind` takes: layout, frames, feature order,
    /// rate, input names and a dynamic time axis.
    fn check_input(&self, kind: Kind) -> Result<(), CardError> {
        let layout = kind.layout();
        if self.input.layout != layout.name() {
            return Err(mismatch(
                "input.layout",
                &self.input.layout,
                format!("{:?} (the input of kind {kind})", layout.name()),
            ));
        }
        if self.input.frames != layout.frames() {
            return Err(mismatch(
                "input.frames",
                self.input.frames,
                format!("{} (the {layout} form)", layout.frames()),
            ));
        }
        if self.input.features.len() != FEATURES
            || self
                .input
                .features
                .iter()
                .zip(FEATURE_NAMES)
                .any(|(a, b)| a != b)
        {
            return Err(mismatch(
                "input.features",
                &self.input.features,
                format!("{FEATURE_NAMES:?} (the order the feature code writes)"),
            ));
        }
        // Equal to the bit in practice (both say 22.0); the tolerance only forgives a
        // decimal rendering of the same rate.
        if !(self.input.rate_hz - FRAME_RATE_HZ).abs().le(&1e-9) {
            return Err(mismatch(
                "input.rate_hz",
                self.input.rate_hz,
                format!("{FRAME_RATE_HZ} (the camera rate the features are computed at)"),
            ));
        }
        let forms = kind.input_forms();
        if !forms.iter().any(|names| {
            self.input.names.len() == names.len()
                && self
                    .input
                    .names
                    .iter()
                    .zip(names.iter())
                    .all(|(a, b)| a == b)
        }) {
            let want: Vec<String> = forms.iter().map(|f| format!("{f:?}")).collect();
            return Err(mismatch(
                "input.names",
                &self.input.names,
                format!("{} for kind {kind}", want.join(" or ")),
            ));
        }
        if self.input.dynamic_time != (kind == Kind::Lstm) {
            return Err(mismatch(
                "input.dynamic_time",
                self.input.dynamic_time,
                format!("{} for kind {kind}", kind == Kind::Lstm),
            ));
        }
        Ok(())
    }

    /// The output fields against what a model for `task` answers: name, classes, positive.
    fn check_output(&self, task: Task) -> Result<(), CardError> {
        if self.output.name != OUTPUT_NAME {
            return Err(mismatch(
                "output.name",
                &self.output.name,
                format!("{OUTPUT_NAME:?}"),
            ));
        }
        let classes = task.classes();
        if self.output.classes.len() != 2
            || self.output.classes.iter().zip(classes).any(|(a, b)| a != b)
        {
            return Err(mismatch(
                "output.classes",
                &self.output.classes,
                format!("{classes:?} for task {task}"),
            ));
        }
        if self.output.positive != 1 {
            return Err(mismatch("output.positive", self.output.positive, "1"));
        }
        Ok(())
    }

    /// The format-2 fields: `role`, `calibration` for each role the card has, `early`'s rule.
    fn check_format2(&self, kind: Kind) -> Result<(), CardError> {
        let Some(role) = &self.role else {
            return Err(mismatch(
                "role",
                "null",
                "{\"partials\": …, \"final\": …} in a format-2 card",
            ));
        };
        if role.partials && kind != Kind::Lstm {
            return Err(mismatch(
                "role.partials",
                true,
                format!("false for kind {kind} (partials come from the variable-length lstm)"),
            ));
        }
        if role.partials || role.final_ {
            let Some(cal) = &self.calibration else {
                return Err(mismatch(
                    "calibration",
                    "null",
                    "a calibration for the card's role (every published probability is calibrated)",
                ));
            };
            check_calibration(cal, role)?;
        }
        if let Some(early) = &self.early {
            check_early(early)?;
        }
        Ok(())
    }

    /// Which answers the model gives, `(partials, final)`: a format-2 card's `role`; `None` for
    /// a format-1 card (the service's rule of before decides).
    pub fn roles(&self) -> Option<(bool, bool)> {
        if self.format == 1 {
            return None;
        }
        Some(
            self.role
                .as_ref()
                .map_or((false, false), |r| (r.partials, r.final_)),
        )
    }

    /// How the model's raw probabilities become published ones (a format-1 card: unchanged).
    pub fn calibrator(&self) -> Calibrator {
        match (self.format, &self.calibration) {
            (2, Some(c)) => Calibrator::new(c.partial.clone(), c.final_),
            _ => Calibrator::identity(),
        }
    }

    /// When the model's partials answer early: format 2, the card's threshold per bucket; format
    /// 1, its one threshold at every k; never without one.
    pub fn early_rule(&self) -> EarlyRule {
        match (self.format, &self.early) {
            (_, None) => EarlyRule::never(),
            (1, Some(e)) => e
                .threshold
                .map_or_else(EarlyRule::never, EarlyRule::constant),
            (_, Some(e)) => EarlyRule::by_frames(e.thresholds.clone()),
        }
    }

    /// The optical flow a flow model was trained on (Farneback when the card does not say);
    /// `None` for a MoCap model or a card [`ModelCard::check`] refuses.
    pub fn flow_method(&self) -> Option<FlowMethod> {
        let source = parse_source(&self.source)?;
        self.checked_flow_method(source).ok().flatten()
    }

    /// `input.flow_method` held against the card's source: a known name (or none, Farneback's)
    /// for a flow model, none for a MoCap model.
    fn checked_flow_method(&self, source: Source) -> Result<Option<FlowMethod>, CardError> {
        match (source, &self.input.flow_method) {
            (Source::Flow, None) => Ok(Some(FlowMethod::Farneback)),
            (Source::Flow, Some(m)) => FlowMethod::parse(m)
                .map(Some)
                .map_err(|e| mismatch("input.flow_method", m, e)),
            (Source::Mocap, None) => Ok(None),
            (Source::Mocap, Some(m)) => Err(mismatch(
                "input.flow_method",
                m,
                "absent (a MoCap model has no optical flow)",
            )),
        }
    }

    /// The camera a flow model's flow was computed at (the paper's iCub camera when the card does
    /// not say); `None` for a MoCap model or a card [`ModelCard::check`] refuses.
    pub fn camera(&self) -> Option<CardCamera> {
        let source = parse_source(&self.source)?;
        self.checked_camera(source).ok().flatten()
    }

    /// `input.camera` held against the card's source: a size of at least 16×16 pixels under
    /// 8192 and a finite rate in (0, 1000] Hz for a flow model, none for a MoCap model.
    fn checked_camera(&self, source: Source) -> Result<Option<CardCamera>, CardError> {
        match (source, self.input.camera) {
            (Source::Flow, None) => Ok(Some(CardCamera::ICUB_PAPER)),
            (Source::Flow, Some(c)) => {
                let side = 16..=8192;
                if !side.contains(&c.width) {
                    return Err(mismatch("input.camera.width", c.width, "16 to 8192 pixels"));
                }
                if !side.contains(&c.height) {
                    return Err(mismatch(
                        "input.camera.height",
                        c.height,
                        "16 to 8192 pixels",
                    ));
                }
                if !(c.rate_hz.is_finite() && c.rate_hz > 0.0 && c.rate_hz <= 1000.0) {
                    return Err(mismatch(
                        "input.camera.rate_hz",
                        c.rate_hz,
                        "a rate in (0, 1000] Hz",
                    ));
                }
                Ok(Some(c))
            }
            (Source::Mocap, None) => Ok(None),
            (Source::Mocap, Some(c)) => Err(mismatch(
                "input.camera",
                c,
                "absent (a MoCap model has no camera)",
            )),
        }
    }

    /// Checks `onnx` (the bytes of [`ModelCard::file`]) against `onnx_sha256`.
    pub fn check_onnx(&self, onnx: &[u8]) -> Result<(), CardError> {
        let found = sha256_hex(onnx);
        if found.eq_ignore_ascii_case(self.onnx_sha256.trim()) {
            Ok(())
        } else {
            Err(CardError::Checksum {
                file: self.file.clone(),
                found,
                expected: self.onnx_sha256.clone(),
            })
        }
    }

    /// The early threshold, when a format-1 card gives one.
    pub fn early_threshold(&self) -> Option<f64> {
        self.early.as_ref().and_then(|e| e.threshold)
    }
}

/// A Platt scaling usable as one: finite, a positive slope (a negative one would turn a
/// confident answer into its opposite), `b = 0` for temperature scaling.
fn check_platt(field: &'static str, at: &str, c: Platt, method: &str) -> Result<(), CardError> {
    if !(c.a.is_finite() && c.a > 0.0 && c.b.is_finite()) {
        return Err(mismatch(
            field,
            format!("{at}a = {}, b = {}", c.a, c.b),
            "a finite a > 0 and a finite b",
        ));
    }
    if method == "temperature" && c.b != 0.0 {
        return Err(mismatch(
            field,
            format!("{at}b = {}", c.b),
            "b = 0 (method temperature)",
        ));
    }
    Ok(())
}

/// `calibration` against the card's role: buckets for partials, one scaling for the final.
fn check_calibration(cal: &CardCalibration, role: &Role) -> Result<(), CardError> {
    if cal.method != "platt" && cal.method != "temperature" {
        return Err(mismatch(
            "calibration.method",
            &cal.method,
            "\"platt\" or \"temperature\"",
        ));
    }
    if role.partials {
        let limits: Vec<Option<u32>> = cal.partial.iter().map(|b| b.frames_max).collect();
        check_buckets(&limits)
            .map_err(|e| mismatch("calibration.partial", e, "buckets of k for the partials"))?;
        for (i, b) in cal.partial.iter().enumerate() {
            let platt = Platt { a: b.a, b: b.b };
            check_platt(
                "calibration.partial",
                &format!("bucket {i}: "),
                platt,
                &cal.method,
            )?;
        }
    }
    if role.final_ {
        let Some(c) = cal.final_ else {
            return Err(mismatch(
                "calibration.final",
                "null",
                "{\"a\": …, \"b\": …} for the final model",
            ));
        };
        check_platt("calibration.final", "", c, &cal.method)?;
    }
    Ok(())
}

/// A format-2 `early`: the rule this build applies, buckets of k, thresholds in [0.5, 1].
pub(crate) fn check_early(early: &Early) -> Result<(), CardError> {
    if early.rule.as_deref() != Some(EARLY_RULE) {
        return Err(mismatch(
            "early.rule",
            &early.rule,
            format!("{EARLY_RULE:?} (a threshold per bucket of k)"),
        ));
    }
    let limits: Vec<Option<u32>> = early.thresholds.iter().map(|b| b.frames_max).collect();
    check_buckets(&limits)
        .map_err(|e| mismatch("early.thresholds", e, "buckets of k for the thresholds"))?;
    for (i, b) in early.thresholds.iter().enumerate() {
        if let Some(t) = b.threshold.filter(|t| !(0.5..=1.0).contains(t)) {
            return Err(mismatch(
                "early.thresholds",
                format!("bucket {i}: threshold {t}"),
                "a confidence in [0.5, 1] or null",
            ));
        }
    }
    Ok(())
}

/// SHA-256 of `data`, lower-case hex.
pub fn sha256_hex(data: &[u8]) -> String {
    Sha256::digest(data)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn card() -> serde_json::Value {
        serde_json::json!({
            "format": 1, "name": "careful-mocap-lstm", "task": "careful", "source": "mocap",
            "kind": "lstm", "file": "careful-mocap-lstm.onnx", "onnx_sha256": sha256_hex(b"graph"),
            "opset": 17,
            "input": {"layout": "padded132", "frames": 132,
                      "features": ["speed", "curvature", "radius", "angular_velocity"],
                      "rate_hz": 22.0, "names": ["features", "mask"], "dynamic_time": true},
            "output": {"name": "probabilities", "classes": ["not_careful", "careful"], "positive": 1},
            "normalisation": {"baked_into_graph": true, "transform": ["identity", "log1p", "log1p", "log1p"],
                              "mean": [0.0, 0.0, 0.0, 0.0], "std": [1.0, 1.0, 1.0, 1.0]},
            "training": {"data": "synthetic", "hyperparameters": {"batch": 16}},
            "scores": {"loso_test_accuracy": {"mean": 0.9, "std": 0.05},
                       "loso_train_accuracy": {"mean": null, "std": null}, "folds": 15,
                       "paper": {"test_mean": 95.17, "test_std": 5.56, "table": "Table 3"}},
            "early": {"target_precision": 0.9, "threshold": 0.85, "accuracy_by_fraction": [[0.1, 0.6], [0.2, null]],
                      "accuracy_by_ms": [[100, 0.55]], "test": null},
            "a_field_from_the_future": {"x": 1}
        })
    }

    fn parse(v: &serde_json::Value) -> ModelCard {
        serde_json::from_value(v.clone()).unwrap()
    }

    fn field_of(v: serde_json::Value) -> &'static str {
        parse(&v).check().unwrap_err().field()
    }

    #[test]
    fn a_card_of_the_contract_checks_and_ignores_unknown_fields() {
        let c = parse(&card());
        let spec = c.check().unwrap();
        assert_eq!(
            (spec.task, spec.source, spec.kind),
            (Task::Careful, Source::Mocap, Kind::Lstm)
        );
        assert_eq!(c.early_threshold(), Some(0.85));
        assert_eq!(
            c.early.as_ref().unwrap().accuracy_by_fraction[1],
            (0.2, None)
        );
        c.check_onnx(b"graph").unwrap();
        assert_eq!(c.check_onnx(b"other").unwrap_err().field(), "onnx_sha256");
    }

    #[test]
    fn an_lstm_card_may_carry_its_state_and_says_so() {
        assert!(!parse(&card()).carries_state());
        let mut v = card();
        v["input"]["names"] = serde_json::json!(["features", "mask", "state_h", "state_c"]);
        let c = parse(&v);
        c.check().unwrap();
        assert!(c.carries_state());
        // The fixed form never takes state.
        v["kind"] = serde_json::json!("cnn_lstm");
        v["input"]["layout"] = serde_json::json!("fixed32");
        v["input"]["frames"] = serde_json::json!(32);
        v["input"]["dynamic_time"] = serde_json::json!(false);
        assert_eq!(parse(&v).check().unwrap_err().field(), "input.names");
    }

    #[test]
    fn each_mismatch_names_its_field() {
        let set = |path: &[&str], value: serde_json::Value| {
            let mut v = card();
            let mut at = &mut v;
            for p in &path[..path.len() - 1] {
                at = &mut at[*p];
            }
            at[path[path.len() - 1]] = value;
            v
        };
        use serde_json::json;
        assert_eq!(
            field_of(set(&["input", "layout"], json!("fixed32"))),
            "input.layout"
        );
        assert_eq!(
            field_of(set(&["input", "frames"], json!(128))),
            "input.frames"
        );
        assert_eq!(
            field_of(set(
                &["input", "features"],
                json!(["curvature", "speed", "radius", "angular_velocity"])
            )),
            "input.features"
        );
        assert_eq!(
            field_of(set(&["input", "rate_hz"], json!(30.0))),
            "input.rate_hz"
        );
        assert_eq!(
            field_of(set(&["input", "names"], json!(["x", "mask"]))),
            "input.names"
        );
        assert_eq!(
            field_of(set(
                &["input", "names"],
                json!(["features", "mask", "state_c", "state_h"])
            )),
            "input.names"
        );
        assert_eq!(
            field_of(set(&["input", "dynamic_time"], json!(false))),
            "input.dynamic_time"
        );
        assert_eq!(field_of(set(&["kind"], json!("transformer"))), "kind");
        assert_eq!(field_of(set(&["task"], json!("fragile"))), "task");
        assert_eq!(field_of(set(&["source"], json!("imu"))), "source");
        assert_eq!(field_of(set(&["format"], json!(3))), "format");
        assert_eq!(field_of(set(&["format"], json!(2))), "role");
        assert_eq!(
            field_of(set(&["output", "name"], json!("logits"))),
            "output.name"
        );
        assert_eq!(
            field_of(set(&["output", "classes"], json!(["light", "heavy"]))),
            "output.classes"
        );
        assert_eq!(
            field_of(set(&["normalisation", "baked_into_graph"], json!(false))),
            "normalisation.baked_into_graph"
        );
        assert_eq!(field_of(set(&["file"], json!("../x.onnx"))), "file");
        assert_eq!(
            field_of(set(&["early", "threshold"], json!(1.5))),
            "early.threshold"
        );
        let e = parse(&set(&["input", "layout"], json!("fixed32")))
            .check()
            .unwrap_err();
        assert!(
            e.to_string().contains("input.layout") && e.to_string().contains("fixed32"),
            "{e}"
        );
    }

    #[test]
    fn a_flow_card_states_its_camera_and_bad_ones_name_the_field() {
        use serde_json::json;
        let mut v = card();
        // A MoCap card has no camera.
        assert_eq!(parse(&v).camera(), None);
        v["input"]["camera"] = json!({"width": 320, "height": 240, "rate_hz": 22});
        assert_eq!(field_of(v.clone()), "input.camera");
        v["source"] = json!("flow");
        v["name"] = json!("careful-flow-lstm");
        let c = parse(&v);
        c.check().unwrap();
        assert_eq!(
            c.camera(),
            Some(CardCamera {
                width: 320,
                height: 240,
                rate_hz: 22.0
            })
        );
        let bad = |k: &str, x: serde_json::Value| {
            let mut w = v.clone();
            w["input"]["camera"][k] = x;
            w
        };
        assert_eq!(field_of(bad("width", json!(0))), "input.camera.width");
        assert_eq!(
            field_of(bad("height", json!(100_000))),
            "input.camera.height"
        );
        assert_eq!(
            field_of(bad("rate_hz", json!(-1.0))),
            "input.camera.rate_hz"
        );
        // A flow card written before the field: the paper's camera.
        v["input"].as_object_mut().unwrap().remove("camera");
        assert_eq!(parse(&v).camera(), Some(CardCamera::ICUB_PAPER));
    }
}
