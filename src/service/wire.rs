//! The `Prediction` of `proto/careful.thrift` on the wire, both ways, sans-IO.
//!
//! [`Prediction::to_bottle`] gives exactly the Bottle the code `yarpidl_thrift` (YARP 3.5)
//! generates writes: 18 tagged values in declaration order (i32 and enums as int32, bools as the
//! vocabs `[ok]`/`[fail]`, doubles as float64, the reason as a string). The unit tests compare the
//! bytes with ones the generated C++ writer produced (`proto/vectors/`).
//! [`Prediction::from_bottle`] takes what the generated reader takes (integers of up to 32 bits or
//! a vocab for an i32, any number for a double, a vocab or an int32 for a bool, a string or a
//! vocab for a string), so a Prediction typed into `yarp write` decodes too; it is stricter only
//! about enum values (an unknown one is an error, not a cast).
//!
//! "Not known" is -1 on the wire (probabilities, times, the protocol trial), never NaN: every
//! real value is >= 0 and -1 reads back the same from every YARP reader.

use super::answers::{Answer, AnswerSource, Stage, Task};
use std::sync::Arc;
use yarp_proto::bottle::{Bottle, Value, Vocab};

/// Turns an answer, its protocol trial number and its processing latency (ms) into the Bottle
/// published on `prediction:o` ([`encoder`] makes the `Prediction` one).
pub type Encoder = Arc<dyn Fn(&Answer, Option<u32>, f64) -> Bottle + Send + Sync>;

/// What `/careful/prediction:o` publishes: the thrift `Prediction`, field for field.
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// 0-based count of key presses (the trial).
    pub trial: i32,
    /// The protocol's trial number, -1 when not known.
    pub protocol_trial: i32,
    /// Who answers.
    pub source: AnswerSource,
    /// Which answer.
    pub stage: Stage,
    /// P(careful), -1 when no model for the task.
    pub p_careful: f64,
    /// P(heavy), -1 when no model for the task.
    pub p_heavy: f64,
    /// `p_careful >= 0.5`.
    pub careful: bool,
    /// `p_heavy >= 0.5`.
    pub heavy: bool,
    /// max(p, 1 − p) of the answer's task (careful unless an `early` answer for weight), -1
    /// when none.
    pub confidence: f64,
    /// The trial's key press, s (envelope clock), -1 when not known.
    pub key_press: f64,
    /// Transport start, s (envelope clock), -1 when not known.
    pub transport_start: f64,
    /// Transport end, s (envelope clock), -1 until the final answer.
    pub transport_end: f64,
    /// Newest feature frame used, s (envelope clock), -1 when none.
    pub last_sample: f64,
    /// Feature frames used.
    pub frames: i32,
    /// Processing latency, ms.
    pub latency_ms: f64,
    /// The models' share of it, ms.
    pub inference_ms: f64,
    /// Why the trial was skipped for this source; empty unless skipped.
    pub reason: String,
    /// The task an `early` answer is for; `None` (thrift `BOTH`) for the other stages.
    pub task: Option<Task>,
}

/// The fields of [`Prediction`] in wire order (what [`WireError`] names).
pub const FIELDS: [&str; 18] = [
    "trial",
    "protocol_trial",
    "source",
    "stage",
    "p_careful",
    "p_heavy",
    "careful",
    "heavy",
    "confidence",
    "key_press",
    "transport_start",
    "transport_end",
    "last_sample",
    "frames",
    "latency_ms",
    "inference_ms",
    "reason",
    "task",
];

/// Why a Bottle is not a `Prediction`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    /// The Bottle does not have the struct's 18 values.
    #[error("a Prediction is {expected} values (proto/careful.thrift), this Bottle has {got}")]
    FieldCount {
        /// 18.
        expected: usize,
        /// What came.
        got: usize,
    },
    /// A value of the wrong kind.
    #[error("Prediction field {index} `{field}`: expected {expected}, got {got}")]
    FieldType {
        /// The field.
        field: &'static str,
        /// Its 0-based position in the Bottle.
        index: usize,
        /// What it must be.
        expected: &'static str,
        /// What it is (as YARP prints it).
        got: String,
    },
    /// An enum value the IDL does not define.
    #[error("Prediction field {index} `{field}`: {value} is not a {what} (proto/careful.thrift)")]
    EnumValue {
        /// The field.
        field: &'static str,
        /// Its 0-based position in the Bottle.
        index: usize,
        /// The value.
        value: i32,
        /// The enum (`Source`, `Stage`, `Task`).
        what: &'static str,
    },
}

/// The thrift `Source` value of an answer source.
pub fn source_code(s: AnswerSource) -> i32 {
    match s {
        AnswerSource::Mocap => 0,
        AnswerSource::Flow => 1,
        AnswerSource::Fused => 2,
    }
}

/// The thrift `Stage` value of a stage.
pub fn stage_code(s: Stage) -> i32 {
    match s {
        Stage::Partial => 0,
        Stage::Early => 1,
        Stage::Final => 2,
        Stage::Skipped => 3,
    }
}

/// The thrift `Task` value of an answer's task (`BOTH` = 2 for none).
pub fn task_code(t: Option<Task>) -> i32 {
    match t {
        Some(Task::Careful) => 0,
        Some(Task::Heavy) => 1,
        None => 2,
    }
}

fn task_of(v: i32) -> Option<Option<Task>> {
    Some(match v {
        0 => Some(Task::Careful),
        1 => Some(Task::Heavy),
        2 => None,
        _ => return None,
    })
}

fn source_of(v: i32) -> Option<AnswerSource> {
    Some(match v {
        0 => AnswerSource::Mocap,
        1 => AnswerSource::Flow,
        2 => AnswerSource::Fused,
        _ => return None,
    })
}

fn stage_of(v: i32) -> Option<Stage> {
    Some(match v {
        0 => Stage::Partial,
        1 => Stage::Early,
        2 => Stage::Final,
        3 => Stage::Skipped,
        _ => return None,
    })
}

/// -1 for "not known" (NaN, ±inf), else the value.
fn known(x: f64) -> f64 {
    if x.is_finite() {
        x
    } else {
        -1.0
    }
}

fn vocab_bool(b: bool) -> Value {
    Value::Vocab(Vocab::new(if b { "ok" } else { "fail" }))
}

impl Prediction {
    /// The Prediction of an answer: `protocol_trial` is the protocol's number of its trial (when
    /// known), `latency_ms` the processing latency measured by the caller.
    pub fn from_answer(a: &Answer, protocol_trial: Option<u32>, latency_ms: f64) -> Prediction {
        let p = a.p.map(|p| p.filter(|x| x.is_finite()));
        let task = if a.stage == Stage::Early {
            a.task
        } else {
            None
        };
        let of_task = p[match task {
            Some(Task::Heavy) => 1,
            _ => 0,
        }];
        let to_i32 = |x: u64| i32::try_from(x).unwrap_or(i32::MAX);
        Prediction {
            trial: to_i32(a.trial.into()),
            protocol_trial: protocol_trial.map_or(-1, |t| to_i32(t.into())),
            source: a.source,
            stage: a.stage,
            p_careful: p[0].unwrap_or(-1.0),
            p_heavy: p[1].unwrap_or(-1.0),
            careful: p[0].is_some_and(|x| x >= 0.5),
            heavy: p[1].is_some_and(|x| x >= 0.5),
            confidence: of_task.map_or(-1.0, |x| x.max(1.0 - x)),
            key_press: known(a.key_press),
            transport_start: known(a.transport_start),
            transport_end: known(a.transport_end),
            last_sample: known(a.last_sample),
            frames: to_i32(a.frames as u64),
            latency_ms: known(latency_ms),
            inference_ms: known(a.inference_ms),
            reason: a.skip.as_ref().map_or(String::new(), |s| s.to_string()),
            task,
        }
    }

    /// The Bottle the generated `Prediction::write` puts on the wire.
    pub fn to_bottle(&self) -> Bottle {
        Bottle(vec![
            Value::Int32(self.trial),
            Value::Int32(self.protocol_trial),
            Value::Int32(source_code(self.source)),
            Value::Int32(stage_code(self.stage)),
            Value::Float64(self.p_careful),
            Value::Float64(self.p_heavy),
            vocab_bool(self.careful),
            vocab_bool(self.heavy),
            Value::Float64(self.confidence),
            Value::Float64(self.key_press),
            Value::Float64(self.transport_start),
            Value::Float64(self.transport_end),
            Value::Float64(self.last_sample),
            Value::Int32(self.frames),
            Value::Float64(self.latency_ms),
            Value::Float64(self.inference_ms),
            Value::String(self.reason.clone()),
            Value::Int32(task_code(self.task)),
        ])
    }

    /// Reads a Prediction as the generated `Prediction::read` does.
    pub fn from_bottle(b: &Bottle) -> Result<Prediction, WireError> {
        if b.len() != FIELDS.len() {
            return Err(WireError::FieldCount {
                expected: FIELDS.len(),
                got: b.len(),
            });
        }
        let r = Fields(b);
        Ok(Prediction {
            trial: r.i32(0)?,
            protocol_trial: r.i32(1)?,
            source: r.enumerated(2, "Source", source_of)?,
            stage: r.enumerated(3, "Stage", stage_of)?,
            p_careful: r.f64(4)?,
            p_heavy: r.f64(5)?,
            careful: r.bool(6)?,
            heavy: r.bool(7)?,
            confidence: r.f64(8)?,
            key_press: r.f64(9)?,
            transport_start: r.f64(10)?,
            transport_end: r.f64(11)?,
            last_sample: r.f64(12)?,
            frames: r.i32(13)?,
            latency_ms: r.f64(14)?,
            inference_ms: r.f64(15)?,
            reason: r.string(16)?,
            task: r.enumerated(17, "Task", task_of)?,
        })
    }
}

/// The values of a Bottle of the right length, read field by field as `WireReader` does.
struct Fields<'a>(&'a Bottle);

impl Fields<'_> {
    fn value(&self, i: usize) -> &Value {
        // The length was checked against FIELDS before any field is read.
        &self.0 .0[i]
    }

    fn wrong(&self, i: usize, expected: &'static str) -> WireError {
        WireError::FieldType {
            field: FIELDS[i],
            index: i,
            expected,
            got: self.value(i).to_string(),
        }
    }

    /// `readI32`: int8, int16, int32 or a vocab's code.
    fn i32(&self, i: usize) -> Result<i32, WireError> {
        match *self.value(i) {
            Value::Int8(x) => Ok(x.into()),
            Value::Int16(x) => Ok(x.into()),
            Value::Int32(x) => Ok(x),
            Value::Vocab(v) => Ok(v.0),
            _ => Err(self.wrong(i, "an int32")),
        }
    }

    /// `readFloat64`: any integer or float.
    fn f64(&self, i: usize) -> Result<f64, WireError> {
        match self.value(i) {
            Value::Vocab(_) => Err(self.wrong(i, "a float64")),
            v => v.as_f64().ok_or_else(|| self.wrong(i, "a float64")),
        }
    }

    /// `readBool`: an int32 or a vocab, true unless 0 or `[fail]`.
    fn bool(&self, i: usize) -> Result<bool, WireError> {
        let code = match *self.value(i) {
            Value::Int32(x) => x,
            Value::Vocab(v) => v.0,
            _ => return Err(self.wrong(i, "[ok] or [fail]")),
        };
        Ok(code != 0 && code != Vocab::new("fail").0)
    }

    /// `readString`: a string, or a vocab's characters.
    fn string(&self, i: usize) -> Result<String, WireError> {
        match self.value(i) {
            Value::String(s) => Ok(s.clone()),
            Value::Vocab(v) => Ok(v.as_string()),
            _ => Err(self.wrong(i, "a string")),
        }
    }

    /// `readEnum` on binary input: an int32, which must be one of the enum's values.
    fn enumerated<T>(
        &self,
        i: usize,
        what: &'static str,
        of: fn(i32) -> Option<T>,
    ) -> Result<T, WireError> {
        let Value::Int32(v) = *self.value(i) else {
            return Err(self.wrong(i, "an int32 enum value"));
        };
        of(v).ok_or(WireError::EnumValue {
            field: FIELDS[i],
            index: i,
            value: v,
            what,
        })
    }
}

/// The service's encoder: each answer as a [`Prediction`] Bottle.
pub fn encoder() -> Encoder {
    Arc::new(|a: &Answer, protocol_trial: Option<u32>, latency_ms: f64| {
        Prediction::from_answer(a, protocol_trial, latency_ms).to_bottle()
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::SkipReason;
    use crate::service::answers::SkipCause;

    // Written by the code yarpidl_thrift 3.5 generates (tests/cpp/thrift_peer.cpp `vectors`; see
    // proto/vectors/README.md), from the same values as the Predictions below.
    const PARTIAL: &[u8] = include_bytes!("../../proto/vectors/prediction_partial.bin");
    const FUSED: &[u8] = include_bytes!("../../proto/vectors/prediction_fused_final.bin");
    const SKIPPED: &[u8] = include_bytes!("../../proto/vectors/prediction_skipped.bin");
    const EARLY_HEAVY: &[u8] = include_bytes!("../../proto/vectors/prediction_early_heavy.bin");

    /// A MoCap early answer for weight: its confidence is P(heavy)'s, its task HEAVY.
    fn early_heavy_answer() -> Answer {
        Answer {
            stage: Stage::Early,
            task: Some(Task::Heavy),
            p: [Some(0.6), Some(0.04)],
            ..partial_answer()
        }
    }

    fn partial_answer() -> Answer {
        Answer {
            run: 1,
            trial: 3,
            source: AnswerSource::Mocap,
            stage: Stage::Partial,
            task: None,
            p: [Some(0.93), Some(0.12)],
            key_press: 1700000012.5,
            transport_start: 1700000013.125,
            transport_end: f64::NAN,
            last_sample: 1700000013.5,
            frames: 9,
            arrival: 0.0,
            inference_ms: 1.5,
            skip: None,
        }
    }

    fn fused() -> Prediction {
        Prediction {
            trial: 0,
            protocol_trial: -1,
            source: AnswerSource::Fused,
            stage: Stage::Final,
            p_careful: 0.25,
            p_heavy: 0.75,
            careful: false,
            heavy: true,
            confidence: 0.75,
            key_press: 100.0,
            transport_start: 101.0,
            transport_end: 102.5,
            last_sample: 102.5,
            frames: 31,
            latency_ms: 12.0,
            inference_ms: 7.75,
            reason: String::new(),
            task: None,
        }
    }

    fn skipped_answer() -> Answer {
        Answer {
            run: 1,
            trial: 7,
            source: AnswerSource::Flow,
            stage: Stage::Skipped,
            task: None,
            p: [None, None],
            key_press: 12.0,
            transport_start: f64::NAN,
            transport_end: f64::NAN,
            last_sample: f64::NAN,
            frames: 0,
            arrival: 0.0,
            inference_ms: 0.0,
            skip: Some(SkipCause::Pipeline(SkipReason::NoReach)),
        }
    }

    #[test]
    fn answers_encode_to_the_bytes_the_generated_writer_produces() {
        let p = Prediction::from_answer(&partial_answer(), Some(19), 4.25);
        assert_eq!(p.to_bottle().to_bytes(), PARTIAL);
        assert_eq!(fused().to_bottle().to_bytes(), FUSED);
        let s = Prediction::from_answer(&skipped_answer(), Some(23), 0.5);
        assert_eq!(s.to_bottle().to_bytes(), SKIPPED);
        let e = Prediction::from_answer(&early_heavy_answer(), Some(19), 4.25);
        assert_eq!((e.task, e.confidence), (Some(Task::Heavy), 0.96));
        assert_eq!(e.to_bottle().to_bytes(), EARLY_HEAVY);
        assert_eq!(
            Prediction::from_bottle(&Bottle::decode(EARLY_HEAVY).unwrap()).unwrap(),
            e
        );
    }

    #[test]
    fn only_an_early_answer_names_a_task() {
        // A partial that came with a task (it cannot) still says BOTH on the wire.
        let mut a = early_heavy_answer();
        a.stage = Stage::Partial;
        let p = Prediction::from_answer(&a, None, 1.0);
        assert_eq!((p.task, p.confidence), (None, 0.6));
        a.stage = Stage::Early;
        a.task = Some(Task::Careful);
        let p = Prediction::from_answer(&a, None, 1.0);
        assert_eq!((p.task, p.confidence), (Some(Task::Careful), 0.6));
        let mut b = p.to_bottle();
        b.0[17] = Value::Int32(3);
        assert_eq!(
            Prediction::from_bottle(&b),
            Err(WireError::EnumValue {
                field: "task",
                index: 17,
                value: 3,
                what: "Task"
            })
        );
    }

    #[test]
    fn the_generated_writers_bytes_decode_field_for_field() {
        let read = |b: &[u8]| Prediction::from_bottle(&Bottle::decode(b).unwrap()).unwrap();
        let p = read(PARTIAL);
        assert_eq!(
            p,
            Prediction::from_answer(&partial_answer(), Some(19), 4.25)
        );
        assert_eq!((p.trial, p.protocol_trial, p.frames), (3, 19, 9));
        assert_eq!((p.careful, p.heavy, p.confidence), (true, false, 0.93));
        assert_eq!(p.transport_end, -1.0);
        assert_eq!(read(FUSED), fused());
        let s = read(SKIPPED);
        assert_eq!(s.reason, "no movement: the hand never left rest");
        assert_eq!(s.stage, Stage::Skipped);
        assert_eq!(s.source, AnswerSource::Flow);
        assert_eq!(
            (s.p_careful, s.p_heavy, s.confidence, s.transport_start),
            (-1.0, -1.0, -1.0, -1.0)
        );
    }

    #[test]
    fn not_known_is_minus_one_and_the_booleans_follow_the_probabilities() {
        let mut a = partial_answer();
        a.p = [Some(0.5), Some(f64::NAN)];
        a.key_press = f64::INFINITY;
        let p = Prediction::from_answer(&a, None, f64::NAN);
        assert_eq!((p.careful, p.confidence), (true, 0.5));
        assert_eq!((p.p_heavy, p.heavy), (-1.0, false));
        assert_eq!(
            (p.protocol_trial, p.key_press, p.latency_ms),
            (-1, -1.0, -1.0)
        );
        a.p = [Some(0.2), None];
        let p = Prediction::from_answer(&a, None, 1.0);
        assert_eq!((p.careful, p.confidence), (false, 0.8));
        assert!(p.reason.is_empty());
    }

    #[test]
    fn a_prediction_typed_as_text_decodes_as_the_generated_reader_takes_it() {
        // Integers where doubles go, 1/0 for bools, a vocab as the reason: all accepted by
        // WireReader, so by us.
        let b = Bottle::parse_text("3 19 0 0 1 -1 1 0 1 1700000012.5 -1 -1 -1 9 4 1 [none] 2");
        let p = Prediction::from_bottle(&b).unwrap();
        assert_eq!(
            (p.p_careful, p.p_heavy, p.careful, p.heavy),
            (1.0, -1.0, true, false)
        );
        assert_eq!(p.reason, "none");
        // The text form we print reads back as the same Prediction.
        let q = Prediction::from_answer(&skipped_answer(), Some(23), 0.5);
        let text = q.to_bottle().to_text();
        assert_eq!(
            Prediction::from_bottle(&Bottle::parse_text(&text)).unwrap(),
            q
        );
    }

    #[test]
    fn refusals_name_the_field() {
        let good = fused().to_bottle();
        let mut short = good.clone();
        short.0.pop();
        assert_eq!(
            Prediction::from_bottle(&short),
            Err(WireError::FieldCount {
                expected: 18,
                got: 17
            })
        );
        let mut b = good.clone();
        b.0[4] = Value::String("high".into());
        let e = Prediction::from_bottle(&b).unwrap_err();
        assert_eq!(
            e,
            WireError::FieldType {
                field: "p_careful",
                index: 4,
                expected: "a float64",
                got: "high".into()
            }
        );
        assert!(e.to_string().contains("`p_careful`"), "{e}");
        let mut b = good.clone();
        b.0[2] = Value::Int32(7);
        assert_eq!(
            Prediction::from_bottle(&b),
            Err(WireError::EnumValue {
                field: "source",
                index: 2,
                value: 7,
                what: "Source"
            })
        );
        let mut b = good.clone();
        b.0[3] = Value::Float64(2.0);
        assert!(matches!(
            Prediction::from_bottle(&b),
            Err(WireError::FieldType { field: "stage", .. })
        ));
        let mut b = good.clone();
        b.0[6] = Value::Float64(1.0);
        assert!(matches!(
            Prediction::from_bottle(&b),
            Err(WireError::FieldType {
                field: "careful",
                ..
            })
        ));
        let mut b = good;
        b.0[16] = Value::Int32(0);
        assert!(matches!(
            Prediction::from_bottle(&b),
            Err(WireError::FieldType {
                field: "reason",
                ..
            })
        ));
    }

    #[test]
    fn the_encoder_is_from_answer_then_to_bottle() {
        let a = partial_answer();
        assert_eq!(encoder()(&a, Some(19), 4.25).to_bytes(), PARTIAL);
    }
}
