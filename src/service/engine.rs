//! What runs the service's models, the [`Engine`] its answer thread owns, and [`ModelEngine`],
//! the one on the loaded ONNX models ([`crate::infer`]): which model answers what, from the
//! cards.
//!
//! Per task and source, when its cards are format 2 (`docs/models.md` "Roles"):
//! - **partial** answers come from the card with `role.partials` (a variable-length `lstm`),
//!   **final** answers from the card with `role.final`; a card with neither answers nothing;
//! - the **early** rule is the partial card's thresholds per bucket of k, for that task;
//! - every probability is calibrated by its card ([`Model::partial_answer`],
//!   [`Model::final_answer`]).
//!
//! Format-1 cards (before issue 16), as before: partials from the `lstm`, finals from `cnn_lstm`
//! when the folder has one for the task and source, else from the `lstm` on the padded form, no
//! calibration, and one early threshold, the careful `lstm` card's `early.threshold`, for the
//! careful task only. When a task and source has cards of both formats, the format-2 roles
//! decide and its format-1 cards answer nothing.
//!
//! A fusion card of a task (for the loaded flow) turns on fused partials for it and gives the
//! fused early rule.

use super::answers::{InferRequest, InferResult, ModelPlan, Purpose, Task};
use crate::flow::FlowMethod;
use crate::infer::{EarlyRule, InferError, Kind, Model, Models};
use crate::pipeline::Source;
use std::path::Path;
use std::time::Instant;

/// What runs the models: the service's inference thread owns one.
pub trait Engine: Send + 'static {
    /// Which models there are (what the answer stage asks for).
    fn plan(&self) -> ModelPlan;
    /// Runs one request.
    fn infer(&mut self, request: &InferRequest) -> InferResult;
    /// One line per loaded model (name, task, source, kind, scores), for the `models` call.
    fn describe(&self) -> Vec<String>;
    /// The camera the flow models were trained at (their cards' `input.camera`); `None`: the
    /// camera path takes images as they arrive.
    fn camera(&self) -> Option<crate::flow::CameraFormat> {
        None
    }
}

/// Runs the requests of the answer stage on [`Models`].
#[derive(Debug)]
pub struct ModelEngine {
    models: Models,
    plan: ModelPlan,
}

impl ModelEngine {
    /// An engine on `models`; its plan is fixed here from the cards.
    pub fn new(models: Models) -> ModelEngine {
        let mut plan = ModelPlan::default();
        for (s, source) in Source::ALL.into_iter().enumerate() {
            for (t, task) in Task::ALL.into_iter().enumerate() {
                let (partial, final_) = roles(&models, task, source);
                plan.partial[s][t] = partial.is_some();
                plan.final_layout[s][t] = final_.map(|m| m.spec().layout());
                plan.early[s][t] = partial.map_or_else(EarlyRule::never, |m| {
                    let format1 = m.card().roles().is_none();
                    if format1 && task != Task::Careful {
                        EarlyRule::never()
                    } else {
                        m.card().early_rule()
                    }
                });
            }
        }
        for (t, task) in Task::ALL.into_iter().enumerate() {
            plan.fused[t] = models.fusion(task).map(|f| f.early.clone());
        }
        ModelEngine { models, plan }
    }

    /// An engine on every model of `dir` ([`Models::load`]).
    pub fn load(dir: &Path) -> Result<ModelEngine, InferError> {
        Models::load(dir).map(ModelEngine::new)
    }

    /// An engine on the models of `dir` for a camera path computing `flow` ([`Models::load_for`]).
    pub fn load_for(dir: &Path, flow: FlowMethod) -> Result<ModelEngine, InferError> {
        Models::load_for(dir, flow).map(ModelEngine::new)
    }

    /// The models.
    pub fn models(&self) -> &Models {
        &self.models
    }
}

/// The models giving the partial and the final answers of a task and source (see the module
/// docs).
fn roles(models: &Models, task: Task, source: Source) -> (Option<&Model>, Option<&Model>) {
    let group: Vec<&Model> = models
        .iter()
        .filter(|m| (m.spec().task, m.spec().source) == (task, source))
        .collect();
    if group.iter().any(|m| m.card().roles().is_some()) {
        let with = |pick: fn((bool, bool)) -> bool| {
            group
                .iter()
                .copied()
                .find(|m| m.card().roles().is_some_and(pick))
        };
        return (with(|r| r.0), with(|r| r.1));
    }
    let get = |kind| group.iter().copied().find(|m| m.spec().kind == kind);
    let lstm = get(Kind::Lstm);
    (lstm, get(Kind::CnnLstm).or(lstm))
}

/// One line about a model for the `models` call.
pub fn describe_model(m: &Model) -> String {
    let c = m.card();
    let spec = m.spec();
    let pct = |x: Option<f64>| x.map_or_else(|| "–".to_string(), |v| format!("{:.1}", 100.0 * v));
    let acc = &c.scores.loso_test_accuracy;
    let mut line = format!(
        "{}: task {}, source {}, kind {}, LOSO test accuracy {} ± {} % over {} folds",
        c.name,
        spec.task,
        spec.source,
        spec.kind,
        pct(acc.mean),
        pct(acc.std),
        c.scores.folds
    );
    if let Some(flow) = c.flow_method() {
        line.push_str(&format!(", {flow} flow"));
    }
    if let Some(p) = &c.scores.paper {
        line.push_str(&format!(
            " (paper {:.2} ± {:.2} %, {})",
            p.test_mean, p.test_std, p.table
        ));
    }
    if let Some((partials, final_)) = c.roles() {
        let role = match (partials, final_) {
            (true, true) => "partials and final",
            (true, false) => "partials",
            (false, true) => "final",
            (false, false) => "no answers",
        };
        line.push_str(&format!(", role {role}"));
        if c.calibration.is_some() {
            line.push_str(", calibrated");
        }
        if partials {
            line.push_str(&early_summary(c.early.as_ref()));
        }
    } else if spec.kind == Kind::Lstm {
        match c.early_threshold() {
            Some(t) => line.push_str(&format!(", early threshold {t}")),
            None => line.push_str(", no early threshold"),
        }
    }
    line.push_str(&format!(", trained on {} data", c.training.data));
    if c.training.quick {
        line.push_str(" (quick smoke run)");
    }
    line
}

/// ", early answers for N % of test transports at P % precision", or that there are none.
fn early_summary(early: Option<&crate::infer::card::Early>) -> String {
    let rule_answers = early.is_some_and(|e| e.thresholds.iter().any(|b| b.threshold.is_some()));
    match early.and_then(|e| e.test.as_ref()) {
        Some(t) if rule_answers => match (t.answered, t.precision, t.mean_fraction) {
            (Some(a), Some(p), Some(f)) => format!(
                ", early answers for {:.1} % of LOSO test transports at {:.1} % of them, precision {:.1} %",
                100.0 * a,
                100.0 * f,
                100.0 * p
            ),
            _ => ", early rule by frames".to_string(),
        },
        _ if rule_answers => ", early rule by frames".to_string(),
        _ => ", no early answers".to_string(),
    }
}

/// One line about a fusion card for the `models` call.
pub fn describe_fusion(f: &crate::infer::Fusion) -> String {
    let acc = f
        .card
        .scores
        .as_ref()
        .and_then(|s| s.loso_test_accuracy.mean)
        .map_or_else(|| "–".to_string(), |m| format!("{:.1} %", 100.0 * m));
    format!(
        "{}: fused {} (mean of the MoCap and {} flow answers), fused final LOSO test accuracy {acc}{}",
        f.card.name,
        f.task,
        f.flow,
        early_summary(f.card.early.as_ref())
    )
}

impl Engine for ModelEngine {
    fn plan(&self) -> ModelPlan {
        self.plan.clone()
    }

    fn infer(&mut self, request: &InferRequest) -> InferResult {
        let began = Instant::now();
        let mut p: [Option<Result<f64, String>>; 2] = [None, None];
        for (t, task) in Task::ALL.into_iter().enumerate() {
            let Some(input) = &request.inputs[t] else {
                continue;
            };
            let kind = Kind::for_layout(input.layout());
            p[t] = Some(match self.models.get_mut(task, request.source, kind) {
                // A partial extends the trial's previous one: a model that carries its state
                // feeds only the new frames.
                Some(model) if request.purpose == Purpose::Partial => {
                    model.partial_answer(input).map_err(|e| e.to_string())
                }
                Some(model) => model.final_answer(input).map_err(|e| e.to_string()),
                None => Err(format!(
                    "no {task} model of kind {kind} for {} is loaded",
                    request.source
                )),
            });
        }
        InferResult {
            id: request.id,
            p,
            inference_ms: began.elapsed().as_secs_f64() * 1e3,
            superseded: false,
        }
    }

    fn camera(&self) -> Option<crate::flow::CameraFormat> {
        // The flow models of one folder were trained on one camera; should they disagree, the
        // final models' (the `lstm` first) decide, and the disagreement is told.
        let mut flow = self
            .models
            .iter()
            .filter(|m| m.spec().source == Source::Flow)
            .map(|m| (m.card().name.clone(), m.card().camera()));
        let (first, camera) = flow.next()?;
        for (name, other) in flow {
            if other != camera {
                tracing::warn!(
                    "flow models trained at different cameras: {first} at {camera:?}, {name} at                      {other:?}; the camera path matches {first}'s"
                );
            }
        }
        camera
    }

    fn describe(&self) -> Vec<String> {
        let models = self.models.iter().map(describe_model);
        models
            .chain(self.models.fusions().iter().map(describe_fusion))
            .collect()
    }
}
