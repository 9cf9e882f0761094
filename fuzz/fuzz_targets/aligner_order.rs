//! The aligner (`align::Aligner`) fed an arbitrary interleaving of three streams (key presses,
//! MoCap, camera): envelopes missing, repeated, out of order, clock steps, polls anywhere. The
//! on-time releases must never break (time, stream) order, no stream may hold more than its bound,
//! and every item pushed is accounted for once flushed (released, late, or a duplicate).
#![no_main]
use careful::align::{Aligner, AlignerConfig, StreamConfig, StreamId};
use libfuzzer_sys::fuzz_target;

const MAX_BUFFERED: usize = 16;

fuzz_target!(|data: &[u8]| {
    let config = AlignerConfig {
        streams: vec![
            StreamConfig::sporadic("/keys"),
            StreamConfig::continuous("/mocap"),
            StreamConfig::continuous("/camera"),
        ],
        lateness_s: 0.05,
        silence_timeout_s: 0.5,
        max_buffered: MAX_BUFFERED,
    };
    let mut aligner: Aligner<u32> = Aligner::new(config).expect("a valid configuration");
    let mut out = Vec::new();
    let mut arrival = 0.0f64;
    let mut pushed = [0u64; 3];
    let mut last_on_time: Option<(f64, usize)> = None;
    for (k, op) in data.chunks_exact(4).enumerate() {
        let stream = usize::from(op[0] % 3);
        // Arrival steps of 0–25.5 ms; a high bit in op[0] steps the clock back instead.
        let step = f64::from(op[1]) * 1e-4;
        arrival += if op[0] & 0x80 != 0 { -step } else { step };
        let envelope = match op[0] & 0x60 {
            0x60 => None,
            0x40 => Some(f64::NAN),
            _ => Some(f64::from(u16::from_le_bytes([op[2], op[3]])) * 1e-3),
        };
        if op[0] & 0x10 != 0 {
            aligner.poll(arrival, &mut out);
        } else {
            aligner.push(StreamId(stream), envelope, arrival, k as u32, &mut out);
            pushed[stream] += 1;
        }
        for s in 0..3 {
            assert!(
                aligner.held(StreamId(s)) <= MAX_BUFFERED,
                "stream {s} over its bound"
            );
        }
        for o in out.drain(..) {
            if o.late {
                continue;
            }
            let key = (o.time, o.stream.0);
            if let Some(prev) = last_on_time {
                assert!(
                    prev.0 < key.0 || (prev.0 == key.0 && prev.1 <= key.1),
                    "released {key:?} after {prev:?}"
                );
            }
            last_on_time = Some(key);
        }
    }
    aligner.flush(&mut out);
    for s in 0..3 {
        let c = aligner.counts(StreamId(s));
        assert_eq!(c.received, pushed[s]);
        assert_eq!(aligner.held(StreamId(s)), 0, "flush left items held");
        assert_eq!(
            c.released + c.late + c.duplicates,
            c.received,
            "stream {s}: {c:?}"
        );
    }
});
