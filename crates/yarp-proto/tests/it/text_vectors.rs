//! The text form against real YARP 3.5: what `yarp.Bottle.fromString` made of 1,516 lines
//! (`proto/vectors/text-parse.json`, written by `scripts/make_text_vectors.py` from the YARP
//! 3.5.0 Python bindings: hand-picked oddities and a seeded random sample). Both
//! `Bottle::parse_text` and the test oracle (`tests/it/oracle/`) are held to it, so the property
//! tests that compare the two (`tests/it/text_oracle.rs`) compare against something real YARP
//! agrees with.

use crate::oracle;

use serde_json::{json, Value as Json};
use std::path::PathBuf;
use yarp_proto::bottle::{Bottle, BottleLimits, Value};

/// Each line and YARP's values for it.
fn vectors() -> Vec<(String, Json)> {
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../proto/vectors/text-parse.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let file: Json = serde_json::from_str(&text).expect("text-parse.json is JSON");
    file["vectors"]
        .as_array()
        .expect("a vectors array")
        .iter()
        .map(|v| {
            (
                v["text"].as_str().expect("text").to_string(),
                v["values"].clone(),
            )
        })
        .collect()
}

/// Our values in the file's form: `[tag, value]` per element.
fn tree(b: &Bottle) -> Json {
    Json::Array(
        b.iter()
            .map(|v| match v {
                Value::Int32(x) => json!(["int32", x]),
                Value::Int64(x) => json!(["int64", x]),
                Value::Float64(x) if x.is_nan() => json!(["float64", "nan"]),
                Value::Float64(x) => json!(["float64", format!("{:016x}", x.to_bits())]),
                Value::String(s) => json!(["string", s]),
                Value::Vocab(w) => json!(["vocab", w.0]),
                Value::Blob(bytes) => json!(["blob", bytes]),
                Value::List(l) => json!(["list", tree(l)]),
                other => json!(["unexpected", format!("{other:?}")]),
            })
            .collect(),
    )
}

/// Every line on which `parse` disagrees with YARP, as a message.
fn disagreements(parse: impl Fn(&str) -> Bottle) -> Vec<String> {
    vectors()
        .into_iter()
        .filter_map(|(text, yarp)| {
            let ours = tree(&parse(&text));
            (ours != yarp).then(|| format!("{text:?}\n  YARP: {yarp}\n  ours: {ours}"))
        })
        .collect()
}

#[test]
fn the_file_holds_the_lines() {
    let v = vectors();
    assert_eq!(v.len(), 1516);
    assert_eq!(v[0].0, "1 2.5 hello (3 4) [ok] {1 2 255}");
}

#[test]
fn parse_text_reads_every_line_as_real_yarp_does() {
    let bad = disagreements(Bottle::parse_text);
    assert!(
        bad.is_empty(),
        "{} of 1516 lines differ, the first:\n{}",
        bad.len(),
        bad.iter().take(5).cloned().collect::<Vec<_>>().join("\n")
    );
}

#[test]
fn from_text_reads_every_line_as_real_yarp_does() {
    let bad =
        disagreements(|t| Bottle::from_text(t, &BottleLimits::default()).expect("within limits"));
    assert!(
        bad.is_empty(),
        "{}",
        bad.iter().take(5).cloned().collect::<Vec<_>>().join("\n")
    );
}

#[test]
fn the_oracle_reads_every_line_as_real_yarp_does() {
    let bad = disagreements(oracle::parse_text);
    assert!(
        bad.is_empty(),
        "{} of 1516 lines differ, the first:\n{}",
        bad.len(),
        bad.iter().take(5).cloned().collect::<Vec<_>>().join("\n")
    );
}
