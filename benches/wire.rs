//! The cost of putting one answer on the wire: `Prediction::from_answer` + `to_bottle` (what the
//! service's encoder does per answer), the Bottle's binary form, and the reverse
//! (`Bottle::decode` + `Prediction::from_bottle`), plus one RPC `status` answer, and one
//! `scope:o` row (`service::scope`: the answer thread's work per feature frame, before the
//! port's write).
//!
//! `cargo bench --bench wire`.

use careful::pipeline::SkipReason;
use careful::service::answers::{Answer, AnswerSource, SkipCause, Stage};
use careful::service::rpc;
use careful::service::serve::Status;
use careful::service::wire::{self, Prediction};
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use yarp_proto::bottle::Bottle;

fn answer(skipped: bool) -> Answer {
    Answer {
        run: 1,
        trial: 3,
        source: AnswerSource::Mocap,
        stage: if skipped {
            Stage::Skipped
        } else {
            Stage::Partial
        },
        task: None,
        p: if skipped {
            [None, None]
        } else {
            [Some(0.93), Some(0.12)]
        },
        key_press: 1700000012.5,
        transport_start: 1700000013.125,
        transport_end: f64::NAN,
        last_sample: 1700000013.5,
        frames: 9,
        arrival: 0.0,
        inference_ms: 1.5,
        skip: skipped.then_some(SkipCause::Pipeline(SkipReason::NoReach)),
    }
}

fn bench(c: &mut Criterion) {
    let encode = wire::encoder();
    let partial = answer(false);
    let skipped = answer(true);
    c.bench_function("encode partial (from_answer + to_bottle)", |b| {
        b.iter(|| encode(black_box(&partial), Some(19), 4.25))
    });
    c.bench_function("encode skipped (with reason)", |b| {
        b.iter(|| encode(black_box(&skipped), Some(19), 4.25))
    });
    let bottle = encode(&partial, Some(19), 4.25);
    c.bench_function("to_bytes", |b| b.iter(|| black_box(&bottle).to_bytes()));
    let bytes = bottle.to_bytes();
    c.bench_function("decode + from_bottle", |b| {
        b.iter(|| Prediction::from_bottle(&Bottle::decode(black_box(&bytes)).unwrap()).unwrap())
    });
    let mut st = Status {
        models: vec!["careful-mocap-lstm careful mocap lstm loso 0.81".into(); 4],
        ..Status::default()
    };
    st.latencies_ms.extend((0..4096).map(|i| i as f64 * 0.01));
    st.inference_ms.extend((0..4096).map(|i| i as f64 * 0.005));
    let request = Bottle::parse_text("status");
    c.bench_function("rpc status (4096 latencies)", |b| {
        b.iter(|| rpc::answer(black_box(&request), &st, 0.0))
    });
}

fn scope(c: &mut Criterion) {
    use careful::kinematics::Features;
    use careful::pipeline::{Event, FeatureFrame, PathEvent, Source};
    use careful::service::scope::{self, Scope};
    let mut s = Scope::new(Some(17));
    let at = |event| PathEvent {
        run: 1,
        arrival: 0.0,
        event,
    };
    s.on_event(
        Source::Mocap,
        &at(Event::TrialStarted {
            trial: 0,
            key_press: 1.0,
        }),
    );
    s.on_answer(&answer(false));
    let frame = at(Event::Frame {
        trial: 0,
        frame: FeatureFrame {
            t: 1700000013.5,
            features: Features {
                speed: 420.0,
                ..Features::default()
            },
        },
    });
    c.bench_function("scope row (on_event + bottle + to_bytes)", |b| {
        b.iter(|| {
            let row = s.on_event(Source::Mocap, black_box(&frame)).unwrap();
            scope::bottle(&row).to_bytes()
        })
    });
}

criterion_group!(benches, bench, scope);
criterion_main!(benches);
