//! The fusion card (`models/<task>-fused[-<flow>].json`, `docs/models.md` "Fusion"): how the
//! service fuses the MoCap and flow answers of one task (the mean of their calibrated P) and when
//! the fused partials answer early (a threshold per bucket of k, k = the MoCap partial's frame
//! count). It has no graph. No fusion card: no fused partials and no fused early answer.

use super::calibration::EarlyRule;
use super::card::{check_early, CardError, Early, Task, CARD_FORMAT};
use crate::flow::FlowMethod;
use serde::Deserialize;
use std::fmt;

/// A fusion card as `train.py` writes it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct FusionCard {
    /// Card format (2).
    pub format: u32,
    /// `fusion`.
    pub kind: String,
    /// `<task>-fused[-<flow>]`.
    pub name: String,
    /// `careful` or `heavy`.
    pub task: String,
    /// `mean`.
    pub rule: String,
    /// `["mocap", "flow"]`.
    pub sources: Vec<String>,
    /// The flow its flow answers come from.
    pub input: FusionInput,
    /// The fused partials' early rule (`frames_of: mocap`).
    #[serde(default)]
    pub early: Option<Early>,
    /// The models it was validated with, by source.
    #[serde(default)]
    pub validated_with: std::collections::BTreeMap<String, String>,
    /// LOSO test of the fused final.
    #[serde(default)]
    pub scores: Option<FusionScores>,
}

/// The fusion card's `input`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct FusionInput {
    /// `farneback` or `dis` (absent: Farneback).
    #[serde(default)]
    pub flow_method: Option<String>,
}

/// The fusion card's `scores`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct FusionScores {
    /// LOSO test accuracy of the fused final.
    pub loso_test_accuracy: super::card::MeanStd,
    /// Folds.
    #[serde(default)]
    pub folds: u32,
}

/// What a checked fusion card is, in this build's types.
#[derive(Debug, Clone, PartialEq)]
pub struct Fusion {
    /// Its task.
    pub task: Task,
    /// The flow it fuses.
    pub flow: FlowMethod,
    /// When its partials answer early.
    pub early: EarlyRule,
    /// The card.
    pub card: FusionCard,
}

impl fmt::Display for Fusion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}-fused ({} flow)", self.task, self.flow)
    }
}

/// The only rule this build fuses by.
pub const FUSION_RULE: &str = "mean";

fn mismatch(field: &'static str, found: impl fmt::Debug, expected: impl Into<String>) -> CardError {
    CardError::Mismatch {
        field,
        found: format!("{found:?}"),
        expected: expected.into(),
    }
}

impl FusionCard {
    /// Whether a card's text is a fusion card (its `kind` is `fusion`), before parsing it whole.
    pub fn is_fusion(text: &[u8]) -> bool {
        #[derive(Deserialize)]
        struct Head {
            #[serde(default)]
            kind: Option<String>,
        }
        serde_json::from_slice::<Head>(text).is_ok_and(|h| h.kind.as_deref() == Some("fusion"))
    }

    /// Parses a fusion card (unknown fields are ignored).
    pub fn from_json(text: &[u8]) -> Result<FusionCard, serde_json::Error> {
        serde_json::from_slice(text)
    }

    /// Holds the card against what this build fuses: format 2, kind, task, the mean of MoCap
    /// and flow, a known flow, an early rule by the MoCap partial's k.
    pub fn check(self) -> Result<Fusion, CardError> {
        if self.format != CARD_FORMAT {
            return Err(mismatch("format", self.format, CARD_FORMAT.to_string()));
        }
        if self.kind != "fusion" {
            return Err(mismatch("kind", &self.kind, "\"fusion\""));
        }
        let task = Task::parse(&self.task)
            .ok_or_else(|| mismatch("task", &self.task, "one of [\"careful\", \"heavy\"]"))?;
        if self.rule != FUSION_RULE {
            return Err(mismatch("rule", &self.rule, format!("{FUSION_RULE:?}")));
        }
        if self.sources != ["mocap", "flow"] {
            return Err(mismatch("sources", &self.sources, "[\"mocap\", \"flow\"]"));
        }
        let flow = match &self.input.flow_method {
            None => FlowMethod::Farneback,
            Some(m) => FlowMethod::parse(m).map_err(|e| mismatch("input.flow_method", m, e))?,
        };
        let early = match &self.early {
            None => EarlyRule::never(),
            Some(e) => {
                check_early(e)?;
                if e.frames_of.as_deref().is_some_and(|f| f != "mocap") {
                    return Err(mismatch(
                        "early.frames_of",
                        &e.frames_of,
                        "\"mocap\" (the fused rule counts the MoCap partial's frames)",
                    ));
                }
                EarlyRule::by_frames(e.thresholds.clone())
            }
        };
        Ok(Fusion {
            task,
            flow,
            early,
            card: self,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn card() -> serde_json::Value {
        json!({"format": 2, "kind": "fusion", "name": "careful-fused-dis", "task": "careful",
               "rule": "mean", "sources": ["mocap", "flow"], "input": {"flow_method": "dis"},
               "early": {"rule": "confidence_by_frames", "frames_of": "mocap", "target_precision": 0.9,
                         "thresholds": [{"frames_max": 4, "threshold": null},
                                        {"frames_max": null, "threshold": 0.8}]},
               "scores": {"loso_test_accuracy": {"mean": 0.9, "std": 0.1}, "folds": 15}})
    }

    fn field_of(v: serde_json::Value) -> &'static str {
        let c: FusionCard = serde_json::from_value(v).unwrap();
        c.check().unwrap_err().field()
    }

    #[test]
    fn a_fusion_card_checks_and_gives_its_rule() {
        let text = serde_json::to_vec(&card()).unwrap();
        assert!(FusionCard::is_fusion(&text));
        assert!(!FusionCard::is_fusion(b"{\"kind\": \"lstm\"}"));
        let f = FusionCard::from_json(&text).unwrap().check().unwrap();
        assert_eq!((f.task, f.flow), (Task::Careful, FlowMethod::Dis));
        assert!(!f.early.fires(0.99, 4));
        assert!(f.early.fires(0.15, 5));
    }

    #[test]
    fn each_mismatch_names_its_field() {
        let set = |k: &str, v: serde_json::Value| {
            let mut c = card();
            c[k] = v;
            c
        };
        assert_eq!(field_of(set("format", json!(1))), "format");
        assert_eq!(field_of(set("task", json!("fragile"))), "task");
        assert_eq!(field_of(set("rule", json!("product"))), "rule");
        assert_eq!(
            field_of(set("sources", json!(["flow", "mocap"]))),
            "sources"
        );
        assert_eq!(
            field_of(set("input", json!({"flow_method": "lk"}))),
            "input.flow_method"
        );
        let mut c = card();
        c["early"]["frames_of"] = json!("flow");
        assert_eq!(field_of(c), "early.frames_of");
        let mut c = card();
        c["early"]["thresholds"][1]["threshold"] = json!(0.3);
        assert_eq!(field_of(c), "early.thresholds");
        let mut c = card();
        c["early"]["thresholds"][1]["frames_max"] = json!(9);
        assert_eq!(field_of(c), "early.thresholds");
    }
}
