//! What both plots share: the font their text is measured (and in PNG drawn) with, the colours,
//! and the two outputs, drawn by `plotters`: SVG text (its SVG backend) and PNG (its bitmap
//! backend into an RGB buffer, encoded by OpenCV's `imwrite`, which the crate links anyway).
//!
//! The font: `plotters` is built with its `ab_glyph` feature (pure Rust, no fontconfig or
//! FreeType at build or run time), which measures and rasterises a TrueType file given to it.
//! [`ensure_font`] reads one at the first plot: `CAREFUL_PLOT_FONT` when set, else DejaVu Sans
//! where Debian's `fonts-dejavu-core` (which `scripts/setup.sh` installs), Fedora or Arch put it,
//! else Liberation Sans. SVG text needs it too: the layout measures the labels.

use super::PlotError;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// An sRGB colour.
pub type Rgb = [u8; 3];
/// The page.
pub const WHITE: Rgb = [255, 255, 255];
/// Text and axes.
pub const BLACK: Rgb = [0, 0, 0];
/// Secondary text.
pub const GREY: Rgb = [90, 90, 90];
/// Grid lines.
pub const GRID: Rgb = [225, 225, 225];
/// The MoCap source.
pub const MOCAP: Rgb = [31, 90, 180];
/// The flow source.
pub const FLOW: Rgb = [214, 95, 20];
/// The fused answers.
pub const FUSED: Rgb = [44, 140, 60];

/// The plotters colour of `c`.
pub fn colour(c: Rgb) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// `c` mixed with white, `alpha` of `c`.
pub fn blend(c: Rgb, alpha: f64) -> Rgb {
    c.map(|v| (alpha * v as f64 + (1.0 - alpha) * 255.0).round() as u8)
}

/// The `#rrggbb` form SVG output writes for `c` (what tests look for).
pub fn hex(c: Rgb) -> String {
    format!("#{:02X}{:02X}{:02X}", c[0], c[1], c[2])
}

/// The family every text of both plots is set in (the name the font is registered under).
pub const FAMILY: &str = "sans-serif";

/// A text style of `px` SVG font size (plotters' sizes are 1.24 × the SVG `font-size`).
pub fn font(px: f64, c: Rgb) -> TextStyle<'static> {
    TextStyle {
        color: colour(c).to_backend_color(),
        ..TextStyle::from((FAMILY, px * 1.24).into_font())
    }
}

/// Decimals for the labels of an axis spanning `span` with about `ticks` ticks (plotters puts
/// them at 1, 2 or 5 × a power of ten).
pub fn tick_decimals(span: f64, ticks: usize) -> usize {
    let step = span / ticks.max(1) as f64;
    if step >= 1.0 || !step.is_finite() {
        0
    } else {
        (-step.log10().floor()).clamp(0.0, 6.0) as usize
    }
}

/// The output kind, from the file name's extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// `.svg`.
    Svg,
    /// `.png`.
    Png,
}

impl Format {
    /// The format `path` names (`.svg` or `.png`, any case).
    pub fn of(path: &Path) -> Result<Format, PlotError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("svg") => Ok(Format::Svg),
            Some("png") => Ok(Format::Png),
            _ => Err(PlotError::OutputKind(path.display().to_string())),
        }
    }
}

/// A plot `plotters` draws on any backend.
pub trait Figure {
    /// Width and height in pixels.
    fn size(&self) -> (u32, u32);
    /// Draws the whole figure on `root` (the page, already white).
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), PlotError>;
}

/// Maps a plotters error to [`PlotError::Draw`].
pub trait Drawn<T> {
    /// The value, or the error as text.
    fn drawn(self) -> Result<T, PlotError>;
}

impl<T, E: std::fmt::Display> Drawn<T> for Result<T, E> {
    fn drawn(self) -> Result<T, PlotError> {
        self.map_err(|e| PlotError::Draw(e.to_string()))
    }
}

/// The figure as an SVG document.
pub fn to_svg<F: Figure>(fig: &F) -> Result<String, PlotError> {
    ensure_font()?;
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, fig.size()).into_drawing_area();
        root.fill(&colour(WHITE)).drawn()?;
        fig.draw(&root)?;
        root.present().drawn()?;
    }
    Ok(out)
}

/// The figure as packed RGB rows (width × height × 3 bytes).
pub fn to_rgb<F: Figure>(fig: &F) -> Result<Vec<u8>, PlotError> {
    ensure_font()?;
    let (w, h) = fig.size();
    let mut buf = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        fig.draw(&root)?;
        root.present().drawn()?;
    }
    Ok(buf)
}

/// The figure as a BGR OpenCV image.
pub fn to_mat<F: Figure>(fig: &F) -> Result<opencv::core::Mat, PlotError> {
    use opencv::prelude::*;
    let (w, h) = fig.size();
    let rgb = to_rgb(fig)?;
    let mut mat = opencv::core::Mat::new_rows_cols_with_default(
        h as i32,
        w as i32,
        opencv::core::CV_8UC3,
        opencv::core::Scalar::all(255.0),
    )?;
    // A new Mat is continuous: its bytes are the rows one after the other.
    for (bgr, rgb) in mat
        .data_bytes_mut()?
        .chunks_exact_mut(3)
        .zip(rgb.chunks_exact(3))
    {
        bgr.copy_from_slice(&[rgb[2], rgb[1], rgb[0]]);
    }
    Ok(mat)
}

/// Draws `fig` to `path`, SVG or PNG by its extension.
pub fn save<F: Figure>(fig: &F, path: &Path) -> Result<(), PlotError> {
    let name = path.display().to_string();
    let io = |source| PlotError::Io {
        path: name.clone(),
        source,
    };
    match Format::of(path)? {
        Format::Svg => std::fs::write(path, to_svg(fig)?).map_err(io),
        Format::Png => {
            let mat = to_mat(fig)?;
            if opencv::imgcodecs::imwrite(&name, &mat, &opencv::core::Vector::new())? {
                Ok(())
            } else {
                Err(io(std::io::Error::other("OpenCV imwrite refused the file")))
            }
        }
    }
}

/// Where the font is looked for when `CAREFUL_PLOT_FONT` is not set.
pub const FONT_FILES: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu-sans-fonts/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
];

/// Registers the plots' font with plotters, once per process; the file it read, or why none.
pub fn ensure_font() -> Result<&'static Path, PlotError> {
    static FONT: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    FONT.get_or_init(load_font)
        .as_ref()
        .map(PathBuf::as_path)
        .map_err(|e| PlotError::Font(e.clone()))
}

fn load_font() -> Result<PathBuf, String> {
    let candidates: Vec<PathBuf> = match std::env::var_os("CAREFUL_PLOT_FONT") {
        Some(p) => vec![PathBuf::from(p)],
        None => FONT_FILES.iter().map(PathBuf::from).collect(),
    };
    for path in &candidates {
        let Ok(bytes) = std::fs::read(path) else {
            continue;
        };
        // plotters keeps fonts for the life of the process: read once, kept once.
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        return match plotters::style::register_font(FAMILY, FontStyle::Normal, bytes) {
            Ok(()) => Ok(path.clone()),
            Err(_) => Err(format!(
                "{} is not a TrueType or OpenType font",
                path.display()
            )),
        };
    }
    let tried: Vec<String> = candidates.iter().map(|p| p.display().to_string()).collect();
    Err(format!(
        "no font for the plot's text (tried {}): install Debian's fonts-dejavu-core \
         (scripts/setup.sh does), or set CAREFUL_PLOT_FONT to a .ttf file",
        tried.join(", ")
    ))
}
