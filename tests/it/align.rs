//! The aligner of input streams by envelope time: ordering under any arrival order, late key
//! presses, silent streams, duplicates, clock offsets and bounded memory.
//!
//! Time is simulated (the aligner takes the clock as an argument): no sleeps, no timing.

use careful::align::{
    Admission, AlignError, Aligned, Aligner, AlignerConfig, LatePolicy, Presence, StreamConfig,
    StreamId, Timing,
};
use proptest::prelude::*;

const KEYS: StreamId = StreamId(0);
const MOCAP: StreamId = StreamId(1);
const CAMERA: StreamId = StreamId(2);

/// Keys, MoCap and (when `camera`) camera, in that tie-break order.
fn config(
    camera: bool,
    lateness_s: f64,
    silence_timeout_s: f64,
    max_buffered: usize,
) -> AlignerConfig {
    let mut streams = vec![
        StreamConfig::sporadic("/careful/keys:i"),
        StreamConfig::continuous("/careful/mocap:i"),
    ];
    if camera {
        streams.push(StreamConfig::continuous("/careful/camera:i"));
    }
    AlignerConfig {
        streams,
        lateness_s,
        silence_timeout_s,
        max_buffered,
    }
}

/// One message as it reaches the service.
#[derive(Debug, Clone, Copy)]
struct Msg {
    stream: usize,
    envelope: Option<f64>,
    arrival: f64,
    id: usize,
}

/// A released item with the local time of the call that released it.
#[derive(Debug, Clone)]
struct Out {
    at: f64,
    a: Aligned<usize>,
}

/// Feeds messages (in the given order) as the service would: push then poll at each arrival,
/// and in between poll at every [`Aligner::next_deadline`] (its timer) and at each of
/// `extra_polls`; after the last message, runs the timer out and flushes. Returns what came
/// out, with when. Checks the timer contract on the way: after `poll(d)` the next deadline is
/// later than `d`.
fn drive(aligner: &mut Aligner<usize>, msgs: &[Msg], extra_polls: &[f64]) -> Vec<Out> {
    let mut released = Vec::new();
    let mut buf = Vec::new();
    let mut polls = extra_polls.to_vec();
    polls.sort_by(f64::total_cmp);
    let mut polls = polls.into_iter().peekable();
    let mut until = |aligner: &mut Aligner<usize>, released: &mut Vec<Out>, limit: f64| loop {
        let timer = aligner.next_deadline().filter(|&d| d < limit);
        let extra = polls.peek().copied().filter(|&p| p < limit);
        let at = match (timer, extra) {
            (None, None) => break,
            (Some(t), Some(p)) if p < t => polls.next().unwrap(),
            (Some(t), _) => t,
            (None, Some(_)) => polls.next().unwrap(),
        };
        aligner.poll(at, &mut buf);
        released.extend(buf.drain(..).map(|a| Out { at, a }));
        if let Some(next) = aligner.next_deadline() {
            assert!(next > at, "next deadline {next} not after the poll at {at}");
        }
    };
    let mut buf2 = Vec::new();
    for m in msgs {
        until(aligner, &mut released, m.arrival);
        aligner.push(StreamId(m.stream), m.envelope, m.arrival, m.id, &mut buf2);
        aligner.poll(m.arrival, &mut buf2);
        released.extend(buf2.drain(..).map(|a| Out { at: m.arrival, a }));
    }
    until(aligner, &mut released, f64::INFINITY);
    aligner.flush(&mut buf2);
    assert!(buf2.is_empty(), "the timer released everything");
    released
}

/// Messages sorted by arrival (stable: equal arrivals keep their order).
fn by_arrival(mut msgs: Vec<Msg>) -> Vec<Msg> {
    msgs.sort_by(|a, b| a.arrival.total_cmp(&b.arrival));
    msgs
}

/// A periodic stream: `n` frames every `period` from `t0`, each arriving `delay(i)` later.
fn periodic(
    stream: usize,
    t0: f64,
    period: f64,
    n: usize,
    first_id: usize,
    delay: impl Fn(usize) -> f64,
) -> Vec<Msg> {
    (0..n)
        .map(|i| {
            let t = t0 + i as f64 * period;
            Msg {
                stream,
                envelope: Some(t),
                arrival: t + delay(i),
                id: first_id + i,
            }
        })
        .collect()
}

fn ids(out: &[Out]) -> Vec<usize> {
    out.iter().map(|o| o.a.item).collect()
}

fn position(out: &[Out], id: usize) -> usize {
    out.iter()
        .position(|o| o.a.item == id)
        .expect("item released")
}

// ---------------------------------------------------------------------------------------------
// Property tests

/// Envelope times of one stream on a 1 ms grid (ties across streams happen), strictly
/// increasing, with the per-message delays of its connection.
fn stream_strategy(period_ms: u32, max_n: usize) -> impl Strategy<Value = Vec<(u32, u32)>> {
    prop::collection::vec((1..=2 * period_ms, 0u32..=40), 0..max_n).prop_map(|steps| {
        let mut t = 0;
        steps
            .into_iter()
            .map(|(step, delay)| {
                t += step;
                (t, delay)
            })
            .collect()
    })
}

/// Arrival times for one in-order connection: envelope + delay, never before the previous.
fn connection(stream: usize, times: &[(u32, u32)], first_id: usize) -> Vec<Msg> {
    let mut last = f64::NEG_INFINITY;
    times
        .iter()
        .enumerate()
        .map(|(i, &(t_ms, d_ms))| {
            let t = t_ms as f64 * 1e-3;
            let arrival = (t + d_ms as f64 * 1e-3).max(last);
            last = arrival;
            Msg {
                stream,
                envelope: Some(t),
                arrival,
                id: first_id + i,
            }
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Any arrival order whose delays differ by less than the lateness bound (each connection in
    /// order, delays 0–40 ms, bound 50 ms) releases the one sequence sorted by (time, stream),
    /// nothing late, however often the caller polls.
    #[test]
    fn arrival_order_within_the_bound_releases_the_same_sequence(
        keys in stream_strategy(400, 6),
        mocap in stream_strategy(10, 120),
        camera in stream_strategy(45, 30),
        polls in prop::collection::vec(0u32..3000, 0..40),
    ) {
        let mut msgs = connection(0, &keys, 0);
        msgs.extend(connection(1, &mocap, 1000));
        msgs.extend(connection(2, &camera, 2000));
        let mut expected = msgs.clone();
        expected.sort_by(|a, b| {
            a.envelope.unwrap().total_cmp(&b.envelope.unwrap()).then(a.stream.cmp(&b.stream))
        });
        let expected: Vec<usize> = expected.iter().map(|m| m.id).collect();
        let polls: Vec<f64> = polls.iter().map(|&p| p as f64 * 1e-3).collect();

        let mut aligner = Aligner::new(config(true, 0.050, 10.0, 1024)).unwrap();
        let out = drive(&mut aligner, &by_arrival(msgs), &polls);
        prop_assert_eq!(ids(&out), expected);
        prop_assert!(out.iter().all(|o| !o.a.late));
        for s in 0..3 {
            let c = aligner.counts(StreamId(s));
            prop_assert_eq!((c.late, c.duplicates, c.out_of_order, c.forced), (0, 0, 0, 0));
        }
    }

    /// Whatever arrives in whatever order (streams out of order, duplicates, missing envelopes,
    /// clock steps back, silences, tiny buffers, rare polls): the on-time items come out in
    /// non-decreasing (time, stream) order, a late one only after an on-time one it precedes,
    /// every item is released once or dropped as its admission said, and no stream ever holds
    /// more than `max_buffered`.
    #[test]
    fn nothing_on_time_is_released_out_of_order(
        raw in prop::collection::vec(
            (0usize..3, prop::option::of(0u32..2000), 0u32..3000, prop::bool::ANY, 0u8..4),
            0..200,
        ),
        lateness_ms in 0u32..200,
        silence_ms in 1u32..500,
        max_buffered in 1usize..8,
        deliver_late_frames in prop::bool::ANY,
    ) {
        let mut cfg = config(true, lateness_ms as f64 * 1e-3, silence_ms as f64 * 1e-3, max_buffered);
        if deliver_late_frames {
            cfg.streams[1].on_late = LatePolicy::Deliver;
        }
        let mut aligner = Aligner::new(cfg).unwrap();
        let mut out: Vec<Aligned<usize>> = Vec::new();
        let mut admissions = Vec::new();
        let mut previous: [Option<f64>; 3] = [None; 3];
        for (id, &(stream, env, arr, poll, kind)) in raw.iter().enumerate() {
            let envelope = match (env, kind) {
                (None, _) => None,
                (Some(_), 0) => Some(f64::NAN),
                (Some(e), 1) => previous[stream].or(Some(e as f64 * 1e-3)), // a duplicate
                (Some(e), _) => Some(e as f64 * 1e-3),
            };
            previous[stream] = envelope.or(previous[stream]);
            let arrival = arr as f64 * 1e-3;
            let before = out.len();
            let a = aligner.push(StreamId(stream), envelope, arrival, id, &mut out);
            admissions.push(a);
            if poll {
                aligner.poll(arrival, &mut out);
            }
            for s in 0..3 {
                prop_assert!(aligner.held(StreamId(s)) <= max_buffered);
            }
            if a == Admission::Late {
                prop_assert!(out[before..].iter().any(|o| o.item == id && o.late));
            }
        }
        aligner.flush(&mut out);

        // Order of the on-time sequence, and each late item behind an on-time one it precedes.
        let mut last: Option<(f64, usize)> = None;
        for o in &out {
            let k = (o.time, o.stream.0);
            if o.late {
                let l = last.expect("a late item follows an on-time one");
                prop_assert!(k.0 < l.0 || (k.0 == l.0 && k.1 < l.1), "late {k:?} after {l:?}");
            } else {
                if let Some(l) = last {
                    prop_assert!(k.0 > l.0 || (k.0 == l.0 && k.1 >= l.1), "{k:?} after {l:?}");
                }
                last = Some(k);
            }
        }
        // Conservation: released once, or dropped as admitted.
        let mut seen = vec![0u32; raw.len()];
        for o in &out {
            seen[o.item] += 1;
        }
        for (id, a) in admissions.iter().enumerate() {
            let want = match a {
                Admission::Held | Admission::Late => 1,
                Admission::LateDropped | Admission::Duplicate => 0,
            };
            prop_assert_eq!(seen[id], want, "item {} admitted {:?}", id, a);
        }
        for s in 0..3 {
            let c = aligner.counts(StreamId(s));
            prop_assert_eq!(c.received, c.released + c.late + c.duplicates);
            prop_assert!(c.late_dropped <= c.late && c.forced <= c.released);
            prop_assert!(c.peak_held <= max_buffered);
            prop_assert_eq!(aligner.held(StreamId(s)), 0);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Key presses on a slower connection

/// MoCap frames 0..2 s at 100 Hz arriving 2 ms after their stamp, plus one key press.
fn frames_and_key(key_time: f64, key_delay: f64) -> Vec<Msg> {
    let mut msgs = periodic(1, 0.0, 0.01, 200, 0, |_| 0.002);
    msgs.push(Msg {
        stream: 0,
        envelope: Some(key_time),
        arrival: key_time + key_delay,
        id: 9999,
    });
    by_arrival(msgs)
}

#[test]
fn slower_key_press_within_the_bound_goes_before_the_frames_it_precedes() {
    // Stamped 1.005 s, arrives 45 ms later: after frames 1.01 … 1.04 have arrived.
    let mut aligner = Aligner::new(config(false, 0.050, 1.0, 64)).unwrap();
    let out = drive(&mut aligner, &frames_and_key(1.005, 0.045), &[]);
    let key = position(&out, 9999);
    assert_eq!(out[key - 1].a.time, 1.0, "frame 1.00 just before the key");
    assert_eq!(out[key + 1].a.time, 1.01, "frame 1.01 just after the key");
    assert!(!out[key].a.late);
    assert_eq!(aligner.counts(KEYS).late, 0);
    // Frames stamped after the press did arrive before it.
    assert!(out[key + 1].a.arrival < out[key].a.arrival);
    // Every item waited exactly the lateness bound or less (the key pins the frames).
    assert!(out
        .iter()
        .all(|o| !o.a.late && o.at - o.a.arrival <= 0.050 + 1e-12));
}

#[test]
fn key_press_stamped_like_a_frame_goes_first() {
    let mut aligner = Aligner::new(config(false, 0.050, 1.0, 64)).unwrap();
    let out = drive(&mut aligner, &frames_and_key(1.0, 0.020), &[]);
    let key = position(&out, 9999);
    assert_eq!(out[key + 1].a.time, 1.0);
    assert_eq!(out[key - 1].a.time, 0.99);
}

#[test]
fn key_press_beyond_the_bound_is_delivered_late_and_counted() {
    // Arrives 120 ms after its stamp: frames 1.01 … 1.06 were released by then.
    let mut aligner = Aligner::new(config(false, 0.050, 1.0, 64)).unwrap();
    let msgs = frames_and_key(1.005, 0.120);
    let mut out = Vec::new();
    let mut admission = None;
    for m in &msgs {
        let a = aligner.push(StreamId(m.stream), m.envelope, m.arrival, m.id, &mut out);
        if m.id == 9999 {
            admission = Some(a);
        }
        aligner.poll(m.arrival, &mut out);
    }
    aligner.flush(&mut out);
    assert_eq!(admission, Some(Admission::Late));
    let key = out.iter().position(|a| a.item == 9999).unwrap();
    assert!(out[key].late);
    assert_eq!(out[key].time, 1.005);
    assert_eq!(out[key].stream, KEYS);
    // Delivered right behind what was released before it arrived (1.125 s): frames up to 1.07.
    assert_eq!(out[key - 1].time, 1.07);
    assert!(out[..key].iter().any(|a| a.time > 1.005));
    let c = aligner.counts(KEYS);
    assert_eq!(
        (c.received, c.late, c.late_dropped, c.released),
        (1, 1, 0, 0)
    );
    assert_eq!(aligner.counts(MOCAP).released, 200);
}

#[test]
fn a_key_press_is_applied_once_mocap_has_passed_it_without_waiting() {
    // The key arrives after frame 1.02: frames pin it no longer, it goes out at once.
    let mut aligner = Aligner::new(config(false, 0.050, 1.0, 64)).unwrap();
    let out = drive(&mut aligner, &frames_and_key(1.005, 0.030), &[]);
    let key = &out[position(&out, 9999)];
    assert_eq!(key.at, key.a.arrival);
}

#[test]
fn the_mocap_path_never_waits_for_the_camera() {
    // Same input to both consumers; the camera connection is 300 ms late. The MoCap aligner
    // takes keys + MoCap only, so each frame waits the bound at most; the camera aligner
    // (keys + camera) has its own pace.
    let mut mocap_path = Aligner::new(config(false, 0.050, 1.0, 64)).unwrap();
    let mut msgs = periodic(1, 0.0, 0.01, 100, 0, |_| 0.001);
    msgs.extend(periodic(2, 0.0, 1.0 / 22.0, 22, 500, |_| 0.3));
    let msgs = by_arrival(msgs);
    let frames: Vec<Msg> = msgs.iter().filter(|m| m.stream == 1).copied().collect();
    let out = drive(&mut mocap_path, &frames, &[]);
    assert_eq!(out.len(), 100);
    assert!(out.iter().all(|o| o.at - o.a.arrival <= 0.050 + 1e-12));
    // A three-stream aligner would have held MoCap for the camera's watermark up to the bound
    // too, but with the camera ahead of it in release: show the camera is what it waits for.
    let mut camera_path = Aligner::new(AlignerConfig {
        streams: vec![
            StreamConfig::sporadic("/careful/keys:i"),
            StreamConfig::continuous("/careful/camera:i"),
        ],
        lateness_s: 0.050,
        silence_timeout_s: 1.0,
        max_buffered: 64,
    })
    .unwrap();
    let cams: Vec<Msg> = msgs
        .iter()
        .filter(|m| m.stream == 2)
        .map(|m| Msg { stream: 1, ..*m })
        .collect();
    let out = drive(&mut camera_path, &cams, &[]);
    assert_eq!(out.len(), 22);
}

// ---------------------------------------------------------------------------------------------
// Silence, absence, return

#[test]
fn a_stream_going_silent_mid_trial_is_declared_absent_and_the_others_go_on() {
    // MoCap + camera, no key stream (so watermarks decide), bound 1 s, silence 0.2 s.
    let cfg = AlignerConfig {
        streams: vec![
            StreamConfig::continuous("/careful/mocap:i"),
            StreamConfig::continuous("/careful/camera:i"),
        ],
        lateness_s: 1.0,
        silence_timeout_s: 0.2,
        max_buffered: 512,
    };
    let (mocap, camera) = (StreamId(0), StreamId(1));
    let mut aligner = Aligner::new(cfg).unwrap();
    let mut msgs = periodic(0, 0.0, 0.01, 300, 0, |_| 0.002); // 0 … 2.99 s
                                                              // Camera 0 … ~1 s, silent, then back from 2.0 s; one stale backlog frame (1.5 s) first.
    msgs.extend(periodic(1, 0.0, 0.045, 23, 1000, |_| 0.005)); // last 0.99 s, arrives 0.995
    msgs.push(Msg {
        stream: 1,
        envelope: Some(1.5),
        arrival: 2.004,
        id: 2999,
    });
    msgs.extend(periodic(1, 2.0, 0.045, 20, 3000, |_| 0.005));
    let msgs = by_arrival(msgs);

    let last_camera = msgs
        .iter()
        .filter(|m| m.stream == 1 && m.arrival < 1.5)
        .map(|m| m.arrival)
        .fold(0.0, f64::max);
    let absent_from = last_camera + 0.2;

    let mut out = Vec::new();
    let mut log = Vec::new();
    let mut presence_after = None;
    let mut predicted = None;
    for m in &msgs {
        aligner.push(StreamId(m.stream), m.envelope, m.arrival, m.id, &mut out);
        aligner.poll(m.arrival, &mut out);
        if presence_after.is_none() && m.arrival >= absent_from {
            presence_after = Some(aligner.presence(camera));
        }
        if predicted.is_none() && m.arrival > absent_from - 0.01 {
            // Frames are held for the camera (bound 1 s away): its silence is the next event.
            predicted = aligner.next_deadline();
        }
        log.extend(out.drain(..).map(|a| (m.arrival, a)));
    }
    aligner.flush(&mut out);
    log.extend(out.drain(..).map(|a| (f64::INFINITY, a)));

    // While both are present, a frame waits for the camera's watermark (≤ one camera period +
    // its delay), far less than the 1 s bound.
    for (at, a) in log
        .iter()
        .filter(|(_, a)| a.stream == mocap && a.time < 0.95)
    {
        assert!(
            at - a.arrival < 0.06,
            "frame {} released {} s after arrival",
            a.time,
            at - a.arrival
        );
    }
    assert_eq!(predicted, Some(absent_from));
    // The first call after the silence timeout declared it (the caller's timer would be there).
    assert_eq!(
        presence_after,
        Some(Presence::Absent { since: absent_from })
    );
    // Absent: frames pushed later go out in the call that pushed them.
    for (at, a) in log
        .iter()
        .filter(|(_, a)| a.stream == mocap && a.arrival > 1.2 && a.time < 2.0)
    {
        assert_eq!(*at, a.arrival, "frame {} waited", a.time);
    }
    // Back: present, counted; the stale backlog frame is late and dropped; the rest on time.
    assert_eq!(aligner.presence(camera), Presence::Present);
    let c = aligner.counts(camera);
    assert_eq!((c.absences, c.returns), (1, 1));
    assert_eq!((c.late, c.late_dropped), (1, 1));
    assert_eq!(c.released, 23 + 20);
    assert!(!log.iter().any(|(_, a)| a.item == 2999));
    // After the return, frames wait for the camera again (after 2.05 s, released on a camera
    // arrival rather than their own).
    assert!(log
        .iter()
        .filter(|(_, a)| a.stream == mocap && a.time > 2.05 && a.time < 2.8)
        .any(|(at, a)| *at > a.arrival));
    assert_eq!(aligner.counts(mocap).released, 300);
}

#[test]
fn a_stream_never_heard_from_is_waited_for_one_silence_timeout() {
    // MoCap + camera, the camera never connects. Bound 10 s so the lateness rule does not hide
    // what absence does; silence 0.5 s.
    let cfg = AlignerConfig {
        streams: vec![
            StreamConfig::continuous("/careful/mocap:i"),
            StreamConfig::continuous("/careful/camera:i"),
        ],
        lateness_s: 10.0,
        silence_timeout_s: 0.5,
        max_buffered: 1024,
    };
    let mut aligner = Aligner::new(cfg).unwrap();
    let (mocap, camera) = (StreamId(0), aligner.stream_id("/careful/camera:i").unwrap());
    let mut out = Vec::new();
    assert_eq!(aligner.presence(camera), Presence::Waiting);
    for i in 0..5 {
        let t = i as f64 * 0.1;
        aligner.push(mocap, Some(t), t, i, &mut out);
        aligner.poll(t, &mut out);
    }
    assert!(out.is_empty(), "held for the camera");
    assert_eq!(aligner.presence(camera), Presence::Waiting);
    assert_eq!(
        aligner.next_deadline(),
        Some(0.5),
        "the camera's absence is the next event"
    );
    aligner.poll(0.5, &mut out);
    assert_eq!(aligner.presence(camera), Presence::Absent { since: 0.5 });
    assert_eq!(aligner.counts(camera).absences, 1);
    assert_eq!(out.len(), 5, "the others go on");
}

#[test]
fn a_sporadic_stream_is_never_declared_absent() {
    let mut aligner = Aligner::new(config(false, 0.050, 0.5, 64)).unwrap();
    let mut out = Vec::new();
    aligner.push(KEYS, Some(1.0), 1.0, 0, &mut out);
    for i in 0..100 {
        let t = 1.0 + i as f64 * 0.1;
        aligner.push(MOCAP, Some(t), t, 1 + i, &mut out);
        aligner.poll(t, &mut out);
    }
    assert_eq!(aligner.presence(KEYS), Presence::Present);
    assert_eq!(aligner.counts(KEYS).absences, 0);
    aligner.poll(100.0, &mut out);
    assert_eq!(aligner.presence(KEYS), Presence::Present);
    assert!(matches!(aligner.presence(MOCAP), Presence::Absent { .. }));
}

// ---------------------------------------------------------------------------------------------
// Duplicates, clock offsets, missing envelopes

#[test]
fn duplicated_stamps_are_dropped_and_counted_per_stream() {
    let mut aligner = Aligner::new(config(false, 0.050, 1.0, 64)).unwrap();
    let mut out = Vec::new();
    assert_eq!(
        aligner.push(MOCAP, Some(1.00), 1.001, 1, &mut out),
        Admission::Held
    );
    assert_eq!(
        aligner.push(MOCAP, Some(1.01), 1.011, 2, &mut out),
        Admission::Held
    );
    // The same frame again (a second connection): the newest, then an older held one.
    assert_eq!(
        aligner.push(MOCAP, Some(1.01), 1.012, 3, &mut out),
        Admission::Duplicate
    );
    assert_eq!(
        aligner.push(MOCAP, Some(1.00), 1.013, 4, &mut out),
        Admission::Duplicate
    );
    // Same stamp on another stream is no duplicate; the key goes first.
    assert_eq!(
        aligner.push(KEYS, Some(1.01), 1.014, 5, &mut out),
        Admission::Held
    );
    // Two messages without envelope at the same arrival instant are both kept.
    assert_eq!(
        aligner.push(MOCAP, None, 1.020, 6, &mut out),
        Admission::Held
    );
    assert_eq!(
        aligner.push(MOCAP, None, 1.020, 7, &mut out),
        Admission::Held
    );
    aligner.poll(2.0, &mut out);
    // Once released, a re-sent frame is still known (duplicate memory), not late.
    assert_eq!(
        aligner.push(MOCAP, Some(1.00), 2.001, 8, &mut out),
        Admission::Duplicate
    );
    aligner.flush(&mut out);
    let got: Vec<usize> = out.iter().map(|a| a.item).collect();
    assert_eq!(got, vec![1, 5, 2, 6, 7]);
    let c = aligner.counts(MOCAP);
    assert_eq!(
        (c.received, c.duplicates, c.released, c.arrival_timed),
        (7, 3, 4, 2)
    );
    assert_eq!(aligner.counts(KEYS).duplicates, 0);
}

#[test]
fn a_clock_offset_maps_a_stream_onto_the_local_clock() {
    // The camera's clock runs 0.25 s ahead of the others: offset −0.25 s.
    let mut cfg = config(true, 0.050, 1.0, 64);
    cfg.streams[2] = StreamConfig::continuous("/careful/camera:i").with_clock_offset(-0.25);
    let mut aligner = Aligner::new(cfg).unwrap();
    let mut msgs = periodic(1, 0.0, 0.01, 200, 0, |_| 0.002);
    // Camera stamped on its own clock (local + 0.25 s), arriving 5 ms after the local instant.
    msgs.extend((0..40).map(|i| {
        let local = i as f64 * 0.045;
        Msg {
            stream: 2,
            envelope: Some(local + 0.25),
            arrival: local + 0.005,
            id: 1000 + i,
        }
    }));
    let out = drive(&mut aligner, &by_arrival(msgs), &[]);
    assert!(out.iter().all(|o| !o.a.late));
    let cam = position(&out, 1000 + 20); // local 0.9 s
    assert!(
        (out[cam].a.time - 0.9).abs() < 1e-9,
        "time {}",
        out[cam].a.time
    );
    assert!(out[cam - 1].a.time <= 0.9 && out[cam + 1].a.time >= 0.9);
    assert_eq!(out[cam + 1].a.stream, MOCAP);
    // Without the offset the same camera frames would all sort 0.25 s later.
    let mut plain = Aligner::new(config(true, 0.050, 1.0, 64)).unwrap();
    let mut msgs = periodic(1, 0.0, 0.01, 200, 0, |_| 0.002);
    msgs.push(Msg {
        stream: 2,
        envelope: Some(0.9 + 0.25),
        arrival: 0.905,
        id: 1020,
    });
    let out = drive(&mut plain, &by_arrival(msgs), &[]);
    assert_eq!(out[position(&out, 1020)].a.time, 1.15);
}

#[test]
fn an_item_without_a_valid_envelope_is_timed_by_its_arrival() {
    let mut aligner = Aligner::new(config(false, 0.050, 1.0, 64)).unwrap();
    let mut out = Vec::new();
    aligner.push(MOCAP, Some(1.0), 1.0, 0, &mut out);
    aligner.push(KEYS, None, 1.004, 1, &mut out);
    aligner.push(KEYS, Some(f64::INFINITY), 1.006, 2, &mut out);
    aligner.push(MOCAP, Some(f64::NAN), 1.008, 3, &mut out);
    aligner.push(MOCAP, Some(1.005), 1.009, 4, &mut out);
    aligner.flush(&mut out);
    let got: Vec<(usize, f64, Timing)> = out.iter().map(|a| (a.item, a.time, a.timing)).collect();
    assert_eq!(
        got,
        vec![
            (0, 1.0, Timing::Envelope),
            (1, 1.004, Timing::Arrival),
            (4, 1.005, Timing::Envelope),
            (2, 1.006, Timing::Arrival),
            (3, 1.008, Timing::Arrival),
        ]
    );
    assert_eq!(aligner.counts(KEYS).arrival_timed, 2);
    assert_eq!(aligner.counts(MOCAP).arrival_timed, 1);
    // Frame 1.005 came after the NaN frame timed 1.008: older than its stream's newest.
    assert_eq!(aligner.counts(MOCAP).out_of_order, 1);
}

#[test]
fn out_of_order_items_within_a_stream_are_counted_and_placed_by_time() {
    let mut aligner = Aligner::new(config(false, 0.050, 1.0, 64)).unwrap();
    let mut out = Vec::new();
    for (id, t) in [(0, 1.00), (1, 1.02), (2, 1.01), (3, 1.03)] {
        assert_eq!(
            aligner.push(MOCAP, Some(t), 1.04, id, &mut out),
            Admission::Held
        );
    }
    aligner.poll(1.09, &mut out);
    let got: Vec<usize> = out.iter().map(|a| a.item).collect();
    assert_eq!(got, vec![0, 2, 1, 3]);
    assert_eq!(aligner.counts(MOCAP).out_of_order, 1);
}

// ---------------------------------------------------------------------------------------------
// Memory

/// Keys every 2 s and MoCap at `rate_hz` for `seconds`, 1–5 ms delays; bound 50 ms, 16 slots
/// per stream (room for 100 Hz: 5 frames per bound). Returns the aligner after the run and
/// the largest `held` seen after any call.
fn run_at_rate(
    rate_hz: f64,
    seconds: f64,
    poll: bool,
) -> (Aligner<usize>, usize, Vec<Aligned<usize>>) {
    let mut aligner = Aligner::new(config(false, 0.050, 1.0, 16)).unwrap();
    let n = (rate_hz * seconds) as usize;
    let mut msgs = periodic(1, 0.0, 1.0 / rate_hz, n, 0, |i| {
        0.001 + (i * 7 % 5) as f64 * 1e-3
    });
    msgs.extend(periodic(0, 0.5, 2.0, (seconds / 2.0) as usize, n, |_| {
        0.030
    }));
    let msgs = by_arrival(msgs);
    let mut out = Vec::new();
    let mut released = Vec::new();
    let mut max_held = 0;
    for m in &msgs {
        aligner.push(StreamId(m.stream), m.envelope, m.arrival, m.id, &mut out);
        if poll {
            aligner.poll(m.arrival, &mut out);
        }
        max_held = max_held.max(aligner.held(MOCAP)).max(aligner.held(KEYS));
        released.append(&mut out);
    }
    aligner.flush(&mut released);
    (aligner, max_held, released)
}

/// The on-time items are in (time, stream) order.
fn assert_in_order(out: &[Aligned<usize>]) {
    let on_time: Vec<&Aligned<usize>> = out.iter().filter(|a| !a.late).collect();
    for w in on_time.windows(2) {
        let (a, b) = (w[0], w[1]);
        assert!(
            a.time < b.time || (a.time == b.time && a.stream <= b.stream),
            "{a:?} then {b:?}"
        );
    }
}

#[test]
fn memory_stays_flat_under_a_stream_at_ten_times_its_rate() {
    // At its rate nothing is forced and no key press is late.
    let (normal, held_normal, out) = run_at_rate(100.0, 20.0, true);
    assert!(held_normal <= 6, "100 Hz holds {held_normal}");
    assert_eq!(normal.counts(MOCAP).forced, 0);
    assert_eq!(normal.counts(KEYS).late, 0);
    assert_in_order(&out);
    assert!(out.iter().all(|a| !a.late));

    // At 10× the buffer (16 frames = 16 ms) is full: releases are forced, in order. The key
    // presses (30 ms connection) then come behind released frames: delivered late, not lost.
    let (short, held_short, _) = run_at_rate(1000.0, 4.0, true);
    let (long, held_long, out) = run_at_rate(1000.0, 40.0, true);
    assert_eq!(
        (held_short, held_long),
        (16, 16),
        "bounded, and flat in the run's length"
    );
    assert_eq!(short.counts(MOCAP).peak_held, 16);
    assert_eq!(long.counts(MOCAP).peak_held, 16);
    let c = long.counts(MOCAP);
    assert!(c.forced > 0);
    assert_eq!((c.received, c.released, c.late), (40_000, 40_000, 0));
    let k = long.counts(KEYS);
    assert_eq!(
        (k.received, k.released + k.late, k.late_dropped),
        (20, 20, 0)
    );
    assert_eq!(out.iter().filter(|a| a.stream == KEYS).count(), 20);
    assert_in_order(&out);
}

#[test]
fn memory_stays_bounded_when_the_caller_never_polls() {
    let (aligner, held, out) = run_at_rate(1000.0, 10.0, false);
    assert_eq!(held, 16);
    let c = aligner.counts(MOCAP);
    assert_eq!((c.received, c.released), (10_000, 10_000));
    assert!(c.forced >= 10_000 - 16);
    assert_eq!(out.len(), 10_000 + 5);
    assert_in_order(&out);
}

// ---------------------------------------------------------------------------------------------
// Driving, flush, configuration

#[test]
fn next_deadline_tells_when_the_held_frame_is_due() {
    let mut aligner = Aligner::new(config(false, 0.050, 1.0, 64)).unwrap();
    let mut out = Vec::new();
    assert_eq!(aligner.next_deadline(), None);
    aligner.push(MOCAP, Some(1.000), 1.002, 0, &mut out);
    aligner.push(MOCAP, Some(1.010), 1.012, 1, &mut out);
    aligner.poll(1.012, &mut out);
    assert!(out.is_empty());
    assert_eq!(aligner.next_deadline(), Some(1.002 + 0.050));
    aligner.poll(1.051, &mut out);
    assert!(out.is_empty(), "not before its deadline");
    aligner.poll(1.052, &mut out);
    assert_eq!(out.len(), 1);
    assert_eq!(aligner.next_deadline(), Some(1.012 + 0.050));
    // A key press the frames have passed can go at once: the deadline is now.
    aligner.push(KEYS, Some(1.005), 1.053, 2, &mut out);
    assert_eq!(aligner.next_deadline(), Some(1.053));
    aligner.poll(1.053, &mut out);
    let got: Vec<usize> = out.iter().map(|a| a.item).collect();
    assert_eq!(got, vec![0, 2]);
    // Nothing held: the next event is the MoCap stream's silence timeout.
    aligner.poll(1.062, &mut out);
    assert_eq!(aligner.next_deadline(), Some(1.012 + 1.0));
}

#[test]
fn flush_releases_everything_in_order() {
    let mut aligner = Aligner::new(config(true, f64::INFINITY, f64::INFINITY, 64)).unwrap();
    let mut out = Vec::new();
    aligner.push(CAMERA, Some(0.5), 0.6, 0, &mut out);
    aligner.push(MOCAP, Some(0.7), 0.7, 1, &mut out);
    aligner.push(KEYS, Some(0.1), 0.9, 2, &mut out);
    aligner.push(MOCAP, Some(0.3), 1.0, 3, &mut out);
    aligner.poll(1e9, &mut out);
    // Infinite bound and silence: only watermarks release. Every stream has passed the key
    // press at 0.1 s; the rest waits for the key stream.
    let got: Vec<usize> = out.iter().map(|a| a.item).collect();
    assert_eq!(got, vec![2]);
    assert_eq!(aligner.next_deadline(), None);
    aligner.flush(&mut out);
    let got: Vec<usize> = out.iter().map(|a| a.item).collect();
    assert_eq!(got, vec![2, 3, 0, 1]);
    assert!(out.iter().all(|a| !a.late));
}

#[test]
fn a_clock_step_back_neither_releases_nor_holds_by_surprise() {
    let mut aligner = Aligner::new(config(false, 0.050, 1.0, 64)).unwrap();
    let mut out = Vec::new();
    aligner.push(MOCAP, Some(10.0), 10.0, 0, &mut out);
    // The caller's clock jumps back: taken as 10.0, so the deadline stays 10.05.
    aligner.push(MOCAP, Some(10.01), 3.0, 1, &mut out);
    aligner.poll(5.0, &mut out);
    assert!(out.is_empty());
    aligner.poll(10.05, &mut out);
    let got: Vec<(usize, f64)> = out.iter().map(|a| (a.item, a.arrival)).collect();
    assert_eq!(got, vec![(0, 10.0), (1, 10.0)]);
}

#[test]
fn bad_configurations_are_refused_with_the_reason() {
    let ok = config(true, 0.05, 1.0, 8);
    assert!(Aligner::<()>::new(ok.clone()).is_ok());
    let with = |f: &dyn Fn(&mut AlignerConfig)| {
        let mut c = ok.clone();
        f(&mut c);
        Aligner::<()>::new(c).err()
    };
    assert_eq!(with(&|c| c.streams.clear()), Some(AlignError::NoStreams));
    assert_eq!(
        with(&|c| c.streams[1].name = "/careful/keys:i".into()),
        Some(AlignError::DuplicateName("/careful/keys:i".into()))
    );
    assert_eq!(
        with(&|c| c.streams[2].name.clear()),
        Some(AlignError::EmptyName { index: 2 })
    );
    assert!(matches!(
        with(&|c| c.streams[2].clock_offset_s = f64::NAN),
        Some(AlignError::BadClockOffset { .. })
    ));
    assert!(matches!(
        with(&|c| c.lateness_s = -0.1),
        Some(AlignError::BadLateness(_))
    ));
    assert!(matches!(
        with(&|c| c.lateness_s = f64::NAN),
        Some(AlignError::BadLateness(_))
    ));
    assert!(matches!(
        with(&|c| c.silence_timeout_s = 0.0),
        Some(AlignError::BadSilenceTimeout(_))
    ));
    assert_eq!(with(&|c| c.max_buffered = 0), Some(AlignError::ZeroBuffer));
}
