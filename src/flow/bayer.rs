//! Demosaicing what a `(recv bayer)` connection delivers, as YARP's bayer carrier does on the
//! reading side: a mono frame whose pixels are a Bayer mosaic becomes rgb before anything else
//! looks at it (icub-main connects its Bayer cameras `mcast+recv.bayer+method.nearest`).
//!
//! OpenCV has bilinear, VNG and edge-aware demosaicing; YARP's carrier (libdc1394's methods)
//! has those and four more. Nearest, simple, hqlinear and ahd are done bilinear here, and the
//! result says so, so the caller can tell the user once. Half size (`(size half)`, and the
//! downsample method) is the full-size result averaged 2×2 (OpenCV `INTER_AREA`).

use opencv::core::{Mat, Scalar, CV_8UC1};
use opencv::imgproc;
use opencv::prelude::*;
use yarp_proto::image::{Image, PixelCode};
use yarp_proto::mcast::{BayerMethod, BayerOrder, Debayer};

/// A demosaiced frame, and the method used instead of the one asked for, if any.
#[derive(Debug)]
pub struct Demosaiced {
    /// The rgb image.
    pub image: Image,
    /// `Some(asked)` when `asked` is not one OpenCV has and bilinear was used.
    pub substituted: Option<BayerMethod>,
}

/// Why a frame could not be demosaiced.
#[derive(Debug, thiserror::Error)]
pub enum BayerError {
    /// `(recv bayer)` on a stream of another pixel code than mono.
    #[error("(recv bayer) asks to demosaic, but the image is {0:?}, not a mono Bayer mosaic")]
    NotMono(PixelCode),
    /// A mosaic narrower or lower than one 2×2 cell, or of odd size.
    #[error("a {0}×{1} image is not a Bayer mosaic (needs even width and height, at least 2×2)")]
    BadSize(u32, u32),
    /// OpenCV failed.
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
}

/// The OpenCV conversion for a mosaic's layout. OpenCV names a pattern by the second row's
/// second and third pixels, so YARP's `grbg` (first row G R) is OpenCV's `GB`… the mapping
/// is checked by demosaicing flat colours in the tests.
fn code(order: BayerOrder, method: BayerMethod) -> (i32, bool) {
    use imgproc::*;
    let (bilinear, vng, ea) = match order {
        BayerOrder::Grbg => (
            COLOR_BayerGB2RGB,
            COLOR_BayerGB2RGB_VNG,
            COLOR_BayerGB2RGB_EA,
        ),
        BayerOrder::Gbrg => (
            COLOR_BayerGR2RGB,
            COLOR_BayerGR2RGB_VNG,
            COLOR_BayerGR2RGB_EA,
        ),
        BayerOrder::Rggb => (
            COLOR_BayerBG2RGB,
            COLOR_BayerBG2RGB_VNG,
            COLOR_BayerBG2RGB_EA,
        ),
        BayerOrder::Bggr => (
            COLOR_BayerRG2RGB,
            COLOR_BayerRG2RGB_VNG,
            COLOR_BayerRG2RGB_EA,
        ),
    };
    match method {
        BayerMethod::Bilinear | BayerMethod::Downsample => (bilinear, false),
        BayerMethod::Vng => (vng, false),
        BayerMethod::Edgesense => (ea, false),
        BayerMethod::Nearest | BayerMethod::Simple | BayerMethod::Hqlinear | BayerMethod::Ahd => {
            (bilinear, true)
        }
    }
}

/// Demosaics a mono Bayer frame as `how` asks.
pub fn demosaic(image: &Image, how: &Debayer) -> Result<Demosaiced, BayerError> {
    if image.code != PixelCode::MONO {
        return Err(BayerError::NotMono(image.code));
    }
    let (w, h) = (image.width, image.height);
    if w < 2 || h < 2 || w % 2 == 1 || h % 2 == 1 {
        return Err(BayerError::BadSize(w, h));
    }
    let mut mosaic =
        Mat::new_rows_cols_with_default(h as i32, w as i32, CV_8UC1, Scalar::all(0.0))?;
    {
        let dst = mosaic.data_bytes_mut()?;
        for y in 0..h as usize {
            dst[y * w as usize..(y + 1) * w as usize].copy_from_slice(image.row(y));
        }
    }
    let (conversion, substituted) = code(how.order, how.method);
    let mut rgb = Mat::default();
    imgproc::cvt_color_def(&mosaic, &mut rgb, conversion)?;
    let (rgb, w, h) = if how.half {
        let mut half = Mat::default();
        let size = opencv::core::Size::new(w as i32 / 2, h as i32 / 2);
        imgproc::resize(&rgb, &mut half, size, 0.0, 0.0, imgproc::INTER_AREA)?;
        (half, w / 2, h / 2)
    } else {
        (rgb, w, h)
    };
    let bytes = rgb.data_bytes()?;
    let image =
        Image::from_packed(PixelCode::RGB, w, h, bytes).map_err(|_| BayerError::BadSize(w, h))?;
    Ok(Demosaiced {
        image,
        substituted: substituted.then_some(how.method),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The mosaic a sensor with `order` records of a flat colour.
    fn mosaic(order: BayerOrder, rgb: [u8; 3], w: u32, h: u32) -> Image {
        let [r, g, b] = rgb;
        // The 2×2 cell, row-major, as the order's name spells it.
        let cell = match order {
            BayerOrder::Grbg => [g, r, b, g],
            BayerOrder::Gbrg => [g, b, r, g],
            BayerOrder::Rggb => [r, g, g, b],
            BayerOrder::Bggr => [b, g, g, r],
        };
        let px: Vec<u8> = (0..h)
            .flat_map(|y| (0..w).map(move |x| cell[((y % 2) * 2 + x % 2) as usize]))
            .collect();
        Image::from_packed(PixelCode::MONO, w, h, &px).unwrap()
    }

    fn how(order: BayerOrder, method: BayerMethod, half: bool) -> Debayer {
        Debayer {
            method,
            order,
            half,
        }
    }

    #[test]
    fn a_flat_colour_comes_back_for_every_order_and_method() {
        let colour = [200, 90, 30];
        for order in [
            BayerOrder::Grbg,
            BayerOrder::Gbrg,
            BayerOrder::Rggb,
            BayerOrder::Bggr,
        ] {
            for method in [
                BayerMethod::Bilinear,
                BayerMethod::Vng,
                BayerMethod::Edgesense,
            ] {
                let out =
                    demosaic(&mosaic(order, colour, 16, 12), &how(order, method, false)).unwrap();
                assert_eq!(out.substituted, None);
                let img = out.image;
                assert_eq!((img.code, img.width, img.height), (PixelCode::RGB, 16, 12));
                // Away from the border, where every method has its whole neighbourhood.
                let row = img.row(6);
                let px = &row[8 * 3..8 * 3 + 3];
                for c in 0..3 {
                    assert!(
                        px[c].abs_diff(colour[c]) <= 2,
                        "{order:?} {method:?}: {px:?} for {colour:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn methods_opencv_lacks_are_bilinear_and_say_so_and_half_halves() {
        let order = BayerOrder::Grbg;
        let m = mosaic(order, [10, 200, 120], 8, 6);
        let near = demosaic(&m, &how(order, BayerMethod::Nearest, false)).unwrap();
        assert_eq!(near.substituted, Some(BayerMethod::Nearest));
        let half = demosaic(&m, &how(order, BayerMethod::Downsample, true)).unwrap();
        assert_eq!((half.image.width, half.image.height), (4, 3));
        assert_eq!(&half.image.row(1)[3..6], &[10, 200, 120]);
    }

    #[test]
    fn what_is_no_mosaic_is_refused() {
        let d = how(BayerOrder::Grbg, BayerMethod::Bilinear, false);
        let rgb = Image::from_packed(PixelCode::RGB, 2, 2, &[0; 12]).unwrap();
        assert!(matches!(demosaic(&rgb, &d), Err(BayerError::NotMono(_))));
        let odd = Image::from_packed(PixelCode::MONO, 3, 2, &[0; 6]).unwrap();
        assert!(matches!(demosaic(&odd, &d), Err(BayerError::BadSize(3, 2))));
    }
}
