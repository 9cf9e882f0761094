//! The experiment's trial table (`trial-sequence.csv`): for each of the 80 trials, the block,
//! the glass's weight and carefulness, where it starts (scale or shelf) and the shelf slot
//! (level, position, letter and number) it goes to or comes from.
//!
//! The table of the real protocol is embedded ([`Protocol::standard`]); [`Protocol::parse_csv`]
//! reads any table with the same columns, in any order.

use serde::{Deserialize, Serialize};
use std::fmt;

/// The glass's weight class.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Weight {
    /// The light glass.
    W1,
    /// The heavy glass.
    W2,
}

/// Whether the glass needs care (full to the brim) or not (empty).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Carefulness {
    /// Not careful: the glass is empty.
    NC,
    /// Careful: the glass is full of water.
    C,
}

/// Where the glass is at the start of a trial.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Start {
    /// On a shelf slot: the transport goes shelf → scale.
    Shelf,
    /// On the scale: the transport goes scale → shelf.
    Scale,
}

/// Which way the glass travels in a trial's transport.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    /// From the scale to the shelf slot (the glass starts on the scale).
    ScaleToShelf,
    /// From the shelf slot to the scale.
    ShelfToScale,
}

impl Start {
    /// The transport's direction for a glass starting here.
    pub fn direction(self) -> Direction {
        match self {
            Start::Scale => Direction::ScaleToShelf,
            Start::Shelf => Direction::ShelfToScale,
        }
    }
}

/// Shelf level.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShelfLevel {
    /// The lower level.
    Low,
    /// The upper level.
    High,
}

/// Position along the shelves, seen by the person: the left shelf holds `far_left` and `left`,
/// the right shelf `right` and `far_right`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShelfPosition {
    /// Outer slot of the left shelf.
    FarLeft,
    /// Inner slot of the left shelf.
    Left,
    /// Inner slot of the right shelf.
    Right,
    /// Outer slot of the right shelf.
    FarRight,
}

impl ShelfPosition {
    /// Lateral index from the person's left, 0..=3.
    pub fn index(self) -> usize {
        match self {
            ShelfPosition::FarLeft => 0,
            ShelfPosition::Left => 1,
            ShelfPosition::Right => 2,
            ShelfPosition::FarRight => 3,
        }
    }

    /// Whether the slot is on the right shelf.
    pub fn is_right(self) -> bool {
        matches!(self, ShelfPosition::Right | ShelfPosition::FarRight)
    }
}

/// One row of the trial table: the protocol's columns, and in a synthetic session the ground
/// truth of its phases.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Trial {
    /// Trial number, 1-based, in execution order.
    pub trial: u32,
    /// Block name (`Familiarization`, `Block 1 - repetition 1`, …).
    pub block: String,
    /// Weight class of the glass.
    pub weight: Weight,
    /// Whether the glass needs care.
    pub carefulness: Carefulness,
    /// Where the glass starts.
    pub start: Start,
    /// Level of the shelf slot.
    pub shelf_level: ShelfLevel,
    /// Position of the shelf slot.
    pub shelf_position: ShelfPosition,
    /// The letter on the slot.
    pub position_label: String,
    /// The slot's number (1..=8).
    pub position_number: u32,
    /// Ground truth of the phases (synthetic sessions; `None` in a protocol table).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth: Option<TrialTruth>,
}

/// Ground truth of one trial's phases, in seconds on the session clock (synthetic sessions).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrialTruth {
    /// The key press that starts the trial.
    pub key_press: f64,
    /// The hand leaves rest.
    pub reach_start: f64,
    /// The hand reaches the glass.
    pub reach_end: f64,
    /// The glass starts moving (speed leaves zero).
    pub transport_start: f64,
    /// The glass is set down (speed back to zero).
    pub transport_end: f64,
    /// Hand speed first exceeds 5 % of the transport peak (the paper's transport start).
    pub transport_start_5pc: f64,
    /// Hand speed last exceeds 5 % of the transport peak (the paper's transport end).
    pub transport_end_5pc: f64,
    /// The hand leaves the glass.
    pub return_start: f64,
    /// The hand is back at rest.
    pub return_end: f64,
    /// The key press of the next trial (end of this one).
    pub next_key_press: f64,
    /// Straight-line distance of the transport, mm.
    pub transport_path_mm: f64,
}

impl TrialTruth {
    /// The transport duration as the paper measures it (5 % of peak speed on both sides).
    pub fn transport_duration(&self) -> f64 {
        self.transport_end_5pc - self.transport_start_5pc
    }
}

impl Trial {
    /// Whether this trial belongs to the familiarisation block (excluded from training).
    pub fn is_familiarization(&self) -> bool {
        self.block.eq_ignore_ascii_case("familiarization")
            || self.block.eq_ignore_ascii_case("familiarisation")
    }

    /// The carefulness label as a boolean.
    pub fn careful(&self) -> bool {
        self.carefulness == Carefulness::C
    }

    /// The weight label as a boolean.
    pub fn heavy(&self) -> bool {
        self.weight == Weight::W2
    }

    /// Which way the glass travels.
    pub fn direction(&self) -> Direction {
        self.start.direction()
    }
}

/// Why a trial table could not be read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProtocolError {
    /// The file (or `<embedded>`).
    pub file: String,
    /// 1-based line.
    pub line: usize,
    /// What is wrong, naming the column.
    pub detail: String,
}

impl fmt::Display for ProtocolError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} line {}: {}", self.file, self.line, self.detail)
    }
}

impl std::error::Error for ProtocolError {}

/// The trial table.
#[derive(Clone, Debug, PartialEq)]
pub struct Protocol {
    /// Trials in execution order.
    pub trials: Vec<Trial>,
}

/// The columns of `trial-sequence.csv`.
pub const COLUMNS: [&str; 9] = [
    "trial",
    "block",
    "weight",
    "carefulness",
    "start",
    "shelf_level",
    "shelf_position",
    "position_label",
    "position_number",
];

const STANDARD_CSV: &str = include_str!("trial-sequence.csv");

/// One row of the table as text, by header name; converted with messages naming the column.
#[derive(Deserialize)]
struct RawTrial {
    trial: String,
    block: String,
    weight: String,
    carefulness: String,
    start: String,
    shelf_level: String,
    shelf_position: String,
    position_label: String,
    position_number: String,
}

impl RawTrial {
    fn to_trial(&self) -> Result<Trial, String> {
        fn bad(column: &str, cell: &str, want: &str) -> String {
            format!("column {column} {cell:?} is not {want}")
        }
        let trial: u32 = self
            .trial
            .parse()
            .map_err(|_| bad("trial", &self.trial, "a trial number"))?;
        let weight = label(&self.weight).ok_or_else(|| bad("weight", &self.weight, "W1 or W2"))?;
        let carefulness = label(&self.carefulness)
            .ok_or_else(|| bad("carefulness", &self.carefulness, "NC or C"))?;
        let start =
            label(&self.start).ok_or_else(|| bad("start", &self.start, "shelf or scale"))?;
        let shelf_level = label(&self.shelf_level)
            .ok_or_else(|| bad("shelf_level", &self.shelf_level, "low or high"))?;
        let shelf_position = label(&self.shelf_position).ok_or_else(|| {
            bad(
                "shelf_position",
                &self.shelf_position,
                "far_left, left, right or far_right",
            )
        })?;
        let position_number: u32 = self
            .position_number
            .parse()
            .ok()
            .filter(|p| (1..=8).contains(p))
            .ok_or_else(|| {
                bad(
                    "position_number",
                    &self.position_number,
                    "a slot number 1..=8",
                )
            })?;
        Ok(Trial {
            trial,
            block: self.block.clone(),
            weight,
            carefulness,
            start,
            shelf_level,
            shelf_position,
            position_label: self.position_label.clone(),
            position_number,
            truth: None,
        })
    }
}

impl Protocol {
    /// The 80-trial protocol of the experiment.
    pub fn standard() -> Protocol {
        Protocol::parse_csv(STANDARD_CSV, "<embedded trial-sequence.csv>")
            .expect("the embedded trial table is valid")
    }

    /// Reads a trial table file.
    pub fn read(path: &std::path::Path) -> Result<Protocol, ProtocolError> {
        let text = std::fs::read_to_string(path).map_err(|e| ProtocolError {
            file: path.display().to_string(),
            line: 0,
            detail: e.to_string(),
        })?;
        Protocol::parse_csv(&text, &path.display().to_string())
    }

    /// Parses a trial table; `file` only names it in errors. Columns are found by their header
    /// names (any order, extra columns ignored); cells are trimmed; blank lines are skipped.
    pub fn parse_csv(text: &str, file: &str) -> Result<Protocol, ProtocolError> {
        let err = |line: u64, detail: String| ProtocolError {
            file: file.to_string(),
            line: line as usize,
            detail,
        };
        let mut reader = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .flexible(false)
            .from_reader(text.as_bytes());
        let headers = reader.headers().map_err(|e| err(1, e.to_string()))?.clone();
        if headers.iter().all(str::is_empty) {
            return Err(err(1, "empty file".into()));
        }
        for col in COLUMNS {
            if !headers.iter().any(|h| h == col) {
                return Err(err(1, format!("header has no column {col:?}")));
            }
        }
        let mut trials: Vec<Trial> = Vec::new();
        for record in reader.records() {
            let record = record.map_err(|e| {
                let line = e.position().map_or(0, |p| p.line());
                match e.kind() {
                    csv::ErrorKind::UnequalLengths {
                        len, expected_len, ..
                    } => err(
                        line,
                        format!("{len} columns, the header has {expected_len}"),
                    ),
                    _ => err(line, e.to_string()),
                }
            })?;
            let line = record.position().map_or(0, |p| p.line());
            if record.iter().all(str::is_empty) {
                continue;
            }
            let row: RawTrial = record
                .deserialize(Some(&headers))
                .map_err(|e| err(line, e.to_string()))?;
            let trial = row.to_trial().map_err(|detail| err(line, detail))?;
            if let Some(prev) = trials.last() {
                if trial.trial <= prev.trial {
                    return Err(err(
                        line,
                        format!(
                            "column trial {:?} is not greater than the previous trial number",
                            row.trial
                        ),
                    ));
                }
            }
            trials.push(trial);
        }
        if trials.is_empty() {
            return Err(err(2, "no trials".into()));
        }
        Ok(Protocol { trials })
    }

    /// Keeps only the trials whose numbers are in `numbers` (in table order).
    pub fn select(&self, numbers: &[u32]) -> Protocol {
        Protocol {
            trials: self
                .trials
                .iter()
                .filter(|t| numbers.contains(&t.trial))
                .cloned()
                .collect(),
        }
    }
}

/// A label cell (`W1`, `NC`, `shelf`, `far_left`, …) read through the label's serde name, so
/// that the trial table and `session.toml` spell every label the same way.
fn label<T: serde::de::DeserializeOwned>(cell: &str) -> Option<T> {
    use serde::de::IntoDeserializer;
    let cell: serde::de::value::StrDeserializer<'_, serde::de::value::Error> =
        cell.into_deserializer();
    T::deserialize(cell).ok()
}

/// Parses a trial selection such as `17-24,40,77-80`.
pub fn parse_selection(text: &str) -> Result<Vec<u32>, String> {
    let mut out = Vec::new();
    for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let (a, b) = part.split_once('-').unwrap_or((part, part));
        let a: u32 = a
            .trim()
            .parse()
            .map_err(|_| format!("{part:?} is not a trial number or range"))?;
        let b: u32 = b
            .trim()
            .parse()
            .map_err(|_| format!("{part:?} is not a trial number or range"))?;
        if a > b || b - a > 10_000 {
            return Err(format!("{part:?} is not an ascending range"));
        }
        out.extend(a..=b);
    }
    if out.is_empty() {
        return Err("empty trial selection".into());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_standard_protocol_is_balanced() {
        let p = Protocol::standard();
        assert_eq!(p.trials.len(), 80);
        let main: Vec<_> = p
            .trials
            .iter()
            .filter(|t| !t.is_familiarization())
            .collect();
        assert_eq!(main.len(), 64);
        for w in [Weight::W1, Weight::W2] {
            for c in [Carefulness::NC, Carefulness::C] {
                let n = main
                    .iter()
                    .filter(|t| t.weight == w && t.carefulness == c)
                    .count();
                assert_eq!(n, 16, "{w:?} {c:?}");
            }
        }
    }

    #[test]
    fn errors_name_line_and_column() {
        let bad = "trial,block,weight,carefulness,start,shelf_level,shelf_position,position_label,position_number\n1,F,W1,NC,shelf,low,far_right,Z,8\n2,F,W3,NC,shelf,low,far_right,Z,8\n";
        let e = Protocol::parse_csv(bad, "t.csv").unwrap_err();
        assert_eq!(
            e.to_string(),
            "t.csv line 3: column weight \"W3\" is not W1 or W2"
        );
        let e = Protocol::parse_csv("trial,block\n", "t.csv").unwrap_err();
        assert!(e.to_string().contains("no column \"weight\""));
    }

    #[test]
    fn selections() {
        assert_eq!(parse_selection("1-3,7").unwrap(), vec![1, 2, 3, 7]);
        assert!(parse_selection("3-1").is_err());
        assert!(parse_selection("x").is_err());
        assert_eq!(Protocol::standard().select(&[17, 18]).trials.len(), 2);
    }
}
