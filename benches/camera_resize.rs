//! What matching a 640×480 camera to the flow cards' 320×240 costs per image: the grey
//! conversion at the arriving size and OpenCV's `resize` (`INTER_AREA`) alone, and the whole
//! flow stage (Farneback and DIS) on 640×480 images brought to 320×240 against the stage on
//! 320×240 images (no resize: no cost there) and on 640×480 taken as they arrive.
//!
//! Run: `cargo bench --bench camera_resize` (optional: `-- --frames 200`).

use careful::flow::{gray_into, FlowMethod, FlowParams, FlowStage};
use opencv::core::{Mat, Scalar, Size, CV_8UC1};
use opencv::prelude::*;
use std::time::Instant;
use yarp_proto::image::{Image, PixelCode};

/// A textured frame shifted by `k` pixels (something for the flow to find).
fn frame(w: u32, h: u32, k: usize) -> Image {
    let mut img = Image::new(PixelCode::RGB, w, h).expect("rgb");
    let scale = (w / 320) as usize;
    for y in 0..h as usize {
        let row = img.row_mut(y);
        for x in 0..w as usize {
            let (u, v) = ((x / scale + k) as u64, (y / scale) as u64);
            let n = (u.wrapping_mul(2_654_435_761) ^ v.wrapping_mul(40_503)) >> 7;
            let g = ((n % 97) as u8).wrapping_mul(2) + ((u / 8 + v / 8) % 2 * 60) as u8;
            row[x * 3..x * 3 + 3].copy_from_slice(&[g, g.wrapping_add(10), g / 2]);
        }
    }
    img
}

fn stage_ms(method: FlowMethod, size: Option<(u32, u32)>, frames: &[Image]) -> f64 {
    let mut stage = FlowStage::new(FlowParams {
        method,
        size,
        ..FlowParams::default()
    })
    .expect("stage");
    let began = Instant::now();
    for (i, f) in frames.iter().enumerate() {
        stage.push(f, i as f64 / 30.0).expect("flow");
    }
    began.elapsed().as_secs_f64() * 1e3 / frames.len() as f64
}

fn main() {
    careful::flow::run_opencv_on_one_thread().expect("opencv threads");
    let args: Vec<String> = std::env::args().collect();
    let n: usize = args
        .iter()
        .position(|a| a == "--frames")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(200);
    let big: Vec<Image> = (0..n).map(|k| frame(640, 480, k % 40)).collect();
    let small: Vec<Image> = (0..n).map(|k| frame(320, 240, k % 40)).collect();

    // Grey and resize alone, into buffers reused as the flow stage does.
    let zero = Scalar::all(0.0);
    let mut grey = Mat::new_rows_cols_with_default(480, 640, CV_8UC1, zero).expect("mat");
    let mut out = Mat::new_rows_cols_with_default(240, 320, CV_8UC1, zero).expect("mat");
    let began = Instant::now();
    for f in &big {
        gray_into(f, grey.data_bytes_mut().expect("bytes")).expect("grey");
    }
    let grey_ms = began.elapsed().as_secs_f64() * 1e3 / n as f64;
    let began = Instant::now();
    for _ in 0..n {
        opencv::imgproc::resize(
            &grey,
            &mut out,
            Size::new(320, 240),
            0.0,
            0.0,
            opencv::imgproc::INTER_AREA,
        )
        .expect("resize");
    }
    let resize_ms = began.elapsed().as_secs_f64() * 1e3 / n as f64;
    println!("{n} images, one OpenCV thread");
    println!("grey 640x480: {grey_ms:.3} ms/image; resize to 320x240 (INTER_AREA): {resize_ms:.3} ms/image");
    for method in [FlowMethod::Farneback, FlowMethod::Dis] {
        let native = stage_ms(method, Some((320, 240)), &small);
        let matched = stage_ms(method, Some((320, 240)), &big);
        let raw = stage_ms(method, None, &big);
        println!(
            "{method}: stage at 320x240 {native:.3} ms/image; 640x480 resized to 320x240 \
             {matched:.3} ms/image (+{:.3}); 640x480 as it arrives {raw:.3} ms/image",
            matched - native
        );
    }
}
