//! Transport segmentation on constructed speed profiles: sums of minimum-jerk bumps whose 5 %
//! points are known in closed form, with noise, and with phases missing or merged.
//!
//! Offline results are checked against SciPy (`scripts/make_segment_vectors.py`, committed in
//! `tests/data/segment/`) and against the closed-form bounds of the bumps; the online detector
//! against the offline rule.

use careful::dsp::{butter_lowpass, sosfiltfilt, CausalFilter};
use careful::segment::offline::peaks_with_prominence;
use careful::segment::{
    compare_online_offline, segment_offline, Distribution, OfflineParams, OnlineDetector,
    OnlineEvent, OnlineParams, OnlineVsOffline, TrialSpeed, Unsegmentable,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution as _, Normal};
use serde_json::Value;

/// A minimum-jerk bump's speed at `t`: start `t0`, duration `d`, peak speed `peak`.
fn bump(t: f64, t0: f64, d: f64, peak: f64) -> f64 {
    let tau = ((t - t0) / d).clamp(0.0, 1.0);
    peak * 16.0 * tau * tau * (1.0 - tau) * (1.0 - tau)
}

/// Where a minimum-jerk bump crosses `fraction` of its peak, as a fraction of its duration.
fn bump_crossing(fraction: f64) -> f64 {
    // 16 τ² (1 − τ)² = f  ⇒  τ (1 − τ) = √f / 4.
    (1.0 - (1.0 - fraction.sqrt()).sqrt()) / 2.0
}

/// A constructed trial: (t0, duration, peak) of reach, transport, depart.
struct Trial {
    t: Vec<f64>,
    speed: Vec<f64>,
    bumps: Vec<(f64, f64, f64)>,
}

fn trial(fs: f64, total: f64, bumps: &[(f64, f64, f64)], noise: f64, seed: u64) -> Trial {
    let n = (total * fs).round() as usize;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let normal = Normal::new(0.0, noise.max(1e-300)).unwrap();
    let t: Vec<f64> = (0..n).map(|k| 50.0 + k as f64 / fs).collect();
    let speed = t
        .iter()
        .map(|&ti| {
            let s: f64 = bumps
                .iter()
                .map(|&(t0, d, p)| bump(ti, 50.0 + t0, d, p))
                .sum();
            if noise > 0.0 {
                (s + normal.sample(&mut rng)).abs()
            } else {
                s
            }
        })
        .collect();
    Trial {
        t,
        speed,
        bumps: bumps.to_vec(),
    }
}

/// Closed-form transport bounds of a trial (5 % of the transport bump's peak).
fn true_transport(tr: &Trial) -> (f64, f64) {
    let (t0, d, _) = tr.bumps[1];
    let c = bump_crossing(0.05);
    (50.0 + t0 + c * d, 50.0 + t0 + (1.0 - c) * d)
}

/// A random plausible pick-and-place: reach, grasp pause, transport, release pause, depart.
fn random_bumps(rng: &mut ChaCha8Rng, peak_scale: f64) -> (Vec<(f64, f64, f64)>, f64) {
    let mut t = rng.gen_range(0.4..0.8);
    let mut bumps = Vec::new();
    for phase in 0..3 {
        let d = rng.gen_range(0.8..1.5);
        let peak = peak_scale * rng.gen_range(0.5..1.0);
        bumps.push((t, d, peak));
        t += d;
        if phase < 2 {
            t += rng.gen_range(0.15..0.5);
        }
    }
    (bumps, t + rng.gen_range(0.4..0.8))
}

fn load_cases() -> Vec<Value> {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/segment/offline_cases.json"
    ))
    .unwrap();
    let v: Value = serde_json::from_str(&text).unwrap();
    v["cases"].as_array().unwrap().clone()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn offline_matches_scipy_reference() {
    let cases = load_cases();
    assert!(cases.len() >= 14);
    // The reference holds transports of two peaks in one bout, at both rates.
    let double = cases
        .iter()
        .filter(|c| c.get("reason").is_none() && c["bouts"][1].as_array().unwrap().len() > 1)
        .count();
    assert!(double >= 2, "{double} double-peaked transports");
    for c in &cases {
        let name = c["name"].as_str().unwrap();
        let (t, s) = (floats(&c["t"]), floats(&c["speed"]));
        let got = segment_offline(&t, &s, &OfflineParams::default());
        // Peaks: SciPy's find_peaks with the same prominence rule.
        let (filtered, _) =
            careful::segment::offline::filter_speed(&t, &s, &OfflineParams::default()).unwrap();
        let want_filtered = floats(&c["filtered"]);
        for (a, b) in filtered.iter().zip(&want_filtered) {
            assert!((a - b).abs() < 1e-9, "{name}: filtered {a} vs SciPy {b}");
        }
        let max = filtered.iter().copied().fold(0.0, f64::max);
        let ours: Vec<usize> = peaks_with_prominence(&filtered)
            .into_iter()
            .filter(|&(_, p)| p >= 0.1 * max)
            .map(|(i, _)| i)
            .collect();
        let scipy: Vec<usize> = c["peaks"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as usize)
            .collect();
        assert_eq!(ours, scipy, "{name}: peaks");
        let idx = |v: &Value| -> Vec<usize> {
            v.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_u64().unwrap() as usize)
                .collect()
        };
        let scipy_bouts: Vec<Vec<usize>> = c["bouts"].as_array().unwrap().iter().map(idx).collect();
        match c.get("reason").and_then(Value::as_str) {
            None => {
                let seg = got.unwrap_or_else(|e| panic!("{name}: refused: {e}"));
                let close = |a: f64, key: &str| {
                    let b = c[key].as_f64().unwrap();
                    assert!((a - b).abs() < 1e-9, "{name}: {key} {a} vs SciPy {b}");
                };
                close(seg.transport.start, "transport_start");
                close(seg.transport.end, "transport_end");
                close(seg.reach.start, "reach_start");
                close(seg.depart.end, "depart_end");
                let bouts: Vec<Vec<usize>> = seg
                    .bouts
                    .iter()
                    .map(|b| b.iter().map(|p| p.index).collect())
                    .collect();
                assert_eq!(bouts, scipy_bouts, "{name}: bouts");
                let peaks: Vec<usize> = seg.peaks.iter().map(|p| p.index).collect();
                assert_eq!(peaks, idx(&c["bout_peaks"]), "{name}: bout peaks");
                assert_eq!(seg.reach.end, seg.transport.start);
                assert_eq!(seg.depart.start, seg.transport.end);
                let idx = seg.transport_samples.clone();
                assert!(
                    t[idx.start] >= seg.transport.start && t[idx.start - 1] < seg.transport.start
                );
                assert!(t[idx.end - 1] <= seg.transport.end && t[idx.end] > seg.transport.end);
            }
            Some(reason) => {
                let err = got.expect_err(name);
                let ours = match err {
                    Unsegmentable::TooFewBouts { bouts, peaks, .. } => {
                        assert_eq!((bouts, peaks), (scipy_bouts.len(), scipy.len()), "{name}");
                        "TooFewBouts"
                    }
                    Unsegmentable::TooManyBouts { bouts, peaks, .. } => {
                        assert_eq!((bouts, peaks), (scipy_bouts.len(), scipy.len()), "{name}");
                        "TooManyBouts"
                    }
                    Unsegmentable::NoPauseBeforeTransport { .. } => "NoPauseBeforeTransport",
                    Unsegmentable::NoPauseAfterTransport { .. } => "NoPauseAfterTransport",
                    Unsegmentable::MovingAtStart => "MovingAtStart",
                    Unsegmentable::NoReturnToRest => "NoReturnToRest",
                    other => panic!("{name}: unexpected {other:?}"),
                };
                assert_eq!(ours, reason, "{name}");
            }
        }
    }
}

#[test]
fn offline_bounds_land_on_the_bumps_five_percent_points() {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    for (k, (fs, noise)) in [(100.0, 0.0), (100.0, 0.01), (22.0, 0.0), (22.0, 0.01)]
        .into_iter()
        .cycle()
        .take(40)
        .enumerate()
    {
        let (bumps, total) = random_bumps(&mut rng, 1.0);
        let tr = trial(fs, total, &bumps, noise, k as u64);
        let seg = segment_offline(&tr.t, &tr.speed, &OfflineParams::default())
            .unwrap_or_else(|e| panic!("trial {k} ({fs} Hz, noise {noise}): {e}"));
        let (ts, te) = true_transport(&tr);
        // The 5 Hz low-pass slightly widens a bump; noise moves the crossing of a shallow slope.
        let tol = if noise > 0.0 { 0.04 } else { 0.02 };
        assert!(
            (seg.transport.start - ts).abs() < tol && (seg.transport.end - te).abs() < tol,
            "trial {k}: transport {:?} vs true ({ts:.3}, {te:.3})",
            seg.transport
        );
        for (p, &(t0, d, peak)) in seg.peaks.iter().zip(&bumps) {
            // A bump's top is flat: noise moves its maximum by a few samples.
            let centre = 50.0 + t0 + d / 2.0;
            assert!(
                (p.t - centre).abs() < 0.05 + 1.0 / fs,
                "trial {k}: peak at {} vs {centre}",
                p.t
            );
            assert!((p.speed - peak).abs() < 0.05 * peak + 2.0 * noise);
        }
        assert!(seg.sample_rate_hz > 0.99 * fs && seg.sample_rate_hz < 1.01 * fs);
    }
}

#[test]
fn broken_trials_get_a_reason() {
    let p = OfflineParams::default();
    let three = [(0.5, 1.0, 0.8), (1.9, 1.2, 0.7), (3.4, 1.0, 0.9)];
    let ok = trial(100.0, 5.0, &three, 0.0, 1);
    assert!(segment_offline(&ok.t, &ok.speed, &p).is_ok());

    let one = trial(100.0, 2.5, &three[..1], 0.0, 1);
    assert!(matches!(
        segment_offline(&one.t, &one.speed, &p),
        Err(Unsegmentable::TooFewBouts {
            bouts: 1,
            peaks: 1,
            ..
        })
    ));
    // Release pause missing: transport runs into the depart, dipping only to ~40 %: one bout.
    let merged = trial(
        100.0,
        5.0,
        &[(0.5, 1.0, 0.8), (1.9, 1.2, 0.7), (2.7, 1.0, 0.9)],
        0.0,
        1,
    );
    match segment_offline(&merged.t, &merged.speed, &p) {
        Err(Unsegmentable::TooFewBouts {
            bouts: 2,
            peaks: 3,
            pause_level,
        }) => assert!(pause_level > 0.0 && pause_level < 0.07, "{pause_level}"),
        other => panic!("merged transport/depart: {other:?}"),
    }
    // A release pause that dips under the pause level (two bouts) but not under 5 % of the
    // transport peak (0.7; the top speed is the depart's 0.9): the transport has no end.
    let shallow = trial(
        100.0,
        5.0,
        &[(0.5, 1.0, 0.8), (1.9, 1.2, 0.7), (3.01, 1.0, 0.9)],
        0.0,
        1,
    );
    match segment_offline(&shallow.t, &shallow.speed, &p) {
        Err(Unsegmentable::NoPauseAfterTransport { min_fraction }) => {
            assert!(
                min_fraction > 0.05 && min_fraction < 0.07 * 0.9 / 0.7,
                "{min_fraction}"
            )
        }
        other => panic!("shallow release pause: {other:?}"),
    }
    let still = trial(100.0, 5.0, &[], 0.0, 1);
    assert!(matches!(
        segment_offline(&still.t, &still.speed, &p),
        Err(Unsegmentable::NoMotion { .. })
    ));
    let short = trial(100.0, 0.1, &three, 0.0, 1);
    assert!(matches!(
        segment_offline(&short.t, &short.speed, &p),
        Err(Unsegmentable::TooShort { samples: 10, .. })
    ));
    let mut nan = ok.speed.clone();
    nan[77] = f64::NAN;
    assert_eq!(
        segment_offline(&ok.t, &nan, &p),
        Err(Unsegmentable::NonFinite { index: 77 })
    );
    let mut back = ok.t.clone();
    back[120] = back[119];
    assert_eq!(
        segment_offline(&back, &ok.speed, &p),
        Err(Unsegmentable::TimeNotIncreasing { index: 120 })
    );
    let mut gap = ok.t.clone();
    for ti in &mut gap[200..] {
        *ti += 0.2;
    }
    assert!(matches!(
        segment_offline(&gap, &ok.speed, &p),
        Err(Unsegmentable::Gap { index: 200, .. })
    ));
    assert_eq!(
        segment_offline(&ok.t, &ok.speed[1..], &p),
        Err(Unsegmentable::LengthMismatch {
            times: 500,
            speeds: 499
        })
    );
    // An absolute floor: a trial whose peaks are all below it shows no motion.
    let floor = OfflineParams {
        min_peak_speed: 2.0,
        ..p
    };
    assert!(matches!(
        segment_offline(&ok.t, &ok.speed, &floor),
        Err(Unsegmentable::NoMotion { .. })
    ));
}

#[test]
fn gaps_are_measured_against_the_nominal_step_when_the_stream_grabs_faster() {
    use careful::segment::offline::check_samples;
    // A camera grabbing at 30 Hz that delivers about 22 frames/s: the median step is 1/30 s.
    let with_gap = |gap_frames: usize| -> Vec<f64> {
        let mut t: Vec<f64> = (0..200).map(|k| k as f64 / 30.0).collect();
        for ti in &mut t[100..] {
            *ti += gap_frames as f64 / 30.0;
        }
        t
    };
    let speed = vec![0.0; 200];
    let median_only = OfflineParams::default();
    let nominal_22 = OfflineParams {
        nominal_step_s: 1.0 / 22.0,
        ..OfflineParams::default()
    };
    // Five lost grabs: a step of 0.2 s, six median steps but 4.4 nominal ones.
    let five_lost = with_gap(5);
    assert!(matches!(
        check_samples(&five_lost, &speed, &median_only),
        Err(Unsegmentable::Gap { index: 100, .. })
    ));
    let rate = check_samples(&five_lost, &speed, &nominal_22).expect("not a gap at 22 Hz");
    assert!(
        (rate - 30.0).abs() < 1e-9,
        "the filter rate is the median's: {rate}"
    );
    // Eight lost: 0.3 s, beyond five nominal steps (0.227 s) as well.
    assert!(matches!(
        check_samples(&with_gap(8), &speed, &nominal_22),
        Err(Unsegmentable::Gap { index: 100, .. })
    ));
    // A stream slower than its nominal rate is held to its own median step, as before.
    let slow: Vec<f64> = (0..200).map(|k| k as f64 / 10.0).collect();
    let rate = check_samples(&slow, &speed, &nominal_22).expect("even steps");
    assert!((rate - 10.0).abs() < 1e-9, "{rate}");
    let mut slow_gap = slow.clone();
    for ti in &mut slow_gap[100..] {
        *ti += 0.5;
    }
    assert!(matches!(
        check_samples(&slow_gap, &speed, &nominal_22),
        Err(Unsegmentable::Gap { index: 100, .. })
    ));
}

/// 100 Hz MoCap-like trials, noisy.
fn mocap_trials(n: usize, seed: u64) -> Vec<Trial> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|k| {
            let (bumps, total) = random_bumps(&mut rng, 1.0);
            trial(100.0, total, &bumps, 0.01, 1000 + k as u64)
        })
        .collect()
}

/// 22 Hz flow-like trials: raw flow speed (px/frame) with noise, then the flow stage's 4 Hz
/// low-pass: zero-phase for the offline speed, causal for the online one.
fn flow_trials(n: usize, seed: u64) -> Vec<(Trial, Vec<f64>)> {
    let sos = butter_lowpass(2, 4.0, 22.0).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|k| {
            let (bumps, total) = random_bumps(&mut rng, 4.0);
            let mut tr = trial(22.0, total, &bumps, 0.05, 2000 + k as u64);
            let mut f = CausalFilter::with_steady_state(&sos, tr.speed[0]);
            let online: Vec<f64> = tr.speed.iter().map(|&s| f.step(s)).collect();
            tr.speed = sosfiltfilt(&sos, &tr.speed).unwrap();
            (tr, online)
        })
        .collect()
}

/// Compares the online detector with the offline rule over `speeds` (default offline
/// parameters) and prints the error and delay distributions.
fn compare_and_show(speeds: &[TrialSpeed], online: &OnlineParams) -> OnlineVsOffline {
    let r = compare_online_offline(speeds, &OfflineParams::default(), online).unwrap();
    for (name, d) in [
        ("start error", &r.start_error),
        ("re-dated start error", &r.redated_start_error),
        ("end error", &r.end_error),
        ("start delay", &r.start_delay),
        ("end delay", &r.end_delay),
    ] {
        show(name, d);
    }
    r
}

fn show(name: &str, d: &Distribution) {
    eprintln!(
        "{name:>20}: n {:3}  median {:6.1} ms  p90 {:6.1} ms  max {:6.1} ms",
        d.n,
        d.median * 1e3,
        d.p90 * 1e3,
        d.max * 1e3
    );
}

#[test]
fn online_mocap_detector_tracks_offline_bounds() {
    let trials = mocap_trials(60, 7);
    let speeds: Vec<TrialSpeed> = trials
        .iter()
        .map(|t| TrialSpeed {
            t: &t.t,
            speed: &t.speed,
            online: None,
        })
        .collect();
    let r = compare_and_show(&speeds, &OnlineParams::mocap());
    assert!(r.offline_refused.is_empty(), "{:?}", r.offline_refused);
    assert!(r.online_missed_start.is_empty() && r.online_missed_end.is_empty());
    assert_eq!(r.start_error.n, 60);
    // Stated bounds (measured: start error p90 17 ms, max 19; re-dated p90 6, max 9; end p90 5,
    // max 9; start delay median 65, max 106; end delay median 31, max 42).
    assert!(r.start_error.p90 < 0.025 && r.start_error.max < 0.040);
    assert!(r.redated_start_error.p90 < 0.015 && r.redated_start_error.max < 0.025);
    assert!(r.end_error.p90 < 0.015 && r.end_error.max < 0.025);
    assert!(r.start_delay.median > 0.0 && r.start_delay.median < 0.100);
    assert!(r.start_delay.max < 0.150);
    assert!(r.end_delay.median > 0.0 && r.end_delay.max < 0.060);
}

#[test]
fn online_flow_detector_tracks_offline_bounds() {
    let trials = flow_trials(60, 8);
    let speeds: Vec<TrialSpeed> = trials
        .iter()
        .map(|(t, online)| TrialSpeed {
            t: &t.t,
            speed: &t.speed,
            online: Some(online),
        })
        .collect();
    let r = compare_and_show(&speeds, &OnlineParams::flow());
    assert!(r.offline_refused.is_empty(), "{:?}", r.offline_refused);
    assert!(r.online_missed_start.is_empty() && r.online_missed_end.is_empty());
    // At 22 Hz one sample is 45 ms. Stated bounds (measured: start error p90 24 ms, max 45;
    // re-dated p90 6, max 11; end p90 6, max 10; start delay median 119, max 187; end delay
    // median 67, max 91).
    assert!(r.start_error.p90 < 0.040 && r.start_error.max < 0.070);
    assert!(r.redated_start_error.p90 < 0.015 && r.redated_start_error.max < 0.025);
    assert!(r.end_error.p90 < 0.015 && r.end_error.max < 0.025);
    assert!(r.start_delay.median < 0.150 && r.start_delay.max < 0.250);
    assert!(r.end_delay.median > 0.0 && r.end_delay.max < 0.120);
}

#[test]
fn online_events_come_in_order_once_per_trial() {
    let tr = trial(
        100.0,
        5.0,
        &[(0.5, 1.0, 0.8), (1.9, 1.2, 0.7), (3.4, 1.0, 0.9)],
        0.0,
        1,
    );
    let mut det = OnlineDetector::new(OnlineParams::mocap()).unwrap();
    for round in 0..2 {
        det.reset();
        let events: Vec<_> =
            tr.t.iter()
                .zip(&tr.speed)
                .filter_map(|(&t, &s)| det.push(t, s).unwrap())
                .collect();
        assert_eq!(events.len(), 3, "round {round}: {events:?}");
        assert!(matches!(events[0].event, OnlineEvent::Reach { .. }));
        let OnlineEvent::TransportStart { t: ts } = events[1].event else {
            panic!("{events:?}")
        };
        let OnlineEvent::TransportEnd { t: te, start, peak } = events[2].event else {
            panic!("{events:?}")
        };
        let (true_ts, true_te) = true_transport(&tr);
        assert!((ts - true_ts).abs() < 0.03 && (start - true_ts).abs() < 0.03);
        assert!((te - true_te).abs() < 0.03);
        assert!((peak - 0.7).abs() < 0.02, "{peak}");
        assert!(
            events[1].at > ts && events[2].at > te,
            "announced after the bounds"
        );
        assert!(det.finished());
    }
    // The same trial in mm/s with the mm preset, and with a history far shorter than the trial
    // (older samples dropped): the same events.
    let mm: Vec<f64> = tr.speed.iter().map(|s| s * 1000.0).collect();
    let short = OnlineParams {
        max_history: 64,
        ..OnlineParams::mocap_mm()
    };
    for params in [OnlineParams::mocap_mm(), short] {
        let mut d = OnlineDetector::new(params).unwrap();
        let got: Vec<_> =
            tr.t.iter()
                .zip(&mm)
                .filter_map(|(&t, &s)| d.push(t, s).unwrap())
                .collect();
        assert_eq!(got.len(), 3);
        let OnlineEvent::TransportEnd { t: te, start, .. } = got[2].event else {
            panic!("{got:?}")
        };
        let (true_ts, true_te) = true_transport(&tr);
        assert!((te - true_te).abs() < 0.03 && (start - true_ts).abs() < 0.03);
    }
    // Refused samples leave the state alone.
    det.reset();
    det.push(1.0, 0.0).unwrap();
    assert!(det.push(1.0, 0.0).is_err());
    assert!(det.push(f64::NAN, 0.0).is_err());
    assert!(det.push(1.01, f64::INFINITY).is_err());
    assert!(det.push(1.01, 0.0).is_ok());
}

#[test]
fn online_detector_ignores_rest_noise_and_missing_phases() {
    let mut det = OnlineDetector::new(OnlineParams::mocap()).unwrap();
    // Rest with noise under the reach floor: nothing happens.
    let rest = trial(100.0, 5.0, &[], 0.01, 3);
    for (&t, &s) in rest.t.iter().zip(&rest.speed) {
        assert_eq!(det.push(t, s).unwrap(), None);
    }
    // A reach and nothing more: a reach, never a transport.
    det.reset();
    let reach = trial(100.0, 3.0, &[(0.5, 1.0, 0.8)], 0.01, 4);
    let events: Vec<_> = reach
        .t
        .iter()
        .zip(&reach.speed)
        .filter_map(|(&t, &s)| det.push(t, s).unwrap())
        .collect();
    assert_eq!(events.len(), 1);
    assert!(matches!(events[0].event, OnlineEvent::Reach { .. }));
    assert!(!det.in_transport());
    // Hysteresis: jitter in the grasp pause up to 12 % of the reach peak (between pause and
    // start fractions) does not start a transport.
    det.reset();
    let mut tr = trial(100.0, 3.0, &[(0.5, 1.0, 0.8)], 0.0, 5);
    for (k, s) in tr.speed.iter_mut().enumerate().skip(160) {
        *s += 0.8 * 0.12 * (0.5 + 0.5 * (k as f64 * 0.7).sin());
    }
    let n =
        tr.t.iter()
            .zip(&tr.speed)
            .filter_map(|(&t, &s)| det.push(t, s).unwrap())
            .filter(|d| matches!(d.event, OnlineEvent::TransportStart { .. }))
            .count();
    assert_eq!(n, 0);
}

#[test]
fn distribution_percentiles_follow_numpy() {
    // numpy.percentile([1..=10], [50, 90]) = 5.5, 9.1.
    let v: Vec<f64> = (1..=10).rev().map(f64::from).collect();
    let d = Distribution::of(&v);
    assert_eq!((d.n, d.max), (10, 10.0));
    assert!((d.median - 5.5).abs() < 1e-12 && (d.p90 - 9.1).abs() < 1e-12);
    assert!(Distribution::of(&[]).median.is_nan());
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]

    /// Any finite input: no panic, at most one event of each kind, in the state machine's order,
    /// and the reported transport bounds in order.
    #[test]
    fn online_detector_never_panics(
        speeds in proptest::collection::vec(0.0f64..2.0, 0..600),
        history in 16usize..200,
    ) {
        let params = OnlineParams { max_history: history, ..OnlineParams::mocap() };
        let mut det = OnlineDetector::new(params).unwrap();
        let mut kinds = Vec::new();
        for (k, &s) in speeds.iter().enumerate() {
            if let Some(d) = det.push(k as f64 * 0.01, s).unwrap() {
                kinds.push(match d.event {
                    OnlineEvent::Reach { .. } => 0,
                    OnlineEvent::TransportStart { .. } => 1,
                    OnlineEvent::TransportEnd { t, start, .. } => {
                        proptest::prop_assert!(start <= t);
                        2
                    }
                });
            }
        }
        proptest::prop_assert_eq!(kinds.clone(), (0..kinds.len()).collect::<Vec<_>>());
    }

    /// Any finite input: the offline rule answers (a segmentation or a reason) without panic,
    /// and a segmentation has its phases in order.
    #[test]
    fn offline_rule_never_panics(speeds in proptest::collection::vec(0.0f64..2.0, 0..400)) {
        let t: Vec<f64> = (0..speeds.len()).map(|k| k as f64 * 0.01).collect();
        if let Ok(seg) = segment_offline(&t, &speeds, &OfflineParams::default()) {
            proptest::prop_assert!(seg.reach.start <= seg.transport.start);
            proptest::prop_assert!(seg.transport.start < seg.transport.end);
            proptest::prop_assert!(seg.transport.end <= seg.depart.end);
        }
    }
}
