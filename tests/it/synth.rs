//! Synthetic experiments: the effect sizes the parameters promise, the movement a motion-capture
//! person would accept (bell-shaped speed, tremor band, rigid markers, occlusion where the
//! shelves hide the hand), the session folders, the camera and the timing options.

use careful::experiment::markers::{MarkerLayout, OPTOTRAK_MISSING};
use careful::experiment::protocol::TrialTruth;
use careful::experiment::protocol::{Protocol, Start, Trial, Weight};
use careful::session::dumper::{DumpFolder, DumpType, Payload};
use careful::session::format::{SessionFile, StreamKind};
use careful::synth::motion::{self, Timeline};
use careful::synth::params::SynthParams;
use careful::synth::{subject_dir, subject_traits, synthesize, SynthConfig};
use rand::SeedableRng;
use std::path::Path;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Plans (without writing) every subject of an experiment: per subject, (trial, truth) pairs.
fn plan_all(cfg: &SynthConfig) -> Vec<Vec<(careful::experiment::protocol::Trial, TrialTruth)>> {
    subject_traits(cfg)
        .iter()
        .enumerate()
        .map(|(i, tr)| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed * 1000 + i as u64);
            let tl = Timeline::plan(&cfg.params, tr, &cfg.protocol.trials, 0.0, &mut rng);
            cfg.protocol.trials.iter().cloned().zip(tl.truth).collect()
        })
        .collect()
}

#[test]
fn effect_sizes_follow_the_parameters() {
    let cfg = SynthConfig::standard(11);
    let subjects = plan_all(&cfg);
    let med = |s: &[(careful::experiment::protocol::Trial, TrialTruth)], careful: bool| {
        let mut d: Vec<f64> = s
            .iter()
            .filter(|(t, _)| t.careful() == careful)
            .map(|(_, g)| g.transport_duration())
            .collect();
        median(&mut d)
    };
    let mut nc: Vec<f64> = subjects.iter().map(|s| med(s, false)).collect();
    let c: Vec<f64> = subjects.iter().map(|s| med(s, true)).collect();
    // Subject 8 moves carefully even with empty glasses.
    assert!((nc[7] - 2.04).abs() < 0.1, "subject 8 NC median {}", nc[7]);
    assert!(
        c[7] / nc[7] < 1.15,
        "subject 8 barely changes: {} vs {}",
        c[7],
        nc[7]
    );
    for (i, (a, b)) in nc.iter().zip(&c).enumerate() {
        if i != 7 {
            assert!(
                b / a > 1.2,
                "subject {}: careful {b} not clearly longer than {a}",
                i + 1
            );
        }
    }
    let others: Vec<f64> = nc
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != 7)
        .map(|(_, v)| *v)
        .collect();
    let mean = others.iter().sum::<f64>() / others.len() as f64;
    let sd =
        (others.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (others.len() - 1) as f64).sqrt();
    assert!((0.08..0.25).contains(&sd), "subject spread {sd}");
    let m = median(&mut nc);
    assert!((m - 1.47).abs() < 0.05, "median over subjects {m}");
    // Weight changes the duration only slightly.
    let mut w1 = Vec::new();
    let mut w2 = Vec::new();
    for s in &subjects {
        for (t, g) in s {
            if t.weight == Weight::W1 {
                w1.push(g.transport_duration())
            } else {
                w2.push(g.transport_duration())
            }
        }
    }
    let ratio = median(&mut w2) / median(&mut w1);
    assert!((0.98..1.08).contains(&ratio), "weight ratio {ratio}");
}

#[test]
fn the_same_seed_makes_the_same_experiment() {
    let a = plan_all(&SynthConfig::standard(5));
    let b = plan_all(&SynthConfig::standard(5));
    let c = plan_all(&SynthConfig::standard(6));
    assert_eq!(a[3], b[3]);
    assert_ne!(a[3], c[3]);
}

fn small(seed: u64, trials: &[u32]) -> SynthConfig {
    let mut cfg = SynthConfig::standard(seed);
    cfg.subjects = 1;
    cfg.protocol = Protocol::standard().select(trials);
    cfg
}

fn read_markers(dir: &Path) -> (DumpFolder, Vec<Vec<f64>>) {
    let f = DumpFolder::read(&dir.join("mocap")).unwrap();
    let rows = f
        .entries
        .iter()
        .map(|e| match &e.payload {
            Payload::Bottle(b) => b.iter().map(|v| v.as_f64().unwrap()).collect(),
            _ => panic!("mocap holds Bottles"),
        })
        .collect();
    (f, rows)
}

#[test]
fn markers_move_like_a_hand() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = small(21, &[17, 18, 20, 22]);
    synthesize(&cfg, tmp.path()).unwrap();
    let dir = subject_dir(tmp.path(), 1);
    let session = SessionFile::read(&dir).unwrap();
    session.check_folders(&dir).unwrap();
    let (folder, rows) = read_markers(&dir);
    assert!(rows.iter().all(|r| r.len() == 60));
    let times: Vec<f64> = folder.entries.iter().map(|e| e.time).collect();
    assert!(
        folder
            .entries
            .iter()
            .all(|e| e.extra_time.unwrap() > e.time),
        "received after stamped"
    );
    // 100 Hz, stamps from one clock with sub-millisecond jitter.
    for w in times.windows(2) {
        assert!((w[1] - w[0] - 0.01).abs() < 0.003, "{}", w[1] - w[0]);
    }
    // Rigid markers: the distance between the knuckle markers 1 and 2 stays put.
    let d12: Vec<f64> = rows
        .iter()
        .filter(|r| r[3] == 0.0 && r[7] == 0.0)
        .map(|r| ((r[0] - r[4]).powi(2) + (r[1] - r[5]).powi(2) + (r[2] - r[6]).powi(2)).sqrt())
        .collect();
    let mean = d12.iter().sum::<f64>() / d12.len() as f64;
    let sd = (d12.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / d12.len() as f64).sqrt();
    assert!(sd < 0.2, "rigid within noise: sd {sd} mm");
    // Hand position: mean of the visible markers, rigidly offset from the grasp point, so its
    // velocity is the hand's. Use the watch marker 4 where visible, else skip.
    for entry in &session.trials {
        let g = entry.truth.unwrap();
        let speed = |t0: f64, t1: f64| -> Vec<(f64, f64)> {
            let idx: Vec<usize> = (0..times.len())
                .filter(|&i| times[i] >= t0 && times[i] <= t1)
                .collect();
            let mut out = Vec::new();
            for w in idx.windows(5) {
                let (a, b) = (w[0], w[4]);
                let m = (0..15).find(|&m| rows[a][m * 4 + 3] == 0.0 && rows[b][m * 4 + 3] == 0.0);
                if let Some(m) = m {
                    let d: f64 = (0..3)
                        .map(|c| (rows[b][m * 4 + c] - rows[a][m * 4 + c]).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    out.push((times[w[2]], d / (times[b] - times[a])));
                }
            }
            out
        };
        let transport = speed(g.transport_start, g.transport_end);
        let (t_peak, v_peak) =
            transport
                .iter()
                .cloned()
                .fold((0.0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
        assert!(
            (300.0..1600.0).contains(&v_peak),
            "trial {}: peak {v_peak} mm/s",
            entry.trial
        );
        let rel = (t_peak - g.transport_start) / (g.transport_end - g.transport_start);
        assert!((0.25..0.7).contains(&rel), "bell-shaped: peak at {rel}");
        let rest = speed(g.key_press, g.reach_start);
        let v_rest = rest.iter().map(|s| s.1).fold(0.0, f64::max);
        assert!(v_rest < 0.1 * v_peak, "still at rest: {v_rest} mm/s");
        // The transport is the middle one of three speed peaks in the trial.
        let reach = speed(g.reach_start, g.reach_end)
            .iter()
            .map(|s| s.1)
            .fold(0.0, f64::max);
        let back = speed(g.return_start, g.return_end)
            .iter()
            .map(|s| s.1)
            .fold(0.0, f64::max);
        let dwell = speed(g.reach_end + 0.05, g.transport_start - 0.05)
            .iter()
            .map(|s| s.1)
            .fold(0.0, f64::max);
        assert!(
            reach > 5.0 * dwell && back > 5.0 * dwell && v_peak > 5.0 * dwell,
            "three peaks"
        );
    }
}

#[test]
fn tremor_sits_in_the_physiological_band() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = small(4, &[17, 18, 19]);
    cfg.params.marker_noise_mm = 0.02;
    cfg.params.dropout_rate_hz = 0.0;
    synthesize(&cfg, tmp.path()).unwrap();
    let dir = subject_dir(tmp.path(), 1);
    let session = SessionFile::read(&dir).unwrap();
    let (folder, rows) = read_markers(&dir);
    // The longest rest: from the end of trial 1's return to the start of trial 2's reach.
    let (a, b) = (
        session.trials[0].truth.unwrap(),
        session.trials[1].truth.unwrap(),
    );
    let idx: Vec<usize> = (0..rows.len())
        .filter(|&i| {
            folder.entries[i].time > a.return_end + 0.05
                && folder.entries[i].time < b.reach_start - 0.05
        })
        .collect();
    assert!(idx.len() > 60, "{} rest samples", idx.len());
    let mut best = (0.0, 0.0);
    let mut powers = Vec::new();
    let mut amplitude: f64 = 0.0;
    for axis in [0usize, 1, 2] {
        // Remove the linear trend (the hand settling), then look above voluntary movement.
        let raw: Vec<f64> = idx.iter().map(|&i| rows[i][axis]).collect();
        let n = raw.len() as f64;
        let kx = (n - 1.0) / 2.0;
        let my = raw.iter().sum::<f64>() / n;
        let slope = raw
            .iter()
            .enumerate()
            .map(|(k, v)| (k as f64 - kx) * (v - my))
            .sum::<f64>()
            / raw
                .iter()
                .enumerate()
                .map(|(k, _)| (k as f64 - kx).powi(2))
                .sum::<f64>();
        let x: Vec<f64> = raw
            .iter()
            .enumerate()
            .map(|(k, v)| v - slope * (k as f64 - kx))
            .collect();
        let mean = my;
        amplitude = amplitude.max(x.iter().map(|v| (v - mean).abs()).fold(0.0, f64::max));
        for fi in 30..=200 {
            let f = fi as f64 / 10.0;
            let (mut re, mut im) = (0.0, 0.0);
            for (k, v) in x.iter().enumerate() {
                let ph = 2.0 * std::f64::consts::PI * f * k as f64 / 100.0;
                re += (v - mean) * ph.cos();
                im += (v - mean) * ph.sin();
            }
            let p = re * re + im * im;
            powers.push(p);
            if p > best.1 {
                best = (f, p);
            }
        }
    }
    assert!(
        (7.5..=12.5).contains(&best.0),
        "tremor peak at {} Hz",
        best.0
    );
    assert!(amplitude < 1.0, "sub-millimetre: {amplitude} mm");
}

#[test]
fn occlusion_clusters_at_the_lower_right_slots() {
    let tmp = tempfile::tempdir().unwrap();
    // 18: low right (U), 19: low far right (Z), 17: high far left (H), 21: low far left (M).
    let cfg = small(8, &[17, 18, 19, 21]);
    synthesize(&cfg, tmp.path()).unwrap();
    let dir = subject_dir(tmp.path(), 1);
    let session = SessionFile::read(&dir).unwrap();
    let (folder, rows) = read_markers(&dir);
    let hidden_fraction = |g: &TrialTruth| {
        let idx: Vec<usize> = (0..rows.len())
            .filter(|&i| {
                folder.entries[i].time >= g.key_press && folder.entries[i].time < g.next_key_press
            })
            .collect();
        let hidden: usize = idx
            .iter()
            .map(|&i| (0..4).filter(|m| rows[i][m * 4 + 3] == 1.0).count())
            .sum();
        hidden as f64 / (4 * idx.len()) as f64
    };
    let f: Vec<f64> = session
        .trials
        .iter()
        .map(|t| hidden_fraction(&t.truth.unwrap()))
        .collect();
    assert!(f[1] > 2.0 * f[0] && f[1] > 2.0 * f[3], "{f:?}");
    assert!(f[2] > 2.0 * f[0] && f[2] > 2.0 * f[3], "{f:?}");
    // Occluded markers carry Optotrak's missing value.
    for r in &rows {
        for m in 0..15 {
            if r[m * 4 + 3] == 1.0 {
                assert_eq!(r[m * 4], OPTOTRAK_MISSING);
            } else {
                assert!(r[m * 4].abs() < 3000.0);
            }
        }
    }
}

#[test]
fn the_45_value_layout_uses_nan() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = small(9, &[18]);
    cfg.params.layout = MarkerLayout::XyzNan;
    synthesize(&cfg, tmp.path()).unwrap();
    let dir = subject_dir(tmp.path(), 1);
    let (_, rows) = read_markers(&dir);
    assert!(rows.iter().all(|r| r.len() == 45));
    let nan = rows
        .iter()
        .flat_map(|r| r.iter())
        .filter(|v| v.is_nan())
        .count();
    assert!(nan > 0 && nan % 3 == 0);
    let session = SessionFile::read(&dir).unwrap();
    assert_eq!(
        session.stream(StreamKind::Mocap).unwrap().layout,
        Some(MarkerLayout::XyzNan)
    );
}

#[test]
fn keys_and_session_file_match_the_truth() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = small(2, &[17, 30, 63]);
    let reports = synthesize(&cfg, tmp.path()).unwrap();
    let dir = subject_dir(tmp.path(), 1);
    assert_eq!(reports[0].dir, dir);
    let session = SessionFile::read(&dir).unwrap();
    assert_eq!(session.subject, Some(1));
    assert_eq!(
        session.trials.iter().map(|t| t.trial).collect::<Vec<_>>(),
        vec![17, 30, 63]
    );
    let keys = DumpFolder::read(&dir.join("keys")).unwrap();
    assert_eq!(keys.entries.len(), 4);
    for (e, t) in keys.entries.iter().zip(&session.trials) {
        assert!((e.time - t.truth.unwrap().key_press).abs() < 0.005);
    }
    assert_eq!(
        keys.info.source_port(),
        Some(careful::experiment::ports::KEYS_PORT)
    );
    match &session.source {
        careful::session::format::Source::Synth { seed, params, .. } => {
            assert_eq!(*seed, 2);
            assert_eq!(
                SynthParams::from_table(params).unwrap(),
                SynthParams::default()
            );
        }
        other => panic!("{other:?}"),
    }
    // The output folder is not overwritten.
    let err = synthesize(&cfg, tmp.path()).unwrap_err().to_string();
    assert!(err.contains("already exists"), "{err}");
}

#[test]
fn camera_frames_show_the_movement() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = small(3, &[20]);
    cfg.camera = Some(DumpType::Image);
    cfg.params.camera.drop_probability = 0.1;
    cfg.params.camera.clock_offset_s = 0.25;
    synthesize(&cfg, tmp.path()).unwrap();
    let dir = subject_dir(tmp.path(), 1);
    let session = SessionFile::read(&dir).unwrap();
    let g = session.trials[0].truth.unwrap();
    let cam = DumpFolder::read(&dir.join("camera")).unwrap();
    let duration = g.next_key_press - g.key_press + 2.0;
    let n = cam.entries.len() as f64;
    let rate = cfg.params.camera.rate_hz;
    assert!(
        n > 0.8 * duration * rate && n < 0.97 * duration * rate,
        "{n} frames at {rate} Hz with 10 % dropped"
    );
    let gaps = cam
        .entries
        .windows(2)
        .filter(|w| w[1].seq > w[0].seq + 1)
        .count();
    assert!(gaps > 0, "dropped frames leave gaps in the envelope count");
    // The clock offset shows in the envelope, not in the arrival time.
    let first = &cam.entries[0];
    assert!(first.time - first.extra_time.unwrap() > 0.2);
    let frames: Vec<(f64, Vec<u8>)> = cam
        .entries
        .iter()
        .map(|e| {
            let img = cam.load_image(e).unwrap();
            assert_eq!((img.width, img.height), (320, 240));
            (e.time - 0.25, img.to_rgb8().unwrap())
        })
        .collect();
    // Changed beyond the sensor noise (1 grey level: at most ±3.5 per frame, ±7 between two).
    let changed = |a: &[u8], b: &[u8]| a.iter().zip(b).filter(|(&x, &y)| x.abs_diff(y) > 8).count();
    let moving: usize = frames
        .windows(2)
        .filter(|w| w[0].0 > g.transport_start_5pc && w[1].0 < g.transport_end_5pc)
        .map(|w| changed(&w[0].1, &w[1].1))
        .sum();
    let still: usize = frames
        .windows(2)
        .filter(|w| w[0].0 > g.key_press + 0.05 && w[1].0 < g.reach_start)
        .map(|w| changed(&w[0].1, &w[1].1))
        .sum();
    assert!(
        moving > 20 * still.max(1),
        "moving {moving} vs still {still}"
    );
}

#[test]
fn bad_parameters_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = small(1, &[17]);
    cfg.params.careful_peak_at = 0.95;
    let err = synthesize(&cfg, tmp.path()).unwrap_err().to_string();
    assert!(err.contains("careful_peak_at"), "{err}");
    let _ = motion::MARKERS;
}

/// Every transport of the first `subjects` subjects as the planned hand path, sampled every
/// `dt` seconds from its start to its end: (subject index, trial, positions). Subject `i`'s plan
/// is seeded with `seed + i`.
fn planned_transports(
    cfg: &SynthConfig,
    subjects: usize,
    seed: u64,
    dt: f64,
) -> Vec<(usize, Trial, Vec<[f64; 3]>)> {
    let mut out = Vec::new();
    for (i, tr) in subject_traits(cfg).iter().enumerate().take(subjects) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed + i as u64);
        let tl = Timeline::plan(&cfg.params, tr, &cfg.protocol.trials, 0.0, &mut rng);
        for (t, g) in cfg.protocol.trials.iter().zip(&tl.truth) {
            let mut hint = 0;
            let n = ((g.transport_end - g.transport_start) / dt) as usize;
            let pos = (0..=n)
                .map(|k| tl.hand(g.transport_start + k as f64 * dt, &mut hint).0)
                .collect();
            out.push((i, t.clone(), pos));
        }
    }
    out
}

/// Per transport: (careful, heavy, lift-off vertical speed mm/s, mean |jerk| mm/s³), from the
/// planned hand path without tremor, sampled at 1 kHz.
fn transport_kinematics(cfg: &SynthConfig) -> Vec<(bool, bool, f64, f64)> {
    let dt = 0.001;
    let mut out = Vec::new();
    for (_, t, pos) in planned_transports(cfg, 6, 0, dt) {
        let d = |v: &[[f64; 3]]| -> Vec<[f64; 3]> {
            v.windows(2)
                .map(|w| {
                    [
                        (w[1][0] - w[0][0]) / dt,
                        (w[1][1] - w[0][1]) / dt,
                        (w[1][2] - w[0][2]) / dt,
                    ]
                })
                .collect()
        };
        let vel = d(&pos);
        let jerk = d(&d(&vel));
        // Lift-off: the first quarter of the movement, where the glass leaves the surface.
        let lift = vel[..vel.len() / 4]
            .iter()
            .map(|v| v[2].abs())
            .fold(0.0, f64::max);
        let mean_jerk = jerk
            .iter()
            .map(|j| (j[0] * j[0] + j[1] * j[1] + j[2] * j[2]).sqrt())
            .sum::<f64>()
            / jerk.len() as f64;
        out.push((t.careful(), t.heavy(), lift, mean_jerk));
    }
    out
}

#[test]
fn careful_is_smoother_and_weight_shows_at_lift_off() {
    let mut cfg = SynthConfig::standard(12);
    cfg.params.tremor_mm = 0.0;
    let k = transport_kinematics(&cfg);
    let pick = |careful: bool, heavy: Option<bool>, f: fn(&(bool, bool, f64, f64)) -> f64| {
        let mut v: Vec<f64> = k
            .iter()
            .filter(|x| x.0 == careful && heavy.is_none_or(|h| x.1 == h))
            .map(f)
            .collect();
        median(&mut v)
    };
    let jerk_c = pick(true, None, |x| x.3);
    let jerk_nc = pick(false, None, |x| x.3);
    assert!(jerk_c < 0.6 * jerk_nc, "careful jerk {jerk_c} vs {jerk_nc}");
    for careful in [false, true] {
        let light = pick(careful, Some(false), |x| x.2);
        let heavy = pick(careful, Some(true), |x| x.2);
        println!(
            "careful {careful}: lift-off vertical speed heavy/light = {:.3}",
            heavy / light
        );
        assert!(
            heavy < 0.95 * light,
            "lift-off vertical speed heavy {heavy} vs light {light}"
        );
        assert!(
            heavy > 0.6 * light,
            "but only slightly slower: {heavy} vs {light}"
        );
    }
}

#[test]
fn the_command_line_runs_a_selection() {
    use careful::cli::{Cli, Command};
    use clap::Parser;
    let tmp = tempfile::tempdir().unwrap();
    let params = tmp.path().join("params.toml");
    std::fs::write(&params, "always_careful_subject = 0\nlift_mm = 70.0\n").unwrap();
    let out = tmp.path().join("out");
    let cli = Cli::try_parse_from([
        "careful",
        "synth",
        "--subjects",
        "2",
        "--seed",
        "4",
        "--trials",
        "17-18,40",
        "--nan-layout",
        "--params",
        params.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ])
    .unwrap();
    let Command::Synth(args) = cli.command else {
        panic!("parsed as synth")
    };
    careful::cli::synth::run(&args).unwrap();
    for s in [1, 2] {
        let session = SessionFile::read(&subject_dir(&out, s)).unwrap();
        assert_eq!(
            session.trials.iter().map(|t| t.trial).collect::<Vec<_>>(),
            vec![17, 18, 40]
        );
        let careful::session::format::Source::Synth { params, .. } = &session.source else {
            panic!()
        };
        let params = SynthParams::from_table(params).unwrap();
        assert_eq!(params.lift_mm, 70.0);
        assert_eq!(params.always_careful_subject, 0);
        assert_eq!(params.layout, MarkerLayout::XyzNan);
    }
    let bad = Cli::try_parse_from([
        "careful",
        "synth",
        "--subjects",
        "1",
        "--trials",
        "9-3",
        "--out",
        "x",
    ])
    .unwrap();
    let Command::Synth(args) = bad.command else {
        panic!()
    };
    let e = careful::cli::synth::run(&args).unwrap_err().to_string();
    assert!(e.contains("--trials"), "{e}");
}

/// The transport median `careful synth` prints per subject is the median, over the experimental
/// trials of that carefulness, of the 5 %-of-peak bounds the session's trials carry (what the
/// paper and the offline segmentation measure), not of the longer rest-to-rest motion.
#[test]
fn the_printed_transport_median_is_that_of_the_5pc_bounds() {
    use careful::experiment::protocol::Carefulness;
    let tmp = tempfile::tempdir().unwrap();
    // Familiarisation trials 1-4 are in the session but not in the median.
    let trials: Vec<u32> = (1..=4).chain(17..=32).collect();
    let cfg = small(14, &trials);
    let reports = synthesize(&cfg, tmp.path()).unwrap();
    let session = SessionFile::read(&subject_dir(tmp.path(), 1)).unwrap();
    let line = careful::cli::synth::subject_line(&reports[0]);
    for (level, tag) in [(Carefulness::NC, "NC"), (Carefulness::C, "C")] {
        let mut bounds: Vec<f64> = session
            .trials
            .iter()
            .filter(|t| t.carefulness == level && t.trial >= 17)
            .map(|t| {
                let g = t.truth.unwrap();
                g.transport_end_5pc - g.transport_start_5pc
            })
            .collect();
        assert_eq!(bounds.len(), 8);
        let mut rest_to_rest: Vec<f64> = session
            .trials
            .iter()
            .filter(|t| t.carefulness == level && t.trial >= 17)
            .map(|t| t.truth.unwrap().transport_end - t.truth.unwrap().transport_start)
            .collect();
        let want = median(&mut bounds);
        let printed = line
            .split(&format!(" {tag} "))
            .nth(1)
            .and_then(|rest| rest.split(" s").next())
            .unwrap_or_else(|| panic!("no `{tag} … s` in {line}"));
        assert_eq!(printed, format!("{want:.2}"), "{line}");
        // The rest-to-rest motion is visibly longer: the two could not be confused.
        assert!(median(&mut rest_to_rest) > want + 0.1, "{line}");
    }
}

/// Per transport of the first `subjects` subjects: (subject, trial, speed-peak time as a
/// fraction of the transport, path length in mm), from the hand's smooth path (tremor off).
fn transport_shapes(cfg: &SynthConfig, subjects: usize) -> Vec<(usize, Trial, f64, f64)> {
    let mut out = Vec::new();
    for (i, t, pos) in planned_transports(cfg, subjects, 100, 0.002) {
        let step: Vec<f64> = pos
            .windows(2)
            .map(|w| {
                ((w[1][0] - w[0][0]).powi(2)
                    + (w[1][1] - w[0][1]).powi(2)
                    + (w[1][2] - w[0][2]).powi(2))
                .sqrt()
            })
            .collect();
        let peak = step
            .iter()
            .enumerate()
            .fold((0, 0.0), |m, (k, &s)| if s > m.1 { (k, s) } else { m })
            .0;
        out.push((i, t, peak as f64 / step.len() as f64, step.iter().sum()));
    }
    out
}

#[test]
fn direction_and_slot_change_the_movement_more_than_weight_does() {
    let mut cfg = SynthConfig::standard(13);
    cfg.params.tremor_mm = 0.0;
    cfg.params.orientation_wobble_rad = 0.0;
    let peak_shift = |shapes: &[(usize, Trial, f64, f64)]| {
        let med = |f: &dyn Fn(&Trial) -> bool| {
            let mut v: Vec<f64> = shapes.iter().filter(|s| f(&s.1)).map(|s| s.2).collect();
            median(&mut v)
        };
        let direction = med(&|t| t.start == Start::Shelf) - med(&|t| t.start == Start::Scale);
        let weight = med(&|t| t.heavy()) - med(&|t| !t.heavy());
        (direction, weight)
    };
    // Drawn out of a slot, the glass starts slowly (the speed peaks later); set into one, the
    // hand decelerates longer (it peaks earlier). Weight's slower lift-off moves the peak less.
    let (direction, weight) = peak_shift(&transport_shapes(&cfg, 4));
    println!("speed peak shift: direction {direction:.3}, weight {weight:.3}");
    assert!(
        direction > 0.06,
        "direction moves the speed peak by {direction}"
    );
    assert!(weight > 0.0, "heavy glasses peak later: {weight}");
    assert!(
        direction > 2.0 * weight,
        "direction {direction} vs weight {weight}"
    );
    // Without the direction effects and habits, both directions share one profile.
    let mut flat = cfg.clone();
    flat.params.slot_exit_onset_order = 0.0;
    flat.params.slot_entry_offset_order = 0.0;
    flat.params.placement_onset_spread = 0.0;
    let (direction, _) = peak_shift(&transport_shapes(&flat, 4));
    assert!(
        direction.abs() < 0.03,
        "no direction effect left: {direction}"
    );
}

#[test]
fn no_path_is_taken_twice_unless_the_spreads_are_zero() {
    // The light, not-careful transport of one placement in two subjects: the same path when
    // every path spread is zero, different ones with the defaults.
    let path_lengths = |cfg: &SynthConfig| -> Vec<(f64, f64)> {
        let shapes = transport_shapes(cfg, 2);
        let pick = |subject: usize| -> Vec<f64> {
            shapes
                .iter()
                .filter(|s| s.0 == subject && !s.1.heavy() && !s.1.careful())
                .map(|s| s.3)
                .collect()
        };
        pick(0).into_iter().zip(pick(1)).collect()
    };
    let mut cfg = SynthConfig::standard(14);
    cfg.protocol = Protocol::standard().select(&(17..=80).collect::<Vec<_>>());
    cfg.params.tremor_mm = 0.0;
    cfg.params.orientation_wobble_rad = 0.0;
    let varied = path_lengths(&cfg);
    assert_eq!(varied.len(), 16);
    let differ = varied.iter().filter(|(a, b)| (a - b).abs() > 1.0).count();
    assert!(
        differ >= 12,
        "{differ} of 16 placements differ by over 1 mm: {varied:?}"
    );
    cfg.params.lift_spread_mm = 0.0;
    cfg.params.path_spread_mm = 0.0;
    cfg.params.subject_lift_spread_mm = 0.0;
    for (a, b) in path_lengths(&cfg) {
        // Sampled at 2 ms along transports of different durations: equal up to the chords.
        assert!(
            (a - b).abs() < 0.05,
            "same placement, same path: {a} vs {b}"
        );
    }
}
