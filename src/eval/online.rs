//! Online accuracy as the ICSR 2021 study measured it (issue 16 item 5): the service's answers to
//! a replayed session, read back from its prediction port, scored against the session's truth
//! (its labels and its true transport bounds, 5 % of the transport's peak speed).
//!
//! Per source (MoCap, flow, fused) and task: the finals' accuracy; the partials' accuracy, the
//! share of partials with confidence max(p, 1 − p) ≥ 0.9 (≥ 0.95) that were wrong, and the
//! partials' accuracy in each fifth of the true transport (a partial counts where its newest frame
//! falls); the early answers: the share of trials answered early, their precision and when they
//! came (fraction of the true transport, seconds after its start, seconds before its end).
//!
//! Pure: predictions and truth in, numbers out (`careful eval online` runs the service).

use crate::service::answers::{AnswerSource, Stage, Task};
use crate::service::wire::Prediction;
use crate::session::format::SessionFile;
use std::collections::BTreeMap;

/// Right answers out of a count.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Tally {
    /// Right ones.
    pub right: usize,
    /// All.
    pub n: usize,
}

impl Tally {
    fn add(&mut self, right: bool) {
        self.n += 1;
        self.right += usize::from(right);
    }

    /// The share right, `None` of nothing.
    pub fn accuracy(&self) -> Option<f64> {
        (self.n > 0).then(|| self.right as f64 / self.n as f64)
    }

    /// The share wrong, `None` of nothing.
    pub fn wrong(&self) -> Option<f64> {
        self.accuracy().map(|a| 1.0 - a)
    }
}

/// The confidences at which partials are counted (`confident`).
pub const CONFIDENCES: [f64; 2] = [0.9, 0.95];

/// One source's early answers for one task.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EarlyScores {
    /// Trials the source answered (final or skipped).
    pub trials: usize,
    /// Early answers, and how many were right.
    pub answers: Tally,
    /// Sums over the early answers of: the fraction of the true transport at the answer, the
    /// seconds from its true start, the seconds to its true end.
    pub sum_fraction: f64,
    /// See `sum_fraction`.
    pub sum_after_start: f64,
    /// See `sum_fraction`.
    pub sum_before_end: f64,
}

impl EarlyScores {
    /// Share of the trials answered early.
    pub fn share(&self) -> Option<f64> {
        (self.trials > 0).then(|| self.answers.n as f64 / self.trials as f64)
    }

    fn mean(&self, sum: f64) -> Option<f64> {
        (self.answers.n > 0).then(|| sum / self.answers.n as f64)
    }

    /// Mean fraction of the true transport at the early answers.
    pub fn mean_fraction(&self) -> Option<f64> {
        self.mean(self.sum_fraction)
    }

    /// Mean seconds after the true start.
    pub fn mean_after_start(&self) -> Option<f64> {
        self.mean(self.sum_after_start)
    }

    /// Mean seconds before the true end.
    pub fn mean_before_end(&self) -> Option<f64> {
        self.mean(self.sum_before_end)
    }
}

/// One source's numbers, per task ([`Task::ALL`] order).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SourceScores {
    /// Finals against the labels.
    pub finals: [Tally; 2],
    /// Trials answered `skipped`.
    pub skipped: usize,
    /// Every partial against the labels.
    pub partials: [Tally; 2],
    /// Per [`CONFIDENCES`], the partials at least that confident (their `wrong()` is the share).
    pub confident: [[Tally; 2]; 2],
    /// The partials in each fifth of the true transport.
    pub fifths: [[Tally; 5]; 2],
    /// Trials with a partial at confidence ≥ 0.9 that was wrong, out of trials with partials.
    pub confidently_wrong_trials: [Tally; 2],
    /// The early answers (the first of a trial and task; later ones go to `early_repeats`).
    pub early: [EarlyScores; 2],
    /// Early answers beyond the first of a trial, task and source (the service promises none).
    pub early_repeats: usize,
}

/// The numbers of a run: per source, and the trials scored.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct OnlineScores {
    /// Trials with answers and a truth.
    pub trials: usize,
    /// Protocol trial numbers answered that the session does not know (not scored), once per
    /// session and trial: the trial a session's last key press opens, answered `skipped` when
    /// the run ends.
    pub unmatched: Vec<i32>,
    /// Per source that answered.
    pub sources: BTreeMap<AnswerSource, SourceScores>,
}

/// The P of a task in an answer, `None` when it has none (-1).
fn p_of(p: &Prediction, task: Task) -> Option<f64> {
    let v = match task {
        Task::Careful => p.p_careful,
        Task::Heavy => p.p_heavy,
    };
    (0.0..=1.0).contains(&v).then_some(v)
}

/// The truth of one trial: labels (careful, heavy) and the true transport bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialTruth {
    /// (careful, heavy).
    pub labels: [bool; 2],
    /// True transport start, s (envelope clock).
    pub start: f64,
    /// True transport end, s.
    pub end: f64,
}

/// The truth of each trial of a session with labels and bounds, by protocol trial number.
pub fn truths(session: &SessionFile) -> BTreeMap<u32, TrialTruth> {
    session
        .trials
        .iter()
        .filter(|_| session.labels_known)
        .filter_map(|e| {
            let t = e.truth?;
            let trial = e.clone();
            Some((
                e.trial,
                TrialTruth {
                    labels: [trial.careful(), trial.heavy()],
                    start: t.transport_start_5pc,
                    end: t.transport_end_5pc,
                },
            ))
        })
        .collect()
}

impl OnlineScores {
    /// Adds one session's answers (`protocol_trial` set: `careful serve --first-trial`).
    pub fn add(&mut self, answers: &[Prediction], truth: &BTreeMap<u32, TrialTruth>) {
        let mut by_trial: BTreeMap<i32, Vec<&Prediction>> = BTreeMap::new();
        for a in answers {
            by_trial.entry(a.protocol_trial).or_default().push(a);
        }
        for (number, answers) in by_trial {
            let Some(t) = u32::try_from(number).ok().and_then(|n| truth.get(&n)) else {
                self.unmatched.push(number);
                continue;
            };
            self.trials += 1;
            self.add_trial(&answers, t);
        }
    }

    fn add_trial(&mut self, answers: &[&Prediction], truth: &TrialTruth) {
        let length = truth.end - truth.start;
        let mut sources: Vec<AnswerSource> = answers.iter().map(|a| a.source).collect();
        sources.dedup();
        sources.sort();
        sources.dedup();
        for source in sources {
            let s = self.sources.entry(source).or_default();
            let mine = answers.iter().filter(|a| a.source == source);
            let mut confidently_wrong = [false; 2];
            let mut had_partial = false;
            let mut early_seen = [false; 2];
            let mut answered = false;
            for a in mine.clone() {
                match a.stage {
                    Stage::Final | Stage::Skipped => answered = true,
                    _ => {}
                }
                if a.stage == Stage::Skipped {
                    s.skipped += 1;
                }
                for (t, task) in Task::ALL.into_iter().enumerate() {
                    let Some(p) = p_of(a, task) else { continue };
                    let right = (p >= 0.5) == truth.labels[t];
                    match a.stage {
                        Stage::Final => s.finals[t].add(right),
                        Stage::Partial => {
                            had_partial = true;
                            s.partials[t].add(right);
                            let confidence = p.max(1.0 - p);
                            for (c, &at) in CONFIDENCES.iter().enumerate() {
                                if confidence >= at {
                                    s.confident[c][t].add(right);
                                }
                            }
                            confidently_wrong[t] |= confidence >= CONFIDENCES[0] && !right;
                            let f = (a.last_sample - truth.start) / length;
                            if length > 0.0 && (0.0..1.0).contains(&f) {
                                s.fifths[t][((f * 5.0) as usize).min(4)].add(right);
                            }
                        }
                        Stage::Early if a.task == Some(task) && early_seen[t] => {
                            s.early_repeats += 1;
                        }
                        Stage::Early if a.task == Some(task) && length > 0.0 => {
                            early_seen[t] = true;
                            let e = &mut s.early[t];
                            e.answers.add(right);
                            e.sum_fraction += (a.last_sample - truth.start) / length;
                            e.sum_after_start += a.last_sample - truth.start;
                            e.sum_before_end += truth.end - a.last_sample;
                        }
                        _ => {}
                    }
                }
            }
            if answered {
                for e in &mut s.early {
                    e.trials += 1;
                }
            }
            if had_partial {
                for (tally, wrong) in s.confidently_wrong_trials.iter_mut().zip(confidently_wrong) {
                    tally.add(!wrong);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn answer(
        trial: i32,
        source: AnswerSource,
        stage: Stage,
        t: f64,
        pc: f64,
        ph: f64,
    ) -> Prediction {
        Prediction {
            trial: 0,
            protocol_trial: trial,
            source,
            stage,
            p_careful: pc,
            p_heavy: ph,
            careful: pc >= 0.5,
            heavy: ph >= 0.5,
            confidence: pc.max(1.0 - pc),
            key_press: 0.0,
            transport_start: 1.0,
            transport_end: -1.0,
            last_sample: t,
            frames: 0,
            latency_ms: 1.0,
            inference_ms: 0.5,
            reason: String::new(),
            task: None,
        }
    }

    /// Two trials worked out by hand.
    ///
    /// Trial 17 (careful, light; true transport 1.0 – 3.0 s): MoCap partials at 1.1 s (P(careful)
    /// 0.05: confident and wrong, first fifth), 1.5 s (0.6: right, second fifth), 2.9 s (0.97:
    /// confident and right, fifth five), 3.5 s (after the end: in no fifth); an early careful
    /// answer at 1.5 s (right: fraction 0.25, 0.5 s after the start, 1.5 s before the end); final
    /// P(careful) 0.9 right, P(heavy) 0.7 wrong.
    /// Trial 18 (not careful, heavy; 10.0 – 11.0 s): one partial at 10.5 s (0.2: right, fifth
    /// three); final P(careful) 0.3 right, P(heavy) 0.2 wrong. Flow skipped it.
    /// Trial 99: not in the session.
    #[test]
    fn scores_of_a_small_case_worked_out_by_hand() {
        use AnswerSource::{Flow, Mocap};
        let truth: BTreeMap<u32, TrialTruth> = [
            (
                17,
                TrialTruth {
                    labels: [true, false],
                    start: 1.0,
                    end: 3.0,
                },
            ),
            (
                18,
                TrialTruth {
                    labels: [false, true],
                    start: 10.0,
                    end: 11.0,
                },
            ),
        ]
        .into_iter()
        .collect();
        let mut early = answer(17, Mocap, Stage::Early, 1.5, 0.6, 0.4);
        early.task = Some(Task::Careful);
        // A second careful early answer to trial 17 (the service must not send one): not scored.
        let mut again = answer(17, Mocap, Stage::Early, 2.5, 0.2, 0.4);
        again.task = Some(Task::Careful);
        let answers = vec![
            answer(17, Mocap, Stage::Partial, 1.1, 0.05, 0.5),
            answer(17, Mocap, Stage::Partial, 1.5, 0.6, 0.4),
            early,
            again,
            answer(17, Mocap, Stage::Partial, 2.9, 0.97, 0.4),
            answer(17, Mocap, Stage::Partial, 3.5, 0.97, 0.4),
            answer(17, Mocap, Stage::Final, 3.6, 0.9, 0.7),
            answer(18, Mocap, Stage::Partial, 10.5, 0.2, 0.3),
            answer(18, Mocap, Stage::Final, 11.2, 0.3, 0.2),
            answer(18, Flow, Stage::Skipped, 11.2, -1.0, -1.0),
            answer(99, Mocap, Stage::Final, 20.0, 0.3, 0.2),
        ];
        let mut s = OnlineScores::default();
        s.add(&answers, &truth);
        assert_eq!((s.trials, s.unmatched.clone()), (2, vec![99]));
        let m = &s.sources[&Mocap];
        assert_eq!(m.finals[0], Tally { right: 2, n: 2 });
        assert_eq!(m.finals[1], Tally { right: 0, n: 2 });
        // Careful partials: 0.05 ✗, 0.6 ✓, 0.97 ✓, 0.97 ✓, 0.2 ✓.
        assert_eq!(m.partials[0], Tally { right: 4, n: 5 });
        // Confidence ≥ 0.9: 0.05 ✗, 0.97 ✓, 0.97 ✓; ≥ 0.95: the same three.
        assert_eq!(m.confident[0][0], Tally { right: 2, n: 3 });
        assert_eq!(m.confident[1][0], Tally { right: 2, n: 3 });
        assert!((m.confident[0][0].wrong().unwrap() - 1.0 / 3.0).abs() < 1e-12);
        // Heavy partials: 0.5 (says heavy: wrong in 17), 0.4 ✓ three times, 0.3 (wrong in 18):
        // none confident.
        assert_eq!(m.confident[0][1].n, 0);
        assert_eq!(m.partials[1], Tally { right: 3, n: 5 });
        // Fifths (careful): 1st ✗, 2nd ✓, 3rd ✓ (trial 18), 5th ✓; 3.5 s in none.
        assert_eq!(
            m.fifths[0],
            [
                Tally { right: 0, n: 1 },
                Tally { right: 1, n: 1 },
                Tally { right: 1, n: 1 },
                Tally::default(),
                Tally { right: 1, n: 1 },
            ]
        );
        assert_eq!(m.confidently_wrong_trials[0], Tally { right: 1, n: 2 });
        let e = m.early[0];
        assert_eq!((e.trials, e.answers), (2, Tally { right: 1, n: 1 }));
        assert_eq!(e.share(), Some(0.5));
        assert!((e.mean_fraction().unwrap() - 0.25).abs() < 1e-12);
        assert!((e.mean_after_start().unwrap() - 0.5).abs() < 1e-12);
        assert!((e.mean_before_end().unwrap() - 1.5).abs() < 1e-12);
        assert_eq!(m.early[1].answers.n, 0);
        assert_eq!(m.early_repeats, 1);
        let f = &s.sources[&Flow];
        assert_eq!((f.skipped, f.finals[0].n, f.early[0].trials), (1, 0, 1));
    }
}
