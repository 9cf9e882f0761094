//! Butterworth design and filtering compared with SciPy outputs.
//!
//! The vectors in `tests/data/reference/` come from `scripts/make_reference_vectors.py` (SciPy's
//! `butter(..., output='sos')`, `sosfilt_zi`, `sosfilt`, `sosfiltfilt`); see its header to
//! regenerate them.

use careful::dsp::{
    butter, sosfilt, sosfilt_with_state, sosfilt_zi, sosfiltfilt, BandType, CausalFilter, DspError,
    Sos,
};
use serde_json::Value;

fn load(name: &str) -> Value {
    let path = format!("{}/tests/data/reference/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

fn rows(v: &Value) -> Vec<Vec<f64>> {
    v.as_array().expect("array").iter().map(floats).collect()
}

fn band(case: &Value) -> BandType {
    match case["btype"].as_str().unwrap() {
        "lowpass" => BandType::Lowpass,
        "highpass" => BandType::Highpass,
        other => panic!("unknown btype {other}"),
    }
}

fn design(case: &Value) -> Sos {
    butter(
        case["order"].as_u64().unwrap() as usize,
        case["cutoff_hz"].as_f64().unwrap(),
        case["fs_hz"].as_f64().unwrap(),
        band(case),
    )
    .unwrap()
}

fn label(case: &Value) -> String {
    format!(
        "{} order {} at {} Hz, fs {} Hz{}",
        case["btype"],
        case["order"],
        case["cutoff_hz"],
        case["fs_hz"],
        case.get("signal")
            .map(|s| format!(", signal {s}"))
            .unwrap_or_default()
    )
}

/// Element-wise relative comparison with a tiny absolute floor (exact zeros stay exact).
fn assert_close_rel(got: &[f64], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= 1e-9 * w.abs() + 1e-14,
            "{what}[{i}]: got {g:e}, SciPy {w:e}"
        );
    }
}

/// Comparison relative to the signal's scale (outputs cross zero, so element-wise relative is
/// meaningless there).
fn assert_close_scaled(got: &[f64], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let scale = want.iter().fold(1.0f64, |m, v| m.max(v.abs()));
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= 1e-9 * scale,
            "{what}[{i}]: got {g:e}, SciPy {w:e}"
        );
    }
}

#[test]
fn butter_sections_match_scipy_section_by_section() {
    let data = load("butter.json");
    let cases = data["cases"].as_array().unwrap();
    assert!(cases.len() >= 10);
    for case in cases {
        let what = label(case);
        let sos = design(case);
        let want = rows(&case["sos"]);
        assert_eq!(sos.len(), want.len(), "{what}: number of sections");
        for (si, (got, want)) in sos.0.iter().zip(&want).enumerate() {
            assert_close_rel(got, want, &format!("{what}, section {si}"));
        }
        let zi = sosfilt_zi(&sos).unwrap();
        let want_zi = rows(&case["sosfilt_zi"]);
        for (si, (got, want)) in zi.iter().zip(&want_zi).enumerate() {
            assert_close_scaled(got, want, &format!("{what}, zi of section {si}"));
        }
    }
}

#[test]
fn sosfilt_matches_scipy_from_rest_and_from_steady_state() {
    let data = load("filters.json");
    for case in data["cases"].as_array().unwrap() {
        let what = label(case);
        let sos = design(case);
        let x = floats(&case["x"]);
        assert_close_scaled(&sosfilt(&sos, &x), &floats(&case["sosfilt"]), &what);

        // Streaming form, started in the steady state for x[0] (sosfilt with zi = zi * x[0]).
        let mut f = CausalFilter::with_steady_state(&sos, x[0]);
        let online: Vec<f64> = x.iter().map(|&v| f.step(v)).collect();
        let want_steady = floats(&case["sosfilt_steady"]);
        assert_close_scaled(&online, &want_steady, &format!("{what}, streaming steady"));

        // Batch with explicit state, split in two calls: state carries over.
        let zi = sosfilt_zi(&sos).unwrap();
        let mut state: Vec<[f64; 2]> = zi.iter().map(|z| [z[0] * x[0], z[1] * x[0]]).collect();
        let mid = x.len() / 2;
        let mut y = sosfilt_with_state(&sos, &x[..mid], &mut state);
        y.extend(sosfilt_with_state(&sos, &x[mid..], &mut state));
        assert_close_scaled(&y, &want_steady, &format!("{what}, split batch"));
    }
}

#[test]
fn sosfiltfilt_matches_scipy_including_its_short_signal_error() {
    let data = load("filters.json");
    let mut compared = 0;
    let mut refused = 0;
    for case in data["cases"].as_array().unwrap() {
        let what = label(case);
        let sos = design(case);
        let x = floats(&case["x"]);
        let padlen = case["padlen"].as_u64().unwrap() as usize;
        assert_eq!(sos.default_padlen(), padlen, "{what}: padlen");
        match &case["sosfiltfilt"] {
            Value::Null => {
                assert_eq!(
                    sosfiltfilt(&sos, &x),
                    Err(DspError::SignalTooShort {
                        len: x.len(),
                        padlen
                    }),
                    "{what}"
                );
                refused += 1;
            }
            want => {
                assert_close_scaled(&sosfiltfilt(&sos, &x).unwrap(), &floats(want), &what);
                compared += 1;
            }
        }
    }
    assert!(
        compared > 20 && refused >= 1,
        "{compared} compared, {refused} refused"
    );
}
