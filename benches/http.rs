//! What a browser costs the service: one 320×240 and one 640×480 RGB image message to JPEG
//! (`service::jpeg::encode`, OpenCV `imencode`, quality 80: what each MJPEG reader pays per
//! image, on a blocking thread), and one `GET /state?format=json` of the live page (the JSON of
//! a 200-row trace, built under the status lock).
//!
//! Run: `cargo bench --bench http`.

use careful::service::live::Live;
use careful::service::status::Status;
use std::time::Instant;
use yarp::http::Request;
use yarp_proto::image::{Image, PixelCode};

fn frame(w: u32, h: u32) -> Image {
    let mut img = Image::new(PixelCode::RGB, w, h).expect("rgb");
    for y in 0..h as usize {
        let row = img.row_mut(y);
        for x in 0..w as usize {
            let n = ((x as u64).wrapping_mul(2_654_435_761) ^ (y as u64).wrapping_mul(40_503)) >> 7;
            let g = (n % 97) as u8 + ((x / 16 + y / 16) % 2 * 80) as u8;
            row[x * 3..x * 3 + 3].copy_from_slice(&[g, g / 2, 255 - g]);
        }
    }
    img
}

/// Median of `n` timings of `f`, ms.
fn median_ms(n: usize, mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..n)
        .map(|_| {
            let began = Instant::now();
            f();
            began.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[n / 2]
}

fn main() {
    for (w, h) in [(320, 240), (640, 480)] {
        let bytes = frame(w, h).to_bytes();
        let size = careful::service::jpeg::encode(&bytes)
            .expect("a JPEG")
            .len();
        let ms = median_ms(200, || {
            std::hint::black_box(careful::service::jpeg::encode(&bytes));
        });
        println!("jpeg {w}x{h}: {ms:.3} ms median of 200, {size} bytes");
    }
    let mut status = Status::default();
    let mut live = Live::default();
    for k in 0..200 {
        let t = f64::from(k) / 22.0;
        live.on_row(
            1,
            &[
                t, 19.0, 38.0, 2.0, 500.0, -1.0, 0.4, 0.6, -1.0, -1.0, -1.0, -1.0,
            ],
        );
    }
    status.live = live;
    let status = std::sync::Mutex::new(status);
    let request = Request {
        method: "GET".into(),
        target: "/state?format=json".into(),
        version: "HTTP/1.1".into(),
        headers: vec![],
    };
    let mut len = 0;
    let ms = median_ms(500, || {
        let r = careful::service::rpc::live_page(&request, &status).expect("the state");
        len = r.body.len();
    });
    println!("GET /state?format=json (200-row trace): {ms:.3} ms median of 500, {len} bytes");
}
