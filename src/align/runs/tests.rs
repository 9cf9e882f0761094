//! The run rules, case by case, on the arrival clock the tests choose.

use super::*;

const KEYS: StreamId = StreamId(0);
const MOCAP: StreamId = StreamId(1);
const CAMERA: StreamId = StreamId(2);

fn watch() -> RunWatch {
    RunWatch::new(RunConfig {
        streams: vec![
            RunStream {
                name: "/keys".into(),
            },
            RunStream {
                name: "/mocap".into(),
            },
            RunStream {
                name: "/camera".into(),
            },
        ],
        jump_s: 1.0,
        decide_s: 0.5,
    })
    .unwrap()
}

/// Feeds the watch and keeps what it said.
struct Feed {
    w: RunWatch,
    events: Vec<RunEvent>,
}

impl Feed {
    fn new() -> Feed {
        Feed {
            w: watch(),
            events: Vec::new(),
        }
    }

    fn item(&mut self, s: StreamId, envelope: f64, arrival: f64) -> Verdict {
        self.w
            .observe(s, Some(envelope), arrival, "/sender", &mut self.events)
    }

    /// MoCap frames at 100 Hz stamped from `t0`, arriving from `a0`, for `secs`; the camera at
    /// 20 Hz alongside when `camera`. Returns the verdicts of the MoCap frames.
    fn session(&mut self, t0: f64, a0: f64, secs: f64, camera: bool) -> Vec<Verdict> {
        let n = (secs * 100.0).round() as usize;
        let mut out = Vec::new();
        for k in 0..n {
            let dt = k as f64 / 100.0;
            out.push(self.item(MOCAP, t0 + dt, a0 + dt));
            if camera && k % 5 == 0 {
                self.item(CAMERA, t0 + dt, a0 + dt + 0.002);
            }
        }
        out
    }

    fn new_runs(&self) -> Vec<(u64, RunCause)> {
        self.events
            .iter()
            .filter_map(|e| match e {
                RunEvent::NewRun { run, cause } => Some((*run, cause.clone())),
                _ => None,
            })
            .collect()
    }
}

fn run_of(v: Verdict) -> Option<u64> {
    match v {
        Verdict::Run { run, .. } => Some(run),
        _ => None,
    }
}

#[test]
fn small_steps_back_and_items_without_envelope_stay_in_the_run() {
    let mut f = Feed::new();
    f.session(100.0, 1000.0, 2.0, false);
    // 0.9 s back: out of order, the aligner's business.
    assert_eq!(
        f.item(MOCAP, 101.09, 1002.0),
        Verdict::Run {
            run: 1,
            time: Some(101.09)
        }
    );
    assert_eq!(
        f.w.observe(KEYS, None, 1002.0, "/k", &mut f.events),
        Verdict::Run { run: 1, time: None }
    );
    assert!(f.events.is_empty(), "{:?}", f.events);
    assert_eq!(f.w.next_deadline(), None);
}

#[test]
fn a_session_replayed_again_after_a_pause_begins_a_new_run_with_its_first_item() {
    let mut f = Feed::new();
    f.item(KEYS, 100.5, 1000.5);
    f.session(100.0, 1000.0, 30.0, false);
    // The replay ended at arrival 1030; it starts again 2 s later with the same stamps.
    let again = f.item(MOCAP, 100.0, 1032.0);
    assert_eq!(
        again,
        Verdict::Run {
            run: 2,
            time: Some(100.0)
        }
    );
    assert_eq!(f.new_runs().len(), 1, "{:?}", f.events);
    assert_eq!(f.new_runs()[0].0, 2);
    let RunCause::WentBack(went) = &f.new_runs()[0].1 else {
        panic!("{:?}", f.events)
    };
    assert_eq!(went.len(), 1);
    assert_eq!(went[0].0, "/mocap");
    assert!((went[0].1 - 29.99).abs() < 1e-9, "{went:?}");
    // The rest of the replay, and its key press, which went back too: run 2, as they are.
    let rest = f.session(100.01, 1032.01, 1.0, false);
    assert!(rest.iter().all(|v| run_of(*v) == Some(2)), "{rest:?}");
    assert_eq!(
        f.item(KEYS, 100.5, 1032.5),
        Verdict::Run {
            run: 2,
            time: Some(100.5)
        }
    );
    assert_eq!(f.events.len(), 1, "{:?}", f.events);
    assert_eq!(
        f.w.state().cause().to_string(),
        "the input went back in time (/mocap by 29.99 s)"
    );
}

#[test]
fn a_replay_started_right_after_the_last_one_is_held_until_the_run_is_quiet() {
    let mut f = Feed::new();
    f.session(100.0, 1000.0, 10.0, true);
    // Last items at arrival ~1009.99; the next replay starts 0.1 s later.
    let held = f.item(MOCAP, 100.0, 1010.1);
    assert_eq!(held, Verdict::Hold { envelope: 100.0 });
    assert_eq!(
        f.item(CAMERA, 100.0, 1010.102),
        Verdict::Hold { envelope: 100.0 }
    );
    // Quiet 0.5 s after the last item on the run's timeline (the frame at 1009.99).
    let due = f.w.next_deadline().unwrap();
    assert!((due - (1009.99 + 0.5)).abs() < 1e-6, "{due}");
    f.w.poll(due - 0.01, &mut f.events);
    assert!(f.events.is_empty());
    assert_eq!(
        f.w.state().resolve(MOCAP, 100.0),
        Verdict::Hold { envelope: 100.0 }
    );
    f.w.poll(due, &mut f.events);
    assert_eq!(f.new_runs().len(), 1, "{:?}", f.events);
    // What was held is the new run's first items, at their own times.
    let st = f.w.state();
    assert_eq!(st.run(), 2);
    assert_eq!(
        st.resolve(MOCAP, 100.0),
        Verdict::Run {
            run: 2,
            time: Some(100.0)
        }
    );
    assert_eq!(
        st.resolve(CAMERA, 100.0),
        Verdict::Run {
            run: 2,
            time: Some(100.0)
        }
    );
    assert_eq!(run_of(f.item(MOCAP, 100.01, 1010.6)), Some(2));
}

#[test]
fn one_stream_stepping_back_while_another_goes_on_changed_its_clock() {
    let mut f = Feed::new();
    f.session(100.0, 1000.0, 5.0, true);
    // From arrival 1005 the MoCap stamps run 2 s behind; the camera goes on.
    let mut verdicts = Vec::new();
    for k in 0..100 {
        let dt = k as f64 / 100.0;
        verdicts.push(f.item(MOCAP, 103.0 + dt, 1005.0 + dt));
        if k % 5 == 0 {
            f.item(CAMERA, 105.0 + dt, 1005.0 + dt + 0.002);
        }
        f.w.poll(1005.0 + dt + 0.005, &mut f.events);
    }
    // Held for the wait, then re-timed: its first item lands where the run was when it came.
    assert_eq!(verdicts[0], Verdict::Hold { envelope: 103.0 });
    let changed: Vec<_> = f
        .events
        .iter()
        .filter_map(|e| match e {
            RunEvent::ClockChanged {
                stream,
                by,
                offset,
                count,
                sender,
            } => Some((*stream, *by, *offset, *count, sender.clone())),
            _ => None,
        })
        .collect();
    assert_eq!(changed.len(), 1, "{:?}", f.events);
    let (stream, by, offset, count, sender) = changed[0].clone();
    assert_eq!((stream, count, sender.as_str()), (MOCAP, 1, "/sender"));
    assert!((by - 1.99).abs() < 1e-9, "{by}");
    // The run's time at 1005.0: the camera's 104.95 + 0.048 s since it arrived, or MoCap's
    // 104.99 + 0.01 s: the stream heard from last (the camera at 1004.952).
    assert!((offset - 2.0).abs() < 0.01, "{offset}");
    assert!(f.new_runs().is_empty());
    assert_eq!(f.w.counts(MOCAP).clock_changes, 1);
    let st = f.w.state();
    let Verdict::Run {
        run: 1,
        time: Some(t),
    } = st.resolve(MOCAP, 103.0)
    else {
        panic!("{:?}", st.resolve(MOCAP, 103.0));
    };
    assert!((t - 105.0).abs() < 0.01, "{t}");
    // After the decision, MoCap frames are re-timed at once.
    let later = verdicts.last().copied().unwrap();
    let Verdict::Run {
        run: 1,
        time: Some(t),
    } = later
    else {
        panic!("{later:?}");
    };
    assert!((t - (103.99 + offset)).abs() < 1e-9);
}

#[test]
fn a_second_replay_while_the_first_runs_is_behind_until_the_first_ends() {
    let mut f = Feed::new();
    f.session(100.0, 1000.0, 20.0, false);
    // A second replay of the same session starts at arrival 1020 while the first goes on
    // (stamps 120 …): their frames interleave on one stream.
    let mut verdicts = Vec::new();
    for k in 0..300 {
        let dt = k as f64 / 100.0;
        f.item(MOCAP, 120.0 + dt, 1020.0 + dt);
        verdicts.push(f.item(MOCAP, 100.0 + dt, 1020.0 + dt + 0.003));
    }
    assert_eq!(verdicts[0], Verdict::Hold { envelope: 100.0 });
    assert!(verdicts[1..]
        .iter()
        .all(|v| matches!(v, Verdict::Behind { .. })));
    let seconds: Vec<_> = f
        .events
        .iter()
        .filter(|e| matches!(e, RunEvent::SecondTimeline { .. }))
        .collect();
    assert_eq!(seconds.len(), 1, "{:?}", f.events);
    // Held items of it are not used either.
    assert!(matches!(
        f.w.state().resolve(MOCAP, 100.0),
        Verdict::Behind { .. }
    ));
    assert!(f.new_runs().is_empty());
    // The first replay ends at 1023; the second goes on: once the run is quiet, a new run.
    let mut later = Vec::new();
    for k in 300..400 {
        let dt = k as f64 / 100.0;
        later.push(f.item(MOCAP, 100.0 + dt, 1020.0 + dt + 0.003));
    }
    let first = later.iter().position(|v| run_of(*v) == Some(2)).unwrap();
    // Quiet 0.5 s after the first replay's last frame (1022.99): frame 50 of these.
    assert!((49..=51).contains(&first), "{first} {later:?}");
    assert!(later[first..].iter().all(|v| run_of(*v) == Some(2)));
    assert_eq!(f.new_runs().len(), 1);
}

#[test]
fn the_only_continuous_stream_stepping_back_is_a_new_run_until_a_key_press_shows_otherwise() {
    let mut f = Feed::new();
    f.item(KEYS, 101.0, 1001.0);
    f.session(100.0, 1000.0, 5.0, false);
    // MoCap steps back 2 s at arrival 1005; key presses are too sparse to wait for.
    let mut verdicts = Vec::new();
    for k in 0..200 {
        let dt = k as f64 / 100.0;
        verdicts.push(f.item(MOCAP, 103.0 + dt, 1005.0 + dt));
    }
    assert_eq!(f.new_runs().len(), 1);
    assert!(run_of(verdicts[199]) == Some(2));
    // The next key press continues the previous run's timeline (stamped as MoCap was
    // before the step): it did not go back; it is re-timed onto MoCap's new clock.
    let key = f.item(KEYS, 106.995, 1006.995);
    let Verdict::Run {
        run: 2,
        time: Some(t),
    } = key
    else {
        panic!("{key:?}");
    };
    // MoCap's newest is 104.99, arrived at 1006.99.
    assert!((t - 104.995).abs() < 1e-6, "{t}");
    let did_not: Vec<_> = f
        .events
        .iter()
        .filter_map(|e| match e {
            RunEvent::DidNotGoBack { stream, offset, .. } => Some((*stream, *offset)),
            _ => None,
        })
        .collect();
    assert_eq!(did_not.len(), 1);
    assert_eq!(did_not[0].0, KEYS);
    assert!((did_not[0].1 + 2.0).abs() < 1e-6, "{did_not:?}");
    // Later presses keep the re-timing.
    assert_eq!(
        run_of(f.item(KEYS, 108.0, 1008.0)),
        Some(2),
        "{:?}",
        f.events
    );
}

#[test]
fn reset_forgets_everything_and_counts_a_run() {
    let mut f = Feed::new();
    f.session(100.0, 1000.0, 3.0, false);
    f.w.reset(&mut f.events);
    assert_eq!(f.new_runs(), vec![(2, RunCause::Reset)]);
    // Stamps behind the old run are the new run's own.
    assert_eq!(
        f.item(MOCAP, 50.0, 1004.0),
        Verdict::Run {
            run: 2,
            time: Some(50.0)
        }
    );
    assert_eq!(f.events.len(), 1);
    assert_eq!(f.w.cause().to_string(), "the service was reset (rpc reset)");
}

#[test]
fn a_bad_configuration_is_refused_and_long_sender_names_are_cut() {
    let mut c = RunConfig {
        streams: vec![],
        jump_s: 1.0,
        decide_s: 0.5,
    };
    assert_eq!(
        RunWatch::new(c.clone()).unwrap_err(),
        RunConfigError::NoStreams
    );
    c.streams.push(RunStream { name: "/x".into() });
    for bad in [0.0, -1.0, f64::NAN] {
        c.jump_s = bad;
        assert!(matches!(
            RunWatch::new(c.clone()),
            Err(RunConfigError::BadJump(_))
        ));
    }
    c.jump_s = 1.0;
    for bad in [0.0, f64::INFINITY, f64::NAN] {
        c.decide_s = bad;
        assert!(matches!(
            RunWatch::new(c.clone()),
            Err(RunConfigError::BadDecide(_))
        ));
    }
    let mut s = String::new();
    remember_sender(&mut s, &"é".repeat(400));
    assert!(
        s.len() <= MAX_SENDER && s.chars().all(|c| c == 'é'),
        "{}",
        s.len()
    );
}

#[test]
fn a_replay_stopped_early_and_started_again_keeps_its_key_press_where_it_is() {
    let mut f = Feed::new();
    f.item(KEYS, 101.0, 1001.0);
    f.session(100.0, 1000.0, 3.0, false);
    // Stopped after 3 s, started again at once: MoCap goes back 3 s, the key press is
    // stamped as the one before (it did go back, to where it was).
    f.session(100.0, 1003.1, 1.0, false);
    assert_eq!(f.new_runs().len(), 1);
    assert_eq!(
        f.item(KEYS, 101.0, 1004.1),
        Verdict::Run {
            run: 2,
            time: Some(101.0)
        }
    );
    assert!(
        !f.events
            .iter()
            .any(|e| matches!(e, RunEvent::DidNotGoBack { .. })),
        "{:?}",
        f.events
    );
}

#[test]
fn key_presses_stepping_back_alone_are_re_timed_onto_the_run() {
    let mut f = Feed::new();
    f.item(KEYS, 101.0, 1001.0);
    f.session(100.0, 1000.0, 5.0, false);
    // The key PC's clock stepped back 10 s: the next press, at 1005.2, is stamped 95.2, behind
    // the press before it. (A step smaller than the time between presses does not show in the
    // key stream itself: such a press is late, as before.)
    f.session(105.0, 1005.0, 0.2, false);
    assert_eq!(f.item(KEYS, 95.2, 1005.2), Verdict::Hold { envelope: 95.2 });
    f.session(105.2, 1005.2, 1.0, false);
    let changed = f
        .events
        .iter()
        .find_map(|e| match e {
            RunEvent::ClockChanged { stream, offset, .. } => Some((*stream, *offset)),
            _ => None,
        })
        .expect("a clock change");
    assert_eq!(changed.0, KEYS);
    // Placed where MoCap was when it came (105.19 + 0.01 s).
    let Verdict::Run {
        run: 1,
        time: Some(t),
    } = f.w.state().resolve(KEYS, 95.2)
    else {
        panic!()
    };
    assert!((t - 105.2).abs() < 1e-6, "{t}");
    assert!(f.new_runs().is_empty());
}

#[test]
fn a_key_press_of_the_second_replay_is_behind_the_run_too_not_a_clock_change() {
    let mut f = Feed::new();
    f.item(KEYS, 110.0, 1010.0);
    f.session(100.0, 1000.0, 20.0, false);
    // The second replay's frames interleave with the first's; its first key press comes
    // while no key press of the first replay follows within the wait (presses are seconds
    // apart at speed 1).
    let (mut key, mut resolved) = (None, None);
    for k in 0..200 {
        let dt = k as f64 / 100.0;
        f.item(MOCAP, 120.0 + dt, 1020.0 + dt);
        f.item(MOCAP, 100.0 + dt, 1020.0 + dt + 0.003);
        if k == 10 {
            key = Some(f.item(KEYS, 100.1, 1020.104));
        }
        // Just after the wait: what the paths holding it are told.
        if k == 62 {
            resolved = Some(f.w.state().resolve(KEYS, 100.1));
        }
    }
    assert_eq!(key, Some(Verdict::Hold { envelope: 100.1 }));
    assert!(
        matches!(resolved, Some(Verdict::Behind { .. })),
        "{resolved:?} {:?}",
        f.events
    );
    assert!(!f
        .events
        .iter()
        .any(|e| matches!(e, RunEvent::ClockChanged { .. })));
    assert!(matches!(
        f.item(KEYS, 105.0, 1022.0),
        Verdict::Behind { .. }
    ));
}

#[test]
fn a_stream_stepped_back_stays_behind_as_it_comes_up_to_and_past_where_it_was() {
    let mut f = Feed::new();
    f.item(KEYS, 101.0, 1001.0);
    f.session(100.0, 1000.0, 5.0, false);
    // MoCap steps back 2 s at arrival 1005.0, replayed at 20×: within the 0.5 s wait it comes
    // up to 104.99 (its newest before the step) and goes past it.
    let mut verdicts = Vec::new();
    for k in 0..1000 {
        let dt = k as f64 / 100.0;
        verdicts.push(f.item(MOCAP, 103.0 + dt, 1005.0 + dt / 20.0));
    }
    assert!(
        !f.events
            .iter()
            .any(|e| matches!(e, RunEvent::SecondTimeline { .. })),
        "{:?}",
        f.events
    );
    assert_eq!(f.new_runs().len(), 1, "{:?}", f.events);
    let first = verdicts.iter().position(|v| run_of(*v) == Some(2)).unwrap();
    assert!(verdicts[..first]
        .iter()
        .all(|v| matches!(v, Verdict::Hold { .. })));
    // Held until the run was quiet 0.5 s after MoCap's last frame before the step (1004.99):
    // 0.49 s at 2000 frames a second.
    assert!((975..=985).contains(&first), "{first}");
}
