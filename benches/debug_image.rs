//! What `/careful/debug/image:o` costs per image while a reader is connected: drawing one
//! debug image (`service::debug_view::DebugView::render`: the RGB copy, the tint of the moving
//! pixels, the panels, the text, the bar and the chart, and the copy into a YARP image) at
//! 320×240, against the Farneback and DIS flow of the same images as the baseline; and a
//! 640×480 image brought to the flow's 320×240 (the resize included).
//!
//! The images are a texture shifted a few pixels per frame: every pixel moves, so every pixel
//! is tinted (the most the tint costs).
//!
//! Run: `cargo bench --bench debug_image` (optional: `-- --frames 300`).

use careful::flow::{FlowMethod, FlowParams, FlowStage};
use careful::service::debug_view::{Board, Cell, DebugView};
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

/// A board as it is mid-trial: every source answered, one early, one final.
fn board() -> Board {
    let cell = |p: f64, early: bool, last: bool| Cell {
        p: Some(p),
        early,
        last,
    };
    Board {
        run: 1,
        trial: Some(3),
        cells: [
            [cell(0.91, true, false), cell(0.22, false, false)],
            [cell(0.64, false, false), cell(0.35, false, true)],
            [cell(0.78, false, false), cell(0.29, false, false)],
        ],
        skipped: [false; 3],
    }
}

/// Per image: the flow stage's time and the debug image's, ms.
fn run(method: FlowMethod, frames: &[Image]) -> (f64, f64, usize) {
    let mut stage = FlowStage::new(FlowParams {
        method,
        size: Some((320, 240)),
        ..FlowParams::default()
    })
    .expect("stage");
    let mut view = DebugView::new(Some(17), stage.params().magnitude_threshold);
    let board = board();
    let (mut flow_s, mut draw_s, mut n, mut tinted) = (0.0, 0.0, 0, 0);
    for (i, f) in frames.iter().enumerate() {
        let began = Instant::now();
        let sample = stage.push(f, i as f64 / 22.0).expect("flow");
        flow_s += began.elapsed().as_secs_f64();
        let Some(s) = sample else { continue };
        let began = Instant::now();
        view.on_flow(s.speed());
        let img = view.render(f, stage.field(), &board).expect("render");
        draw_s += began.elapsed().as_secs_f64();
        std::hint::black_box(&img);
        n += 1;
        tinted = s.raw.moving_pixels;
    }
    (
        flow_s * 1e3 / frames.len() as f64,
        draw_s * 1e3 / n as f64,
        tinted,
    )
}

fn main() {
    careful::flow::run_opencv_on_one_thread().expect("opencv threads");
    let args: Vec<String> = std::env::args().collect();
    let n: usize = args
        .iter()
        .position(|a| a == "--frames")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(300);
    let small: Vec<Image> = (0..n).map(|k| frame(320, 240, (k * 3) % 60)).collect();
    let big: Vec<Image> = (0..n).map(|k| frame(640, 480, (k * 3) % 60)).collect();
    println!("{n} images, one OpenCV thread");
    for method in [FlowMethod::Farneback, FlowMethod::Dis] {
        let (flow, draw, moving) = run(method, &small);
        println!(
            "{method}: flow {flow:.3} ms/image at 320x240; debug image {draw:.3} ms/image \
             ({:.1} % of the flow; {moving} of 76800 pixels moving in the last)",
            100.0 * draw / flow
        );
    }
    let (flow, draw, _) = run(FlowMethod::Farneback, &big);
    println!(
        "640x480 brought to 320x240: flow (farneback, resize included) {flow:.3} ms/image; \
         debug image (resize included) {draw:.3} ms/image"
    );
}
