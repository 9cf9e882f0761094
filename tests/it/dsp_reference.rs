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
        let mut y = sosfilt_with_state(&sos, &x[..mid], &mut state).unwrap();
        y.extend(sosfilt_with_state(&sos, &x[mid..], &mut state).unwrap());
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

// --- Interpolation, re-sampling and gap filling (NumPy references) -----------------------------

use careful::mocap::{fill_gaps_linear, inpaint, EdgeGaps};
use careful::resample::{interp1, resample_rows, to_fixed_length, Extrapolation};

fn floats_or_nan(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap_or(f64::NAN))
        .collect()
}

fn assert_close_nan(got: &[f64], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        if w.is_nan() {
            assert!(g.is_nan(), "{what}[{i}]: got {g}, reference NaN");
        } else {
            assert!(
                (g - w).abs() <= 1e-9 * w.abs().max(1.0),
                "{what}[{i}]: got {g}, reference {w}"
            );
        }
    }
}

#[test]
fn interp1_matches_numpy_interp_and_the_nan_aware_reference() {
    let d = load("interp.json");
    let t = floats(&d["src_t"]);
    let y = floats(&d["src_y"]);
    let q = floats(&d["dst_t"]);
    let clamp = interp1(&t, &y, &q, Extrapolation::Clamp).unwrap();
    assert_close_nan(&clamp, &floats(&d["numpy_interp_clamp"]), "clamp");
    let nan = interp1(&t, &y, &q, Extrapolation::Nan).unwrap();
    let want_nan = floats_or_nan(&d["numpy_interp_nan"]);
    assert!(
        want_nan.iter().any(|v| v.is_nan()),
        "reference has out-of-range stamps"
    );
    assert_close_nan(&nan, &want_nan, "nan outside");

    // 100 Hz rows to the camera's 22 Hz stamps.
    let rows: Vec<[f64; 2]> = y.iter().map(|&v| [v, -2.0 * v]).collect();
    let r = resample_rows(&t, &rows, &q, Extrapolation::Nan).unwrap();
    let col0: Vec<f64> = r.iter().map(|x| x[0]).collect();
    let col1: Vec<f64> = r.iter().map(|x| -0.5 * x[1]).collect();
    assert_close_nan(&col0, &want_nan, "rows col 0");
    assert_close_nan(&col1, &want_nan, "rows col 1");

    let y_nan = floats_or_nan(&d["y_with_nan"]);
    let queries = floats(&d["queries"]);
    let got = interp1(&t, &y_nan, &queries, Extrapolation::Nan).unwrap();
    assert_close_nan(&got, &floats_or_nan(&d["interp1_nan_aware"]), "nan-aware");
}

#[test]
fn fixed_length_transport_matches_numpy() {
    let d = load("interp.json");
    for case in d["fixed_length"].as_array().unwrap() {
        let frames: Vec<[f32; 4]> = rows(&case["frames"])
            .iter()
            .map(|r| [r[0] as f32, r[1] as f32, r[2] as f32, r[3] as f32])
            .collect();
        let n = case["n"].as_u64().unwrap() as usize;
        let got = to_fixed_length(&frames, n).unwrap();
        let want = rows(&case["expected"]);
        assert_eq!(got.len(), want.len());
        for (k, (g, w)) in got.iter().zip(&want).enumerate() {
            for dd in 0..4 {
                // f32 output: one rounding to single precision of the f64 result.
                let tol = 1e-6 * w[dd].abs().max(1.0);
                assert!(
                    (f64::from(g[dd]) - w[dd]).abs() <= tol,
                    "L {} frame {k}: {} vs {}",
                    frames.len(),
                    g[dd],
                    w[dd]
                );
            }
        }
    }
}

#[test]
fn gap_filling_matches_numpy_and_inpainting_beats_linear_on_a_curve() {
    let d = load("gaps.json");
    let t = floats(&d["t"]);
    let y = floats_or_nan(&d["y"]);
    let truth = floats(&d["truth"]);
    let linear = fill_gaps_linear(&t, &y, EdgeGaps::HoldNearest).unwrap();
    assert_close_nan(&linear, &floats(&d["linear_hold_edges"]), "linear");
    let painted = inpaint(&y, EdgeGaps::HoldNearest).unwrap();
    // Dense normal-equation solve in NumPy vs our banded factorisation: allow for conditioning.
    let want = floats(&d["inpaint_hold_edges"]);
    for (i, (g, w)) in painted.iter().zip(&want).enumerate() {
        assert!(
            (g - w).abs() <= 1e-7 * w.abs().max(1.0),
            "inpaint[{i}]: {g} vs {w}"
        );
    }
    // Interior gaps only (edges are held by both methods).
    let interior = 4..295;
    let err = |f: &[f64]| -> f64 {
        interior
            .clone()
            .filter(|&i| y[i].is_nan())
            .map(|i| (f[i] - truth[i]).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    let (e_lin, e_inp) = (err(&linear), err(&painted));
    assert!(
        e_inp < 0.5 * e_lin,
        "inpaint error {e_inp} vs linear {e_lin}"
    );
}
