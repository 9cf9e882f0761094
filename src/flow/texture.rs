//! Synthetic camera frames with known motion, for tests, benchmarks and synthetic sessions:
//! smooth random textures (sums of sinusoids, so any sub-pixel shift is exact), a static
//! background and an optional textured rectangle moving over it.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use yarp_proto::image::{Image, ImageError, PixelCode};

/// One plane wave of a texture channel.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Wave {
    kx: f64,
    ky: f64,
    phase: f64,
    amplitude: f64,
}

/// A smooth random colour texture defined on the whole plane, reproducible from a seed.
#[derive(Debug, Clone, PartialEq)]
pub struct Texture {
    channels: [Vec<Wave>; 3],
}

impl Texture {
    /// A texture of 6 waves per channel with wavelengths of 6–32 px in random directions.
    ///
    /// Wavelengths above ~6 px keep the texture resolvable by Farneback's 5-px polynomial fit;
    /// below ~32 px leave enough structure inside a 15-px window.
    pub fn random(seed: u64) -> Texture {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut channel = || {
            (0..6)
                .map(|_| {
                    let wavelength: f64 = rng.gen_range(6.0..32.0);
                    let dir: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
                    let k = std::f64::consts::TAU / wavelength;
                    Wave {
                        kx: k * dir.cos(),
                        ky: k * dir.sin(),
                        phase: rng.gen_range(0.0..std::f64::consts::TAU),
                        amplitude: rng.gen_range(10.0..25.0),
                    }
                })
                .collect::<Vec<_>>()
        };
        Texture {
            channels: [channel(), channel(), channel()],
        }
    }

    /// Value of channel `c` (0 red, 1 green, 2 blue) at plane point (x, y), in 0..=255.
    pub fn value(&self, c: usize, x: f64, y: f64) -> u8 {
        let s: f64 = self.channels[c]
            .iter()
            .map(|w| w.amplitude * (w.kx * x + w.ky * y + w.phase).sin())
            .sum();
        (128.0 + s).round().clamp(0.0, 255.0) as u8
    }
}

/// A textured rectangle that moves over the background, carrying its texture with it.
#[derive(Debug, Clone, PartialEq)]
pub struct Patch {
    /// The patch's own texture, in patch coordinates.
    pub texture: Texture,
    /// Left edge in pixels.
    pub x: f64,
    /// Top edge in pixels.
    pub y: f64,
    /// Width in pixels.
    pub width: f64,
    /// Height in pixels.
    pub height: f64,
}

/// Renders a frame: `background` shifted by `offset` (content moves by +offset), then `patch`
/// on top if given, in pixel format `code` (rgb, bgr, rgba, bgra or mono).
pub fn render(
    width: u32,
    height: u32,
    code: PixelCode,
    background: &Texture,
    offset: (f64, f64),
    patch: Option<&Patch>,
) -> Result<Image, ImageError> {
    let mut img = Image::new(code, width, height)?;
    let depth = img.depth;
    let order: [usize; 3] = match code {
        PixelCode::RGB | PixelCode::RGBA => [0, 1, 2],
        PixelCode::BGR | PixelCode::BGRA => [2, 1, 0],
        PixelCode::MONO => [0, 0, 0],
        other => return Err(ImageError::Unsupported(other)),
    };
    for y in 0..height as usize {
        let row = img.row_mut(y);
        for x in 0..width as usize {
            let (fx, fy) = (x as f64, y as f64);
            let (tex, px, py) = match patch {
                Some(p) if fx >= p.x && fx < p.x + p.width && fy >= p.y && fy < p.y + p.height => {
                    (&p.texture, fx - p.x, fy - p.y)
                }
                _ => (background, fx - offset.0, fy - offset.1),
            };
            let rgb = [
                tex.value(0, px, py),
                tex.value(1, px, py),
                tex.value(2, px, py),
            ];
            let pixel = &mut row[x * depth..(x + 1) * depth];
            if code == PixelCode::MONO {
                let (r, g, b) = (rgb[0] as u32, rgb[1] as u32, rgb[2] as u32);
                pixel[0] = ((299 * r + 587 * g + 114 * b + 500) / 1000) as u8;
            } else {
                for (slot, &ch) in order.iter().enumerate() {
                    pixel[slot] = rgb[ch];
                }
                if depth == 4 {
                    pixel[3] = 255;
                }
            }
        }
    }
    Ok(img)
}
