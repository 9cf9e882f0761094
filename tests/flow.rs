//! The flow stage on synthetic frames with known motion: real OpenCV Farneback on smooth random
//! textures shifted by known amounts.

use careful::flow::texture::{render, Patch, Texture};
use careful::flow::{
    flow_offline, FarnebackParams, FlowError, FlowEstimator, FlowParams, FlowStage, FrameFlow,
};
use careful::yarp::image::{Image, PixelCode};

const W: u32 = 320;
const H: u32 = 240;

fn frame(code: PixelCode, bg: &Texture, offset: (f64, f64), patch: Option<&Patch>) -> Image {
    render(W, H, code, bg, offset, patch).unwrap()
}

fn pair_flow(a: &Image, b: &Image, threshold: f32) -> FrameFlow {
    let mut est = FlowEstimator::new(FarnebackParams::default(), threshold).unwrap();
    assert_eq!(est.push(a).unwrap(), None, "first frame has no flow");
    est.push(b).unwrap().expect("second frame gives flow")
}

#[test]
fn whole_frame_shift_is_recovered() {
    let bg = Texture::random(7);
    for &(dx, dy) in &[
        (2.0, 0.0),
        (0.0, -3.0),
        (1.5, 1.0),
        (-2.5, -1.5),
        (4.0, 3.0),
    ] {
        let a = frame(PixelCode::RGB, &bg, (0.0, 0.0), None);
        let b = frame(PixelCode::RGB, &bg, (dx, dy), None);
        let f = pair_flow(&a, &b, 0.5);
        let (mag, got) = (f64::hypot(dx, dy), f64::hypot(f.u, f.v));
        let cos = (f.u * dx + f.v * dy) / (mag * got);
        assert!(
            cos > 0.98,
            "shift ({dx},{dy}) gave ({:.2},{:.2}): wrong direction",
            f.u,
            f.v
        );
        assert!(
            (got - mag).abs() < 0.2 * mag,
            "shift ({dx},{dy}) gave ({:.2},{:.2}): magnitude {got:.2}",
            f.u,
            f.v
        );
        assert!(f.moving_fraction() > 0.8, "most of a shifted frame moves");
    }
}

#[test]
fn threshold_keeps_the_moving_patch_only() {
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

    let f = pair_flow(&a, &b, 0.5);
    let patch_fraction = 80.0 * 60.0 / (W * H) as f64;
    assert!(
        f.moving_fraction() > 0.5 * patch_fraction && f.moving_fraction() < 2.0 * patch_fraction,
        "moving fraction {:.4} vs patch {:.4}",
        f.moving_fraction(),
        patch_fraction
    );
    assert!(f.u > 2.0 && f.u < 4.0, "u = {:.2} for a 3 px shift", f.u);
    assert!(f.v.abs() < 0.5, "v = {:.2} for a horizontal shift", f.v);

    // With no threshold the still background dilutes the mean.
    let all = pair_flow(&a, &b, 0.0);
    assert!(all.moving_pixels > f.moving_pixels);
    assert!(all.u < 0.5 * f.u, "unthresholded mean {:.2}", all.u);

    // A threshold nothing passes: defined zero result, flagged.
    let none = pair_flow(&a, &b, 1000.0);
    assert!(!none.moving());
    assert_eq!((none.u, none.v, none.moving_pixels), (0.0, 0.0, 0));
    assert_eq!(none.total_pixels, (W * H) as usize);
}

#[test]
fn still_frames_do_not_move() {
    let bg = Texture::random(3);
    let a = frame(PixelCode::BGR, &bg, (0.0, 0.0), None);
    let f = pair_flow(&a, &a.clone(), 0.5);
    assert!(!f.moving());
    assert_eq!((f.u, f.v), (0.0, 0.0));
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
    short.data.truncate(100);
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
