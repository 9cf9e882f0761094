//! The service's [`Engine`] on the loaded ONNX models ([`crate::infer`]): which model answers
//! what, from the cards.
//!
//! - **partial** answers come from the `lstm` kind (the only one that takes the frames so far);
//! - **final** answers from `cnn_lstm` when the folder has one for the task and source (the
//!   paper's better model on whole transports), else from the `lstm` on the padded form;
//! - the **early** threshold is the careful `lstm` card's `early.threshold` per source (a card
//!   without one gives no early answer, as the answer stage expects).

use super::answers::{InferRequest, InferResult, ModelPlan, Purpose, Task};
use super::serve::Engine;
use crate::features::InputLayout;
use crate::flow::FlowMethod;
use crate::infer::{InferError, Kind, Model, Models};
use crate::pipeline::Source;
use std::path::Path;
use std::time::Instant;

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
                let has = |kind| models.get(task, source, kind).is_some();
                plan.partial[s][t] = has(Kind::Lstm);
                plan.final_layout[s][t] = if has(Kind::CnnLstm) {
                    Some(InputLayout::Fixed32)
                } else if has(Kind::Lstm) {
                    Some(InputLayout::Padded132)
                } else {
                    None
                };
            }
            plan.early_threshold[s] = models
                .get(Task::Careful, source, Kind::Lstm)
                .and_then(|m| m.card().early_threshold());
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
    if spec.kind == Kind::Lstm {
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

impl Engine for ModelEngine {
    fn plan(&self) -> ModelPlan {
        self.plan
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
                    model.predict_partial(input).map_err(|e| e.to_string())
                }
                Some(model) => model.predict(input).map_err(|e| e.to_string()),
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

    fn describe(&self) -> Vec<String> {
        self.models.iter().map(describe_model).collect()
    }
}
