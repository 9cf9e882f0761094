//! JPEG for browsers: the [`yarp::http::ImageEncoder`] the service installs on its image output
//! ports, so `GET /?action=stream` on one shows its images live (MJPEG). OpenCV's `imencode`.

use opencv::core::{Mat, Vec3b, Vector};
use opencv::imgcodecs;
use opencv::prelude::*;
use std::sync::Arc;
use yarp::output::OutputPort;
use yarp_proto::image::{Image, PixelCode};

/// JPEG quality: 80 (a noisy 320×240 frame: 0.75 ms, 27 KB on the 2-core test machine; 640×480
/// 4.8 ms, 106 KB: `benches/http.rs`).
pub const QUALITY: i32 = 80;

/// A YARP image message (header and pixels, as the port writes it) as a JPEG; `None` when the
/// bytes are not an image OpenCV can encode (logged at debug).
pub fn encode(payload: &[u8]) -> Option<Vec<u8>> {
    let r = (|| -> Result<Vec<u8>, String> {
        let image = Image::decode(payload).map_err(|e| e.to_string())?;
        let (w, h) = (image.width as i32, image.height as i32);
        let params = Vector::<i32>::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, QUALITY]);
        let mut out = Vector::<u8>::new();
        let ok = if image.code == PixelCode::MONO {
            let grey = image.to_gray8().map_err(|e| e.to_string())?;
            let mat = Mat::new_rows_cols_with_data::<u8>(h, w, &grey).map_err(|e| e.to_string())?;
            imgcodecs::imencode(".jpg", &mat, &mut out, &params)
        } else {
            let bgr: Vec<Vec3b> = image
                .to_rgb8()
                .map_err(|e| e.to_string())?
                .chunks_exact(3)
                .map(|p| Vec3b::from([p[2], p[1], p[0]]))
                .collect();
            let mat =
                Mat::new_rows_cols_with_data::<Vec3b>(h, w, &bgr).map_err(|e| e.to_string())?;
            imgcodecs::imencode(".jpg", &mat, &mut out, &params)
        }
        .map_err(|e| e.to_string())?;
        if ok {
            Ok(out.to_vec())
        } else {
            Err("OpenCV could not encode it".into())
        }
    })();
    r.map_err(|e| tracing::debug!("no JPEG of an image message: {e}"))
        .ok()
}

/// The encoder, for [`OutputPort::set_http_image_encoder`].
pub fn encoder() -> yarp::http::ImageEncoder {
    Arc::new(encode)
}

/// Lets browsers watch `port`'s images as MJPEG (`http://host:port/?action=stream`).
pub fn install(port: &OutputPort) {
    port.set_http_image_encoder(encoder());
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::imgcodecs::{imdecode, IMREAD_UNCHANGED};

    #[test]
    fn an_rgb_image_message_becomes_a_jpeg_opencv_reads_back_at_its_size() {
        let mut img = Image::new(PixelCode::RGB, 64, 48).unwrap();
        for y in 0..48 {
            for (x, p) in img.row_mut(y).chunks_exact_mut(3).enumerate() {
                p.copy_from_slice(&[(x * 4) as u8, (y * 5) as u8, 128]);
            }
        }
        let jpeg = encode(&img.to_bytes()).expect("a JPEG");
        assert_eq!(&jpeg[..2], &[0xFF, 0xD8]);
        let back = imdecode(&Vector::<u8>::from_slice(&jpeg), IMREAD_UNCHANGED).unwrap();
        assert_eq!((back.cols(), back.rows(), back.channels()), (64, 48, 3));
        // Lossy, but the colour is there: blue (OpenCV's first channel) is the constant 128.
        let px = back.at_2d::<Vec3b>(24, 32).unwrap();
        assert!((i32::from(px[0]) - 128).abs() < 12, "{px:?}");
        let grey = Image::new(PixelCode::MONO, 16, 8).unwrap();
        let back = imdecode(
            &Vector::<u8>::from_slice(&encode(&grey.to_bytes()).unwrap()),
            IMREAD_UNCHANGED,
        )
        .unwrap();
        assert_eq!((back.cols(), back.rows(), back.channels()), (16, 8, 1));
        assert_eq!(encode(b"not an image"), None);
    }
}
