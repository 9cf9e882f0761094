//! The flow stage on synthetic frames with known motion: real OpenCV Farneback (and DIS, the
//! cheaper method) on smooth random textures shifted by known amounts.

use careful::flow::texture::{render, Patch, Texture};
use careful::flow::{
    flow_offline, FarnebackParams, FlowError, FlowEstimator, FlowMethod, FlowParams, FlowStage,
    FrameFlow,
};
use yarp_proto::image::{Image, PixelCode};

const W: u32 = 320;
const H: u32 = 240;

fn frame(code: PixelCode, bg: &Texture, offset: (f64, f64), patch: Option<&Patch>) -> Image {
    render(W, H, code, bg, offset, patch).unwrap()
}

fn pair_flow(a: &Image, b: &Image, threshold: f32) -> FrameFlow {
    pair_flow_by(FlowMethod::Farneback, a, b, threshold)
}

fn pair_flow_by(method: FlowMethod, a: &Image, b: &Image, threshold: f32) -> FrameFlow {
    let mut est = FlowEstimator::for_params(&FlowParams {
        method,
        magnitude_threshold: threshold,
        ..FlowParams::default()
    })
    .unwrap();
    assert_eq!(est.push(a).unwrap(), None, "first frame has no flow");
    est.push(b).unwrap().expect("second frame gives flow")
}

#[test]
fn whole_frame_shift_is_recovered() {
    for method in FlowMethod::ALL {
        whole_frame_shift_is_recovered_by(method);
    }
}

fn whole_frame_shift_is_recovered_by(method: FlowMethod) {
    let bg = Texture::random(7);
    let shifts: &[(f64, f64)] = match method {
        FlowMethod::Farneback => &[
            (2.0, 0.0),
            (0.0, -3.0),
            (1.5, 1.0),
            (-2.5, -1.5),
            (4.0, 3.0),
        ],
        // DIS ultrafast matches at quarter resolution, where this texture's 6-px waves alias:
        // a 5-px shift can lock onto a wrong match (measured: (4, 3) read as (-0.7, 1.5)).
        FlowMethod::Dis => &[(2.0, 0.0), (0.0, -3.0), (1.5, 1.0), (-2.5, -1.5)],
    };
    for &(dx, dy) in shifts {
        let a = frame(PixelCode::RGB, &bg, (0.0, 0.0), None);
        let b = frame(PixelCode::RGB, &bg, (dx, dy), None);
        let f = pair_flow_by(method, &a, &b, 0.5);
        let (mag, got) = (f64::hypot(dx, dy), f64::hypot(f.u, f.v));
        let cos = (f.u * dx + f.v * dy) / (mag * got);
        assert!(
            cos > 0.98,
            "{method}: shift ({dx},{dy}) gave ({:.2},{:.2}): wrong direction",
            f.u,
            f.v
        );
        assert!(
            (got - mag).abs() < 0.2 * mag,
            "{method}: shift ({dx},{dy}) gave ({:.2},{:.2}): magnitude {got:.2}",
            f.u,
            f.v
        );
        assert!(
            f.moving_fraction() > 0.8,
            "{method}: most of a shifted frame moves"
        );
    }
}

#[test]
fn threshold_keeps_the_moving_patch_only() {
    for method in FlowMethod::ALL {
        threshold_keeps_the_moving_patch_only_by(method);
    }
}

fn threshold_keeps_the_moving_patch_only_by(method: FlowMethod) {
    let bg = Texture::random(11);
    let patch = |x: f64| Patch {
        texture: Texture::random(12),
        x,
        y: 90.0,
        width: 80.0,
        height: 60.0,
    };
    let a = frame(PixelCode::RGB, &bg, (0.0, 0.0), Some(&patch(100.0)));
    let b = frame(PixelCode::RGB, &bg, (0.0, 0.0), Some(&patch(103.0)));

    let f = pair_flow_by(method, &a, &b, 0.5);
    let patch_fraction = 80.0 * 60.0 / (W * H) as f64;
    assert!(
        f.moving_fraction() > 0.5 * patch_fraction && f.moving_fraction() < 2.0 * patch_fraction,
        "{method}: moving fraction {:.4} vs patch {:.4}",
        f.moving_fraction(),
        patch_fraction
    );
    // DIS ultrafast blends a small region's flow with the still background around it at its
    // quarter-resolution scale, so it reads a patch's motion short (measured: 1.7 px for 3).
    let low = match method {
        FlowMethod::Farneback => 2.0,
        FlowMethod::Dis => 1.2,
    };
    assert!(
        f.u > low && f.u < 4.0,
        "{method}: u = {:.2} for a 3 px shift",
        f.u
    );
    assert!(
        f.v.abs() < 0.5,
        "{method}: v = {:.2} for a horizontal shift",
        f.v
    );

    // With no threshold the still background dilutes the mean.
    let all = pair_flow_by(method, &a, &b, 0.0);
    assert!(all.moving_pixels > f.moving_pixels, "{method}");
    // DIS leaves most of the still background at exactly zero, which even a zero threshold
    // keeps out; Farneback gives it small non-zero vectors.
    let dilution = match method {
        FlowMethod::Farneback => 0.5,
        FlowMethod::Dis => 0.9,
    };
    assert!(
        all.u < dilution * f.u,
        "{method}: unthresholded mean {:.2} against {:.2}",
        all.u,
        f.u
    );

    // A threshold nothing passes: defined zero result, flagged.
    let none = pair_flow_by(method, &a, &b, 1000.0);
    assert!(!none.moving());
    assert_eq!((none.u, none.v, none.moving_pixels), (0.0, 0.0, 0));
    assert_eq!(none.total_pixels, (W * H) as usize);
}

#[test]
fn still_frames_do_not_move() {
    let bg = Texture::random(3);
    let a = frame(PixelCode::BGR, &bg, (0.0, 0.0), None);
    for method in FlowMethod::ALL {
        let f = pair_flow_by(method, &a, &a.clone(), 0.5);
        assert!(!f.moving(), "{method}");
        assert_eq!((f.u, f.v), (0.0, 0.0), "{method}");
    }
}

#[test]
fn rgb_bgr_rgba_and_mono_give_the_same_flow() {
    let bg = Texture::random(21);
    let p = |x| Patch {
        texture: Texture::random(22),
        x,
        y: 40.0,
        width: 90.0,
        height: 70.0,
    };
    // An odd width exercises YARP's row padding (318 * 3 = 954 bytes, padded to 960).
    let make = |code, x: f64| render(318, H, code, &bg, (0.5, 0.0), Some(&p(x))).unwrap();
    let run = |a: &Image, b: &Image| pair_flow(a, b, 0.5);
    let rgb = run(&make(PixelCode::RGB, 50.0), &make(PixelCode::RGB, 52.5));
    let bgr = run(&make(PixelCode::BGR, 50.0), &make(PixelCode::BGR, 52.5));
    let rgba = run(&make(PixelCode::RGBA, 50.0), &make(PixelCode::RGBA, 52.5));
    let mono_of = |img: &Image| {
        Image::from_packed(PixelCode::MONO, 318, H, &img.to_gray8().unwrap()).unwrap()
    };
    let mono = run(
        &mono_of(&make(PixelCode::RGB, 50.0)),
        &mono_of(&make(PixelCode::RGB, 52.5)),
    );
    assert!(rgb.moving() && rgb.u > 1.5, "{rgb:?}");
    assert_eq!(rgb, bgr);
    assert_eq!(rgb, rgba);
    assert_eq!(rgb, mono);

    // A bottom-up image is flipped before the flow: its vertical flow changes sign.
    let flip = |img: Image| {
        let mut f = img.clone();
        let h = img.height as usize;
        for y in 0..h {
            f.row_mut(y).copy_from_slice(img.row(h - 1 - y));
        }
        f.bottom_up = true;
        f
    };
    let a = frame(PixelCode::RGB, &bg, (0.0, 0.0), None);
    let b = frame(PixelCode::RGB, &bg, (0.0, 2.0), None);
    let up = pair_flow(&flip(a.clone()), &flip(b.clone()), 0.5);
    assert_eq!(up, pair_flow(&a, &b, 0.5));
}

#[test]
fn unsupported_and_empty_images_are_refused() {
    let mut est = FlowEstimator::new(FarnebackParams::default(), 0.5).unwrap();
    let depth = Image::new(PixelCode::MONO_FLOAT, 8, 8).unwrap();
    assert!(matches!(
        est.push(&depth),
        Err(FlowError::UnsupportedPixels(PixelCode::MONO_FLOAT))
    ));
    let empty = Image::new(PixelCode::RGB, 0, 10).unwrap();
    assert!(matches!(
        est.push(&empty),
        Err(FlowError::EmptyImage { .. })
    ));
    let mut short = Image::new(PixelCode::RGB, 16, 16).unwrap();
    short.data = short.data[..100].to_vec().into();
    assert!(matches!(est.push(&short), Err(FlowError::ShortData { .. })));
    let bad = FarnebackParams {
        poly_n: 6,
        ..FarnebackParams::default()
    };
    assert!(matches!(
        FlowEstimator::new(bad, 0.5),
        Err(FlowError::BadParam {
            field: "poly_n",
            ..
        })
    ));
}

#[test]
fn online_stage_filters_times_and_restarts() {
    let bg = Texture::random(5);
    let mut stage = FlowStage::new(FlowParams::default()).unwrap();
    let dt = 1.0 / 22.0;
    // Still for 4 frames, then the scene moves 2 px right per frame for 16 frames.
    let mut x = 0.0;
    let mut out = Vec::new();
    for k in 0..20 {
        if k >= 4 {
            x += 2.0;
        }
        let img = frame(PixelCode::RGB, &bg, (x, 0.0), None);
        let r = stage.push(&img, 10.0 + k as f64 * dt).unwrap();
        if k == 0 {
            assert!(r.is_none());
        } else {
            out.push(r.unwrap());
        }
    }
    // The still part stays at rest, the filter then rises smoothly towards 2 px/frame.
    assert!(out[..3].iter().all(|s| !s.raw.moving() && s.u == 0.0));
    assert!((out[3].raw.u - 2.0).abs() < 0.4, "raw {:?}", out[3].raw);
    assert!(out[3].u < 0.6 * out[3].raw.u, "a 4 Hz low-pass lags a step");
    let last = out.last().unwrap();
    assert!((last.u - 2.0).abs() < 0.3, "settles near 2: {last:?}");
    assert!((last.dt - dt).abs() < 1e-9 && (last.speed() - last.u.hypot(last.v)).abs() < 1e-12);
    // A 2nd-order Butterworth step response: a quick rise, then at most ~4 % overshoot.
    let rises: Vec<f64> = out[3..6].iter().map(|s| s.u).collect();
    assert!(rises.windows(2).all(|w| w[1] > w[0]), "{rises:?}");
    let raw_max = out.iter().map(|s| s.raw.u).fold(0.0, f64::max);
    assert!(
        out.iter().all(|s| s.u < 1.1 * raw_max),
        "overshoot too large"
    );

    // A frame from the past is refused and changes nothing.
    let img = frame(PixelCode::RGB, &bg, (x + 2.0, 0.0), None);
    assert!(matches!(
        stage.push(&img, 10.0),
        Err(FlowError::BadTime { .. })
    ));
    let t_next = 10.0 + 20.0 * dt;
    assert!(stage.push(&img, t_next).unwrap().unwrap().raw.moving());

    // A new frame size restarts the stage from that frame.
    let small = render(160, 120, PixelCode::RGB, &bg, (0.0, 0.0), None).unwrap();
    assert!(matches!(
        stage.push(&small, t_next + dt),
        Err(FlowError::SizeChanged { .. })
    ));
    let small2 = render(160, 120, PixelCode::RGB, &bg, (1.0, 0.0), None).unwrap();
    let s = stage.push(&small2, t_next + 2.0 * dt).unwrap().unwrap();
    assert!(
        s.raw.u > 0.5 && (s.u - s.raw.u).abs() < 1e-9,
        "filter restarts at the new value: {s:?}"
    );
}

#[test]
fn offline_track_is_zero_phase() {
    let bg = Texture::random(9);
    let dt = 1.0 / 22.0;
    // Rest, a 2 px/frame motion for 20 frames, rest again.
    let mut x = 0.0;
    let frames: Vec<(Image, f64)> = (0..44)
        .map(|k| {
            if (12..32).contains(&k) {
                x += 2.0;
            }
            (frame(PixelCode::MONO, &bg, (x, 0.0), None), k as f64 * dt)
        })
        .collect();
    let params = FlowParams::default();
    let track = flow_offline(frames.iter().map(|(i, t)| (i, *t)), &params).unwrap();
    assert_eq!(track.t.len(), 43);
    let mut stage = FlowStage::new(params).unwrap();
    let online: Vec<_> = frames
        .iter()
        .filter_map(|(i, t)| stage.push(i, *t).unwrap())
        .collect();
    assert_eq!(online.len(), 43);
    for (o, r) in online.iter().zip(&track.raw) {
        assert_eq!(&o.raw, r, "same per-frame estimate online and offline");
    }
    // Half-height crossing of the rising edge: zero phase lands at the raw step (sample 11,
    // the pair (11, 12)), the causal filter later.
    let half = |u: &[f64]| u.iter().position(|&v| v > 1.0).unwrap();
    let off = half(&track.u);
    let on = half(&online.iter().map(|s| s.u).collect::<Vec<_>>());
    assert!((10..=12).contains(&off), "offline crossing at {off}");
    assert!(on > off, "online crossing at {on} should lag offline {off}");
    // The falling edge too: the last moving pair is sample 30 (frames 30 → 31).
    let fall = off + track.u[off..].iter().position(|&v| v < 1.0).unwrap();
    assert!((30..=32).contains(&fall), "offline falls at {fall}");
    assert!(track.speed().iter().all(|s| s.is_finite()));

    // Too short for the zero-phase padding: a clear error.
    let few = &frames[..5];
    assert!(matches!(
        flow_offline(few.iter().map(|(i, t)| (i, *t)), &params),
        Err(FlowError::Filter(_))
    ));
}

/// Minimum-jerk displacement fraction at normalised time `tau`.
fn min_jerk(tau: f64) -> f64 {
    let t = tau.clamp(0.0, 1.0);
    10.0 * t.powi(3) - 15.0 * t.powi(4) + 6.0 * t.powi(5)
}

#[test]
fn flow_of_a_carried_patch_segments_into_its_phases() {
    use careful::segment::{
        segment_offline, OfflineParams, OnlineDetector, OnlineEvent, OnlineParams,
    };
    // A textured "hand" patch: reach (1.0 s, 60 px right), transport (1.2 s, 90 px right and
    // 30 px down), depart (1.0 s, 100 px left), with still pauses between, at 22 Hz.
    let phases = [
        (0.5, 1.0, (60.0, 0.0)),
        (1.9, 1.2, (90.0, 30.0)),
        (3.5, 1.0, (-100.0, 0.0)),
    ];
    let position = |t: f64| {
        phases
            .iter()
            .fold((40.0, 60.0), |(x, y), &(t0, d, (dx, dy))| {
                let s = min_jerk((t - t0) / d);
                (x + s * dx, y + s * dy)
            })
    };
    let bg = Texture::random(31);
    let hand = Texture::random(32);
    let dt = 1.0 / 22.0;
    let frames: Vec<(Image, f64)> = (0..(5.2 / dt) as usize)
        .map(|k| {
            let t = k as f64 * dt;
            let (x, y) = position(t);
            let patch = Patch {
                texture: hand.clone(),
                x,
                y,
                width: 70.0,
                height: 60.0,
            };
            (frame(PixelCode::RGB, &bg, (0.0, 0.0), Some(&patch)), t)
        })
        .collect();
    let params = FlowParams::default();
    let track = flow_offline(frames.iter().map(|(i, t)| (i, *t)), &params).unwrap();
    let seg = segment_offline(&track.t, &track.speed(), &OfflineParams::default())
        .expect("three phases in the flow speed");

    // Where the true patch speed crosses the level the flow can see: 5 % of the transport peak,
    // or the magnitude threshold if higher (slower pixels are not "moving"). The flow of frame
    // pair (k−1, k) is dated at k, half a frame after the middle of the motion it measures.
    let (t0, d, (dx, dy)) = phases[1];
    let peak = 1.875 * f64::hypot(dx, dy) / d * dt; // px/frame
    let level = (0.05 * peak).max(params.magnitude_threshold as f64);
    // 16 τ² (1 − τ)² = level / peak.
    let tau = (1.0 - (1.0 - (level / peak).sqrt()).sqrt()) / 2.0;
    let (start, end) = (t0 + tau * d + dt / 2.0, t0 + (1.0 - tau) * d + dt / 2.0);
    assert!(
        (seg.transport.start - start).abs() < 2.0 * dt
            && (seg.transport.end - end).abs() < 2.0 * dt,
        "flow transport {:?}, expected about ({start:.3}, {end:.3})",
        seg.transport
    );
    assert!(
        (seg.peaks[1].speed - peak).abs() < 0.25 * peak,
        "peak {} vs {peak}",
        seg.peaks[1].speed
    );

    // Online: the causal stage and the flow preset announce the same transport.
    let mut stage = FlowStage::new(params).unwrap();
    let mut det = OnlineDetector::new(OnlineParams::flow()).unwrap();
    let (mut on_start, mut on_end) = (None, None);
    for (img, t) in &frames {
        if let Some(s) = stage.push(img, *t).unwrap() {
            match det.push(s.t, s.speed()).unwrap().map(|d| d.event) {
                Some(OnlineEvent::TransportStart { t }) => on_start = Some(t),
                Some(OnlineEvent::TransportEnd { t, .. }) => on_end = Some(t),
                _ => {}
            }
        }
    }
    let (s, e) = (on_start.expect("online start"), on_end.expect("online end"));
    eprintln!(
        "expected ({start:.3}, {end:.3}); offline {:?}; online ({s:.3}, {e:.3})",
        seg.transport
    );
    assert!(
        (s - seg.transport.start).abs() < 2.0 * dt && (e - seg.transport.end).abs() < 2.0 * dt,
        "online ({s:.3}, {e:.3}) vs offline {:?}",
        seg.transport
    );
}

#[test]
fn flow_methods_go_by_their_names() {
    for method in FlowMethod::ALL {
        assert_eq!(FlowMethod::parse(method.name()), Ok(method));
    }
    let e = FlowMethod::parse("lucas-kanade").unwrap_err();
    assert!(e.contains("farneback") && e.contains("dis"), "{e}");
    assert_eq!(FlowParams::default().method, FlowMethod::Farneback);
}

#[test]
fn opencv_can_be_kept_on_the_calling_thread() {
    careful::flow::run_opencv_on_one_thread().unwrap();
    assert_eq!(opencv::core::get_num_threads().unwrap(), 1);
}
