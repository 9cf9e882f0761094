//! Kinematic features: NumPy reference values, exact discrete geometry, and the guards that keep
//! every value finite.
//!
//! `tests/data/reference/kinematics.json` comes from `scripts/make_reference_vectors.py`, which
//! computes the formulas of `docs/design.md` "Method" in NumPy on test trajectories.

use careful::kinematics::{
    features, velocities, FeatureStream, Features, VelocityStream, CURVATURE_MAX, RADIUS_MAX,
    SPEED_EPSILON,
};
use serde_json::Value;

fn load(name: &str) -> Value {
    let path = format!("{}/tests/data/reference/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn triples(v: &Value) -> Vec<[f64; 3]> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|r| {
            let r: Vec<f64> = r
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            [r[0], r[1], r[2]]
        })
        .collect()
}

fn all_finite(f: &Features) -> bool {
    f.to_array().iter().all(|v| v.is_finite())
}

#[test]
fn features_match_numpy_reference() {
    let data = load("kinematics.json");
    let k = &data["constants"];
    assert_eq!(k["speed_epsilon"].as_f64(), Some(SPEED_EPSILON));
    assert_eq!(k["radius_max"].as_f64(), Some(RADIUS_MAX));
    assert_eq!(k["curvature_max"].as_f64(), Some(CURVATURE_MAX));
    let cases = data["cases"].as_array().unwrap();
    assert!(cases.len() >= 5);
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let v = triples(&case["v"]);
        let want = case["features"].as_array().unwrap();
        let got = features(&v);
        assert_eq!(got.len(), want.len(), "{name}");
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            let g = g.to_array();
            for f in 0..4 {
                let w = w[f].as_f64().unwrap();
                assert!(
                    (g[f] - w).abs() <= 1e-9 * w.abs() + 1e-12,
                    "{name} frame {i} feature {f}: got {}, numpy {w}",
                    g[f]
                );
            }
        }
    }
}

#[test]
fn circle_gives_its_radius_within_the_discretisation_error() {
    // Circle of radius r, theta per sample; V = per-sample displacement. Exactly:
    // |V| = 2 r sin(theta/2), |A| = 2 |V| sin(theta/2), angle(V, A) = 90° + theta/2, so
    // C = cos(theta/2) / r, R = r / cos(theta/2), omega = sin(theta).
    for (r, steps) in [(50.0, 100), (0.3, 22), (1200.0, 400)] {
        let theta = 2.0 * std::f64::consts::PI / steps as f64;
        let p: Vec<[f64; 3]> = (0..=2 * steps)
            .map(|i| {
                let a = theta * i as f64;
                [r * a.cos() + 7.0, r * a.sin() - 3.0, 0.5]
            })
            .collect();
        let f = features(&velocities(&p, 1.0));
        let r_exact = r / (theta / 2.0).cos();
        for (i, fr) in f.iter().enumerate().skip(1) {
            assert!(
                (fr.radius - r_exact).abs() <= 1e-9 * r_exact,
                "r {r} frame {i}: {fr:?}"
            );
            // Discretisation error against the continuous radius: 1/cos(theta/2) - 1.
            let bound = r * (1.0 / (theta / 2.0).cos() - 1.0) * 1.000001;
            assert!((fr.radius - r).abs() <= bound, "r {r} frame {i}");
            assert!((fr.angular_velocity - theta.sin()).abs() <= 1e-9);
            assert!((fr.speed - 2.0 * r * (theta / 2.0).sin()).abs() <= 1e-9 * r);
        }
        // Same circle with V in length per second: R scales by 1/dt (the paper's A is per sample).
        let dt = 0.01;
        let f = features(&velocities(&p, dt));
        assert!((f[5].radius - (r_exact / dt).min(RADIUS_MAX)).abs() <= 1e-6 * r_exact / dt);
    }
}

#[test]
fn straight_line_has_zero_curvature_and_capped_radius() {
    let v = vec![[3.0, -4.0, 12.0]; 20];
    for f in features(&v) {
        assert_eq!(f.curvature, 0.0);
        assert_eq!(f.radius, RADIUS_MAX);
        assert_eq!(f.speed, 13.0);
        assert_eq!(f.angular_velocity, 13.0 / RADIUS_MAX);
    }
}

#[test]
fn rest_and_bad_samples_stay_finite() {
    let mut s = FeatureStream::new();
    let inputs = [
        [0.0, 0.0, 0.0],
        [1e-12, 0.0, 0.0],
        [1e-8, 0.0, 0.0],
        [0.0, 1e-8, 0.0],
        [f64::NAN, 0.0, 0.0],
        [f64::INFINITY, 1.0, 0.0],
        [1e200, -1e200, 1e200],
        [-1e200, 1e200, 1e200],
        [0.0, 0.0, 0.0],
    ];
    let out: Vec<Features> = inputs.iter().map(|&v| s.push(v)).collect();
    for (v, f) in inputs.iter().zip(&out) {
        assert!(all_finite(f), "{v:?} -> {f:?}");
        assert!(f.radius > 0.0 && f.radius <= RADIUS_MAX);
        assert!(f.curvature >= 0.0 && f.curvature <= CURVATURE_MAX);
    }
    // At rest: no curvature.
    assert_eq!(out[0].curvature, 0.0);
    assert_eq!(out[1].curvature, 0.0);
    // A sharp turn at tiny speed hits the curvature cap, not infinity.
    assert_eq!(out[3].curvature, CURVATURE_MAX);
    // NaN is treated as rest.
    assert_eq!(out[4].speed, 0.0);
}

#[test]
fn streaming_and_batch_agree_and_reset_restarts_acceleration() {
    let v: Vec<[f64; 3]> = (0..50)
        .map(|i| {
            let t = i as f64 * 0.1;
            [t.sin(), (2.0 * t).cos(), 0.3 * t]
        })
        .collect();
    let batch = features(&v);
    let mut s = FeatureStream::new();
    let online: Vec<Features> = v.iter().map(|&x| s.push(x)).collect();
    assert_eq!(batch, online);
    s.reset();
    assert_eq!(
        s.push(v[10]).curvature,
        0.0,
        "first sample after reset has A = 0"
    );

    let p: Vec<[f64; 3]> = (0..10)
        .map(|i| [i as f64 * i as f64, 1.0, -(i as f64)])
        .collect();
    let mut vs = VelocityStream::new();
    let streamed: Vec<[f64; 3]> = p.iter().filter_map(|&x| vs.push(x, 0.5)).collect();
    assert_eq!(streamed, velocities(&p, 0.5));
    assert_eq!(streamed[2], [10.0, 0.0, -2.0]);
}

mod properties {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn features_are_always_finite_and_within_caps(
            v in prop::collection::vec(prop::array::uniform3(prop::num::f64::ANY), 1..50)
        ) {
            for f in features(&v) {
                prop_assert!(all_finite(&f), "{:?}", f);
                prop_assert!(f.speed >= 0.0);
                prop_assert!((0.0..=CURVATURE_MAX).contains(&f.curvature));
                prop_assert!(f.radius > 0.0 && f.radius <= RADIUS_MAX);
                prop_assert!(f.angular_velocity >= 0.0);
            }
        }
    }
}
