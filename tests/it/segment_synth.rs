//! Segmentation of synthetic sessions end to end: `careful synth`'s library writes real session
//! folders (dumper text files, PPM frames), `eval` reads them back and runs them through the pipeline, and segments
//! every trial offline and online, MoCap and flow, against the ground truth in `session.toml`.
//! Damaged sessions (a key press in the middle of a movement, a recording cut short) must be
//! reported trial by trial with a reason, never segmented by guess.

use careful::cli::plot::{PlotArgs, PlotWhat, TrialArgs};
use careful::eval::{evaluate_session, EvalParams, Refusal, SessionEvaluation};
use careful::experiment::protocol::Protocol;
use careful::pipeline::Source;
use careful::segment::Unsegmentable;
use careful::session::dumper::DumpType;
use careful::session::format::SessionFile;
use careful::synth::params::SynthParams;
use careful::synth::{subject_dir, synthesize, SynthConfig};
use std::path::Path;

/// Offline MoCap bounds vs the truth (hand speed at 5 % of the transport peak): the marker is
/// not the grasp point and the offline filters smooth the 5 % crossing, so tens of ms.
const MOCAP_TRUTH_TOLERANCE_S: f64 = 0.06;
/// The offline start vs the truth: a glass drawn slowly out of an occluded shelf slot hides the
/// hand markers during its lift-off, and the linear fill of that gap moves the hand at its mean
/// speed there, so the 5 % crossing comes early. Measured with the calibrated synthetic defaults
/// (reports/calibration.md): 2.8 ms median, 9.5 ms p90, 89 ms at most over 3 subjects × 80
/// trials of seed 7; 107 ms on this test's subject 1 trial 19. The online path, which does not
/// fill ahead, stays within a few ms of the truth there (checked below against the truth).
const MOCAP_TRUTH_START_TOLERANCE_S: f64 = 0.12;
/// Online bounds that are dated with the transport peak known (the end vs offline, the re-dated
/// start vs the truth): the causal filters' delay is compensated, what is left is their shape.
const ONLINE_DATED_TOLERANCE_S: f64 = 0.04;
/// The announced start vs offline: dated with the reach peak standing in for the transport's.
const ONLINE_ANNOUNCED_START_TOLERANCE_S: f64 = 0.25;
/// Longest wait from the offline start to the start announcement, and from the offline end to
/// the end announcement (the start waits for the speed to rise clearly, the end for it to fall
/// under 5 % through the causal filters).
const START_DELAY_MAX_S: f64 = 0.45;
const END_DELAY_MAX_S: f64 = 0.15;
/// Flow bounds (camera at 22 frames/s, flow of the whole arm and glass) vs the hand's truth. With the
/// calibrated defaults the glass goes into a slot with a longer deceleration, which the arm's
/// flow shows after the hand's 5 % crossing: trial 22 here ends 284 ms after the truth (0.25 s
/// was enough before the calibration).
const FLOW_TRUTH_TOLERANCE_S: f64 = 0.32;

fn config(subjects: u32, trials: &[u32], camera: bool) -> SynthConfig {
    SynthConfig {
        subjects,
        seed: 7,
        camera: camera.then_some(DumpType::Image),
        protocol: Protocol::standard().select(trials),
        params: SynthParams::default(),
    }
}

fn check_clean(eval: &SessionEvaluation, expected_trials: usize) {
    assert_eq!(eval.trials.len(), expected_trials);
    for t in &eval.trials {
        let who = format!("subject {} trial {}", t.subject, t.trial);
        let truth = t.truth.expect("synthetic sessions carry truth");
        let off = t
            .mocap
            .offline
            .as_ref()
            .unwrap_or_else(|e| panic!("{who}: mocap refused: {e}"));
        assert!(
            (off.start - truth.transport_start_5pc).abs() < MOCAP_TRUTH_START_TOLERANCE_S
                && (off.end - truth.transport_end_5pc).abs() < MOCAP_TRUTH_TOLERANCE_S,
            "{who}: offline {off:?} vs truth {:.3} .. {:.3}",
            truth.transport_start_5pc,
            truth.transport_end_5pc
        );
        let (start, announced_at) = t.mocap.online.start.expect("online start announced");
        let (end, redated, end_at) = t.mocap.online.end.expect("online end announced");
        assert!(
            (start - off.start).abs() < ONLINE_ANNOUNCED_START_TOLERANCE_S,
            "{who}: {start}"
        );
        // Against the truth, not the offline start, which an occlusion can move (above).
        assert!(
            (redated - truth.transport_start_5pc).abs() < ONLINE_DATED_TOLERANCE_S,
            "{who}: {redated} vs truth {:.3}",
            truth.transport_start_5pc
        );
        assert!(
            (end - off.end).abs() < ONLINE_DATED_TOLERANCE_S,
            "{who}: {end}"
        );
        // Announcements come after the bound (causal) and within the stated waits.
        let start_delay = announced_at - off.start;
        let end_delay = end_at - off.end;
        assert!(
            start_delay > 0.0 && start_delay < START_DELAY_MAX_S,
            "{who}: start announced {start_delay} s after the offline start"
        );
        assert!(
            end_delay > 0.0 && end_delay < END_DELAY_MAX_S,
            "{who}: end announced {end_delay} s after the offline end"
        );
        // The start is announced while the transport goes on, long before its end.
        assert!(announced_at < off.end - 0.5, "{who}");
    }
    let m = &eval.mocap;
    assert_eq!(m.segmented, expected_trials);
    assert!(m.refused.is_empty() && m.online_missed.is_empty());
    assert_eq!(m.online_end_error.n, expected_trials);
    assert!(m.online_end_error.median <= m.online_end_error.p90);
    assert!(m.online_end_error.p90 <= m.online_end_error.max);
}

#[test]
fn synthetic_sessions_segment_offline_and_online() {
    let out = tempfile::tempdir().unwrap();
    let mocap_dir = out.path().join("mocap_only");
    synthesize(&config(2, &[17, 18, 19, 20], false), &mocap_dir).unwrap();
    let eval = evaluate_session(&mocap_dir, &EvalParams::default()).unwrap();
    check_clean(&eval, 8);
    assert!(eval.flow.is_none(), "no camera, no flow summary");

    // `careful plot trial --session … --subject 2 --trial 18` draws that trial from the session.
    let svg = out.path().join("trial.svg");
    let plot = |subject: Option<u32>| {
        careful::cli::plot::run(&PlotArgs {
            what: PlotWhat::Trial(TrialArgs {
                input: None,
                session: Some(mocap_dir.clone()),
                trial: Some(18),
                subject,
                out: svg.clone(),
                title: None,
            }),
        })
    };
    plot(Some(2)).unwrap();
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(text.contains("subject 2 trial 18"), "title names the trial");
    let e = plot(None).unwrap_err();
    assert!(format!("{e:#}").contains("--subject"), "{e:#}");
    let e = plot(Some(9)).unwrap_err();
    assert!(format!("{e:#}").contains("no subject 9"), "{e:#}");
    assert_eq!(
        eval.trials.iter().map(|t| t.subject).collect::<Vec<_>>(),
        [1, 1, 1, 1, 2, 2, 2, 2]
    );

    // One subject, two trials, with the camera: flow offline and online as well.
    let camera_dir = out.path().join("camera");
    synthesize(&config(1, &[21, 22], true), &camera_dir).unwrap();
    let eval = evaluate_session(&subject_dir(&camera_dir, 1), &EvalParams::default()).unwrap();
    check_clean(&eval, 2);
    let flow = eval.flow.as_ref().expect("camera → flow summary");
    assert_eq!(flow.trials, 2, "{flow:?}");
    assert_eq!(flow.segmented + flow.refused.len(), 2);
    for t in &eval.trials {
        let truth = t.truth.unwrap();
        let f = t.flow.as_ref().expect("a flow result for every trial");
        // The flow speed (mean flow vector over moving pixels) of the synthetic camera often
        // has more than three prominent peaks: then the trial must be refused with the
        // offline rule's reason (or for a run of lost frames: the calibrated camera loses 27 %
        // of them), and when it is segmented the bounds must be near the truth.
        match &f.offline {
            Ok(off) => assert!(
                (off.start - truth.transport_start_5pc).abs() < FLOW_TRUTH_TOLERANCE_S
                    && (off.end - truth.transport_end_5pc).abs() < FLOW_TRUTH_TOLERANCE_S,
                "trial {}: flow {off:?} vs truth {:.3} .. {:.3}",
                t.trial,
                truth.transport_start_5pc,
                truth.transport_end_5pc
            ),
            Err(why) => assert!(
                matches!(why, Refusal::Rule(_) | Refusal::Sampling { .. }),
                "{why}"
            ),
        }
        // The online flow path runs regardless and announces a transport inside the trial.
        let (start, at) = f.online.start.expect("flow start announced");
        let (end, _, end_at) = f.online.end.expect("flow end announced");
        let next = t.next_key_press.unwrap();
        assert!(t.key_press < start && start < at && at < end_at && end_at < next);
        assert!(start < end, "trial {}", t.trial);
    }
    assert_eq!(flow.online_end_vs_truth.n, 2);
}

/// Rewrites the time columns (tx and rx) of line `line` (0-based) of a dumper `data.log`.
fn set_line_time(data_log: &Path, line: usize, t: f64) {
    let text = std::fs::read_to_string(data_log).unwrap();
    let lines: Vec<String> = text
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if i != line {
                return l.to_string();
            }
            let mut f: Vec<String> = l.split(' ').map(str::to_string).collect();
            f[1] = format!("{t:.6}");
            f[2] = format!("{:.6}", t + 0.001);
            f.join(" ")
        })
        .collect();
    std::fs::write(data_log, lines.join("\n") + "\n").unwrap();
}

/// Keeps the lines of a dumper `data.log` whose first time is before `t`.
fn cut_after(data_log: &Path, t: f64) {
    let text = std::fs::read_to_string(data_log).unwrap();
    let kept: String = text
        .lines()
        .filter(|l| l.split(' ').nth(1).unwrap().parse::<f64>().unwrap() < t)
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(data_log, kept).unwrap();
}

#[test]
fn damaged_trials_are_refused_with_a_reason() {
    let out = tempfile::tempdir().unwrap();
    synthesize(&config(1, &[17, 18, 19, 20], false), out.path()).unwrap();
    let dir = subject_dir(out.path(), 1);
    let truth: Vec<_> = SessionFile::read(&dir)
        .unwrap()
        .trials
        .iter()
        .map(|t| t.truth.unwrap())
        .collect();

    // The key press of the third trial comes in the middle of the second trial's transport:
    // trial 18 loses its depart, trial 19 starts moving.
    let g = &truth[1];
    set_line_time(
        &dir.join("keys/data.log"),
        2,
        0.5 * (g.transport_start_5pc + g.transport_end_5pc),
    );
    // The recording stops in the middle of the last trial's transport.
    let last = &truth[3];
    cut_after(
        &dir.join("mocap/data.log"),
        0.5 * (last.transport_start_5pc + last.transport_end_5pc),
    );

    let eval = evaluate_session(out.path(), &EvalParams::default()).unwrap();
    let reasons: Vec<_> = eval
        .trials
        .iter()
        .map(|t| (t.trial, t.mocap.offline.clone().err()))
        .collect();
    assert!(reasons[0].1.is_none(), "{reasons:?}");
    assert!(
        matches!(
            reasons[1].1,
            Some(Refusal::Rule(
                Unsegmentable::TooFewBouts { .. } | Unsegmentable::NoReturnToRest
            ))
        ),
        "trial cut mid-transport by the next key press: {reasons:?}"
    );
    assert!(
        matches!(
            reasons[2].1,
            Some(Refusal::Rule(
                Unsegmentable::MovingAtStart
                    | Unsegmentable::TooFewBouts { .. }
                    | Unsegmentable::TooManyBouts { .. }
            ))
        ),
        "trial starting mid-movement: {reasons:?}"
    );
    match &reasons[3].1 {
        Some(Refusal::Cut {
            stream: Source::Mocap,
            last,
            length,
            ..
        }) => assert!(last < length),
        other => panic!("cut recording: {other:?}"),
    }
    // Refused trials are listed with their reasons and left out of the distributions.
    let m = &eval.mocap;
    assert_eq!((m.trials, m.segmented, m.refused.len()), (4, 1, 3));
    assert_eq!(m.online_end_error.n, 1);
    assert!(m.refused.iter().all(|e| !e.reason.is_empty()));
    assert_eq!(
        m.refused.iter().map(|e| e.trial).collect::<Vec<_>>(),
        [18, 19, 20]
    );
    // The report's table lists them with their reasons.
    let table = careful::cli::segment_report::table(m);
    assert!(
        table.contains("refused: subject 1 trial 20: mocap data cut"),
        "{table}"
    );
    assert!(
        table.contains("refused: subject 1 trial 18: offline:"),
        "{table}"
    );
}
