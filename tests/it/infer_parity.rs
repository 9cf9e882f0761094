//! The shipped models through ONNX Runtime against PyTorch: every `models/*.parity.json`
//! (written by `scripts/train.py` from PyTorch's own outputs) run through `careful::infer`, and
//! each probability within the file's tolerance (≤ 1e-5, `docs/models.md` "Parity vectors").
//!
//! The folder is `CAREFUL_MODELS_DIR` when set, else the repository's `models/`. A folder without
//! models fails these tests: once models are shipped, their absence is a regression.
//!
//! The calibration (format-2 cards) against the Python side's numbers: each parity file's
//! `calibration` cases (raw P and k of real validation rows, and the calibrated P `train.py`
//! computed) through the card's calibrator, and the engine's answers against the raw graph
//! output calibrated here by the contract's formula, written out in this file.
//!
//! Also here: cards that do not match the feature code's input are refused naming the field,
//! and a missing ONNX Runtime library is a clear error, not a panic (in a child process, where
//! no library has been loaded yet).

use careful::features::{InputLayout, ModelInput};
use careful::flow::FlowMethod;
use careful::infer::{
    card_files, fusion_card_files, CardError, InferError, Kind, ModelCard, Models, Runtime,
};
use careful::kinematics::Features;
use careful::pipeline::FeatureFrame;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The contract's tolerance; a parity file may be stricter, never looser.
const TOLERANCE: f64 = 1e-5;

fn models_dir() -> PathBuf {
    match std::env::var_os("CAREFUL_MODELS_DIR") {
        Some(d) if !d.is_empty() => PathBuf::from(d),
        _ => Path::new(env!("CARGO_MANIFEST_DIR")).join("models"),
    }
}

/// The cards of the models folder; fails when there are none.
/// The shipped cards a camera path computing `flow` loads: the MoCap ones and that flow's.
fn cards_for(flow: FlowMethod) -> Vec<PathBuf> {
    shipped_cards()
        .into_iter()
        .filter(|c| {
            let card = ModelCard::from_json(&std::fs::read(c).unwrap()).unwrap();
            card.flow_method().is_none_or(|m| m == flow)
        })
        .collect()
}

fn shipped_cards() -> Vec<PathBuf> {
    let dir = models_dir();
    let cards = card_files(&dir).unwrap_or_else(|e| panic!("{e}"));
    assert!(
        !cards.is_empty(),
        "{}: no model cards. The models are shipped in models/ (or point CAREFUL_MODELS_DIR at a \
         folder scripts/train.py wrote); without them the service has nothing to run",
        dir.display()
    );
    cards
}

fn runtime() -> Runtime {
    Runtime::from_env().unwrap_or_else(|e| panic!("{e}"))
}

#[derive(Debug, Deserialize)]
struct Tensor {
    shape: Vec<usize>,
    data: Vec<f32>,
}

#[derive(Debug, Deserialize)]
struct Case {
    name: String,
    inputs: BTreeMap<String, Tensor>,
    probabilities: Tensor,
}

#[derive(Debug, Deserialize)]
struct Parity {
    format: u32,
    model: String,
    tolerance: f64,
    cases: Vec<Case>,
    /// Format-2 models: raw and calibrated P of validation rows (`k`: frames; null: the final).
    #[serde(default)]
    calibration: Vec<CalibrationCase>,
}

#[derive(Debug, Deserialize)]
struct CalibrationCase {
    k: Option<usize>,
    p_raw: f64,
    p_calibrated: f64,
}

/// The contract's calibration, written independently of `careful::infer::calibration`: on the
/// odds, `p' / (1 − p') = (p / (1 − p))^a · e^b`, p clipped to [1e-6, 1 − 1e-6].
fn platt(p: f64, a: f64, b: f64) -> f64 {
    let p = p.clamp(1e-6, 1.0 - 1e-6);
    let odds = (p / (1.0 - p)).powf(a) * b.exp();
    odds / (1.0 + odds)
}

/// The card JSON's scaling for a partial after `k` frames (`Some`) or the final (`None`);
/// identity when the card has none (format 1).
fn card_platt(card: &serde_json::Value, k: Option<usize>) -> (f64, f64) {
    let cal = &card["calibration"];
    let ab = |v: &serde_json::Value| (v["a"].as_f64().unwrap(), v["b"].as_f64().unwrap_or(0.0));
    if card["format"] == 1 || cal.is_null() {
        return (1.0, 0.0);
    }
    match k {
        None => cal
            .get("final")
            .filter(|f| !f.is_null())
            .map_or((1.0, 0.0), ab),
        Some(k) => cal["partial"]
            .as_array()
            .and_then(|b| {
                b.iter().find(|b| {
                    b["frames_max"].is_null() || k as u64 <= b["frames_max"].as_u64().unwrap()
                })
            })
            .map_or((1.0, 0.0), ab),
    }
}

#[test]
fn calibration_gives_the_python_sides_numbers() {
    let mut checked = 0;
    let mut worst = 0.0f64;
    for card_path in shipped_cards() {
        let card: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&card_path).unwrap()).unwrap();
        let parity: Parity =
            serde_json::from_slice(&std::fs::read(parity_path(&card_path)).unwrap()).unwrap();
        let model = ModelCard::from_json(&std::fs::read(&card_path).unwrap()).unwrap();
        model.check().unwrap();
        let cal = model.calibrator();
        if card["format"] == 1 {
            assert!(cal.is_identity(), "{}", card_path.display());
        }
        for c in &parity.calibration {
            let got = match c.k {
                Some(k) => cal.partial(c.p_raw, k),
                None => cal.final_answer(c.p_raw),
            };
            let (a, b) = card_platt(&card, c.k);
            let here = platt(c.p_raw, a, b);
            let d = (got - c.p_calibrated)
                .abs()
                .max((here - c.p_calibrated).abs());
            worst = worst.max(d);
            assert!(
                d <= 1e-9,
                "{} k {:?}: p_raw {} → ours {got}, by the formula {here}, Python {}",
                card_path.display(),
                c.k,
                c.p_raw,
                c.p_calibrated
            );
            checked += 1;
        }
    }
    println!("{checked} calibration cases, worst |ours − Python| {worst:e}");
    if shipped_cards().iter().any(|c| {
        ModelCard::from_json(&std::fs::read(c).unwrap())
            .unwrap()
            .format
            == 2
    }) {
        assert!(checked > 0, "format-2 cards without calibration cases");
    }
}

fn parity_path(card: &Path) -> PathBuf {
    let stem = card.file_stem().unwrap().to_str().unwrap();
    card.with_file_name(format!("{stem}.parity.json"))
}

/// The feature frames of row `row` of a `[batch, time, 4]` tensor, its first `len` frames.
fn frames_of(features: &Tensor, row: usize, len: usize) -> Vec<FeatureFrame> {
    let time = features.shape[1];
    (0..len)
        .map(|k| {
            let v = &features.data[(row * time + k) * 4..(row * time + k) * 4 + 4];
            FeatureFrame {
                t: k as f64 / 22.0,
                // f32 → f64 → f32 is exact: the input rebuilt is the one PyTorch saw.
                features: Features {
                    speed: f64::from(v[0]),
                    curvature: f64::from(v[1]),
                    radius: f64::from(v[2]),
                    angular_velocity: f64::from(v[3]),
                },
            }
        })
        .collect()
}

/// The case's rows as the service builds them: `ModelInput::fixed` for the CNN-LSTM (32 frames
/// re-sampled to 32 is the identity), and for the LSTM the real frames (the mask's ones) as
/// `variable` when the case is unpadded, `padded` when it is padded to 132, and `variable`
/// (padded by `predict_batch` to the longest) otherwise.
fn service_inputs(kind: Kind, case: &Case) -> Vec<ModelInput> {
    let f = &case.inputs["features"];
    let (batch, time) = (f.shape[0], f.shape[1]);
    (0..batch)
        .map(|r| match kind {
            Kind::CnnLstm => {
                let m = ModelInput::fixed(&frames_of(f, r, time)).unwrap();
                assert_eq!(m.values(), &f.data[r * time * 4..(r + 1) * time * 4]);
                m
            }
            Kind::Lstm => {
                let mask = &case.inputs["mask"].data[r * time..(r + 1) * time];
                let len = mask.iter().filter(|&&v| v == 1.0).count();
                assert!(
                    mask[..len].iter().all(|&v| v == 1.0) && mask[len..].iter().all(|&v| v == 0.0),
                    "case {}: padding only at the end",
                    case.name
                );
                let frames = frames_of(f, r, len);
                if time == 132 && len < 132 {
                    ModelInput::padded(&frames).unwrap()
                } else {
                    ModelInput::variable(&frames).unwrap()
                }
            }
        })
        .collect()
}

#[test]
fn every_shipped_model_gives_pytorchs_probabilities() {
    let cards = shipped_cards();
    let dir = models_dir();
    let mut sets = shipped_model_sets(&dir);
    let mut seen = std::collections::BTreeSet::new();
    let mut worst = 0.0f64;
    let mut checked = 0usize;
    for model in sets.iter_mut().flat_map(|m| m.iter_mut()) {
        let card_path = model.card_path().to_path_buf();
        if !seen.insert(card_path.clone()) {
            continue; // a MoCap model, in the set of each flow
        }
        let path = parity_path(&card_path);
        let text = std::fs::read(&path).unwrap_or_else(|e| {
            panic!(
                "{}: {e} (every model ships its parity vectors)",
                path.display()
            )
        });
        let parity: Parity =
            serde_json::from_slice(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert_eq!(parity.format, 1, "{}", path.display());
        assert_eq!(
            parity.model,
            model.card().file,
            "{}: `model`",
            path.display()
        );
        assert!(
            parity.tolerance > 0.0 && parity.tolerance <= TOLERANCE,
            "{}: tolerance {} (the contract is at most {TOLERANCE})",
            path.display(),
            parity.tolerance
        );
        assert!(!parity.cases.is_empty(), "{}: no cases", path.display());
        let kind = model.spec().kind;
        for case in &parity.cases {
            let at = format!("{} case {}", path.display(), case.name);
            let f = &case.inputs["features"];
            assert_eq!(f.shape.len(), 3, "{at}: features shape");
            let shape = [f.shape[0], f.shape[1], f.shape[2]];
            let mask = case.inputs.get("mask").map(|m| {
                assert_eq!(m.shape, [shape[0], shape[1]], "{at}: mask shape");
                &m.data[..]
            });
            assert_eq!(mask.is_some(), kind == Kind::Lstm, "{at}: inputs");
            // The tensors exactly as PyTorch got them.
            let got = model
                .run(&f.data, shape, mask)
                .unwrap_or_else(|e| panic!("{at}: {e}"));
            let want = &case.probabilities;
            assert_eq!(want.shape, [shape[0], 2], "{at}: probabilities shape");
            assert_eq!(got.data.len(), want.data.len(), "{at}");
            for (i, (g, w)) in got.data.iter().zip(&want.data).enumerate() {
                let d = (f64::from(*g) - f64::from(*w)).abs();
                worst = worst.max(d);
                assert!(
                    d <= parity.tolerance,
                    "{at}: element {i}: ort {g}, torch {w}, |Δ| {d:e} > {}",
                    parity.tolerance
                );
            }
            // The same rows as the service builds them, through predict_batch.
            let inputs = service_inputs(kind, case);
            let p = model
                .predict_batch(&inputs)
                .unwrap_or_else(|e| panic!("{at}: {e}"));
            for (r, p) in p.iter().enumerate() {
                let w = f64::from(want.data[r * 2 + 1]);
                assert!(
                    (p - w).abs() <= parity.tolerance,
                    "{at}: row {r} through ModelInput: ort {p}, torch {w}"
                );
            }
            if shape[0] == 1 {
                let one = model.predict(&inputs[0]).unwrap();
                assert!(
                    (one - f64::from(want.data[1])).abs() <= parity.tolerance,
                    "{at}"
                );
            }
            checked += 1;
        }
    }
    assert_eq!(seen.len(), cards.len(), "every card's model was checked");
    println!(
        "{} models, {checked} parity cases, worst |ort − torch| {worst:e}",
        seen.len()
    );
}

/// The shipped models for each flow method the folder has flow models for (a camera path of
/// one flow loads only that flow's models; the MoCap models come in every set).
fn shipped_model_sets(dir: &Path) -> Vec<Models> {
    let sets: Vec<Models> = FlowMethod::ALL
        .into_iter()
        .filter_map(|method| match Models::load_for(dir, method) {
            Ok(m) => Some(m),
            Err(InferError::NoFlowModels { .. }) => None,
            Err(e) => panic!("{e}"),
        })
        .collect();
    assert!(!sets.is_empty(), "no models in {}", dir.display());
    sets
}

/// The LSTM's partial answers with the state carried from call to call (only the new frames fed)
/// against PyTorch: the unpadded parity cases of a model are prefixes of one transport (1, 5,
/// half, all of its frames), so feeding that transport's prefixes in order, frame by frame and
/// then in jumps, must give PyTorch's probability at each stored length, and the whole-prefix
/// answer at every length. An unrelated input in between starts from a zero state again.
#[test]
fn lstm_partials_with_carried_state_give_pytorchs_probabilities() {
    let dir = models_dir();
    let mut sets = shipped_model_sets(&dir);
    let mut seen = std::collections::BTreeSet::new();
    let mut lstms = 0;
    for model in sets.iter_mut().flat_map(|m| m.iter_mut()) {
        if model.spec().kind != Kind::Lstm || !seen.insert(model.card_path().to_path_buf()) {
            continue;
        }
        lstms += 1;
        let card_path = model.card_path().to_path_buf();
        assert!(
            model.carries_state(),
            "{}: the shipped LSTMs carry their state (scripts/upgrade_models.py upgrades older ones)",
            card_path.display()
        );
        let path = parity_path(&card_path);
        let parity: Parity = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        let unpadded: Vec<&Case> = parity
            .cases
            .iter()
            .filter(|c| c.name.ends_with("_unpadded"))
            .collect();
        let longest = unpadded
            .iter()
            .max_by_key(|c| c.inputs["features"].shape[1])
            .expect("unpadded cases");
        let n = longest.inputs["features"].shape[1];
        let frames = frames_of(&longest.inputs["features"], 0, n);
        let torch_at: BTreeMap<usize, f64> = unpadded
            .iter()
            .map(|c| {
                let t = c.inputs["features"].shape[1];
                assert_eq!(
                    c.inputs["features"].data[..],
                    longest.inputs["features"].data[..t * 4],
                    "{}: case {} is a prefix of {}",
                    path.display(),
                    c.name,
                    longest.name
                );
                (t, f64::from(c.probabilities.data[1]))
            })
            .collect();
        let other =
            ModelInput::variable(&frames_of(&longest.inputs["features"], 0, 1)[..]).unwrap();
        for step in [1usize, 3, 7] {
            // Something else first: the carried state must not leak into this transport.
            let shifted: Vec<FeatureFrame> = frames
                .iter()
                .map(|f| FeatureFrame {
                    features: Features {
                        speed: f.features.speed * 1.5 + 40.0,
                        ..f.features
                    },
                    ..*f
                })
                .collect();
            model
                .predict_partial(&ModelInput::variable(&shifted).unwrap())
                .unwrap();
            let mut t = 0;
            while t < n {
                t = (t + step).min(n);
                let input = ModelInput::variable(&frames[..t]).unwrap();
                let carried = model.predict_partial(&input).unwrap();
                let whole = model.predict(&input).unwrap();
                assert!(
                    (carried - whole).abs() <= parity.tolerance,
                    "{}: step {step}, {t} frames: carried {carried}, whole prefix {whole}",
                    path.display()
                );
                if let Some(w) = torch_at.get(&t) {
                    assert!(
                        (carried - w).abs() <= parity.tolerance,
                        "{}: step {step}, {t} frames: carried {carried}, torch {w}",
                        path.display()
                    );
                }
                // Asked again, the same answer without a call on nothing.
                assert_eq!(model.predict_partial(&input).unwrap(), carried);
            }
            model.predict_partial(&other).unwrap();
        }
    }
    assert!(lstms > 0, "no LSTM models in {}", dir.display());
}

/// A copy of one shipped model (card and ONNX file) in a folder of its own, with the card's
/// JSON changed by `edit`.
fn copy_model(card: &Path, to: &Path, edit: impl FnOnce(&mut serde_json::Value)) -> PathBuf {
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(card).unwrap()).unwrap();
    let file = v["file"].as_str().unwrap().to_string();
    std::fs::copy(card.with_file_name(&file), to.join(&file)).unwrap();
    edit(&mut v);
    let dest = to.join(card.file_name().unwrap());
    std::fs::write(&dest, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
    dest
}

/// A change to a card's JSON.
type CardEdit = Box<dyn FnOnce(&mut serde_json::Value)>;

fn refused_field(
    rt: &Runtime,
    card: &Path,
    edit: impl FnOnce(&mut serde_json::Value),
) -> (String, String) {
    let tmp = tempfile::tempdir().unwrap();
    let dest = copy_model(card, tmp.path(), edit);
    let e = match Models::load_with(rt, tmp.path()) {
        Err(e) => e,
        Ok(_) => panic!("a mismatched card was accepted"),
    };
    let msg = e.to_string();
    let InferError::Card { path, source } = &e else {
        panic!("expected a refused card, got: {e}");
    };
    assert_eq!(path, &dest, "the error names the card");
    assert!(msg.contains(&dest.display().to_string()), "{msg}");
    assert!(msg.contains(source.field()), "{msg}");
    (source.field().to_string(), msg)
}

#[test]
fn flow_models_serve_only_the_flow_they_were_trained_on() {
    let rt = runtime();
    let card_of = |source: &str, kind: &str| {
        shipped_cards().into_iter().find(|c| {
            let card = ModelCard::from_json(&std::fs::read(c).unwrap()).unwrap();
            card.source == source && card.kind == kind && card.input.flow_method.is_none()
        })
    };
    let (Some(flow), Some(mocap)) = (card_of("flow", "cnn_lstm"), card_of("mocap", "cnn_lstm"))
    else {
        panic!("the shipped models have a flow and a MoCap CNN-LSTM");
    };
    let sources_and_flows = |models: &Models| -> Vec<(String, Option<FlowMethod>)> {
        let mut v: Vec<_> = models
            .iter()
            .map(|m| (m.spec().source.to_string(), m.card().flow_method()))
            .collect();
        v.sort_by_key(|(s, _)| s.clone());
        v
    };

    // A card without the field is Farneback's; one saying dis serves a DIS camera path only.
    let tmp = tempfile::tempdir().unwrap();
    copy_model(&mocap, tmp.path(), |_| {});
    copy_model(&flow, tmp.path(), |v| {
        v["input"]["flow_method"] = "dis".into();
    });
    let dis = Models::load_with_for(&rt, tmp.path(), FlowMethod::Dis).unwrap();
    assert_eq!(
        sources_and_flows(&dis),
        [
            ("flow".to_string(), Some(FlowMethod::Dis)),
            ("mocap".to_string(), None)
        ]
    );
    // For Farneback the folder has flow models of another flow only: refused, saying which.
    let e = Models::load_with_for(&rt, tmp.path(), FlowMethod::Farneback).unwrap_err();
    assert!(matches!(e, InferError::NoFlowModels { .. }), "{e}");
    let msg = e.to_string();
    assert!(msg.contains("dis flow") && msg.contains("--flow"), "{msg}");

    // Both sets in one folder: each camera path gets its own, no duplicate.
    let both = tempfile::tempdir().unwrap();
    copy_model(&mocap, both.path(), |_| {});
    copy_model(&flow, both.path(), |_| {});
    let dis_card = copy_model(&flow, tmp.path(), |v| {
        v["input"]["flow_method"] = "dis".into();
    });
    std::fs::copy(&dis_card, both.path().join("dis-copy.json")).unwrap();
    for method in FlowMethod::ALL {
        let models = Models::load_with_for(&rt, both.path(), method).unwrap();
        assert_eq!(
            sources_and_flows(&models),
            [
                ("flow".to_string(), Some(method)),
                ("mocap".to_string(), None)
            ]
        );
    }

    // An unknown flow, or a flow on a MoCap card, is refused naming the field.
    let (field, msg) = refused_field(&rt, &flow, |v| {
        v["input"]["flow_method"] = "lucas_kanade".into();
    });
    assert_eq!(field, "input.flow_method", "{msg}");
    let (field, msg) = refused_field(&rt, &mocap, |v| {
        v["input"]["flow_method"] = "dis".into();
    });
    assert_eq!(field, "input.flow_method", "{msg}");
}

#[test]
fn a_card_that_does_not_match_the_input_is_refused_naming_the_field() {
    let cards = cards_for(FlowMethod::Farneback);
    let rt = runtime();
    let by_kind = |kind: &str| {
        cards.iter().find(|c| {
            let card = ModelCard::from_json(&std::fs::read(c).unwrap()).unwrap();
            card.kind == kind
        })
    };
    let card = by_kind("lstm")
        .or_else(|| by_kind("cnn_lstm"))
        .unwrap()
        .clone();
    let lstm = ModelCard::from_json(&std::fs::read(&card).unwrap())
        .unwrap()
        .kind
        == "lstm";

    // Unchanged, and with a field from a later train.py: loads.
    {
        let tmp = tempfile::tempdir().unwrap();
        copy_model(&card, tmp.path(), |v| {
            v["a_later_field"] = serde_json::json!({"x": [1, 2]})
        });
        let models = Models::load_with(&rt, tmp.path()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(models.len(), 1);
    }
    let swapped = serde_json::json!(["speed", "radius", "curvature", "angular_velocity"]);
    let cases: Vec<(&str, CardEdit)> = vec![
        (
            "input.layout",
            Box::new(move |v| {
                v["input"]["layout"] = (if lstm { "fixed32" } else { "padded132" }).into()
            }),
        ),
        (
            "input.features",
            Box::new(move |v| v["input"]["features"] = swapped),
        ),
        (
            "input.frames",
            Box::new(|v| v["input"]["frames"] = 64.into()),
        ),
        (
            "input.rate_hz",
            Box::new(|v| v["input"]["rate_hz"] = 30.0.into()),
        ),
        (
            "input.names",
            Box::new(|v| v["input"]["names"] = serde_json::json!(["x"])),
        ),
        (
            "onnx_sha256",
            Box::new(|v| v["onnx_sha256"] = "00".repeat(32).into()),
        ),
    ];
    for (field, edit) in cases {
        let (got, msg) = refused_field(&rt, &card, edit);
        assert_eq!(got, field, "{msg}");
        println!("{msg}");
    }

    // A card whose graph is of another kind: the card checks, the graph's inputs do not.
    if let (Some(a), Some(b)) = (by_kind("cnn_lstm"), by_kind("lstm")) {
        let tmp = tempfile::tempdir().unwrap();
        let lstm_card = ModelCard::from_json(&std::fs::read(b).unwrap()).unwrap();
        std::fs::copy(
            b.with_file_name(&lstm_card.file),
            tmp.path().join(&lstm_card.file),
        )
        .unwrap();
        copy_model(a, tmp.path(), |v| {
            v["file"] = lstm_card.file.clone().into();
            v["onnx_sha256"] = lstm_card.onnx_sha256.clone().into();
        });
        let e = Models::load_with(&rt, tmp.path()).unwrap_err();
        assert!(matches!(e, InferError::Graph { .. }), "{e}");
        assert!(e.to_string().contains("inputs"), "{e}");
    }

    // A folder without cards says how to get models.
    let empty = tempfile::tempdir().unwrap();
    let e = Models::load_with(&rt, empty.path()).unwrap_err();
    assert!(matches!(e, InferError::NoModels { .. }), "{e}");
    assert!(e.to_string().contains("scripts/train.py"), "{e}");

    // A model fed the other form is an error, not a wrong answer.
    let mut models = Models::load(&models_dir()).unwrap();
    let m = models.iter_mut().next().unwrap();
    let frames = frames_of(
        &Tensor {
            shape: vec![1, 40, 4],
            data: (0..160).map(|i| i as f32 * 0.01).collect(),
        },
        0,
        40,
    );
    let other = match m.spec().layout() {
        InputLayout::Fixed32 => ModelInput::padded(&frames).unwrap(),
        InputLayout::Padded132 => ModelInput::fixed(&frames).unwrap(),
    };
    let e = m.predict(&other).unwrap_err();
    assert!(matches!(e, InferError::Input { .. }), "{e}");
}

#[test]
fn a_format2_card_is_refused_naming_the_field_and_roles_are_one_per_task_and_source() {
    let rt = runtime();
    let cards = cards_for(FlowMethod::Farneback);
    let find = |kind: &str, role: &str| {
        cards.iter().find(|c| {
            let v: serde_json::Value = serde_json::from_slice(&std::fs::read(c).unwrap()).unwrap();
            v["format"] == 2 && v["kind"] == kind && v["role"][role] == true
        })
    };
    let (Some(lstm), Some(final_card)) = (find("lstm", "partials"), find("cnn_lstm", "final"))
    else {
        println!("no format-2 cards with both roles here: nothing to check");
        return;
    };
    let cases: Vec<(&Path, &str, CardEdit)> = vec![
        (
            lstm,
            "role",
            Box::new(|v| v["role"] = serde_json::Value::Null),
        ),
        (
            lstm,
            "calibration",
            Box::new(|v| v["calibration"] = serde_json::Value::Null),
        ),
        (
            lstm,
            "calibration.method",
            Box::new(|v| v["calibration"]["method"] = "isotonic".into()),
        ),
        (
            lstm,
            "calibration.partial",
            Box::new(|v| {
                let last = v["calibration"]["partial"]
                    .as_array_mut()
                    .unwrap()
                    .pop()
                    .unwrap();
                v["calibration"]["partial"]
                    .as_array_mut()
                    .unwrap()
                    .insert(0, last);
            }),
        ),
        (
            lstm,
            "calibration.partial",
            Box::new(|v| v["calibration"]["partial"][1]["a"] = (-1.0).into()),
        ),
        (
            lstm,
            "early.thresholds",
            Box::new(|v| v["early"]["thresholds"][0]["threshold"] = 0.2.into()),
        ),
        (
            lstm,
            "early.rule",
            Box::new(|v| v["early"]["rule"] = "teaser".into()),
        ),
        (
            final_card,
            "calibration.final",
            Box::new(|v| v["calibration"]["final"] = serde_json::Value::Null),
        ),
        (
            final_card,
            "role.partials",
            Box::new(|v| v["role"]["partials"] = true.into()),
        ),
    ];
    for (card, field, edit) in cases {
        let (got, msg) = refused_field(&rt, card, edit);
        assert_eq!(got, field, "{msg}");
        println!("{msg}");
    }
    // Two final models for one task and source: refused, naming both cards.
    let tmp = tempfile::tempdir().unwrap();
    let a = copy_model(final_card, tmp.path(), |_| {});
    let b = copy_model(lstm, tmp.path(), |v| {
        v["role"]["final"] = true.into();
        v["calibration"]["final"] = serde_json::json!({"a": 1.0, "b": 0.0});
    });
    let e = Models::load_with(&rt, tmp.path()).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, InferError::DuplicateRole { .. }), "{msg}");
    assert!(
        msg.contains(&a.display().to_string()) && msg.contains(&b.display().to_string()),
        "{msg}"
    );
    assert!(msg.contains("final"), "{msg}");
}

#[test]
fn a_card_check_is_pure_and_names_the_field_without_models() {
    // Independent of the models folder: the docs' example card, then its layout changed.
    let mut v: serde_json::Value = serde_json::json!({
        "format": 1, "name": "careful-mocap-cnn_lstm", "task": "careful", "source": "mocap",
        "kind": "cnn_lstm", "file": "careful-mocap-cnn_lstm.onnx", "onnx_sha256": "x", "opset": 17,
        "input": {"layout": "fixed32", "frames": 32,
                  "features": ["speed", "curvature", "radius", "angular_velocity"],
                  "rate_hz": 22.0, "names": ["features"], "dynamic_time": false},
        "output": {"name": "probabilities", "classes": ["not_careful", "careful"], "positive": 1},
        "normalisation": {"baked_into_graph": true},
        "training": {"data": "synthetic"},
        "scores": {"loso_test_accuracy": {"mean": 0.9, "std": 0.1},
                   "loso_train_accuracy": {"mean": 0.95, "std": 0.01}, "folds": 15, "paper": null},
        "early": null
    });
    let card: ModelCard = serde_json::from_value(v.clone()).unwrap();
    card.check().unwrap();
    v["input"]["layout"] = "padded132".into();
    let card: ModelCard = serde_json::from_value(v.clone()).unwrap();
    let e = card.check().unwrap_err();
    assert!(
        matches!(
            e,
            CardError::Mismatch {
                field: "input.layout",
                ..
            }
        ),
        "{e}"
    );
    v["input"]["layout"] = "fixed32".into();
    v["input"]["features"] =
        serde_json::json!(["speed", "curvature", "angular_velocity", "radius"]);
    let card: ModelCard = serde_json::from_value(v).unwrap();
    assert_eq!(card.check().unwrap_err().field(), "input.features");
}

#[test]
fn a_missing_library_path_is_a_clear_error() {
    let e = Runtime::from_path(Path::new("/nonexistent/libonnxruntime.so.1.31.1")).unwrap_err();
    assert!(matches!(e, InferError::RuntimeMissing { .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("/nonexistent/libonnxruntime.so.1.31.1"),
        "{msg}"
    );
    assert!(
        msg.contains("scripts/setup.sh") && msg.contains("ORT_DYLIB_PATH"),
        "{msg}"
    );
}

/// Which child scenario this process is (see [`child_without_onnx_runtime`]).
const CHILD_VAR: &str = "CAREFUL_INFER_TEST_CHILD";

/// Runs [`child_without_onnx_runtime`] in a fresh process of this test binary, where no ONNX
/// Runtime has been loaded, with `ORT_DYLIB_PATH` as given (`None`: unset).
fn run_child(scenario: &str, ort_path: Option<&Path>) {
    run_child_in(scenario, ort_path, None);
}

/// [`run_child`] with `CAREFUL_CACHE` as given and `HOME` an empty folder, so the only place an
/// unset `ORT_DYLIB_PATH` can be made good is that cache.
fn run_child_in(scenario: &str, ort_path: Option<&Path>, cache: Option<&Path>) {
    let exe = std::env::current_exe().unwrap();
    let home = tempfile::tempdir().unwrap();
    let mut cmd = Command::new(exe);
    let child = test_path("child_without_onnx_runtime");
    cmd.args(["--exact", child.as_str(), "--nocapture", "--test-threads=1"])
        .env(CHILD_VAR, scenario)
        .env("CAREFUL_MODELS_DIR", models_dir())
        .env("HOME", home.path());
    match ort_path {
        Some(p) => cmd.env("ORT_DYLIB_PATH", p),
        None => cmd.env_remove("ORT_DYLIB_PATH"),
    };
    match cache {
        Some(c) => cmd.env("CAREFUL_CACHE", c),
        None => cmd.env_remove("CAREFUL_CACHE"),
    };
    let out = cmd.output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && stdout.contains("1 passed"),
        "child {scenario} failed:\n{stdout}\n{stderr}"
    );
    assert!(
        !stderr.contains("panicked") && !stdout.contains("panicked"),
        "{stdout}\n{stderr}"
    );
    for line in stdout.lines().filter(|l| l.starts_with("error: ")) {
        println!("{scenario}: {line}");
    }
}

#[test]
fn a_missing_onnx_runtime_is_a_clear_error_in_a_fresh_process() {
    run_child(
        "missing",
        Some(Path::new("/nonexistent/lib/libonnxruntime.so.1.31.1")),
    );
    run_child("unset", None);
    let tmp = tempfile::tempdir().unwrap();
    let junk = tmp.path().join("libonnxruntime.so.1.31.1");
    std::fs::write(&junk, b"not a shared library\n").unwrap();
    run_child("not_a_library", Some(&junk));
}

#[test]
fn without_ort_dylib_path_the_runtime_is_found_in_the_cache_setup_fills() {
    let Some(real) = std::env::var_os("ORT_DYLIB_PATH") else {
        println!("SKIPPED: ORT_DYLIB_PATH unset, no library to lay out");
        return;
    };
    let cache = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(cache.path().join("lib")).unwrap();
    std::os::unix::fs::symlink(
        std::fs::canonicalize(&real).unwrap(),
        cache.path().join("lib/libonnxruntime.so.1.31.1"),
    )
    .unwrap();
    run_child_in("found", None, Some(cache.path()));
    // The same empty HOME and no cache: the error lists where it looked.
    let empty = tempfile::tempdir().unwrap();
    run_child_in("unset_cache", None, Some(empty.path()));
}

/// The name the test harness knows `test` of this module by (`infer_parity::test` in the binary
/// `it`).
fn test_path(test: &str) -> String {
    let module = module_path!().split_once("::").map_or("", |(_, m)| m);
    format!("{module}::{test}")
}

/// The child side: nothing unless [`CHILD_VAR`] is set.
#[test]
fn child_without_onnx_runtime() {
    let Ok(scenario) = std::env::var(CHILD_VAR) else {
        return;
    };
    if scenario == "found" {
        let rt = Runtime::from_env().unwrap_or_else(|e| panic!("found: {e}"));
        let cache = std::env::var_os("CAREFUL_CACHE").unwrap();
        assert!(
            rt.path().starts_with(&cache),
            "{} not from the cache",
            rt.path().display()
        );
        let dir = models_dir();
        if card_files(&dir).is_ok_and(|c| !c.is_empty()) {
            Models::load(&dir).unwrap_or_else(|e| panic!("found: {e}"));
        }
        return;
    }
    let check = |e: &InferError| {
        let ok = match scenario.as_str() {
            "missing" => matches!(e, InferError::RuntimeMissing { .. }),
            "unset" => matches!(e, InferError::RuntimeUnset { .. }),
            "unset_cache" => match e {
                InferError::RuntimeUnset { looked } => looked
                    .iter()
                    .any(|p| p.starts_with(std::env::var_os("CAREFUL_CACHE").unwrap())),
                _ => false,
            },
            "not_a_library" => matches!(e, InferError::RuntimeLoad { .. }),
            s => panic!("unknown scenario {s}"),
        };
        assert!(ok, "{scenario}: {e:?}");
        let msg = e.to_string();
        assert!(
            msg.contains("scripts/setup.sh") && msg.contains("ORT_DYLIB_PATH"),
            "{msg}"
        );
        println!("error: {msg}");
    };
    check(&Runtime::from_env().unwrap_err());
    // Models::load checks the cards, then loads the library: the same error, never a panic.
    let dir = models_dir();
    if card_files(&dir).is_ok_and(|c| !c.is_empty()) {
        check(&Models::load(&dir).unwrap_err());
    }
}

mod engine {
    use super::*;
    use careful::infer::Task;
    use careful::pipeline::Source;
    use careful::service::answers::{InferRequest, Purpose};
    use careful::service::engine::Engine;
    use careful::service::engine::ModelEngine;

    fn card_of(path: &Path) -> ModelCard {
        ModelCard::from_json(&std::fs::read(path).unwrap()).unwrap()
    }

    #[test]
    fn the_plan_comes_from_the_cards_and_each_task_runs_its_model() {
        for method in FlowMethod::ALL {
            if cards_for(method)
                .iter()
                .any(|c| card_of(c).source == "flow")
            {
                the_plan_comes_from_the_cards_for(method);
            }
        }
    }

    fn the_plan_comes_from_the_cards_for(method: FlowMethod) {
        let cards = cards_for(method);
        let dir = models_dir();
        let engine = ModelEngine::load_for(&dir, method).unwrap_or_else(|e| panic!("{e}"));
        let mut models = Models::load_for(&dir, method).unwrap();
        let plan = engine.plan();
        let json = |c: &PathBuf| -> serde_json::Value {
            serde_json::from_slice(&std::fs::read(c).unwrap()).unwrap()
        };
        for (s, source) in Source::ALL.into_iter().enumerate() {
            for (t, task) in Task::ALL.into_iter().enumerate() {
                let group: Vec<serde_json::Value> = cards
                    .iter()
                    .map(json)
                    .filter(|c| c["task"] == task.name() && c["source"] == source.name())
                    .collect();
                let kind = |k: &str| group.iter().find(|c| c["kind"] == k);
                let format2 = group.iter().any(|c| c["format"] == 2);
                // The contract's rule, from the JSON: roles in format 2, else the lstm for
                // partials and the cnn_lstm (else the lstm) for finals.
                let (partial, final_) = if format2 {
                    let role = |r: &str| group.iter().find(|c| c["role"][r] == true);
                    (role("partials"), role("final"))
                } else {
                    (kind("lstm"), kind("cnn_lstm").or(kind("lstm")))
                };
                assert_eq!(
                    plan.partial[s][t],
                    partial.is_some(),
                    "{task} {source} partial"
                );
                let layout = |c: &serde_json::Value| match c["kind"].as_str().unwrap() {
                    "cnn_lstm" => InputLayout::Fixed32,
                    _ => InputLayout::Padded132,
                };
                assert_eq!(
                    plan.final_layout[s][t],
                    final_.map(layout),
                    "{task} {source} final"
                );
                // The early threshold at each k, from the JSON.
                for k in 1..140usize {
                    let want = match partial {
                        None => None,
                        Some(c) if c["format"] == 1 => (task == Task::Careful)
                            .then(|| c["early"]["threshold"].as_f64())
                            .flatten(),
                        Some(c) => c["early"]["thresholds"].as_array().and_then(|b| {
                            b.iter()
                                .find(|b| {
                                    b["frames_max"].is_null()
                                        || k as u64 <= b["frames_max"].as_u64().unwrap()
                                })
                                .and_then(|b| b["threshold"].as_f64())
                        }),
                    };
                    assert_eq!(
                        plan.early[s][t].threshold(k),
                        want,
                        "{task} {source} early threshold at k = {k}"
                    );
                }
            }
        }
        let fusions = fusion_card_files(&dir).unwrap();
        for (t, task) in Task::ALL.into_iter().enumerate() {
            let card = fusions.iter().map(json).find(|c| {
                c["task"] == task.name()
                    && c["input"]["flow_method"].as_str().unwrap_or("farneback") == method.name()
            });
            assert_eq!(plan.fused[t].is_some(), card.is_some(), "{task} fused");
            if let (Some(rule), Some(card)) = (&plan.fused[t], card) {
                let first = &card["early"]["thresholds"][0];
                let k = first["frames_max"].as_u64().unwrap_or(1) as usize;
                assert_eq!(
                    rule.threshold(k),
                    first["threshold"].as_f64(),
                    "{task} fused"
                );
            }
        }
        let lines = engine.describe();
        assert_eq!(
            lines.len(),
            cards.len() + plan.fused.iter().flatten().count()
        );
        for m in models.iter() {
            assert!(
                lines
                    .iter()
                    .any(|l| l.starts_with(&format!("{}:", m.name()))
                        && l.contains("LOSO test accuracy")),
                "{lines:?}"
            );
        }

        // Requests as the answer stage makes them, answered with the models' own numbers.
        let mut engine = engine;
        let run = frames_of(
            &Tensor {
                shape: vec![1, 50, 4],
                data: (0..200)
                    .map(|i| ((i % 4) as f32 + 1.0) * (1.0 + (i / 4) as f32))
                    .collect(),
            },
            0,
            50,
        );
        for (s, source) in Source::ALL.into_iter().enumerate() {
            for (purpose, layouts) in [
                (
                    Purpose::Partial,
                    [plan.partial[s][0], plan.partial[s][1]].map(|p| p.then_some(None)),
                ),
                (Purpose::Final, plan.final_layout[s].map(|l| l.map(Some))),
            ] {
                let inputs = layouts.map(|l| {
                    l.map(|layout| match layout {
                        None => ModelInput::variable(&run[..20]).unwrap(),
                        Some(layout) => ModelInput::for_layout(layout, &run).unwrap(),
                    })
                });
                let request = InferRequest {
                    run: 1,
                    id: 7,
                    trial: 3,
                    source,
                    purpose,
                    inputs: inputs.clone(),
                };
                let result = engine.infer(&request);
                assert_eq!(result.id, 7);
                assert!(!result.superseded);
                for (t, task) in Task::ALL.into_iter().enumerate() {
                    match (&inputs[t], &result.p[t]) {
                        (None, None) => {}
                        (Some(input), Some(Ok(p))) => {
                            let kind = Kind::for_layout(input.layout());
                            let model = models.get_mut(task, source, kind).unwrap();
                            let raw = model.predict(input).unwrap();
                            let card = json(&model.card_path().to_path_buf());
                            let k = (purpose == Purpose::Partial).then(|| input.frames());
                            let (a, b) = card_platt(&card, k);
                            let want = platt(raw, a, b);
                            // Format 1: the raw answer, untouched.
                            if card["format"] == 1 {
                                assert_eq!(*p, raw, "{task} {source} {purpose:?}");
                            }
                            assert!(
                                (*p - want).abs() < 1e-6,
                                "{task} {source} {purpose:?}: {p} against {want} (raw {raw})"
                            );
                            assert!((0.0..=1.0).contains(p));
                        }
                        other => panic!("{task} {source} {purpose:?}: {other:?}"),
                    }
                }
            }
        }
    }

    #[test]
    fn without_a_cnn_lstm_the_final_comes_from_the_lstm_and_a_missing_model_is_an_error() {
        let tmp = tempfile::tempdir().unwrap();
        let mut copied = 0;
        for c in shipped_cards() {
            let card = card_of(&c);
            if card.kind == "lstm" {
                // The careful card's threshold set (quick runs have none), the heavy one's
                // too: the plan must take the careful one. Format 1, as before issue 16 (a
                // format-2 card read as format 1 behaves as one: its roles are not read).
                let threshold = if card.task == "careful" { 0.8 } else { 0.6 };
                copy_model(&c, tmp.path(), |v| {
                    v["format"] = 1.into();
                    v["early"] =
                        serde_json::json!({"target_precision": 0.9, "threshold": threshold});
                });
                copied += 1;
            }
        }
        assert!(copied > 0, "the models folder has no lstm model");
        let mut engine = ModelEngine::load(tmp.path()).unwrap();
        let plan = engine.plan();
        for (s, source) in Source::ALL.into_iter().enumerate() {
            let careful = engine
                .models()
                .get(Task::Careful, source, Kind::Lstm)
                .is_some();
            assert_eq!(
                plan.early[s][0].threshold(7),
                careful.then_some(0.8),
                "{source}"
            );
            assert_eq!(plan.early[s][1].threshold(7), None, "{source}");
        }
        for s in 0..2 {
            for t in 0..2 {
                if plan.partial[s][t] {
                    assert_eq!(plan.final_layout[s][t], Some(InputLayout::Padded132));
                }
            }
        }
        let frames = frames_of(
            &Tensor {
                shape: vec![1, 40, 4],
                data: vec![1.0; 160],
            },
            0,
            40,
        );
        let source = if plan.partial[0].iter().any(|&p| p) {
            Source::Mocap
        } else {
            Source::Flow
        };
        let request = InferRequest {
            run: 1,
            id: 1,
            trial: 0,
            source,
            purpose: Purpose::Final,
            inputs: [Some(ModelInput::fixed(&frames).unwrap()), None],
        };
        let r = engine.infer(&request);
        let Some(Err(e)) = &r.p[0] else {
            panic!("{r:?}")
        };
        assert!(e.contains("cnn_lstm"), "{e}");
    }
}
