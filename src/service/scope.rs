//! The rows of `<prefix>/scope:o`: one flat Bottle of float64 per 22 Hz feature frame, for
//! yarpscope (`get(index).asFloat64()`). Pure: the answer thread hands it the path events and the
//! answers it publishes, in that thread's order, and writes the rows it returns.
//!
//! A row is made per MoCap feature frame once the MoCap path has seen a transport in the run;
//! before that (a run without MoCap input), per flow feature frame.
//! Feature frames exist only while a path sees a transport, so rows come while the transport goes
//! on. The field order is [`FIELDS`] (`proto/scope.md`).

use super::answers::{Answer, AnswerSource, Stage};
use crate::pipeline::{Event, PathEvent, Source};

/// The fields of a row, in order: name and meaning (what `careful serve --help` and
/// `proto/scope.md` list).
pub const FIELDS: [(&str, &str); 12] = [
    ("time", "the feature frame's time, s (envelope clock)"),
    ("trial", "0-based count of key presses in the run"),
    ("protocol_trial", "the protocol's trial number, -1 when not known"),
    (
        "phase",
        "0 no trial yet, 1 trial started (waiting for the transport), 2 transport, 3 transport over",
    ),
    ("hand_speed", "the MoCap frame's hand speed, mm/s, -1 when none"),
    (
        "flow_speed",
        "the newest flow frame's speed in this trial (the flow models' unit), -1 when none",
    ),
    ("mocap_p_careful", "newest MoCap P(careful) of the trial, -1 when none yet"),
    ("mocap_p_heavy", "newest MoCap P(heavy) of the trial, -1 when none yet"),
    ("flow_p_careful", "newest flow P(careful) of the trial, -1 when none yet"),
    ("flow_p_heavy", "newest flow P(heavy) of the trial, -1 when none yet"),
    ("fused_p_careful", "newest fused P(careful) of the trial, -1 when none yet"),
    ("fused_p_heavy", "newest fused P(heavy) of the trial, -1 when none yet"),
];

/// One row, in [`FIELDS`] order.
pub type Row = [f64; FIELDS.len()];

/// Where the lead path is in its trial (the `phase` field).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Phase {
    /// No key press yet in this run.
    #[default]
    NoTrial = 0,
    /// A key press started the trial; no transport yet.
    Waiting = 1,
    /// The transport goes on.
    Transport = 2,
    /// The transport is over; the trial waits for the next key press.
    After = 3,
}

/// What the rows are made from: each path's trial and phase, the newest flow speed and the
/// newest answers of the newest trial.
#[derive(Debug, Clone, Default)]
pub struct Scope {
    first_trial: Option<u32>,
    run: u64,
    /// Whether the MoCap path has seen a transport in this run: then MoCap leads (both paths see
    /// every key press, so key events alone do not say a stream comes).
    mocap_moves: bool,
    /// Trial and phase per path (MoCap, flow).
    at: [(u32, Phase); 2],
    /// The newest flow frame's trial and speed.
    flow_speed: Option<(u32, f64)>,
    /// The trial of `p`, and P(careful), P(heavy) per answer source (MoCap, flow, fused).
    p_trial: u32,
    p: [[Option<f64>; 2]; 3],
}

impl Scope {
    /// A scope for trials numbered from `first_trial` in the protocol (`None`: unknown).
    pub fn new(first_trial: Option<u32>) -> Scope {
        Scope {
            first_trial,
            ..Scope::default()
        }
    }

    /// Takes a path event; returns the row it makes, if any (a feature frame of the lead path).
    pub fn on_event(&mut self, source: Source, ev: &PathEvent) -> Option<Row> {
        if ev.run < self.run {
            return None;
        }
        if ev.run > self.run {
            *self = Scope {
                first_trial: self.first_trial,
                run: ev.run,
                ..Scope::default()
            };
        }
        let s = usize::from(source == Source::Flow);
        let (trial, phase) = match &ev.event {
            Event::TrialStarted { trial, .. } => (*trial, Phase::Waiting),
            Event::TransportStarted { trial, .. } => (*trial, Phase::Transport),
            Event::TransportEnded { trial, .. } => (*trial, Phase::After),
            Event::Frame { trial, .. } | Event::TrialEnded { trial, .. } => {
                let phase = if self.at[s].0 == *trial {
                    self.at[s].1
                } else {
                    Phase::Transport
                };
                (*trial, phase)
            }
        };
        self.at[s] = (trial, phase);
        if source == Source::Mocap
            && matches!(
                ev.event,
                Event::TransportStarted { .. } | Event::Frame { .. }
            )
        {
            self.mocap_moves = true;
        }
        let Event::Frame { frame, .. } = &ev.event else {
            return None;
        };
        let speed = frame.features.speed;
        if source == Source::Flow {
            self.flow_speed = Some((trial, speed));
        }
        let lead = if self.mocap_moves {
            Source::Mocap
        } else {
            Source::Flow
        };
        if source != lead {
            return None;
        }
        let n = |x: Option<f64>| x.unwrap_or(-1.0);
        let hand = (source == Source::Mocap).then_some(speed);
        let flow = self.flow_speed.filter(|f| f.0 == trial).map(|f| f.1);
        let p = if self.p_trial == trial {
            self.p
        } else {
            [[None; 2]; 3]
        };
        Some([
            frame.t,
            f64::from(trial),
            self.first_trial.map_or(-1.0, |f| f64::from(f + trial)),
            f64::from(phase as u8),
            n(hand),
            n(flow),
            n(p[0][0]),
            n(p[0][1]),
            n(p[1][0]),
            n(p[1][1]),
            n(p[2][0]),
            n(p[2][1]),
        ])
    }

    /// Takes an answer as it is published: the newest probabilities of its trial (an answer of
    /// an older trial than the newest one answered is late and not shown).
    pub fn on_answer(&mut self, a: &Answer) {
        if a.run != self.run || a.trial < self.p_trial || a.stage == Stage::Skipped {
            return;
        }
        if a.trial > self.p_trial {
            self.p_trial = a.trial;
            self.p = [[None; 2]; 3];
        }
        let s = match a.source {
            AnswerSource::Mocap => 0,
            AnswerSource::Flow => 1,
            AnswerSource::Fused => 2,
        };
        // An early answer is for one task: the other keeps its newest value.
        for (t, p) in a.p.iter().enumerate() {
            if p.is_some() && a.task.is_none_or(|task| task as usize == t) {
                self.p[s][t] = *p;
            }
        }
    }
}

/// The Bottle of a row: every value a float64.
pub fn bottle(row: &Row) -> yarp_proto::bottle::Bottle {
    let mut b = yarp_proto::bottle::Bottle::new();
    for &v in row {
        b.push(yarp_proto::bottle::Value::Float64(v));
    }
    b
}

/// The field list as `careful serve --help` prints it: a heading, then `index name: meaning`,
/// one per line.
pub fn fields_text() -> String {
    let fields: Vec<String> = FIELDS
        .iter()
        .enumerate()
        .map(|(i, (name, what))| format!("  {i:>2} {name}: {what}"))
        .collect();
    format!(
        "NAME/scope:o (for yarpscope, app/careful-scope.xml; proto/scope.md): one flat Bottle of \
         float64 per feature frame while a transport goes on (MoCap frames; flow frames when no \
         MoCap comes), written only while a reader is connected. Fields by index:\n{}",
        fields.join("\n")
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::Features;
    use crate::pipeline::FeatureFrame;
    use crate::service::answers::Task;

    fn ev(run: u64, event: Event) -> PathEvent {
        PathEvent {
            run,
            arrival: 0.0,
            event,
        }
    }

    fn frame(trial: u32, t: f64, speed: f64) -> Event {
        Event::Frame {
            trial,
            frame: FeatureFrame {
                t,
                features: Features {
                    speed,
                    ..Features::default()
                },
            },
        }
    }

    fn answer(trial: u32, source: AnswerSource, stage: Stage, p: [Option<f64>; 2]) -> Answer {
        Answer::sample(trial, source, stage, p)
    }

    #[test]
    fn a_row_per_lead_frame_with_the_newest_answers_of_its_trial() {
        let mut s = Scope::new(Some(17));
        let key = Event::TrialStarted {
            trial: 0,
            key_press: 0.5,
        };
        assert_eq!(s.on_event(Source::Mocap, &ev(1, key.clone())), None);
        assert_eq!(s.on_event(Source::Flow, &ev(1, key)), None);
        let started = Event::TransportStarted {
            trial: 0,
            start: 1.0,
            at: 1.1,
        };
        assert_eq!(s.on_event(Source::Mocap, &ev(1, started)), None);
        // Before any flow frame or answer: -1 in their places.
        let row = s
            .on_event(Source::Mocap, &ev(1, frame(0, 1.0, 420.0)))
            .unwrap();
        assert_eq!(
            row,
            [1.0, 0.0, 17.0, 2.0, 420.0, -1.0, -1.0, -1.0, -1.0, -1.0, -1.0, -1.0]
        );
        // A flow frame makes no row (MoCap leads) but gives the flow speed.
        assert_eq!(s.on_event(Source::Flow, &ev(1, frame(0, 1.02, 3.5))), None);
        s.on_answer(&answer(
            0,
            AnswerSource::Mocap,
            Stage::Partial,
            [Some(0.8), Some(0.3)],
        ));
        // An early answer for carefulness leaves P(heavy) as it was.
        let mut early = answer(0, AnswerSource::Flow, Stage::Early, [Some(0.9), Some(0.7)]);
        early.task = Some(Task::Careful);
        s.on_answer(&early);
        // A skip has no probabilities.
        s.on_answer(&answer(
            0,
            AnswerSource::Fused,
            Stage::Skipped,
            [None, None],
        ));
        let row = s
            .on_event(Source::Mocap, &ev(1, frame(0, 1.0 + 1.0 / 22.0, 450.0)))
            .unwrap();
        assert_eq!(
            row,
            [
                1.0 + 1.0 / 22.0,
                0.0,
                17.0,
                2.0,
                450.0,
                3.5,
                0.8,
                0.3,
                0.9,
                -1.0,
                -1.0,
                -1.0
            ]
        );
        let ended = Event::TransportEnded {
            trial: 0,
            transport: crate::pipeline::Transport {
                start: 1.0,
                end: 1.1,
                announced_start: 1.0,
                start_announced_at: 1.0,
                end_announced_at: 1.1,
                peak: 450.0,
                frames: Vec::new(),
                missing_frames: 0,
            },
        };
        assert_eq!(s.on_event(Source::Mocap, &ev(1, ended)), None);
        // A frame past the end (the detector's delay): phase 3.
        let row = s
            .on_event(Source::Mocap, &ev(1, frame(0, 1.2, 30.0)))
            .unwrap();
        assert_eq!(row[3], 3.0);
        // The next trial starts clean.
        let key = Event::TrialStarted {
            trial: 1,
            key_press: 5.0,
        };
        s.on_event(Source::Mocap, &ev(1, key));
        let row = s
            .on_event(Source::Mocap, &ev(1, frame(1, 6.0, 10.0)))
            .unwrap();
        assert_eq!(&row[..6], &[6.0, 1.0, 18.0, 1.0, 10.0, -1.0]);
        assert!(row[6..].iter().all(|&p| p == -1.0));
        // Trial 1's answer, then a late final of trial 0: not shown in trial 1's rows.
        s.on_answer(&answer(
            1,
            AnswerSource::Mocap,
            Stage::Partial,
            [Some(0.4), Some(0.6)],
        ));
        s.on_answer(&answer(
            0,
            AnswerSource::Fused,
            Stage::Final,
            [Some(0.1), Some(0.1)],
        ));
        let row = s
            .on_event(Source::Mocap, &ev(1, frame(1, 6.05, 12.0)))
            .unwrap();
        assert_eq!(&row[6..], &[0.4, 0.6, -1.0, -1.0, -1.0, -1.0]);
        // Every value goes out as a float64.
        let b = bottle(&row);
        assert_eq!(b.len(), FIELDS.len());
        assert!(b
            .iter()
            .all(|v| matches!(v, yarp_proto::bottle::Value::Float64(_))));
    }

    #[test]
    fn without_mocap_the_flow_frames_make_the_rows() {
        let mut s = Scope::new(None);
        let key = Event::TrialStarted {
            trial: 0,
            key_press: 0.5,
        };
        // Both paths see the key press; the MoCap path sees no movement.
        s.on_event(Source::Mocap, &ev(1, key.clone()));
        s.on_event(Source::Flow, &ev(1, key));
        let row = s
            .on_event(Source::Flow, &ev(1, frame(0, 1.0, 2.5)))
            .unwrap();
        assert_eq!(&row[..6], &[1.0, 0.0, -1.0, 1.0, -1.0, 2.5]);
        // A new run starts over; an event of an older run is behind it.
        assert!(s
            .on_event(Source::Flow, &ev(2, frame(0, 0.5, 2.0)))
            .is_some());
        assert!(s
            .on_event(Source::Flow, &ev(1, frame(0, 9.0, 2.0)))
            .is_none());
    }
}
