//! What the rpc port's live page shows (`GET /` on `<prefix>/rpc`, `live.html`), kept as the
//! answer thread publishes: the trials so far with their answers per source (early, final or
//! skipped; the service never knows the truth, so the page shows none), and the current trial's
//! traces (hand speed, flow speed and P(careful) per source) from the `scope:o` rows
//! ([`super::scope`]). Pure and bounded; [`Live::to_json`] is what the page polls
//! (`GET /state?format=json`).

use super::answers::{Answer, AnswerSource, Stage};
use super::scope::Row;
use serde_json::{json, Value};
use std::collections::VecDeque;

/// Most trials the page lists (the oldest go first).
pub const MAX_TRIALS: usize = 500;

/// Most rows of the current trial's traces (at 22 Hz, 90 s of transport).
pub const MAX_TRACE: usize = 2000;

/// The live page's HTML: one file, inline script and canvas, no build step, nothing fetched
/// from elsewhere.
pub const PAGE: &str = include_str!("live.html");

/// One source's answers in a trial: P(careful), P(heavy).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SourceAnswers {
    /// The early answer of each task, when one came.
    pub early: [Option<f64>; 2],
    /// The final answer.
    pub fin: Option<[Option<f64>; 2]>,
    /// Why there is no final.
    pub skipped: Option<String>,
}

/// One trial on the page.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialAnswers {
    /// The run.
    pub run: u64,
    /// 0-based trial of the run.
    pub trial: u32,
    /// The protocol's trial number, when known.
    pub protocol_trial: Option<u32>,
    /// MoCap, flow, fused.
    pub sources: [SourceAnswers; 3],
}

/// One row of the current trial's traces: time, hand speed, flow speed, P(careful) of MoCap,
/// flow and fused (`None`: none yet).
pub type TracePoint = [Option<f64>; 6];

/// The page's state.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Live {
    trials: VecDeque<TrialAnswers>,
    /// The run and trial of the traces.
    trace_of: Option<(u64, u32)>,
    protocol_trial: Option<u32>,
    trace: VecDeque<TracePoint>,
    /// Where the debug image streams (`<prefix>/debug/image:o`'s `?action=stream`), when the
    /// service has one.
    pub camera_url: Option<String>,
}

fn source_index(s: AnswerSource) -> usize {
    match s {
        AnswerSource::Mocap => 0,
        AnswerSource::Flow => 1,
        AnswerSource::Fused => 2,
    }
}

impl Live {
    /// Takes an answer as it is published, with its protocol trial number.
    pub fn on_answer(&mut self, a: &Answer, protocol_trial: Option<u32>) {
        if a.stage == Stage::Partial {
            return;
        }
        let at = match self
            .trials
            .iter()
            .rposition(|t| t.run == a.run && t.trial == a.trial)
        {
            Some(i) => i,
            None => {
                // Trials come in order within a run; a new run starts below the old ones.
                self.trials.push_back(TrialAnswers {
                    run: a.run,
                    trial: a.trial,
                    protocol_trial,
                    sources: Default::default(),
                });
                while self.trials.len() > MAX_TRIALS {
                    self.trials.pop_front();
                }
                self.trials.len() - 1
            }
        };
        let s = &mut self.trials[at].sources[source_index(a.source)];
        match a.stage {
            Stage::Early => {
                if let Some(t) = a.task {
                    s.early[t as usize] = a.p[t as usize];
                }
            }
            Stage::Final => s.fin = Some(a.p),
            Stage::Skipped => {
                s.skipped = Some(a.skip.as_ref().map_or("skipped".into(), |c| c.to_string()))
            }
            Stage::Partial => {}
        }
    }

    /// Takes a `scope:o` row of run `run` (made whether or not `scope:o` has a reader): a new
    /// trial starts new traces.
    pub fn on_row(&mut self, run: u64, row: &Row) {
        let trial = row[1] as u32;
        if self.trace_of != Some((run, trial)) {
            self.trace_of = Some((run, trial));
            self.protocol_trial = (row[2] >= 0.0).then_some(row[2] as u32);
            self.trace.clear();
        }
        let v = |x: f64| (x >= 0.0).then_some(x);
        self.trace.push_back([
            Some(row[0]),
            v(row[4]),
            v(row[5]),
            v(row[6]),
            v(row[8]),
            v(row[10]),
        ]);
        while self.trace.len() > MAX_TRACE {
            self.trace.pop_front();
        }
    }

    /// The trials listed, oldest first.
    pub fn trials(&self) -> impl Iterator<Item = &TrialAnswers> {
        self.trials.iter()
    }

    /// What the page polls, but for the run's numbers (`service::rpc::live_page` adds them from
    /// `status`): the camera's URL, the trials, the traces.
    pub fn to_json(&self) -> Value {
        let pair = |p: [Option<f64>; 2]| json!({"careful": p[0], "heavy": p[1]});
        let trials: Vec<Value> = self
            .trials
            .iter()
            .map(|t| {
                let sources: serde_json::Map<String, Value> = ["mocap", "flow", "fused"]
                    .iter()
                    .zip(&t.sources)
                    .filter(|(_, s)| **s != SourceAnswers::default())
                    .map(|(name, s)| {
                        (
                            name.to_string(),
                            json!({
                                "early": pair(s.early),
                                "final": s.fin.map(pair),
                                "skipped": s.skipped,
                            }),
                        )
                    })
                    .collect();
                json!({
                    "run": t.run,
                    "trial": t.trial,
                    "protocol_trial": t.protocol_trial,
                    "sources": sources,
                })
            })
            .collect();
        let col = |i: usize| -> Vec<Option<f64>> { self.trace.iter().map(|p| p[i]).collect() };
        json!({
            "camera": self.camera_url,
            "trials": trials,
            "trace": {
                "run": self.trace_of.map(|t| t.0),
                "trial": self.trace_of.map(|t| t.1),
                "protocol_trial": self.protocol_trial,
                "t": col(0),
                "hand_speed": col(1),
                "flow_speed": col(2),
                "p_careful": {"mocap": col(3), "flow": col(4), "fused": col(5)},
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::answers::Task;

    fn answer(trial: u32, source: AnswerSource, stage: Stage, p: [Option<f64>; 2]) -> Answer {
        Answer {
            task: (stage == Stage::Early).then_some(Task::Careful),
            key_press: 0.0,
            transport_start: 0.0,
            last_sample: 0.0,
            frames: 3,
            ..Answer::sample(trial, source, stage, p)
        }
    }

    #[test]
    fn trials_keep_their_early_and_final_answers_per_source_and_partials_are_not_listed() {
        let mut live = Live::default();
        live.on_answer(
            &answer(0, AnswerSource::Mocap, Stage::Partial, [Some(0.5), None]),
            Some(17),
        );
        assert_eq!(live.trials().count(), 0);
        live.on_answer(
            &answer(0, AnswerSource::Mocap, Stage::Early, [Some(0.9), None]),
            Some(17),
        );
        live.on_answer(
            &answer(0, AnswerSource::Mocap, Stage::Final, [Some(0.8), Some(0.3)]),
            Some(17),
        );
        live.on_answer(
            &answer(1, AnswerSource::Flow, Stage::Skipped, [None, None]),
            Some(18),
        );
        let t: Vec<&TrialAnswers> = live.trials().collect();
        assert_eq!(t.len(), 2);
        assert_eq!(t[0].protocol_trial, Some(17));
        assert_eq!(t[0].sources[0].early, [Some(0.9), None]);
        assert_eq!(t[0].sources[0].fin, Some([Some(0.8), Some(0.3)]));
        assert_eq!(t[1].sources[1].skipped.as_deref(), Some("skipped"));
        let j = live.to_json();
        assert_eq!(j["trials"][0]["sources"]["mocap"]["final"]["careful"], 0.8);
        assert_eq!(j["trials"][0]["sources"]["mocap"]["early"]["careful"], 0.9);
        assert!(j["trials"][0]["sources"].get("flow").is_none());
        assert_eq!(j["trials"][1]["sources"]["flow"]["skipped"], "skipped");
    }

    #[test]
    fn the_traces_are_the_current_trials_rows() {
        let mut live = Live::default();
        let row = |t: f64, trial: f64, hand: f64| {
            [
                t,
                trial,
                16.0 + trial,
                2.0,
                hand,
                -1.0,
                0.7,
                -1.0,
                -1.0,
                -1.0,
                -1.0,
                -1.0,
            ]
        };
        live.on_row(1, &row(1.0, 0.0, 100.0));
        live.on_row(1, &row(1.1, 0.0, 120.0));
        let j = live.to_json();
        assert_eq!(j["trace"]["hand_speed"], json!([100.0, 120.0]));
        assert_eq!(j["trace"]["flow_speed"], json!([null, null]));
        assert_eq!(j["trace"]["p_careful"]["mocap"], json!([0.7, 0.7]));
        assert_eq!(j["trace"]["protocol_trial"], 16);
        live.on_row(1, &row(5.0, 1.0, 50.0));
        let j = live.to_json();
        assert_eq!(j["trace"]["t"], json!([5.0]));
        assert_eq!(j["trace"]["trial"], 1);
        for k in 0..MAX_TRACE + 10 {
            live.on_row(1, &row(6.0 + k as f64, 1.0, 1.0));
        }
        assert_eq!(live.trace.len(), MAX_TRACE);
    }
}
