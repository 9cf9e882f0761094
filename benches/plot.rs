//! The cost of drawing the plots, in process (no file written, no process started):
//! `careful plot trial`'s figure of `tests/data/plot/synthetic_trial.csv` (540 MoCap and 119
//! flow samples) as SVG text and as a BGR image, and `careful plot answers`' figure of one trial
//! (66 partials per source, early and final answers, three sources) likewise. The trial part
//! uses only `TrialPlot::to_svg` / `to_mat`, which the hand-written renderer had too, so the
//! same file measured the code before plotters.
//!
//! Measured when plotters replaced it (release builds, `valgrind --tool=callgrind` on
//! `careful plot trial tests/data/plot/synthetic_trial.csv`, instructions, so not the machine's
//! load): the SVG 2.69 M before, 2.89 M with plotters (1.07×); the PNG's pixels 28.6 M before
//! (OpenCV drawing, anti-aliased), 22.2 M (0.78×, plotters' bitmap backend, not anti-aliased);
//! the whole PNG save with OpenCV's `imwrite` 92.4 M and 82.0 M (0.89×). The process is ~350 M
//! either way (start-up), so `careful plot` takes the same wall time.
//!
//! `cargo bench --bench plot`.

use careful::plot::{read_trial_csv, SourcePlot, SpeedSeries, TrialPlot};
use careful::segment::offline::{filter_and_segment, OfflineParams};
use criterion::{black_box, criterion_group, criterion_main, Criterion};

fn source(s: &SpeedSeries) -> Option<SourcePlot> {
    let (filtered, seg) = filter_and_segment(&s.t, &s.speed, &OfflineParams::default());
    SourcePlot::new(s.t.clone(), s.speed.clone(), filtered, seg)
}

fn trial_plot() -> TrialPlot {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/plot/synthetic_trial.csv"
    );
    let text = std::fs::read_to_string(path).expect("the CSV");
    let trial = read_trial_csv(&text, path).expect("a trial");
    TrialPlot::new(
        "synthetic trial",
        100.0,
        source(&trial.mocap),
        source(&trial.flow),
    )
}

fn bench(c: &mut Criterion) {
    let plot = trial_plot();
    c.bench_function("plot trial: SVG", |b| {
        b.iter(|| black_box(&plot).to_svg().unwrap())
    });
    c.bench_function("plot trial: image (PNG's pixels)", |b| {
        b.iter(|| black_box(&plot).to_mat().unwrap())
    });
    answers::bench(c);
}

mod answers {
    use careful::plot::answers::{trials, AnswersPlot};
    use careful::service::answers::{AnswerSource, Stage};
    use careful::service::wire::Prediction;
    use criterion::{black_box, Criterion};

    fn answer(source: AnswerSource, stage: Stage, k: usize) -> Prediction {
        let p = 0.5 + 0.4 * (k as f64 / 10.0).sin();
        Prediction {
            trial: 0,
            protocol_trial: 17,
            source,
            stage,
            p_careful: p,
            p_heavy: 1.0 - p,
            careful: p >= 0.5,
            heavy: p < 0.5,
            confidence: p.max(1.0 - p),
            key_press: 100.0,
            transport_start: 101.0,
            transport_end: if stage == Stage::Final { 104.0 } else { -1.0 },
            last_sample: 101.0 + k as f64 / 22.0,
            frames: k as i32,
            latency_ms: 1.0,
            inference_ms: 0.5,
            reason: String::new(),
            task: None,
        }
    }

    pub fn bench(c: &mut Criterion) {
        let mut all = Vec::new();
        for s in [AnswerSource::Mocap, AnswerSource::Flow] {
            all.extend((1..=66).map(|k| answer(s, Stage::Partial, k)));
            all.push(answer(s, Stage::Early, 30));
            all.push(answer(s, Stage::Final, 66));
        }
        all.push(answer(AnswerSource::Fused, Stage::Final, 66));
        let plot = AnswersPlot::new("trial 17", trials(all, None), None).unwrap();
        c.bench_function("plot answers: SVG", |b| {
            b.iter(|| black_box(&plot).to_svg().unwrap())
        });
        c.bench_function("plot answers: image (PNG's pixels)", |b| {
            b.iter(|| black_box(&plot).to_mat().unwrap())
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
