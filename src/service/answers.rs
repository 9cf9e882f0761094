//! From the pipeline's events to the answers the service publishes, sans-IO: which model runs on
//! which frames when, and which answer each result becomes.
//!
//! Per trial and source (MoCap, flow):
//! - **partial**: while the transport goes on, one inference request per new 22 Hz feature frame,
//!   on the frames so far, with the variable-length models (the LSTM takes any length);
//! - **early**: per task, the first partial whose calibrated confidence max(p, 1 − p) for that
//!   task reaches its early rule's threshold for k, the frames so far (the card's threshold per
//!   bucket of k: answers given there were right at least 90 % of the time on validation), is
//!   published once more as `early`, with the task it is for ([`Answer::task`]): at most one per
//!   trial, task and source. A rule without thresholds (the weight models, near chance) gives no
//!   early answer;
//! - **final**: at the transport's end, one request on the transport's frames with each task's
//!   final model (the kind with the best leave-one-subject-out score), one `final` answer;
//! - **skipped**: a trial that ends without a final for a source in use (no transport found, the
//!   stream absent, the input refused — e.g. frames missing inside the transport) gets one
//!   `skipped` answer with the reason.
//!
//! When both sources have a final for a trial, a `fused` final follows: the mean of the two
//! sources' probabilities (`docs/models.md`). With a fusion card for a task ([`ModelPlan::fused`]),
//! each partial of either source is followed by a `fused` partial once both sources have one in
//! the trial: per task with a card, the mean of each source's newest partial; its frames are the
//! MoCap partial's k, and the first fused partial of a task reaching the fusion card's threshold
//! for that k is the fused `early` answer of the task. Fused partials stop with the fused final.
//! Every probability is the calibrated one (the engine calibrates, `infer`). So every trial ends with exactly one final or one
//! skipped per source in use, and a fused final when both are final. A source is in use once its
//! stream has delivered a sample (a frame or transport start announced, or a trial that ended
//! judging samples); a MoCap-only or camera-only set-up answers for that source only.
//!
//! Trials are numbered within a run (`PathEvent::run`): after a reset or a new run the paths count
//! key presses from 0 again, and the answer stage keeps each run's trials apart, so an old run's
//! last answers and a new run's first ones never mix. A source is in use per run.
//!
//! Inference runs elsewhere (a worker thread: a slow model delays answers, it never holds up the
//! ports); results come back by request id. A partial result that comes back after its source's
//! final was published is stale and dropped. Of the [`KEPT_TRIALS`] trials remembered, the
//! oldest without a final in flight is forgotten first, so a final is never lost to a newer trial.

use crate::features::{InputLayout, ModelInput};
use crate::infer::EarlyRule;
use crate::pipeline::{
    Event, FeatureFrame, PathEvent, SkipReason, Source, Transport, TrialOutcome,
};
use std::collections::{BTreeMap, VecDeque};
use std::fmt;

/// The two classification tasks (the models' own; [`Task::ALL`] is the order of
/// [`Probabilities`]).
pub use crate::infer::Task;

/// Who an answer is from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum AnswerSource {
    /// The MoCap path's models.
    Mocap,
    /// The camera path's models.
    Flow,
    /// Both, averaged.
    Fused,
}

impl From<Source> for AnswerSource {
    fn from(s: Source) -> AnswerSource {
        match s {
            Source::Mocap => AnswerSource::Mocap,
            Source::Flow => AnswerSource::Flow,
        }
    }
}

/// The stage of an answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stage {
    /// On the frames so far, while the transport goes on.
    Partial,
    /// The first partial confident enough to act on.
    Early,
    /// On the whole transport.
    Final,
    /// No final for this trial and source, with the reason.
    Skipped,
}

/// P(careful) and P(heavy); `None` where no model for the task is loaded.
pub type Probabilities = [Option<f64>; 2];

/// Which models the service has, per source (index: [`Source::ALL`]) and task
/// ([`Task::ALL`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ModelPlan {
    /// A variable-length model for partial answers.
    pub partial: [[bool; 2]; 2],
    /// The final model's input form.
    pub final_layout: [[Option<InputLayout>; 2]; 2],
    /// When the partial model's answers are early ([`EarlyRule::never`]: never).
    pub early: [[EarlyRule; 2]; 2],
    /// Per task, the fusion card's early rule; `Some` also turns on fused partials for the task.
    pub fused: [Option<EarlyRule>; 2],
}

/// What an inference request is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Purpose {
    /// A partial answer (superseded by a newer partial of the same trial and source).
    Partial,
    /// The final answer.
    Final,
}

/// One inference to run: per task, the input for that task's model (`None`: no model).
#[derive(Debug, Clone, PartialEq)]
pub struct InferRequest {
    /// Matches the result to the request.
    pub id: u64,
    /// The run of the trial.
    pub run: u64,
    /// The trial.
    pub trial: u32,
    /// The source whose models run.
    pub source: Source,
    /// Partial or final.
    pub purpose: Purpose,
    /// Per task, the model input (its layout says which model kind).
    pub inputs: [Option<ModelInput>; 2],
}

/// What came back.
#[derive(Debug, Clone, PartialEq)]
pub struct InferResult {
    /// The request's id.
    pub id: u64,
    /// Per task, the probability of the positive class, or why the model failed.
    pub p: [Option<Result<f64, String>>; 2],
    /// Time the models took, milliseconds.
    pub inference_ms: f64,
    /// The request was not run: a newer partial of the same trial and source replaced it.
    pub superseded: bool,
}

impl InferResult {
    /// The result of a request that a newer one replaced before it ran.
    pub fn superseded(id: u64) -> InferResult {
        InferResult {
            id,
            p: [None, None],
            inference_ms: 0.0,
            superseded: true,
        }
    }
}

#[cfg(test)]
impl Answer {
    /// A test's answer of run 1: the trial, source, stage and probabilities given, one frame,
    /// the key press at 0.5 s and the transport from 1.0 s, still open.
    pub(crate) fn sample(
        trial: u32,
        source: AnswerSource,
        stage: Stage,
        p: [Option<f64>; 2],
    ) -> Answer {
        Answer {
            run: 1,
            trial,
            source,
            stage,
            task: None,
            p,
            key_press: 0.5,
            transport_start: 1.0,
            transport_end: f64::NAN,
            last_sample: 1.0,
            frames: 1,
            arrival: 0.0,
            inference_ms: 0.0,
            skip: None,
        }
    }
}

/// Drops from `queue` every partial request that a newer partial of the same run, trial and
/// source follows (only the newest partial matters; finals all do), keeping the order of the
/// rest; returns the ids of the dropped ones, in queue order, so the answer stage can be told
/// ([`InferResult::superseded`]).
pub fn coalesce(queue: &mut VecDeque<InferRequest>) -> Vec<u64> {
    let mut newest: BTreeMap<(u64, u32, u8), u64> = BTreeMap::new();
    for r in queue.iter() {
        if r.purpose == Purpose::Partial {
            newest.insert((r.run, r.trial, r.source as u8), r.id);
        }
    }
    let mut superseded = Vec::new();
    queue.retain(|r| {
        let keep = r.purpose == Purpose::Final
            || newest.get(&(r.run, r.trial, r.source as u8)) == Some(&r.id);
        if !keep {
            superseded.push(r.id);
        }
        keep
    });
    superseded
}

/// Why a trial got no final for a source.
#[derive(Debug, Clone, PartialEq)]
pub enum SkipCause {
    /// The pipeline found no transport.
    Pipeline(SkipReason),
    /// The transport's frames cannot be a model input.
    Input(String),
    /// A model failed.
    Model(String),
    /// No model is loaded for the source.
    NoModel,
}

impl fmt::Display for SkipCause {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SkipCause::Pipeline(r) => write!(f, "{r}"),
            SkipCause::Input(e) => write!(f, "input refused: {e}"),
            SkipCause::Model(e) => write!(f, "model failed: {e}"),
            SkipCause::NoModel => f.write_str("no model loaded for this source"),
        }
    }
}

/// One answer, ready to be put on the wire.
#[derive(Debug, Clone, PartialEq)]
pub struct Answer {
    /// The run of the trial (from 1).
    pub run: u64,
    /// Trial index (0-based count of key presses in its run).
    pub trial: u32,
    /// Who answers.
    pub source: AnswerSource,
    /// Which stage.
    pub stage: Stage,
    /// The task an `early` answer is for; `None` (both tasks) for the other stages.
    pub task: Option<Task>,
    /// P(careful), P(heavy), calibrated.
    pub p: Probabilities,
    /// The trial's key press (envelope clock).
    pub key_press: f64,
    /// Transport start as known when answering.
    pub transport_start: f64,
    /// Transport end (final answers), else NaN.
    pub transport_end: f64,
    /// Time of the newest feature frame used.
    pub last_sample: f64,
    /// Feature frames used.
    pub frames: usize,
    /// Arrival (local clock) of the message that let the pipeline decide; latency counts from it.
    pub arrival: f64,
    /// Time the models took, milliseconds.
    pub inference_ms: f64,
    /// Why it was skipped.
    pub skip: Option<SkipCause>,
}

/// A source's state in one trial.
/// A source's newest partial in a trial, for the fused partials.
#[derive(Debug, Clone, Copy)]
struct NewestPartial {
    p: Probabilities,
    frames: usize,
    last_sample: f64,
}

#[derive(Debug, Clone, Default)]
struct SourceTrial {
    transport_start: Option<f64>,
    frames: Vec<FeatureFrame>,
    early_done: [bool; 2],
    newest_partial: Option<NewestPartial>,
    final_requested: bool,
    closed: bool,
    final_p: Option<Probabilities>,
    final_arrival: f64,
    final_inference_ms: f64,
    final_frames: usize,
    final_last_sample: f64,
    transport_end: f64,
}

#[derive(Debug, Clone, Default)]
struct TrialState {
    key_press: f64,
    sources: [SourceTrial; 2],
    fused_done: bool,
    fused_early_done: [bool; 2],
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    run: u64,
    trial: u32,
    source: Source,
    purpose: Purpose,
    frames: usize,
    last_sample: f64,
    arrival: f64,
}

impl Pending {
    /// The answer of `stage` this request makes with the probabilities `p` of `st`'s trial
    /// (started by `key_press`): the transport's end only for a final.
    fn answer(
        &self,
        stage: Stage,
        st: &SourceTrial,
        p: Probabilities,
        key_press: f64,
        inference_ms: f64,
    ) -> Answer {
        Answer {
            run: self.run,
            trial: self.trial,
            source: self.source.into(),
            stage,
            task: None,
            p,
            key_press,
            transport_start: st.transport_start.unwrap_or(f64::NAN),
            transport_end: if stage == Stage::Final {
                st.transport_end
            } else {
                f64::NAN
            },
            last_sample: self.last_sample,
            frames: self.frames,
            arrival: self.arrival,
            inference_ms,
            skip: None,
        }
    }
}

/// Most trials whose state is kept (older ones are done and forgotten).
pub const KEPT_TRIALS: usize = 8;

/// The answer stage (see the module docs).
#[derive(Debug, Default)]
pub struct Answers {
    plan: ModelPlan,
    trials: BTreeMap<(u64, u32), TrialState>,
    pending: BTreeMap<u64, Pending>,
    next_id: u64,
    /// Per source, the run in which it delivered samples.
    in_use: [Option<u64>; 2],
    stale: u64,
}

fn k(source: Source) -> usize {
    match source {
        Source::Mocap => 0,
        Source::Flow => 1,
    }
}

impl Answers {
    /// An answer stage for the models in `plan`.
    pub fn new(plan: ModelPlan) -> Answers {
        Answers {
            plan,
            ..Answers::default()
        }
    }

    /// The model plan.
    pub fn plan(&self) -> &ModelPlan {
        &self.plan
    }

    /// Partial results dropped because the final was already out.
    pub fn stale(&self) -> u64 {
        self.stale
    }

    /// Requests sent and not yet answered.
    pub fn in_flight(&self) -> usize {
        self.pending.len()
    }

    /// Whether a source has delivered samples in run `run`.
    pub fn in_use(&self, source: Source, run: u64) -> bool {
        self.in_use[k(source)] == Some(run)
    }

    /// A source's stream delivered a sample in run `run`: from now on each trial of that run
    /// ends with an answer for it.
    pub fn source_seen(&mut self, source: Source, run: u64) {
        let r = &mut self.in_use[k(source)];
        if r.is_none_or(|r| r < run) {
            *r = Some(run);
        }
    }

    /// Forgets everything: trials, pending requests, sources in use.
    pub fn reset(&mut self) {
        *self = Answers::new(std::mem::take(&mut self.plan));
    }

    fn trial(&mut self, run: u64, trial: u32) -> &mut TrialState {
        let key = (run, trial);
        while self.trials.len() >= KEPT_TRIALS && !self.trials.contains_key(&key) {
            // The oldest trial without a final in flight (else the oldest).
            let busy: Vec<(u64, u32)> = self
                .pending
                .values()
                .filter(|p| p.purpose == Purpose::Final)
                .map(|p| (p.run, p.trial))
                .collect();
            let old = self
                .trials
                .keys()
                .copied()
                .find(|k| !busy.contains(k))
                .or_else(|| self.trials.keys().next().copied());
            let Some(old) = old else { break };
            self.trials.remove(&old);
        }
        self.trials.entry(key).or_default()
    }

    /// Sends a request; `p` says what it is for (its `frames` is filled in here).
    fn request(
        &mut self,
        mut p: Pending,
        inputs: [Option<ModelInput>; 2],
        requests: &mut Vec<InferRequest>,
    ) {
        p.frames = inputs
            .iter()
            .flatten()
            .map(ModelInput::length)
            .max()
            .unwrap_or(0);
        let id = self.next_id;
        self.next_id += 1;
        self.pending.insert(id, p);
        requests.push(InferRequest {
            id,
            run: p.run,
            trial: p.trial,
            source: p.source,
            purpose: p.purpose,
            inputs,
        });
    }

    /// One event of `source`'s path; appends inference requests and answers.
    pub fn on_event(
        &mut self,
        source: Source,
        ev: &PathEvent,
        requests: &mut Vec<InferRequest>,
        answers: &mut Vec<Answer>,
    ) {
        let s = k(source);
        let run = ev.run;
        match &ev.event {
            Event::TrialStarted { trial, key_press } => {
                self.trial(run, *trial).key_press = *key_press;
            }
            Event::TransportStarted { trial, start, .. } => {
                let st = &mut self.trial(run, *trial).sources[s];
                st.transport_start = Some(*start);
                st.frames.clear();
            }
            Event::Frame { trial, frame } => self.on_frame(source, ev, *trial, frame, requests),
            Event::TransportEnded { trial, transport } => {
                self.on_transport_ended(source, ev, *trial, transport, requests, answers);
            }
            Event::TrialEnded {
                trial,
                key_press,
                outcome,
                ..
            } => self.on_trial_ended(source, ev, (*trial, *key_press), outcome, answers),
        }
    }

    /// A feature frame of `source`'s ongoing transport (event `ev`): kept for the final and,
    /// when the source has partial models, a partial request on the frames so far.
    fn on_frame(
        &mut self,
        source: Source,
        ev: &PathEvent,
        trial: u32,
        frame: &FeatureFrame,
        requests: &mut Vec<InferRequest>,
    ) {
        let s = k(source);
        let partial = self.plan.partial[s];
        let st = &mut self.trial(ev.run, trial).sources[s];
        if st.final_requested || st.closed {
            return;
        }
        st.frames.push(*frame);
        if !partial.iter().any(|&p| p) {
            return;
        }
        let Ok(input) = ModelInput::variable(&st.frames) else {
            return;
        };
        let inputs = [0, 1].map(|t| partial[t].then(|| input.clone()));
        let pending = Pending {
            run: ev.run,
            trial,
            source,
            purpose: Purpose::Partial,
            frames: 0,
            last_sample: frame.t,
            arrival: ev.arrival,
        };
        self.request(pending, inputs, requests);
    }

    /// The end of `source`'s transport (event `ev`): the final request on its frames, or the
    /// trial skipped when frames are missing, no final model is loaded or the frames do not
    /// fit one.
    fn on_transport_ended(
        &mut self,
        source: Source,
        ev: &PathEvent,
        trial: u32,
        transport: &Transport,
        requests: &mut Vec<InferRequest>,
        answers: &mut Vec<Answer>,
    ) {
        let s = k(source);
        let (run, arrival) = (ev.run, ev.arrival);
        let final_layout = self.plan.final_layout[s];
        let key_press = self.trial(run, trial).key_press;
        let st = &mut self.trial(run, trial).sources[s];
        st.final_requested = true;
        st.transport_start = Some(transport.start);
        st.transport_end = transport.end;
        let skip = |cause: SkipCause| Answer {
            run,
            trial,
            source: source.into(),
            stage: Stage::Skipped,
            task: None,
            p: [None, None],
            key_press,
            transport_start: transport.start,
            transport_end: transport.end,
            last_sample: transport.end,
            frames: transport.frames.len(),
            arrival,
            inference_ms: 0.0,
            skip: Some(cause),
        };
        if transport.missing_frames > 0 {
            st.closed = true;
            answers.push(skip(SkipCause::Input(format!(
                "{} frames inside the transport have no data (the hand or the image was lost)",
                transport.missing_frames
            ))));
            return;
        }
        if final_layout.iter().all(Option::is_none) {
            st.closed = true;
            answers.push(skip(SkipCause::NoModel));
            return;
        }
        let mut inputs: [Option<ModelInput>; 2] = [None, None];
        for (input, layout) in inputs.iter_mut().zip(final_layout) {
            let Some(layout) = layout else { continue };
            match ModelInput::for_layout(layout, &transport.frames) {
                Ok(i) => *input = Some(i),
                Err(e) => {
                    st.closed = true;
                    answers.push(skip(SkipCause::Input(e.to_string())));
                    return;
                }
            }
        }
        let pending = Pending {
            run,
            trial,
            source,
            purpose: Purpose::Final,
            frames: 0,
            last_sample: transport.frames.last().map_or(transport.end, |f| f.t),
            arrival,
        };
        self.request(pending, inputs, requests);
    }

    /// The end of a trial (started by the key press `key_press`) that got no final request from
    /// `source` (event `ev`): it is closed, and answered skipped with the pipeline's reason when
    /// the source is in use.
    fn on_trial_ended(
        &mut self,
        source: Source,
        ev: &PathEvent,
        (trial, key_press): (u32, f64),
        outcome: &TrialOutcome,
        answers: &mut Vec<Answer>,
    ) {
        let (run, arrival) = (ev.run, ev.arrival);
        if outcome_saw_samples(outcome) {
            // The stream delivered, but no transport showed (a slow camera's first
            // trial): the source is in use, and the trial is answered skipped.
            self.source_seen(source, run);
        }
        let in_use = self.in_use(source, run);
        let st = &mut self.trial(run, trial).sources[k(source)];
        if st.final_requested || st.closed {
            return;
        }
        st.closed = true;
        let reason = match outcome {
            TrialOutcome::Skipped(r) => r.clone(),
            // A transport the path found but never announced as ended cannot happen
            // (the end is what makes it a transport); treat it as not ended.
            TrialOutcome::Transport(_) => SkipReason::TransportNotEnded,
        };
        if !in_use {
            return;
        }
        answers.push(Answer {
            run,
            trial,
            source: source.into(),
            stage: Stage::Skipped,
            task: None,
            p: [None, None],
            key_press,
            transport_start: st.transport_start.unwrap_or(f64::NAN),
            transport_end: f64::NAN,
            last_sample: f64::NAN,
            frames: 0,
            arrival,
            inference_ms: 0.0,
            skip: Some(SkipCause::Pipeline(reason)),
        });
    }

    /// A result of the inference worker; appends the answers it makes.
    pub fn on_result(&mut self, r: InferResult, answers: &mut Vec<Answer>) {
        let Some(pending) = self.pending.remove(&r.id) else {
            return;
        };
        if r.superseded {
            return;
        }
        let s = k(pending.source);
        let plan = &self.plan;
        let Some(trial) = self.trials.get_mut(&(pending.run, pending.trial)) else {
            self.stale += 1;
            return;
        };
        let key_press = trial.key_press;
        let st = &mut trial.sources[s];
        let failed: Vec<String> =
            r.p.iter()
                .flatten()
                .filter_map(|p| p.as_ref().err().cloned())
                .collect();
        let p: Probabilities =
            [0, 1].map(|t| r.p[t].as_ref().and_then(|p| p.as_ref().ok().copied()));
        let answer =
            |stage, st: &SourceTrial| pending.answer(stage, st, p, key_press, r.inference_ms);
        match pending.purpose {
            Purpose::Partial => {
                if st.final_requested || st.closed || !failed.is_empty() {
                    self.stale += 1;
                    return;
                }
                answers.push(answer(Stage::Partial, st));
                for (t, task) in Task::ALL.into_iter().enumerate() {
                    let Some(pt) = p[t] else { continue };
                    if !st.early_done[t] && plan.early[s][t].fires(pt, pending.frames) {
                        st.early_done[t] = true;
                        answers.push(Answer {
                            task: Some(task),
                            ..answer(Stage::Early, st)
                        });
                    }
                }
                st.newest_partial = Some(NewestPartial {
                    p,
                    frames: pending.frames,
                    last_sample: pending.last_sample,
                });
                fused_partial(plan, trial, &pending, key_press, r.inference_ms, answers);
            }
            Purpose::Final => {
                st.closed = true;
                if let Some(e) = failed.into_iter().next() {
                    let mut a = answer(Stage::Skipped, st);
                    a.skip = Some(SkipCause::Model(e));
                    answers.push(a);
                    return;
                }
                st.final_p = Some(p);
                st.final_arrival = pending.arrival;
                st.final_inference_ms = r.inference_ms;
                st.final_frames = pending.frames;
                st.final_last_sample = pending.last_sample;
                answers.push(answer(Stage::Final, st));
                let both = trial.sources.iter().all(|x| x.final_p.is_some());
                if both && !trial.fused_done {
                    trial.fused_done = true;
                    answers.push(fused_final(trial, &pending, key_press));
                }
            }
        }
    }
}

/// The fused final of a trial both sources have a final of: their probabilities averaged (one
/// alone where the other has none), over the union of their transports, arriving with the
/// newer final and costing both inferences.
fn fused_final(trial: &TrialState, pending: &Pending, key_press: f64) -> Answer {
    let [m, f] = &trial.sources;
    let (pm, pf) = (m.final_p.unwrap_or_default(), f.final_p.unwrap_or_default());
    let mean = [0, 1].map(|t| match (pm[t], pf[t]) {
        (Some(a), Some(b)) => Some(0.5 * (a + b)),
        (a, b) => a.or(b),
    });
    let newest = if m.final_arrival >= f.final_arrival {
        m
    } else {
        f
    };
    Answer {
        run: pending.run,
        trial: pending.trial,
        source: AnswerSource::Fused,
        stage: Stage::Final,
        task: None,
        p: mean,
        key_press,
        transport_start: m
            .transport_start
            .unwrap_or(f64::NAN)
            .min(f.transport_start.unwrap_or(f64::NAN)),
        transport_end: m.transport_end.max(f.transport_end),
        last_sample: m.final_last_sample.max(f.final_last_sample),
        frames: m.final_frames.max(f.final_frames),
        arrival: newest.final_arrival,
        inference_ms: m.final_inference_ms + f.final_inference_ms,
        skip: None,
    }
}

/// After a partial of either source: the fused partial of the tasks with a fusion card, when both
/// sources have a partial in the trial, and the fused early answer of a task when its rule fires
/// at the MoCap partial's k (see the module docs).
fn fused_partial(
    plan: &ModelPlan,
    trial: &mut TrialState,
    pending: &Pending,
    key_press: f64,
    inference_ms: f64,
    answers: &mut Vec<Answer>,
) {
    if trial.fused_done || plan.fused.iter().all(Option::is_none) {
        return;
    }
    let [m, f] = &trial.sources;
    let (Some(pm), Some(pf)) = (m.newest_partial, f.newest_partial) else {
        return;
    };
    let p: Probabilities = [0, 1].map(|t| match (&plan.fused[t], pm.p[t], pf.p[t]) {
        (Some(_), Some(a), Some(b)) => Some(0.5 * (a + b)),
        _ => None,
    });
    if p.iter().all(Option::is_none) {
        return;
    }
    let fused = Answer {
        run: pending.run,
        trial: pending.trial,
        source: AnswerSource::Fused,
        stage: Stage::Partial,
        task: None,
        p,
        key_press,
        transport_start: m
            .transport_start
            .unwrap_or(f64::NAN)
            .min(f.transport_start.unwrap_or(f64::NAN)),
        transport_end: f64::NAN,
        last_sample: pm.last_sample.max(pf.last_sample),
        frames: pm.frames,
        arrival: pending.arrival,
        inference_ms,
        skip: None,
    };
    answers.push(fused.clone());
    for (t, task) in Task::ALL.into_iter().enumerate() {
        let (Some(rule), Some(pt)) = (&plan.fused[t], p[t]) else {
            continue;
        };
        if !trial.fused_early_done[t] && rule.fires(pt, pm.frames) {
            trial.fused_early_done[t] = true;
            answers.push(Answer {
                stage: Stage::Early,
                task: Some(task),
                ..fused.clone()
            });
        }
    }
}

/// Whether a trial's outcome says its stream delivered samples during it (the path judged
/// them): such a source is in use even when no frame or transport start was announced.
fn outcome_saw_samples(outcome: &TrialOutcome) -> bool {
    matches!(
        outcome,
        TrialOutcome::Transport(_)
            | TrialOutcome::Skipped(
                SkipReason::NoReach
                    | SkipReason::NoTransportStart
                    | SkipReason::TransportNotEnded
                    | SkipReason::AbsentDuringTransport(_)
                    | SkipReason::CameraUnmatched(_)
            )
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::Features;
    use crate::pipeline::Transport;

    fn plan() -> ModelPlan {
        ModelPlan {
            partial: [[true, true], [true, true]],
            final_layout: [[Some(InputLayout::Fixed32), Some(InputLayout::Padded132)]; 2],
            early: [
                [EarlyRule::constant(0.9), EarlyRule::never()],
                [EarlyRule::never(), EarlyRule::never()],
            ],
            fused: [None, None],
        }
    }

    fn ev(event: Event) -> PathEvent {
        PathEvent {
            run: 1,
            arrival: 100.0,
            event,
        }
    }

    fn frame(t: f64) -> FeatureFrame {
        FeatureFrame {
            t,
            features: Features {
                speed: 1.0,
                ..Features::default()
            },
        }
    }

    fn transport(frames: usize) -> Transport {
        Transport {
            start: 1.0,
            end: 2.0,
            announced_start: 1.0,
            start_announced_at: 1.1,
            end_announced_at: 2.05,
            peak: 500.0,
            frames: (0..frames).map(|i| frame(1.0 + i as f64 / 22.0)).collect(),
            missing_frames: 0,
        }
    }

    fn result(r: &InferRequest, pc: f64, ph: f64) -> InferResult {
        InferResult {
            id: r.id,
            p: [Some(Ok(pc)), Some(Ok(ph))],
            inference_ms: 0.1,
            superseded: false,
        }
    }

    /// One source through a trial: partials, the early one, the final.
    fn run_source(a: &mut Answers, source: Source, p_final: f64, out: &mut Vec<Answer>) {
        let mut req = Vec::new();
        a.source_seen(source, 1);
        a.on_event(
            source,
            &ev(Event::TrialStarted {
                trial: 0,
                key_press: 0.5,
            }),
            &mut req,
            out,
        );
        a.on_event(
            source,
            &ev(Event::TransportStarted {
                trial: 0,
                start: 1.0,
                at: 1.1,
            }),
            &mut req,
            out,
        );
        for i in 0..3 {
            a.on_event(
                source,
                &ev(Event::Frame {
                    trial: 0,
                    frame: frame(1.0 + i as f64 / 22.0),
                }),
                &mut req,
                out,
            );
        }
        assert_eq!(req.len(), 3);
        assert!(req.iter().all(|r| r.purpose == Purpose::Partial));
        assert_eq!(req[2].inputs[0].as_ref().unwrap().frames(), 3);
        // Confidence 0.6, then 0.95 (early), then 0.97 (no second early).
        for (r, pc) in req.drain(..).zip([0.6, 0.95, 0.97]) {
            a.on_result(result(&r, pc, 0.5), out);
        }
        a.on_event(
            source,
            &ev(Event::TransportEnded {
                trial: 0,
                transport: transport(30),
            }),
            &mut req,
            out,
        );
        assert_eq!(req.len(), 1);
        assert_eq!(req[0].purpose, Purpose::Final);
        assert_eq!(
            req[0].inputs.clone().map(|i| i.map(|i| i.layout())),
            [Some(InputLayout::Fixed32), Some(InputLayout::Padded132)]
        );
        let r = req.remove(0);
        a.on_result(result(&r, p_final, 0.4), out);
        a.on_event(
            source,
            &ev(Event::TrialEnded {
                trial: 0,
                key_press: 0.5,
                next_key_press: Some(5.0),
                outcome: TrialOutcome::Transport(transport(30)),
                recording: None,
            }),
            &mut req,
            out,
        );
        assert!(req.is_empty());
    }

    #[test]
    fn partials_one_early_one_final_per_source_and_a_fused_final() {
        let mut a = Answers::new(plan());
        let mut out = Vec::new();
        run_source(&mut a, Source::Mocap, 0.8, &mut out);
        let stages: Vec<Stage> = out.iter().map(|x| x.stage).collect();
        assert_eq!(
            stages,
            [
                Stage::Partial,
                Stage::Partial,
                Stage::Early,
                Stage::Partial,
                Stage::Final
            ]
        );
        assert_eq!(out[2].p[0], Some(0.95));
        out.clear();
        run_source(&mut a, Source::Flow, 0.6, &mut out);
        // Flow's card has no threshold: no early answer; then its final and the fused one.
        let stages: Vec<(AnswerSource, Stage)> = out.iter().map(|x| (x.source, x.stage)).collect();
        assert_eq!(
            stages,
            [
                (AnswerSource::Flow, Stage::Partial),
                (AnswerSource::Flow, Stage::Partial),
                (AnswerSource::Flow, Stage::Partial),
                (AnswerSource::Flow, Stage::Final),
                (AnswerSource::Fused, Stage::Final),
            ]
        );
        let fused = out.last().unwrap();
        assert!((fused.p[0].unwrap() - 0.7).abs() < 1e-12);
        assert_eq!(fused.transport_end, 2.0);
    }

    fn by_frames(buckets: &[(Option<u32>, Option<f64>)]) -> EarlyRule {
        EarlyRule::by_frames(
            buckets
                .iter()
                .map(
                    |&(frames_max, threshold)| crate::infer::calibration::ThresholdBucket {
                        frames_max,
                        threshold,
                    },
                )
                .collect(),
        )
    }

    /// `n` frames of trial 0 of `source` (after its transport start), each answered with the
    /// next of `ps` (P(careful), P(heavy)).
    fn partials(a: &mut Answers, source: Source, ps: &[(f64, f64)], out: &mut Vec<Answer>) {
        let mut req = Vec::new();
        a.source_seen(source, 1);
        a.on_event(
            source,
            &ev(Event::TransportStarted {
                trial: 0,
                start: 1.0,
                at: 1.1,
            }),
            &mut req,
            out,
        );
        for i in 0..ps.len() {
            a.on_event(
                source,
                &ev(Event::Frame {
                    trial: 0,
                    frame: frame(1.0 + i as f64 / 22.0),
                }),
                &mut req,
                out,
            );
        }
        for (r, &(pc, ph)) in req.iter().zip(ps) {
            a.on_result(result(r, pc, ph), out);
        }
    }

    #[test]
    fn early_answers_come_per_task_by_the_threshold_of_their_bucket_of_k() {
        let mut plan = plan();
        // Careful: nothing before 3 frames, 0.9 to 4, then 0.7. Heavy: only from 5 frames, 0.8.
        plan.early[0] = [
            by_frames(&[(Some(2), None), (Some(4), Some(0.9)), (None, Some(0.7))]),
            by_frames(&[(Some(4), None), (None, Some(0.8))]),
        ];
        let mut a = Answers::new(plan);
        let mut out = Vec::new();
        let ps = [
            (0.99, 0.95), // k 1: no bucket threshold for either
            (0.01, 0.9),  // k 2: none
            (0.85, 0.9),  // k 3: careful 0.85 < 0.9
            (0.15, 0.1),  // k 4: careful 0.85 < 0.9; heavy none yet
            (0.25, 0.15), // k 5: careful 0.75 ≥ 0.7: early; heavy 0.85 ≥ 0.8: early
            (0.99, 0.99), // k 6: both again: no second early
        ];
        partials(&mut a, Source::Mocap, &ps, &mut out);
        let early: Vec<(Option<Task>, usize, Probabilities)> = out
            .iter()
            .filter(|x| x.stage == Stage::Early)
            .map(|x| (x.task, x.frames, x.p))
            .collect();
        assert_eq!(
            early,
            [
                (Some(Task::Careful), 5, [Some(0.25), Some(0.15)]),
                (Some(Task::Heavy), 5, [Some(0.25), Some(0.15)]),
            ]
        );
        assert_eq!(out.iter().filter(|x| x.stage == Stage::Partial).count(), 6);
        assert!(out
            .iter()
            .filter(|x| x.stage != Stage::Early)
            .all(|x| x.task.is_none()));
        // Without fusion cards, no fused partials.
        let mut b = Answers::new(a.plan().clone());
        let mut out = Vec::new();
        partials(&mut b, Source::Mocap, &ps[..2], &mut out);
        partials(&mut b, Source::Flow, &ps[..2], &mut out);
        assert!(out.iter().all(|x| x.source != AnswerSource::Fused));
    }

    #[test]
    fn fused_partials_average_the_newest_partials_and_answer_early_by_the_mocap_k() {
        let mut plan = plan();
        plan.early = Default::default();
        // Careful fused: from MoCap k 3 at 0.8; heavy has no fusion card.
        plan.fused = [Some(by_frames(&[(Some(2), None), (None, Some(0.8))])), None];
        let mut a = Answers::new(plan);
        let mut out = Vec::new();
        partials(&mut a, Source::Mocap, &[(0.9, 0.5)], &mut out);
        assert!(
            out.iter().all(|x| x.source == AnswerSource::Mocap),
            "{out:?}"
        );
        // The flow's first partial: both have one, a fused partial (k = MoCap's 1 frame).
        out.clear();
        partials(&mut a, Source::Flow, &[(0.7, 0.5)], &mut out);
        let fused: Vec<&Answer> = out
            .iter()
            .filter(|x| x.source == AnswerSource::Fused)
            .collect();
        assert_eq!(fused.len(), 1);
        assert_eq!(fused[0].stage, Stage::Partial);
        assert!((fused[0].p[0].unwrap() - 0.8).abs() < 1e-12);
        assert_eq!((fused[0].p[1], fused[0].frames), (None, 1));
        // More MoCap frames: k 2 (no threshold), then k 3 (mean 0.85 ≥ 0.8: early), k 4.
        let mut req = Vec::new();
        out.clear();
        for i in 1..4 {
            a.on_event(
                Source::Mocap,
                &ev(Event::Frame {
                    trial: 0,
                    frame: frame(2.0 + i as f64 / 22.0),
                }),
                &mut req,
                &mut out,
            );
        }
        for (r, pc) in req.iter().zip([0.95, 1.0, 1.0]) {
            a.on_result(result(r, pc, 0.5), &mut out);
        }
        let fused: Vec<(Stage, Option<Task>, usize)> = out
            .iter()
            .filter(|x| x.source == AnswerSource::Fused)
            .map(|x| (x.stage, x.task, x.frames))
            .collect();
        assert_eq!(
            fused,
            [
                (Stage::Partial, None, 2),
                (Stage::Partial, None, 3),
                (Stage::Early, Some(Task::Careful), 3),
                (Stage::Partial, None, 4),
            ]
        );
        let early = out.iter().find(|x| x.stage == Stage::Early).unwrap();
        assert!((early.p[0].unwrap() - 0.85).abs() < 1e-12);
    }

    #[test]
    fn a_trial_without_transport_is_skipped_once_with_its_reason_for_a_source_in_use() {
        let mut a = Answers::new(plan());
        let (mut req, mut out) = (Vec::new(), Vec::new());
        let ended = |trial, reason| {
            ev(Event::TrialEnded {
                trial,
                key_press: 0.0,
                next_key_press: Some(1.0),
                outcome: TrialOutcome::Skipped(reason),
                recording: None,
            })
        };
        // The camera never delivered anything: no answer for it.
        let none = SkipReason::NoSamples(Source::Flow);
        a.on_event(Source::Flow, &ended(0, none), &mut req, &mut out);
        assert!(out.is_empty());
        a.source_seen(Source::Mocap, 1);
        a.on_event(
            Source::Mocap,
            &ended(0, SkipReason::NoReach),
            &mut req,
            &mut out,
        );
        a.on_event(
            Source::Mocap,
            &ended(0, SkipReason::NoReach),
            &mut req,
            &mut out,
        );
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].stage, Stage::Skipped);
        assert_eq!(out[0].skip, Some(SkipCause::Pipeline(SkipReason::NoReach)));
        // A stream that delivered without ever showing a transport (the first trial of a
        // slow camera): its trial ends saying so, and is answered skipped, once.
        let mut b = Answers::new(plan());
        let reached = SkipReason::NoTransportStart;
        b.on_event(Source::Flow, &ended(0, reached.clone()), &mut req, &mut out);
        b.on_event(Source::Flow, &ended(0, reached.clone()), &mut req, &mut out);
        assert_eq!(out.len(), 2);
        assert_eq!(out[1].skip, Some(SkipCause::Pipeline(reached)));
        assert!(b.in_use(Source::Flow, 1));
    }

    #[test]
    fn a_transport_with_a_hole_or_too_long_is_refused_not_truncated() {
        let mut plan = plan();
        plan.final_layout[0] = [Some(InputLayout::Padded132); 2];
        let mut a = Answers::new(plan);
        let (mut req, mut out) = (Vec::new(), Vec::new());
        a.source_seen(Source::Mocap, 1);
        let mut t = transport(140);
        a.on_event(
            Source::Mocap,
            &ev(Event::TransportEnded {
                trial: 0,
                transport: t.clone(),
            }),
            &mut req,
            &mut out,
        );
        assert!(req.is_empty());
        assert!(matches!(out[0].skip, Some(SkipCause::Input(ref e)) if e.contains("140 frames")));
        t.frames.truncate(30);
        t.missing_frames = 2;
        a.on_event(
            Source::Mocap,
            &ev(Event::TransportEnded {
                trial: 1,
                transport: t,
            }),
            &mut req,
            &mut out,
        );
        assert!(matches!(out[1].skip, Some(SkipCause::Input(ref e)) if e.contains("2 frames")));
    }

    #[test]
    fn a_partial_that_comes_back_after_the_final_is_dropped() {
        let mut a = Answers::new(plan());
        let (mut req, mut out) = (Vec::new(), Vec::new());
        a.source_seen(Source::Mocap, 1);
        a.on_event(
            Source::Mocap,
            &ev(Event::Frame {
                trial: 0,
                frame: frame(1.0),
            }),
            &mut req,
            &mut out,
        );
        a.on_event(
            Source::Mocap,
            &ev(Event::TransportEnded {
                trial: 0,
                transport: transport(10),
            }),
            &mut req,
            &mut out,
        );
        // The final comes back first, then the partial.
        a.on_result(result(&req[1], 0.9, 0.5), &mut out);
        a.on_result(result(&req[0], 0.9, 0.5), &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].stage, Stage::Final);
        assert_eq!(a.stale(), 1);
        assert_eq!(a.in_flight(), 0);
    }

    fn request(id: u64, run: u64, trial: u32, source: Source, purpose: Purpose) -> InferRequest {
        InferRequest {
            id,
            run,
            trial,
            source,
            purpose,
            inputs: [None, None],
        }
    }

    fn ids(queue: &VecDeque<InferRequest>) -> Vec<u64> {
        queue.iter().map(|r| r.id).collect()
    }

    #[test]
    fn coalescing_keeps_the_newest_partial_of_a_trial_and_source() {
        use Purpose::{Final, Partial};
        use Source::{Flow, Mocap};
        let mut queue: VecDeque<InferRequest> = [
            request(1, 0, 0, Mocap, Partial),
            request(2, 0, 0, Flow, Partial),
            request(3, 0, 0, Mocap, Partial),
            request(4, 0, 0, Mocap, Final),
            request(5, 0, 0, Mocap, Partial),
            request(6, 0, 1, Mocap, Partial),
            request(7, 1, 0, Mocap, Partial),
            request(8, 0, 0, Flow, Partial),
        ]
        .into();
        // 1 and 3: a newer MoCap partial of run 0 trial 0 (5) follows; 2: a newer flow one (8).
        assert_eq!(coalesce(&mut queue), [1, 2, 3]);
        // The final, the other trial and the other run stay, in their order.
        assert_eq!(ids(&queue), [4, 5, 6, 7, 8]);
        // Nothing left to supersede.
        assert!(coalesce(&mut queue).is_empty());
        assert_eq!(ids(&queue), [4, 5, 6, 7, 8]);
    }

    #[test]
    fn coalescing_never_drops_a_final() {
        use Purpose::{Final, Partial};
        let mut queue: VecDeque<InferRequest> = [
            request(1, 0, 0, Source::Mocap, Final),
            request(2, 0, 0, Source::Mocap, Final),
            request(3, 0, 0, Source::Mocap, Partial),
            request(4, 0, 0, Source::Mocap, Final),
        ]
        .into();
        assert!(coalesce(&mut queue).is_empty());
        assert_eq!(ids(&queue), [1, 2, 3, 4]);
        assert!(coalesce(&mut VecDeque::new()).is_empty());
    }
}
