//! Per-frame cost of the whole flow stage at 320×240 (grey conversion, Farneback, threshold,
//! moving-region mean, 4 Hz low-pass) on a fixed sequence of textured frames, and of the bare
//! Farneback call, and of the stage with DIS flow in Farneback's place (`--flow dis`), with the
//! ratio; with `$CAREFUL_PYTHON` set, the same Farneback call with the same parameters
//! on the same frames in opencv-python (`scripts/bench_flow_opencv.py`), and the ratio.
//!
//! Run: `cargo bench --bench flow` (optional: `-- --frames 120 --repeats 3`).

use careful::flow::texture::{render, Patch, Texture};
use careful::flow::{FarnebackParams, FlowMethod, FlowParams, FlowStage};
use opencv::core::{Mat, Scalar, CV_32FC2, CV_8UC1};
use opencv::prelude::*;
use std::io::Write as _;
use std::path::Path;
use std::time::Instant;
use yarp_proto::image::{Image, PixelCode};

const W: u32 = 320;
const H: u32 = 240;

/// A hand-sized textured patch carried along a minimum-jerk path over a textured background,
/// out and back, with a small global shift of the background (camera shake) every 7th frame.
fn sequence(frames: usize) -> Vec<Image> {
    let bg = Texture::random(2020);
    let tex = Texture::random(2021);
    (0..frames)
        .map(|k| {
            let phase = (k % 60) as f64 / 59.0;
            let tau = if phase < 0.5 {
                2.0 * phase
            } else {
                2.0 - 2.0 * phase
            };
            let s = 10.0 * tau.powi(3) - 15.0 * tau.powi(4) + 6.0 * tau.powi(5);
            let patch = Patch {
                texture: tex.clone(),
                x: 30.0 + 180.0 * s,
                y: 80.0 + 40.0 * s,
                width: 80.0,
                height: 60.0,
            };
            let shake = if k % 7 == 0 { 0.7 } else { 0.0 };
            render(W, H, PixelCode::RGB, &bg, (shake, 0.0), Some(&patch)).expect("render")
        })
        .collect()
}

fn write_pgm(path: &Path, img: &Image) -> std::io::Result<()> {
    let grey = img.to_gray8().expect("grey");
    let mut f = std::fs::File::create(path)?;
    write!(f, "P5\n{} {}\n255\n", img.width, img.height)?;
    f.write_all(&grey)
}

fn best(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[0]
}

/// CPU time of the calling thread in ns (Linux `/proc/thread-self/schedstat`, first field):
/// unlike wall time, not inflated by other processes sharing the cores.
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

/// Runs `body` (which processes `per_run` frames) `repeats` times; best wall and best
/// calling-thread CPU ms per frame.
fn measure(repeats: usize, per_run: usize, mut body: impl FnMut()) -> (f64, Option<f64>) {
    let (mut wall, mut cpu) = (Vec::new(), Vec::new());
    for _ in 0..repeats {
        let (c0, t0) = (thread_cpu_ns(), Instant::now());
        body();
        wall.push(t0.elapsed().as_secs_f64() * 1e3 / per_run as f64);
        if let (Some(a), Some(b)) = (c0, thread_cpu_ns()) {
            cpu.push((b - a) as f64 * 1e-6 / per_run as f64);
        }
    }
    let cpu = (!cpu.is_empty()).then(|| best(cpu));
    (best(wall), cpu)
}

/// The whole stage per frame with the flow `method`: (wall, CPU) ms, best of the repeats.
fn bench_stage(frames: &[Image], repeats: usize, method: FlowMethod) -> (f64, Option<f64>) {
    let params = FlowParams {
        method,
        ..FlowParams::default()
    };
    measure(repeats, frames.len() - 1, || {
        let mut stage = FlowStage::new(params).expect("stage");
        stage.push(&frames[0], 0.0).expect("first");
        for (k, f) in frames.iter().enumerate().skip(1) {
            let s = stage.push(f, k as f64 / 22.0).expect("push");
            std::hint::black_box(s);
        }
    })
}

/// The bare Farneback call on pre-converted grey Mats per frame: (wall, CPU) ms.
fn bench_farneback(frames: &[Image], repeats: usize) -> (f64, Option<f64>) {
    let p = FarnebackParams::default();
    let greys: Vec<Mat> = frames
        .iter()
        .map(|f| {
            let g = f.to_gray8().expect("grey");
            let mut m =
                Mat::new_rows_cols_with_default(H as i32, W as i32, CV_8UC1, Scalar::all(0.0))
                    .expect("mat");
            m.data_bytes_mut().expect("bytes").copy_from_slice(&g);
            m
        })
        .collect();
    let mut flow = Mat::new_rows_cols_with_default(H as i32, W as i32, CV_32FC2, Scalar::all(0.0))
        .expect("mat");
    measure(repeats, greys.len() - 1, || {
        for w in greys.windows(2) {
            p.calc(&w[0], &w[1], &mut flow).expect("farneback");
        }
    })
}

/// ms per frame of the stage's own work around Farneback: grey conversion into a reused
/// buffer, and threshold + mean over a flow field, best of the repeats.
fn bench_overhead(frames: &[Image], repeats: usize) -> (f64, f64) {
    let mut grey = vec![0u8; (W * H) as usize];
    let mut stage =
        careful::flow::FlowEstimator::new(FarnebackParams::default(), 0.5).expect("est");
    stage.push(&frames[0]).expect("first");
    stage.push(&frames[1]).expect("second");
    let field: Vec<opencv::core::Vec2f> = stage.field().data_typed().expect("field").to_vec();
    let (mut g, mut m) = (Vec::new(), Vec::new());
    for _ in 0..repeats {
        let start = Instant::now();
        for f in frames {
            careful::flow::gray_into(f, &mut grey).expect("grey");
            std::hint::black_box(&grey);
        }
        g.push(start.elapsed().as_secs_f64() * 1e3 / frames.len() as f64);
        let start = Instant::now();
        for _ in frames {
            std::hint::black_box(careful::flow::moving_mean(
                std::hint::black_box(&field),
                0.5,
            ));
        }
        m.push(start.elapsed().as_secs_f64() * 1e3 / frames.len() as f64);
    }
    (best(g), best(m))
}

/// opencv-python's (Farneback, Farneback + threshold + mean) ms per frame, wall and thread CPU.
fn python(dir: &Path, threads: i32, repeats: usize) -> Option<[f64; 4]> {
    let py = std::env::var("CAREFUL_PYTHON").ok()?;
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/bench_flow_opencv.py");
    let p = FarnebackParams::default();
    let out = std::process::Command::new(py)
        .arg(script)
        .arg(dir)
        .args([
            "--threads",
            &threads.to_string(),
            "--repeats",
            &repeats.to_string(),
        ])
        .args([
            "--pyr-scale",
            &p.pyr_scale.to_string(),
            "--levels",
            &p.levels.to_string(),
        ])
        .args([
            "--winsize",
            &p.winsize.to_string(),
            "--iterations",
            &p.iterations.to_string(),
        ])
        .args([
            "--poly-n",
            &p.poly_n.to_string(),
            "--poly-sigma",
            &p.poly_sigma.to_string(),
        ])
        .args([
            "--threshold",
            &FlowParams::default().magnitude_threshold.to_string(),
        ])
        .output()
        .ok()?;
    if !out.status.success() {
        eprintln!(
            "python bench failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        return None;
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let field = |key: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(key))
            .and_then(|v| v.trim().parse::<f64>().ok())
    };
    if let Some(v) = text.lines().find(|l| l.starts_with("opencv ")) {
        println!("  python: {v}");
    }
    Some([
        field("farneback_ms_per_frame")?,
        field("stage_ms_per_frame")?,
        field("farneback_cpu_ms_per_frame")?,
        field("stage_cpu_ms_per_frame")?,
    ])
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let opt = |name: &str, default: usize| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .and_then(|v| v.parse().ok())
            .unwrap_or(default)
    };
    let (n, repeats) = (opt("--frames", 120), opt("--repeats", 3));
    println!(
        "flow stage at {W}x{H}, {n} frames, {repeats} repeats (best of), Farneback {:?}",
        FarnebackParams::default()
    );
    let frames = sequence(n);
    let dir = tempfile::tempdir().expect("tempdir");
    for (k, f) in frames.iter().enumerate() {
        write_pgm(&dir.path().join(format!("{k:05}.pgm")), f).expect("pgm");
    }
    let default_threads = opencv::core::get_num_threads().unwrap_or(-1);
    for threads in [default_threads, 1] {
        opencv::core::set_num_threads(threads).expect("threads");
        let (stage, stage_cpu) = bench_stage(&frames, repeats, FlowMethod::Farneback);
        let (dis, dis_cpu) = bench_stage(&frames, repeats, FlowMethod::Dis);
        let (farneback, farneback_cpu) = bench_farneback(&frames, repeats);
        let (grey, mean) = bench_overhead(&frames, repeats);
        println!("OpenCV threads {threads}:");
        println!(
            "  ours, around Farneback: grey conversion {grey:.3} ms/frame, threshold + mean {mean:.3} ms/frame"
        );
        println!(
            "  ours (Rust, system OpenCV {}): wall: stage {stage:.3} ms/frame, Farneback alone {farneback:.3} ms/frame",
            opencv::core::get_version_string().unwrap_or_default()
        );
        // With one OpenCV thread all work is on the calling thread: its CPU time is the cost.
        let cpu = (threads == 1)
            .then_some(())
            .and(stage_cpu.zip(farneback_cpu));
        if let Some((sc, fc)) = cpu {
            println!(
                "  ours: thread CPU: stage {sc:.3} ms/frame, Farneback alone {fc:.3} ms/frame"
            );
        }
        println!(
            "  the stage with DIS flow (--flow dis): wall {dis:.3} ms/frame{}; Farneback stage / DIS stage {:.1}",
            match (threads == 1).then_some(dis_cpu).flatten() {
                Some(c) => format!(", thread CPU {c:.3} ms/frame"),
                None => String::new(),
            },
            stage / dis
        );
        match python(dir.path(), threads, repeats) {
            Some([pf, ps, pfc, psc]) => {
                println!(
                    "  opencv-python: wall: Farneback {pf:.3} ms/frame, Farneback + threshold + mean {ps:.3} ms/frame"
                );
                println!(
                    "  ratio ours / python, wall: Farneback {:.2}, stage {:.2}",
                    farneback / pf,
                    stage / ps
                );
                if let Some((sc, fc)) = cpu {
                    println!(
                        "  opencv-python: thread CPU: Farneback {pfc:.3} ms/frame, Farneback + threshold + mean {psc:.3} ms/frame"
                    );
                    println!(
                        "  ratio ours / python, thread CPU: Farneback {:.2}, stage {:.2}",
                        fc / pfc,
                        sc / psc
                    );
                }
            }
            None => println!("  (set CAREFUL_PYTHON to compare with opencv-python)"),
        }
    }
}
