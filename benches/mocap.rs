//! Per-sample cost of the online MoCap stage: Bottle bytes → marker frame → gap rule → causal
//! 10 Hz low-pass (x, y, z) → velocity → features, against the bare low-pass alone.
//!
//! Run with `cargo bench --bench mocap`. Besides criterion's report, prints ns/sample for both
//! and their ratio.

use careful::dsp::{butter_lowpass, CausalFilter, Sos};
use careful::kinematics::{FeatureStream, Features, VelocityStream};
use careful::mocap::{MarkerFrame, OnlineGapFiller, TimedSample};
use criterion::{black_box, criterion_group, Criterion, Throughput};
use std::time::Instant;
use yarp_proto::bottle::{Bottle, Value};

const FS_HZ: f64 = 100.0;
const SAMPLES: usize = 2000;
const MARKER: usize = 2;

/// Wire bytes of one Optotrak frame per sample (60 values, flat), with the chosen marker
/// occluded in short bursts.
fn recording() -> Vec<Vec<u8>> {
    (0..SAMPLES)
        .map(|i| {
            let t = i as f64 / FS_HZ;
            let occluded = i % 97 < 4;
            let mut b = Bottle::new();
            for m in 0..15 {
                let phase = m as f64 * 0.3;
                b.push(Value::Float64(300.0 * (t + phase).sin()));
                b.push(Value::Float64(200.0 * (0.7 * t + phase).cos()));
                b.push(Value::Float64(50.0 * t));
                b.push(Value::Float64(if m == MARKER && occluded {
                    1.0
                } else {
                    0.0
                }));
            }
            b.to_bytes()
        })
        .collect()
}

/// The online MoCap stage for one marker.
struct Stage {
    gaps: OnlineGapFiller,
    filters: [CausalFilter; 3],
    velocity: VelocityStream,
    features: FeatureStream,
    decided: Vec<TimedSample>,
}

impl Stage {
    fn new(sos: &Sos) -> Stage {
        Stage {
            gaps: OnlineGapFiller::default(),
            filters: [0, 1, 2].map(|_| CausalFilter::new(sos)),
            velocity: VelocityStream::new(),
            features: FeatureStream::new(),
            decided: Vec::with_capacity(16),
        }
    }

    /// Processes one frame's bytes; returns the last feature frame produced, if any.
    fn push(&mut self, t: f64, bytes: &[u8]) -> Option<Features> {
        let bottle = Bottle::decode(bytes).expect("valid bottle");
        let frame = MarkerFrame::from_bottle(&bottle).expect("valid frame");
        self.decided.clear();
        self.gaps
            .push(t, frame.position(MARKER), &mut self.decided)
            .expect("ascending time");
        let mut last = None;
        for s in &self.decided {
            let Some(p) = s.sample.position() else {
                self.velocity.reset();
                self.features.reset();
                continue;
            };
            let q = [0, 1, 2].map(|d| self.filters[d].step(p[d]));
            if let Some(v) = self.velocity.push(q, 1.0 / FS_HZ) {
                last = Some(self.features.push(v));
            }
        }
        last
    }
}

fn run_stage(sos: &Sos, frames: &[Vec<u8>]) -> f64 {
    let mut stage = Stage::new(sos);
    let mut acc = 0.0;
    for (i, bytes) in frames.iter().enumerate() {
        if let Some(f) = stage.push(i as f64 / FS_HZ, bytes) {
            acc += f.speed;
        }
    }
    acc
}

fn run_filter(sos: &Sos, xs: &[f64]) -> f64 {
    let mut f = CausalFilter::new(sos);
    xs.iter().map(|&x| f.step(x)).sum()
}

fn benches(c: &mut Criterion) {
    let sos = butter_lowpass(2, 10.0, FS_HZ).unwrap();
    let frames = recording();
    let xs: Vec<f64> = (0..SAMPLES).map(|i| (i as f64 * 0.01).sin()).collect();
    let mut g = c.benchmark_group("mocap");
    g.throughput(Throughput::Elements(SAMPLES as u64));
    g.bench_function("stage_per_sample", |b| {
        b.iter(|| run_stage(black_box(&sos), black_box(&frames)))
    });
    g.bench_function("bare_filter_per_sample", |b| {
        b.iter(|| run_filter(black_box(&sos), black_box(&xs)))
    });
    g.finish();
}

/// Median over repeats of the time per sample, in ns.
fn ns_per_sample(mut f: impl FnMut() -> f64) -> f64 {
    let mut times: Vec<f64> = (0..31)
        .map(|_| {
            let start = Instant::now();
            black_box(f());
            start.elapsed().as_nanos() as f64 / SAMPLES as f64
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

fn summary() {
    let sos = butter_lowpass(2, 10.0, FS_HZ).unwrap();
    let frames = recording();
    let xs: Vec<f64> = (0..SAMPLES).map(|i| (i as f64 * 0.01).sin()).collect();
    let stage = ns_per_sample(|| run_stage(black_box(&sos), black_box(&frames)));
    let bare = ns_per_sample(|| run_filter(black_box(&sos), black_box(&xs)));
    let decode = ns_per_sample(|| {
        frames
            .iter()
            .map(|b| Bottle::decode(black_box(b)).map_or(0, |b| b.len()) as f64)
            .sum()
    });
    let frame = ns_per_sample(|| {
        frames
            .iter()
            .filter_map(|b| MarkerFrame::from_bottle(&Bottle::decode(black_box(b)).ok()?).ok())
            .filter_map(|f| f.position(MARKER))
            .map(|p| p[0])
            .sum()
    });
    println!("of which Bottle::decode: {decode:.1} ns/sample; decode + MarkerFrame: {frame:.1} ns/sample");
    println!(
        "mocap stage: {stage:.1} ns/sample; bare 2nd-order 10 Hz filter (one coordinate): \
         {bare:.1} ns/sample; ratio {:.1}x",
        stage / bare
    );
}

criterion_group!(group, benches);

fn main() {
    group();
    Criterion::default().configure_from_args().final_summary();
    summary();
}
