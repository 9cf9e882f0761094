//! The shipped classifiers through ONNX Runtime (`docs/models.md` "ONNX contract"): every card
//! of a models folder is checked against the input the feature code makes, its graph loaded
//! once, and [`ModelInput`]s become `P(positive)`. A format-2 card's calibration
//! ([`calibration`]) turns that raw `P` into the published one ([`Model::partial_answer`],
//! [`Model::final_answer`]); a folder's fusion cards ([`fusion`]) say how the two sources' answers
//! are fused and when the fused ones answer early.
//!
//! ONNX Runtime is a shared library loaded at run time ([`Runtime`], from `ORT_DYLIB_PATH`,
//! which `scripts/setup.sh` writes into `~/.cache/careful/env.sh`, else from where an
//! installed `careful` keeps it: [`crate::install`]). It is loaded eagerly, before
//! any model, because the `ort` crate otherwise loads it lazily on first use and panics when it
//! is missing: here a missing library is an [`InferError`] saying what to do.
//!
//! Each session runs on one intra-op thread without spinning: the service has its own threads
//! and the machine few cores; a model call is a fraction of a millisecond.

pub mod calibration;
pub mod card;
pub mod fusion;

pub use calibration::{Calibrator, EarlyRule};
pub use card::{CardError, Kind, ModelCard, ModelSpec, Task};
pub use fusion::{Fusion, FusionCard};

use crate::features::{InputLayout, ModelInput, FEATURES};
use crate::flow::FlowMethod;
use crate::pipeline::Source;
use ort::environment::Environment;
use ort::session::Session;
use ort::value::TensorRef;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// The environment variable naming the ONNX Runtime library.
pub const ORT_DYLIB_VAR: &str = "ORT_DYLIB_PATH";

/// What to do when the library is missing.
const GET_RUNTIME: &str = "run scripts/setup.sh (it installs ONNX Runtime into \
     ~/.cache/careful and writes ~/.cache/careful/env.sh), scripts/install.sh (it puts the library \
     beside the installed binary), or set ORT_DYLIB_PATH to a libonnxruntime.so";

/// What to do when there are no models.
const GET_MODELS: &str = "the shipped models live in the repository's models/ folder; \
     scripts/train.py DATASET_DIR --out DIR trains a set into DIR/models (see docs/models.md), \
     scripts/rebuild-models-from-dataset.sh rebuilds them from the published dataset";

/// Why models could not be loaded or run.
#[derive(Debug, thiserror::Error)]
pub enum InferError {
    /// `ORT_DYLIB_PATH` is not set and the library is in none of the places an installed
    /// `careful` keeps it.
    #[error(
        "ONNX Runtime: {ORT_DYLIB_VAR} is not set and {} is not in {}; {GET_RUNTIME}",
        crate::install::ORT_LIBRARY,
        if looked.is_empty() { "any known place".to_string() } else {
            looked.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(" or ")
        }
    )]
    RuntimeUnset {
        /// Where it was looked for.
        looked: Vec<PathBuf>,
    },
    /// The library file is not there.
    #[error("ONNX Runtime: no library at {}; {GET_RUNTIME}", path.display())]
    RuntimeMissing {
        /// Where it was looked for.
        path: PathBuf,
    },
    /// The library is there but could not be loaded or started.
    #[error("ONNX Runtime: {} could not be loaded: {message}; {GET_RUNTIME}", path.display())]
    RuntimeLoad {
        /// The library.
        path: PathBuf,
        /// What failed.
        message: String,
    },
    /// A file could not be read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What failed.
        source: std::io::Error,
    },
    /// A card is not valid JSON of the card's shape (the message has line and column).
    #[error("{}: not a model card: {message}", path.display())]
    CardSyntax {
        /// The card.
        path: PathBuf,
        /// serde's message.
        message: String,
    },
    /// A card does not match this build's input, or its ONNX file does not match the card.
    #[error("{}: model refused: {source}", path.display())]
    Card {
        /// The card.
        path: PathBuf,
        /// The mismatch, naming the field.
        source: CardError,
    },
    /// A folder without model cards.
    #[error("{}: no model cards (*.json) in this folder; {GET_MODELS}", dir.display())]
    NoModels {
        /// The folder.
        dir: PathBuf,
    },
    /// Flow models only for flows other than the one the camera path computes.
    #[error(
        "{}: the flow models here are for {} flow, the camera path computes {wanted} (choose it with --flow, or train models for {wanted}: docs/models.md)",
        dir.display(),
        found.iter().map(|m| m.name()).collect::<Vec<_>>().join(" and ")
    )]
    NoFlowModels {
        /// The folder.
        dir: PathBuf,
        /// The flow the camera path computes.
        wanted: FlowMethod,
        /// The flows the folder's flow models were trained on.
        found: Vec<FlowMethod>,
    },
    /// Two cards for the same task and source claim the same role (format 2), or two fusion
    /// cards for the same task and flow.
    #[error("{} and {}: both are {what} (one per task, source and flow)", first.display(), second.display())]
    DuplicateRole {
        /// The first card.
        first: PathBuf,
        /// The second.
        second: PathBuf,
        /// What both claim to be.
        what: String,
    },
    /// Two cards for the same task, source and kind.
    #[error("{} and {}: both are {spec} (one model per task, source and kind)", first.display(), second.display())]
    Duplicate {
        /// The first card.
        first: PathBuf,
        /// The second.
        second: PathBuf,
        /// What both are.
        spec: ModelSpec,
    },
    /// ONNX Runtime refused the graph, or the graph does not have the card's inputs and output.
    #[error("{}: {message}", path.display())]
    Graph {
        /// The ONNX file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// An input the model does not take.
    #[error("model {model}: {message}")]
    Input {
        /// The model's name.
        model: String,
        /// What is wrong.
        message: String,
    },
    /// ONNX Runtime failed to run the model, or gave something other than probabilities.
    #[error("model {model}: {message}")]
    Run {
        /// The model's name.
        model: String,
        /// What failed.
        message: String,
    },
}

/// The loaded ONNX Runtime library and its environment (one per process).
#[derive(Clone)]
pub struct Runtime {
    env: Environment,
    path: PathBuf,
}

impl std::fmt::Debug for Runtime {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Runtime").field("path", &self.path).finish()
    }
}

/// The process's runtime once loaded (ONNX Runtime allows one environment per process).
static RUNTIME: Mutex<Option<Runtime>> = Mutex::new(None);

impl Runtime {
    /// Loads the library named by `ORT_DYLIB_PATH`; without it, the first of
    /// [`crate::install::runtime_candidates`] that is there (beside the installed binary, then
    /// scripts/setup.sh's cache).
    pub fn from_env() -> Result<Runtime, InferError> {
        match std::env::var_os(ORT_DYLIB_VAR) {
            Some(p) if !p.is_empty() => Runtime::from_path(Path::new(&p)),
            _ => {
                let looked = crate::install::runtime_candidates();
                match looked.iter().find(|p| p.is_file()) {
                    Some(found) => Runtime::from_path(found),
                    None => Err(InferError::RuntimeUnset { looked }),
                }
            }
        }
    }

    /// Loads the library at `path` and starts the environment; later calls with the same path
    /// return the same runtime. A process holds one library: another path after the first is
    /// refused.
    pub fn from_path(path: &Path) -> Result<Runtime, InferError> {
        // Checked before anything else, so that a missing file is always this error, whatever
        // was loaded before.
        if !path.is_file() {
            return Err(InferError::RuntimeMissing {
                path: path.to_path_buf(),
            });
        }
        let mut held = RUNTIME.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(rt) = held.as_ref() {
            if same_file(&rt.path, path) {
                return Ok(rt.clone());
            }
            return Err(InferError::RuntimeLoad {
                path: path.to_path_buf(),
                message: format!(
                    "this process already runs ONNX Runtime from {} (one library per process)",
                    rt.path.display()
                ),
            });
        }
        let load = |message: String| InferError::RuntimeLoad {
            path: path.to_path_buf(),
            message,
        };
        let env = ort::init_from(path)
            .map_err(|e| load(e.to_string()))?
            .with_name("careful")
            .with_telemetry(false)
            .build()
            .map_err(|e| load(e.to_string()))?;
        let rt = Runtime {
            env,
            path: path.to_path_buf(),
        };
        *held = Some(rt.clone());
        Ok(rt)
    }

    /// The library file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A session for the graph in `onnx` (one intra-op thread, no spinning).
    fn session(&self, onnx: &[u8]) -> Result<Session, String> {
        Session::builder(&self.env)
            .map_err(|e| e.to_string())?
            .with_intra_threads(1)
            .map_err(|e| e.to_string())?
            .with_inter_threads(1)
            .map_err(|e| e.to_string())?
            .with_intra_op_spinning(false)
            .map_err(|e| e.to_string())?
            .with_inter_op_spinning(false)
            .map_err(|e| e.to_string())?
            .commit_from_memory(onnx)
            .map_err(|e| e.to_string())
    }
}

fn same_file(a: &Path, b: &Path) -> bool {
    a == b || matches!((a.canonicalize(), b.canonicalize()), (Ok(x), Ok(y)) if x == y)
}

/// One loaded model: its card and its ONNX Runtime session.
pub struct Model {
    card: ModelCard,
    spec: ModelSpec,
    card_path: PathBuf,
    onnx_bytes: usize,
    session: Session,
    /// The card's calibration (identity for a format-1 card).
    calibrator: Calibrator,
    /// The LSTM's state width when the graph takes its state as inputs.
    state_units: Option<usize>,
    /// What the last [`Model::predict_partial`] fed and the state it left.
    carried: Option<Carried>,
}

/// The input a stateful LSTM has seen and the state and answer it left.
struct Carried {
    fed: Vec<f32>,
    h: Vec<f32>,
    c: Vec<f32>,
    p: f64,
}

/// Most state units a graph may declare (the shipped LSTMs have 64; this bounds the zeros we
/// allocate from a number in the graph).
const MAX_STATE_UNITS: usize = 4096;

impl std::fmt::Debug for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Model")
            .field("spec", &self.spec)
            .field("card", &self.card_path)
            .finish()
    }
}

/// Probabilities from the graph: `rows × 2`, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Probabilities {
    /// Rows (the batch).
    pub rows: usize,
    /// `rows × 2` values; column 1 is the positive class.
    pub data: Vec<f32>,
}

impl Model {
    /// Loads the model a card describes: the card checked, the ONNX file next to it checked
    /// against the card's SHA-256, the graph loaded and its inputs and output held against the
    /// card.
    pub fn load(runtime: &Runtime, card_path: &Path) -> Result<Model, InferError> {
        let (card, spec) = read_card(card_path)?;
        Model::from_card(runtime, card, spec, card_path)
    }

    fn from_card(
        runtime: &Runtime,
        card: ModelCard,
        spec: ModelSpec,
        card_path: &Path,
    ) -> Result<Model, InferError> {
        let onnx_path = card_path.with_file_name(&card.file);
        let onnx = std::fs::read(&onnx_path).map_err(|source| InferError::Io {
            path: onnx_path.clone(),
            source,
        })?;
        card.check_onnx(&onnx).map_err(|source| InferError::Card {
            path: card_path.to_path_buf(),
            source,
        })?;
        let graph = |message: String| InferError::Graph {
            path: onnx_path.clone(),
            message,
        };
        let session = runtime
            .session(&onnx)
            .map_err(|e| graph(format!("ONNX Runtime refused the graph: {e}")))?;
        let names: Vec<&str> = session.inputs().iter().map(|i| i.name()).collect();
        if names != card.input.names {
            return Err(graph(format!(
                "the graph's inputs are {names:?}, the card says {:?}",
                card.input.names
            )));
        }
        let state_units = if card.carries_state() {
            let outs: Vec<&str> = session.outputs().iter().map(|o| o.name()).collect();
            if let Some(missing) = card::STATE_OUTPUTS.iter().find(|n| !outs.contains(n)) {
                return Err(graph(format!(
                    "the graph takes the LSTM's state but has no output {missing:?} (its outputs: {outs:?})"
                )));
            }
            let units = session.inputs()[2]
                .dtype()
                .tensor_shape()
                .and_then(|s| s.get(2).copied())
                .and_then(|u| usize::try_from(u).ok())
                .filter(|u| (1..=MAX_STATE_UNITS).contains(u));
            match units {
                Some(u) => Some(u),
                None => {
                    return Err(graph(format!(
                        "the state input {:?} has no fixed width of 1 to {MAX_STATE_UNITS} units in its shape [1, batch, units]",
                        session.inputs()[2].name()
                    )))
                }
            }
        } else {
            None
        };
        if !session
            .outputs()
            .iter()
            .any(|o| o.name() == card::OUTPUT_NAME)
        {
            let outs: Vec<&str> = session.outputs().iter().map(|o| o.name()).collect();
            return Err(graph(format!(
                "the graph's outputs are {outs:?}, without {:?}",
                card::OUTPUT_NAME
            )));
        }
        Ok(Model {
            calibrator: card.calibrator(),
            card,
            spec,
            card_path: card_path.to_path_buf(),
            onnx_bytes: onnx.len(),
            session,
            state_units,
            carried: None,
        })
    }

    /// Whether the graph carries the LSTM's state, so that partial answers cost one call on the
    /// new frames only.
    pub fn carries_state(&self) -> bool {
        self.state_units.is_some()
    }

    /// P(positive) for the frames so far of a transport (a [`ModelInput::variable`] input).
    /// When the graph carries the LSTM's state and `input` extends the input of the previous
    /// call (the same values, then more frames), only the new frames are fed, from the state
    /// that call left; otherwise the whole input, from a zero state. The answer is the same
    /// either way (to rounding; `tests/it/infer_parity.rs` holds them together).
    pub fn predict_partial(&mut self, input: &ModelInput) -> Result<f64, InferError> {
        let Some(units) = self.state_units else {
            return self.predict(input);
        };
        let unpadded = input.layout() == InputLayout::Padded132
            && input.mask().is_some_and(|m| m.iter().all(|&v| v == 1.0));
        if !unpadded || input.frames() == 0 {
            self.carried = None;
            return self.predict(input);
        }
        let values = input.values();
        let carried = self.carried.take().filter(|c| values.starts_with(&c.fed));
        if let Some(c) = carried.as_ref().filter(|c| c.fed.len() == values.len()) {
            let p = c.p;
            self.carried = carried;
            return Ok(p);
        }
        let (mut fed, h, c) = carried.map_or_else(
            || (Vec::new(), vec![0f32; units], vec![0f32; units]),
            |c| (c.fed, c.h, c.c),
        );
        let new = &values[fed.len()..];
        let frames = new.len() / FEATURES;
        let mask = vec![1f32; frames];
        let (probabilities, state) = self.run_graph(
            new,
            [1, frames, FEATURES],
            Some(&mask),
            Some([&h[..], &c[..]]),
        )?;
        let p = f64::from(probabilities.data[self.card.output.positive]);
        let [h, c] = state.ok_or_else(|| InferError::Run {
            model: self.card.name.clone(),
            message: "the graph gave no state".into(),
        })?;
        fed.extend_from_slice(new);
        self.carried = Some(Carried { fed, h, c, p });
        Ok(p)
    }

    /// The calibrated P(positive) of a partial answer on the frames so far
    /// ([`Model::predict_partial`], then the card's scaling for k = `input.frames()`).
    pub fn partial_answer(&mut self, input: &ModelInput) -> Result<f64, InferError> {
        let p = self.predict_partial(input)?;
        Ok(self.calibrator.partial(p, input.frames()))
    }

    /// The calibrated P(positive) of the answer to a whole transport ([`Model::predict`], then
    /// the card's final scaling).
    pub fn final_answer(&mut self, input: &ModelInput) -> Result<f64, InferError> {
        let p = self.predict(input)?;
        Ok(self.calibrator.final_answer(p))
    }

    /// How the raw probabilities are calibrated.
    pub fn calibrator(&self) -> &Calibrator {
        &self.calibrator
    }

    /// The card.
    pub fn card(&self) -> &ModelCard {
        &self.card
    }

    /// Task, source and kind.
    pub fn spec(&self) -> ModelSpec {
        self.spec
    }

    /// The card's file.
    pub fn card_path(&self) -> &Path {
        &self.card_path
    }

    /// Size of the ONNX file, bytes.
    pub fn onnx_bytes(&self) -> usize {
        self.onnx_bytes
    }

    /// The model's name (the card's).
    pub fn name(&self) -> &str {
        &self.card.name
    }

    /// P(positive) for one input.
    pub fn predict(&mut self, input: &ModelInput) -> Result<f64, InferError> {
        let p = self.predict_batch(std::slice::from_ref(input))?;
        Ok(p[0])
    }

    /// P(positive) for each input, in one call. The fixed form's inputs are stacked; the
    /// LSTM's are zero-padded at the end to the longest, with the mask saying so (a
    /// [`ModelInput::variable`] input has a mask of ones; a padded one keeps its own).
    pub fn predict_batch(&mut self, inputs: &[ModelInput]) -> Result<Vec<f64>, InferError> {
        if inputs.is_empty() {
            return Ok(Vec::new());
        }
        let layout = self.spec.layout();
        let input_error = |message: String| InferError::Input {
            model: self.card.name.clone(),
            message,
        };
        if let Some((i, m)) = inputs
            .iter()
            .enumerate()
            .find(|(_, m)| m.layout() != layout)
        {
            return Err(input_error(format!(
                "input {i} is in the {} form, the model takes {layout}",
                m.layout()
            )));
        }
        let time = inputs.iter().map(ModelInput::frames).max().unwrap_or(0);
        if time == 0 {
            return Err(input_error("an input without frames".into()));
        }
        let n = inputs.len();
        let mut features = vec![0f32; n * time * FEATURES];
        let mut mask = vec![0f32; if layout.has_mask() { n * time } else { 0 }];
        for (i, m) in inputs.iter().enumerate() {
            let row = i * time * FEATURES;
            features[row..row + m.values().len()].copy_from_slice(m.values());
            if let Some(k) = m.mask() {
                mask[i * time..i * time + k.len()].copy_from_slice(k);
            }
        }
        let mask = layout.has_mask().then_some(&mask[..]);
        let out = self.run(&features, [n, time, FEATURES], mask)?;
        let positive = self.card.output.positive;
        Ok((0..n)
            .map(|i| f64::from(out.data[i * 2 + positive]))
            .collect())
    }

    /// Runs the graph on raw tensors: `features` of `shape` (`[batch, time, 4]`) and, for the
    /// LSTM, `mask` (`[batch, time]`); a graph that carries the LSTM's state starts from zeros.
    /// The probabilities are checked: `[batch, 2]`, finite, in [0, 1].
    pub fn run(
        &mut self,
        features: &[f32],
        shape: [usize; 3],
        mask: Option<&[f32]>,
    ) -> Result<Probabilities, InferError> {
        let zeros = self.state_units.map(|u| vec![0f32; u * shape[0]]);
        let state = zeros.as_deref().map(|z| [z, z]);
        Ok(self.run_graph(features, shape, mask, state)?.0)
    }

    /// [`Model::run`] from the given state (`[1, batch, units]` each, for a graph that carries
    /// it), also giving the state after the last frame.
    #[allow(clippy::type_complexity)]
    fn run_graph(
        &mut self,
        features: &[f32],
        shape: [usize; 3],
        mask: Option<&[f32]>,
        state: Option<[&[f32]; 2]>,
    ) -> Result<(Probabilities, Option<[Vec<f32>; 2]>), InferError> {
        let name = self.card.name.clone();
        let input_error = |message: String| InferError::Input {
            model: name.clone(),
            message,
        };
        let [n, time, width] = shape;
        if width != FEATURES || n == 0 || time == 0 || features.len() != n * time * width {
            return Err(input_error(format!(
                "features of shape {shape:?} with {} values; the model takes [batch ≥ 1, time ≥ 1, {FEATURES}]",
                features.len()
            )));
        }
        if self.spec.layout() == InputLayout::Fixed32 && time != InputLayout::Fixed32.frames() {
            return Err(input_error(format!(
                "{time} frames; the model takes {}",
                InputLayout::Fixed32.frames()
            )));
        }
        let run_error = |e: String| InferError::Run {
            model: name.clone(),
            message: e,
        };
        let f =
            TensorRef::from_array_view((shape, features)).map_err(|e| run_error(e.to_string()))?;
        let outputs = match (self.spec.layout().has_mask(), mask, self.state_units, state) {
            (false, None, None, None) => self.session.run(ort::inputs!["features" => f]),
            (true, Some(mask), units, state) => {
                if mask.len() != n * time {
                    return Err(input_error(format!(
                        "a mask of {} values for [{n}, {time}]",
                        mask.len()
                    )));
                }
                let m = TensorRef::from_array_view(([n, time], mask))
                    .map_err(|e| run_error(e.to_string()))?;
                match (units, state) {
                    (None, None) => self.session.run(ort::inputs!["features" => f, "mask" => m]),
                    (Some(u), Some([h, c])) => {
                        if h.len() != u * n || c.len() != u * n {
                            return Err(input_error(format!(
                                "a state of {} and {} values for [1, {n}, {u}]",
                                h.len(),
                                c.len()
                            )));
                        }
                        let h = TensorRef::from_array_view(([1, n, u], h))
                            .map_err(|e| run_error(e.to_string()))?;
                        let c = TensorRef::from_array_view(([1, n, u], c))
                            .map_err(|e| run_error(e.to_string()))?;
                        self.session.run(ort::inputs![
                            "features" => f, "mask" => m, "state_h" => h, "state_c" => c
                        ])
                    }
                    (Some(_), None) => {
                        return Err(input_error("the graph takes the LSTM's state".into()))
                    }
                    (None, Some(_)) => return Err(input_error("the graph takes no state".into())),
                }
            }
            (true, None, ..) => return Err(input_error("the LSTM needs a mask".into())),
            (false, Some(_), ..) => return Err(input_error("the CNN-LSTM takes no mask".into())),
            (false, None, ..) => return Err(input_error("the CNN-LSTM takes no state".into())),
        }
        .map_err(|e| run_error(e.to_string()))?;
        let (out_shape, data) = outputs[card::OUTPUT_NAME]
            .try_extract_tensor::<f32>()
            .map_err(|e| run_error(format!("output {}: {e}", card::OUTPUT_NAME)))?;
        let dims: Vec<i64> = out_shape.iter().copied().collect();
        if dims != [n as i64, 2] {
            return Err(run_error(format!(
                "output {} has shape {dims:?}, expected [{n}, 2]",
                card::OUTPUT_NAME
            )));
        }
        if let Some(v) = data.iter().find(|v| !(0.0..=1.0).contains(*v)) {
            return Err(run_error(format!("a probability of {v}")));
        }
        let probabilities = Probabilities {
            rows: n,
            data: data.to_vec(),
        };
        let state = match self.state_units {
            None => None,
            Some(u) => {
                let mut out = [Vec::new(), Vec::new()];
                for (slot, name) in out.iter_mut().zip(card::STATE_OUTPUTS) {
                    let (_, v) = outputs[name]
                        .try_extract_tensor::<f32>()
                        .map_err(|e| run_error(format!("output {name}: {e}")))?;
                    if v.len() != u * n {
                        return Err(run_error(format!(
                            "output {name} has {} values, expected [1, {n}, {u}]",
                            v.len()
                        )));
                    }
                    *slot = v.to_vec();
                }
                Some(out)
            }
        };
        Ok((probabilities, state))
    }
}

/// Reads and checks one card.
fn read_card(path: &Path) -> Result<(ModelCard, ModelSpec), InferError> {
    let text = std::fs::read(path).map_err(|source| InferError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let card = ModelCard::from_json(&text).map_err(|e| InferError::CardSyntax {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let spec = card.check().map_err(|source| InferError::Card {
        path: path.to_path_buf(),
        source,
    })?;
    Ok((card, spec))
}

/// The model cards of a folder: `*.json` except the parity vectors (`*.parity.json`) and the
/// fusion cards ([`fusion_card_files`]), sorted.
pub fn card_files(dir: &Path) -> Result<Vec<PathBuf>, InferError> {
    Ok(json_files(dir)?
        .into_iter()
        .filter(|(_, f)| !f)
        .map(|(p, _)| p)
        .collect())
}

/// The fusion cards of a folder (`"kind": "fusion"`), sorted.
pub fn fusion_card_files(dir: &Path) -> Result<Vec<PathBuf>, InferError> {
    Ok(json_files(dir)?
        .into_iter()
        .filter(|(_, f)| *f)
        .map(|(p, _)| p)
        .collect())
}

/// The `*.json` of a folder but the parity vectors, sorted, each with whether it is a fusion
/// card.
fn json_files(dir: &Path) -> Result<Vec<(PathBuf, bool)>, InferError> {
    let io = |source| InferError::Io {
        path: dir.to_path_buf(),
        source,
    };
    let mut cards = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let path = entry.map_err(io)?.path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if name.ends_with(".json")
            && !name.ends_with(".parity.json")
            && !name.starts_with('.')
            && path.is_file()
        {
            let text = std::fs::read(&path).map_err(|source| InferError::Io {
                path: path.clone(),
                source,
            })?;
            cards.push((path, FusionCard::is_fusion(&text)));
        }
    }
    cards.sort();
    Ok(cards)
}

/// Reads and checks one fusion card.
fn read_fusion(path: &Path) -> Result<Fusion, InferError> {
    let text = std::fs::read(path).map_err(|source| InferError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let card = FusionCard::from_json(&text).map_err(|e| InferError::CardSyntax {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    card.check().map_err(|source| InferError::Card {
        path: path.to_path_buf(),
        source,
    })
}

/// The fusion cards of `dir` for `flow`; two for one task is an error.
fn read_fusions(dir: &Path, flow: FlowMethod) -> Result<Vec<(PathBuf, Fusion)>, InferError> {
    let mut out: Vec<(PathBuf, Fusion)> = Vec::new();
    for path in fusion_card_files(dir)? {
        let f = read_fusion(&path)?;
        if f.flow != flow {
            continue;
        }
        if let Some((first, _)) = out.iter().find(|(_, g)| g.task == f.task) {
            return Err(InferError::DuplicateRole {
                first: first.clone(),
                second: path,
                what: format!("the fusion card of {f}"),
            });
        }
        out.push((path, f));
    }
    Ok(out)
}

/// Two format-2 cards of one task and source claiming the same role is an error.
fn check_roles(cards: &[(PathBuf, ModelCard, ModelSpec)]) -> Result<(), InferError> {
    for (i, (path, card, spec)) in cards.iter().enumerate() {
        let Some((partials, final_)) = card.roles() else {
            continue;
        };
        for (first, other, s) in &cards[..i] {
            let Some((p2, f2)) = other.roles() else {
                continue;
            };
            if (s.task, s.source) != (spec.task, spec.source) {
                continue;
            }
            let role = if partials && p2 {
                "partials"
            } else if final_ && f2 {
                "final"
            } else {
                continue;
            };
            return Err(InferError::DuplicateRole {
                first: first.clone(),
                second: path.clone(),
                what: format!("the {role} model of {} {}", spec.task, spec.source),
            });
        }
    }
    Ok(())
}

/// Every model of a folder.
#[derive(Debug)]
pub struct Models {
    dir: PathBuf,
    models: Vec<Model>,
    fusions: Vec<Fusion>,
}

impl Models {
    /// Loads every card of `dir` and its model, with ONNX Runtime from `ORT_DYLIB_PATH`, for a
    /// camera path computing Farneback flow (the default; [`Models::load_for`] chooses). Every
    /// card is checked before the library is loaded; the first problem is the error, naming its
    /// file. A folder without cards is an error.
    pub fn load(dir: &Path) -> Result<Models, InferError> {
        Models::load_for(dir, FlowMethod::default())
    }

    /// [`Models::load`] for a camera path computing `flow`: flow models trained on another flow
    /// are left out (their features would not be what the camera path computes); a folder whose
    /// flow models are all for other flows is an error saying which it has.
    pub fn load_for(dir: &Path, flow: FlowMethod) -> Result<Models, InferError> {
        let cards = Models::read_cards(dir, flow)?;
        let fusions = read_fusions(dir, flow)?;
        let runtime = Runtime::from_env()?;
        Models::from_cards(&runtime, dir, cards, fusions)
    }

    /// [`Models::load`] with a runtime already loaded.
    pub fn load_with(runtime: &Runtime, dir: &Path) -> Result<Models, InferError> {
        Models::load_with_for(runtime, dir, FlowMethod::default())
    }

    /// [`Models::load_for`] with a runtime already loaded.
    pub fn load_with_for(
        runtime: &Runtime,
        dir: &Path,
        flow: FlowMethod,
    ) -> Result<Models, InferError> {
        let cards = Models::read_cards(dir, flow)?;
        let fusions = read_fusions(dir, flow)?;
        Models::from_cards(runtime, dir, cards, fusions)
    }

    fn read_cards(
        dir: &Path,
        flow: FlowMethod,
    ) -> Result<Vec<(PathBuf, ModelCard, ModelSpec)>, InferError> {
        let files = card_files(dir)?;
        if files.is_empty() {
            return Err(InferError::NoModels {
                dir: dir.to_path_buf(),
            });
        }
        let mut cards: Vec<(PathBuf, ModelCard, ModelSpec)> = Vec::with_capacity(files.len());
        let mut other_flows: Vec<FlowMethod> = Vec::new();
        for path in files {
            let (card, spec) = read_card(&path)?;
            if let Some(m) = card.flow_method().filter(|m| *m != flow) {
                if !other_flows.contains(&m) {
                    other_flows.push(m);
                }
                continue;
            }
            if let Some((first, _, _)) = cards.iter().find(|(_, _, s)| *s == spec) {
                return Err(InferError::Duplicate {
                    first: first.clone(),
                    second: path,
                    spec,
                });
            }
            cards.push((path, card, spec));
        }
        let has_flow = cards.iter().any(|(_, _, s)| s.source == Source::Flow);
        if !has_flow && !other_flows.is_empty() {
            return Err(InferError::NoFlowModels {
                dir: dir.to_path_buf(),
                wanted: flow,
                found: other_flows,
            });
        }
        check_roles(&cards)?;
        Ok(cards)
    }

    fn from_cards(
        runtime: &Runtime,
        dir: &Path,
        cards: Vec<(PathBuf, ModelCard, ModelSpec)>,
        fusions: Vec<(PathBuf, Fusion)>,
    ) -> Result<Models, InferError> {
        let models = cards
            .into_iter()
            .map(|(path, card, spec)| Model::from_card(runtime, card, spec, &path))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Models {
            dir: dir.to_path_buf(),
            models,
            fusions: fusions.into_iter().map(|(_, f)| f).collect(),
        })
    }

    /// The fusion card of a task for the loaded flow, when the folder has one.
    pub fn fusion(&self, task: Task) -> Option<&Fusion> {
        self.fusions.iter().find(|f| f.task == task)
    }

    /// The fusion cards loaded.
    pub fn fusions(&self) -> &[Fusion] {
        &self.fusions
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The model for a task, source and kind.
    pub fn get(&self, task: Task, source: Source, kind: Kind) -> Option<&Model> {
        self.models
            .iter()
            .find(|m| m.spec == ModelSpec { task, source, kind })
    }

    /// The same, to run it.
    pub fn get_mut(&mut self, task: Task, source: Source, kind: Kind) -> Option<&mut Model> {
        self.models
            .iter_mut()
            .find(|m| m.spec == ModelSpec { task, source, kind })
    }

    /// The models, in card file order.
    pub fn iter(&self) -> impl Iterator<Item = &Model> {
        self.models.iter()
    }

    /// The models, to run them.
    pub fn iter_mut(&mut self) -> impl Iterator<Item = &mut Model> {
        self.models.iter_mut()
    }

    /// How many models.
    pub fn len(&self) -> usize {
        self.models.len()
    }

    /// Whether there are none (never, for a loaded folder).
    pub fn is_empty(&self) -> bool {
        self.models.is_empty()
    }
}
