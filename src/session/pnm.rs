//! Binary PPM (`P6`) and PGM (`P5`) images, the files `yarpdatadumper` writes for each frame.
//!
//! Writing follows YARP's `SavePPM`/`SavePGM` exactly (`P6\n<w> <h>\n255\n` + packed rows), so a
//! frame we store is byte for byte what YARP would store. Reading accepts any valid 8-bit binary
//! PNM (comments, arbitrary whitespace, maxval ≤ 255), as other tools may have produced the file.

use std::fmt;
use yarp_proto::image::{Image, ImageError, PixelCode, MAX_SIDE};

/// Why bytes are not a PPM/PGM image we can read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PnmError(pub String);

impl fmt::Display for PnmError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for PnmError {}

/// Encodes an image as YARP stores it: `mono` as PGM (`P5`), everything else as RGB PPM (`P6`).
pub fn encode(image: &Image) -> Result<Vec<u8>, ImageError> {
    let (w, h) = (image.width, image.height);
    if image.code == PixelCode::MONO {
        let mut out = format!("P5\n{w} {h}\n255\n").into_bytes();
        out.reserve(w as usize * h as usize);
        out.extend_from_slice(&image.to_gray8()?);
        Ok(out)
    } else {
        let mut out = format!("P6\n{w} {h}\n255\n").into_bytes();
        out.reserve(3 * w as usize * h as usize);
        out.extend_from_slice(&image.to_rgb8()?);
        Ok(out)
    }
}

/// Decodes a binary PPM (to an `rgb` image) or PGM (to a `mono` image).
pub fn decode(bytes: &[u8]) -> Result<Image, PnmError> {
    let mut pos = 0usize;
    let magic = header_token(bytes, &mut pos)?;
    let (code, channels) = match magic.as_str() {
        "P6" => (PixelCode::RGB, 3usize),
        "P5" => (PixelCode::MONO, 1usize),
        other => {
            return Err(PnmError(format!(
                "magic {other:?} is not a binary PPM (P6) or PGM (P5)"
            )))
        }
    };
    let width = header_number(bytes, &mut pos, "width")?;
    let height = header_number(bytes, &mut pos, "height")?;
    let maxval = header_number(bytes, &mut pos, "maxval")?;
    if maxval == 0 || maxval > 255 {
        return Err(PnmError(format!(
            "maxval {maxval} not supported (only 8-bit, 1..=255)"
        )));
    }
    for (name, v) in [("width", width), ("height", height)] {
        if v > MAX_SIDE {
            return Err(PnmError(format!("{name} {v} exceeds {MAX_SIDE}")));
        }
    }
    // Exactly one whitespace byte separates the header from the pixels.
    match bytes.get(pos) {
        Some(c) if c.is_ascii_whitespace() => pos += 1,
        _ => return Err(PnmError("no whitespace after maxval".into())),
    }
    let need = width as usize * height as usize * channels;
    let pixels = &bytes[pos..];
    if pixels.len() < need {
        return Err(PnmError(format!(
            "pixel data truncated: {} bytes, {width}x{height}x{channels} needs {need}",
            pixels.len()
        )));
    }
    if pixels.len() > need {
        return Err(PnmError(format!(
            "{} unexpected bytes after the pixel data",
            pixels.len() - need
        )));
    }
    let scaled;
    let pixels = if maxval == 255 {
        pixels
    } else {
        scaled = pixels
            .iter()
            .map(|&p| ((p.min(maxval as u8) as u32 * 255 + maxval / 2) / maxval) as u8)
            .collect::<Vec<u8>>();
        &scaled[..]
    };
    Image::from_packed(code, width, height, pixels).map_err(|e| PnmError(e.to_string()))
}

/// Reads one header token, skipping whitespace and `#` comments.
fn header_token(bytes: &[u8], pos: &mut usize) -> Result<String, PnmError> {
    loop {
        match bytes.get(*pos) {
            Some(c) if c.is_ascii_whitespace() => *pos += 1,
            Some(b'#') => {
                while let Some(&c) = bytes.get(*pos) {
                    *pos += 1;
                    if c == b'\n' {
                        break;
                    }
                }
            }
            Some(_) => break,
            None => return Err(PnmError("header ends early".into())),
        }
    }
    let start = *pos;
    while let Some(c) = bytes.get(*pos) {
        if c.is_ascii_whitespace() || *pos - start > 16 {
            break;
        }
        *pos += 1;
    }
    Ok(String::from_utf8_lossy(&bytes[start..*pos]).into_owned())
}

fn header_number(bytes: &[u8], pos: &mut usize, field: &str) -> Result<u32, PnmError> {
    let tok = header_token(bytes, pos)?;
    tok.parse::<u32>()
        .map_err(|_| PnmError(format!("header {field} {tok:?} is not a number")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rgb_and_mono_round_trip() {
        let packed: Vec<u8> = (0..5 * 3 * 3).map(|i| (i * 7) as u8).collect();
        let img = Image::from_packed(PixelCode::RGB, 5, 3, &packed).unwrap();
        let bytes = encode(&img).unwrap();
        assert!(bytes.starts_with(b"P6\n5 3\n255\n"));
        assert_eq!(decode(&bytes).unwrap(), img);
        let grey: Vec<u8> = (0..6 * 2).map(|i| i as u8 * 20).collect();
        let mono = Image::from_packed(PixelCode::MONO, 6, 2, &grey).unwrap();
        let bytes = encode(&mono).unwrap();
        assert!(bytes.starts_with(b"P5\n6 2\n255\n"));
        assert_eq!(decode(&bytes).unwrap(), mono);
    }

    #[test]
    fn bgr_is_stored_as_rgb() {
        let img = Image::from_packed(PixelCode::BGR, 1, 1, &[1, 2, 3]).unwrap();
        assert_eq!(&encode(&img).unwrap()[11..], &[3, 2, 1]);
    }

    #[test]
    fn comments_and_maxval_are_understood() {
        let mut b = b"P5 # grey\n# size next\n2 1\n15\n".to_vec();
        b.extend_from_slice(&[0, 15]);
        let img = decode(&b).unwrap();
        assert_eq!(img.to_gray8().unwrap(), vec![0, 255]);
    }

    #[test]
    fn bad_files_say_why() {
        assert!(decode(b"P3\n1 1\n255\n1 2 3").unwrap_err().0.contains("P3"));
        assert!(decode(b"P6\n2 2\n255\n\x01\x02")
            .unwrap_err()
            .0
            .contains("truncated"));
        assert!(decode(b"P6\nx 2\n255\n").unwrap_err().0.contains("width"));
        assert!(decode(b"P6\n1 1\n65535\n\0\0\0\0\0\0")
            .unwrap_err()
            .0
            .contains("maxval"));
        assert!(decode(b"P6\n99999999 1\n255\n")
            .unwrap_err()
            .0
            .contains("exceeds"));
    }
}
