//! Cameras as labs have them (issue 19 item 6): the same synthetic scene seen by the paper's
//! camera (320×240 at 22 Hz) and by a newer iCub head's (640×480 at 30 Hz) gives the same flow
//! answers through the camera path once it is matched to the flow cards' camera (resized with
//! `INTER_AREA`, thinned to 22 Hz), and very different ones when taken as it arrives.
//!
//! The renderer draws at 320×240; the 640×480 images are its render of the same instant with
//! each pixel doubled (what a camera of twice the resolution sees of the same scene, up to
//! detail finer than the 320×240 render has). Times are the render instants, so the 22 Hz and
//! 30 Hz streams see one motion at different instants.

use careful::flow::CameraFormat;
use careful::pipeline::{CameraParams, CameraPath, Event, TrialOutcome};
use careful::synth::camera::{CameraRenderer, View};
use careful::synth::motion::Timeline;
use careful::synth::{subject_traits, SynthConfig};
use rand::SeedableRng;
use yarp_proto::image::{Image, PixelCode};

/// Trials of the scene.
const TRIALS: usize = 3;

/// What the camera path made of one trial: the transport's bounds and its feature frames'
/// mean speed feature.
#[derive(Debug, Clone, Copy)]
struct Found {
    start: f64,
    end: f64,
    frames: usize,
    mean_speed: f64,
}

struct Run {
    found: Vec<Option<Found>>,
    images: usize,
    thinned: u64,
    refused: usize,
}

fn timeline() -> Timeline {
    let cfg = SynthConfig::standard(3);
    let traits = subject_traits(&cfg)[0];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    Timeline::plan(
        &cfg.params,
        &traits,
        &cfg.protocol.trials[..TRIALS],
        1.0,
        &mut rng,
    )
}

/// Each pixel of `small` doubled.
fn doubled(small: &Image) -> Image {
    let mut big = Image::new(PixelCode::RGB, small.width * 2, small.height * 2).unwrap();
    let w = small.width as usize;
    for y in 0..small.height as usize * 2 {
        let src = small.row(y / 2);
        let dst = big.row_mut(y);
        for x in 0..w * 2 {
            dst[x * 3..x * 3 + 3].copy_from_slice(&src[(x / 2) * 3..(x / 2) * 3 + 3]);
        }
    }
    big
}

fn run(tl: &Timeline, rate_hz: f64, double: bool, camera: Option<CameraFormat>) -> Run {
    let renderer = CameraRenderer::new(5);
    let mut frame = CameraRenderer::new_frame();
    let mut path = CameraPath::new(CameraParams {
        camera,
        ..CameraParams::default()
    })
    .unwrap();
    let mut presses: Vec<f64> = tl.truth.iter().map(|g| g.key_press).collect();
    presses.push(tl.truth.last().unwrap().next_key_press);
    let (mut hand_hint, mut glass_hint, mut trial_hint) = (0, 0, 0);
    let mut out = Vec::new();
    let (mut k, mut images) = (0, 0);
    let end = *presses.last().unwrap() + 0.5;
    let mut i = 0u32;
    loop {
        let t = 0.5 + i as f64 / rate_hz;
        i += 1;
        if t > end {
            break;
        }
        while k < presses.len() && presses[k] <= t {
            path.key_press(presses[k], &mut out).unwrap();
            k += 1;
        }
        let (grasp, attitude) = tl.hand(t, &mut hand_hint);
        let glass = tl.glass(t, &mut glass_hint, &mut trial_hint);
        renderer.render(
            &View {
                grasp,
                attitude,
                glass,
            },
            &mut frame,
        );
        let image = if double {
            doubled(&frame)
        } else {
            frame.clone()
        };
        // No image is refused by the path (a queue of the service's would count drops).
        path.image(t, &image, &mut out).unwrap();
        images += 1;
    }
    path.finish(&mut out);
    // The closing key press starts one more trial, which the end of input ends: left out.
    let mut found = Vec::new();
    let mut refused = 0;
    for ev in &out {
        if let Event::TrialEnded { outcome, .. } = ev {
            found.push(match outcome {
                TrialOutcome::Transport(t) => Some(Found {
                    start: t.start,
                    end: t.end,
                    frames: t.frames.len(),
                    mean_speed: t.frames.iter().map(|f| f.features.speed).sum::<f64>()
                        / t.frames.len().max(1) as f64,
                }),
                TrialOutcome::Skipped(why) => {
                    if matches!(why, careful::pipeline::SkipReason::CameraUnmatched(_)) {
                        refused += 1;
                    }
                    None
                }
            });
        }
    }
    found.truncate(TRIALS);
    Run {
        found,
        images,
        thinned: path.thinned(),
        refused,
    }
}

/// Tolerances: transport bounds within 70 ms (1.5 frames at 22 Hz: the two streams sample
/// the motion at different instants), feature frames within 15 %, the mean speed feature within
/// 15 %.
const BOUND_S: f64 = 0.07;
const SHARE: f64 = 0.15;

fn differences(a: &Found, b: &Found) -> (f64, f64, f64, f64) {
    (
        (a.start - b.start).abs(),
        (a.end - b.end).abs(),
        (a.frames as f64 / b.frames as f64 - 1.0).abs(),
        (a.mean_speed / b.mean_speed - 1.0).abs(),
    )
}

#[test]
fn a_640x480_30hz_camera_matched_gives_the_flow_of_the_papers_camera() {
    let tl = timeline();
    let paper_camera = CameraFormat::ICUB_PAPER;
    // The card's camera is the renderer's.
    let size = (
        careful::synth::camera::WIDTH,
        careful::synth::camera::HEIGHT,
    );
    assert_eq!(size, (paper_camera.width, paper_camera.height));
    let card = Some(paper_camera);
    let paper = run(&tl, 22.0, false, card);
    let lab = run(&tl, 30.0, true, card);
    assert_eq!(paper.found.len(), TRIALS);
    assert_eq!(lab.found.len(), TRIALS);
    assert_eq!(paper.thinned, 0, "the paper's camera is taken whole");
    // About 8 of every 30 images thinned (30 Hz to 22), none refused.
    let kept = (lab.images as u64 - lab.thinned) as f64 / lab.images as f64;
    assert!((kept - 22.0 / 30.0).abs() < 0.03, "kept {kept}");
    assert_eq!(lab.refused, 0);
    for (n, (p, l)) in paper.found.iter().zip(&lab.found).enumerate() {
        let (p, l) = (
            p.expect("paper camera: a transport"),
            l.expect("lab camera: a transport"),
        );
        let (ds, de, dframes, dspeed) = differences(&l, &p);
        eprintln!(
            "trial {n}: start Δ {:.0} ms, end Δ {:.0} ms, frames {} vs {} ({:.1} %), mean speed \
             feature {:.3} vs {:.3} ({:.1} %)",
            ds * 1e3,
            de * 1e3,
            l.frames,
            p.frames,
            100.0 * dframes,
            l.mean_speed,
            p.mean_speed,
            100.0 * dspeed
        );
        assert!(ds <= BOUND_S && de <= BOUND_S, "trial {n}: {p:?} vs {l:?}");
        assert!(
            dframes <= SHARE && dspeed <= SHARE,
            "trial {n}: {p:?} vs {l:?}"
        );
    }
}

#[test]
fn unmatched_the_same_camera_gives_other_flow_and_another_aspect_is_refused() {
    let tl = timeline();
    let paper = run(&tl, 22.0, false, Some(CameraFormat::ICUB_PAPER));
    // As it arrives (no card camera): the flow in px/frame at twice the size and 30 Hz is
    // outside the tolerance the matched one keeps.
    let raw = run(&tl, 30.0, true, None);
    let outside = paper
        .found
        .iter()
        .zip(&raw.found)
        .any(|(p, r)| match (p, r) {
            (Some(p), Some(r)) => {
                let (ds, de, dframes, dspeed) = differences(r, p);
                ds > BOUND_S || de > BOUND_S || dframes > SHARE || dspeed > SHARE
            }
            _ => true,
        });
    for (p, r) in paper.found.iter().zip(&raw.found) {
        eprintln!("unmatched: {r:?} against the paper camera's {p:?}");
    }
    assert!(outside, "{:?} vs {:?}", paper.found, raw.found);
    // A 4:3 card and a 16:9 camera: every trial skipped, CameraUnmatched.
    let wide = CameraFormat {
        width: 320,
        height: 180,
        rate_hz: 22.0,
    };
    let refused = run(&tl, 22.0, false, Some(wide));
    assert!(refused.refused >= TRIALS, "{}", refused.refused);
    assert!(refused.found.iter().all(Option::is_none));
}
