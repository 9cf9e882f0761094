//! Optical flow from the iCub camera → one 2-D motion vector per frame (`docs/design.md` "Method",
//! optical flow): dense Farneback flow between consecutive frames (OpenCV), keep the pixels whose
//! flow magnitude is above a threshold, average the flow over that moving region, then a 2nd-order
//! Butterworth low-pass at 4 Hz designed for the camera rate (22 Hz).
//!
//! [`FlowMethod::Dis`] puts OpenCV's DIS flow in Farneback's place, everything else the same: about
//! a tenth of the cost an image (both in `docs/design.md` "Method", from `cargo bench --bench
//! flow`), for a service that answers within 2 ms; models are trained for one
//! or the other (`docs/design.md`, "Optical flow").
//!
//! Two ways in, same numbers:
//! - online, [`FlowStage`]: fed one [`Image`] with its time at a time, causal filter;
//! - offline, [`flow_offline`]: a whole trial, zero-phase filter (`sosfiltfilt`, as SciPy).
//!
//! Units: `u`, `v` are pixels per frame (x to the right, y down, as OpenCV's flow field), which
//! is what the paper's V = (u, v, Δt) takes; [`FlowSample::dt`] carries the frame interval.
//!
//! The grey frames (two OpenCV matrices swapped each frame) and the flow field are allocated
//! once per image size and reused; the grey conversion writes straight into them. (OpenCV's
//! Farneback builds its pyramids and polynomial buffers inside each call; that is beyond reach
//! from its API.)

use crate::dsp::{butter_lowpass, sosfiltfilt, CausalFilter, DspError, Sos};
use opencv::core::{Mat, Scalar, Vec2f, CV_32FC2, CV_8UC1};
use opencv::prelude::*;
use yarp_proto::image::{Image, PixelCode};

pub mod bayer;
pub mod texture;

/// The camera rate the low-pass is designed for (iCub camera, `docs/design.md` "Ports and
/// messages").
pub const CAMERA_RATE_HZ: f64 = 22.0;

/// The images a flow is computed at: size and delivered rate (a flow card's `input.camera`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
pub struct CameraFormat {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Images per second delivered to the flow, Hz.
    pub rate_hz: f64,
}

impl CameraFormat {
    /// The synthetic iCub camera of the paper every flow model so far was trained on: 320×240
    /// (`synth::camera`'s size, which `tests/it/camera_match.rs` renders at), about 22 images a
    /// second delivered (`models/README.md`).
    pub const ICUB_PAPER: CameraFormat = CameraFormat {
        width: 320,
        height: 240,
        rate_hz: CAMERA_RATE_HZ,
    };
}

/// Parameters of OpenCV's `calcOpticalFlowFarneback`.
///
/// The defaults are the values OpenCV's own samples and most Farneback users take for video of
/// people at low resolution (pyr_scale 0.5, levels 3, winsize 15, iterations 3, poly_n 5,
/// poly_sigma 1.2): a 3-level pyramid halving each time lets the coarsest level see motions of
/// up to ~4× the window's reach (a hand moving 10–20 px per frame at 320×240 and 22 Hz), a
/// 15-px window averages enough texture to be robust to sensor noise yet stays smaller than a
/// hand at that resolution, and poly_n 5 with sigma 1.2 is the pairing the Farneback paper and
/// OpenCV recommend for the polynomial expansion (poly_n 7 wants sigma 1.5 and smooths more).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FarnebackParams {
    /// Scale between pyramid levels (< 1; 0.5 = each level half the previous).
    pub pyr_scale: f64,
    /// Number of pyramid levels, the full-size image included.
    pub levels: i32,
    /// Side of the averaging window in pixels.
    pub winsize: i32,
    /// Iterations of the algorithm at each pyramid level.
    pub iterations: i32,
    /// Neighbourhood size of the polynomial expansion (5 or 7).
    pub poly_n: i32,
    /// Gaussian standard deviation of the polynomial expansion (1.1–1.2 for poly_n 5).
    pub poly_sigma: f64,
    /// Gaussian rather than box window (OpenCV's `OPTFLOW_FARNEBACK_GAUSSIAN`); slower.
    pub gaussian_window: bool,
}

impl Default for FarnebackParams {
    fn default() -> Self {
        FarnebackParams {
            pyr_scale: 0.5,
            levels: 3,
            winsize: 15,
            iterations: 3,
            poly_n: 5,
            poly_sigma: 1.2,
            gaussian_window: false,
        }
    }
}

impl FarnebackParams {
    /// The `flags` argument OpenCV takes.
    pub fn flags(&self) -> i32 {
        if self.gaussian_window {
            opencv::video::OPTFLOW_FARNEBACK_GAUSSIAN
        } else {
            0
        }
    }

    /// Runs OpenCV's Farneback with these parameters: the dense flow from `prev` to `next`
    /// (8-bit grey) into `flow` (CV_32FC2, reused between calls).
    pub fn calc(&self, prev: &Mat, next: &Mat, flow: &mut Mat) -> opencv::Result<()> {
        opencv::video::calc_optical_flow_farneback(
            prev,
            next,
            flow,
            self.pyr_scale,
            self.levels,
            self.winsize,
            self.iterations,
            self.poly_n,
            self.poly_sigma,
            self.flags(),
        )
    }

    fn check(&self) -> Result<(), FlowError> {
        let bad = |field: &'static str, value: String| Err(FlowError::BadParam { field, value });
        if !(self.pyr_scale > 0.0 && self.pyr_scale < 1.0) {
            return bad("pyr_scale", self.pyr_scale.to_string());
        }
        if self.levels < 1 {
            return bad("levels", self.levels.to_string());
        }
        if self.winsize < 1 {
            return bad("winsize", self.winsize.to_string());
        }
        if self.iterations < 1 {
            return bad("iterations", self.iterations.to_string());
        }
        if self.poly_n != 5 && self.poly_n != 7 {
            return bad("poly_n", self.poly_n.to_string());
        }
        if !(self.poly_sigma > 0.0 && self.poly_sigma.is_finite()) {
            return bad("poly_sigma", self.poly_sigma.to_string());
        }
        Ok(())
    }
}

/// Makes OpenCV run its calls on the calling thread only (process-wide). The flow gains nothing
/// from OpenCV's thread pool at 320×240 (`cargo bench --bench flow`: the same Farneback cost with
/// one thread or two), and the pool's threads would compete with the service's answer thread.
pub fn run_opencv_on_one_thread() -> Result<(), FlowError> {
    opencv::core::set_num_threads(1)?;
    Ok(())
}

/// Which dense optical flow the stage computes between two frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FlowMethod {
    /// Farneback's polynomial expansion with [`FlowParams::farneback`]: the paper's method
    /// (`docs/design.md` "Method", which gives its cost per frame).
    #[default]
    Farneback,
    /// OpenCV's DIS (dense inverse search, Kroeger et al. 2016) at its ultrafast preset: about
    /// a tenth of Farneback's cost (`docs/design.md` "Method"), for a camera path that must answer within a couple of
    /// milliseconds. Its mean flow tracks Farneback's closely but not exactly, so models are
    /// trained for one method or the other (the card's `input.flow_method`).
    Dis,
}

impl FlowMethod {
    /// Every method, in the order help texts list them.
    pub const ALL: [FlowMethod; 2] = [FlowMethod::Farneback, FlowMethod::Dis];

    /// The name used on the command line, in `dataset.json` and in model cards.
    pub fn name(self) -> &'static str {
        match self {
            FlowMethod::Farneback => "farneback",
            FlowMethod::Dis => "dis",
        }
    }

    /// The method a name gives, or an error listing the names there are.
    pub fn parse(name: &str) -> Result<FlowMethod, String> {
        FlowMethod::ALL
            .into_iter()
            .find(|m| m.name() == name)
            .ok_or_else(|| format!("unknown flow method {name:?} (farneback or dis)"))
    }
}

impl std::fmt::Display for FlowMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Everything the flow stage needs: the flow method, the moving-region threshold, the low-pass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlowParams {
    /// Which dense flow to compute.
    pub method: FlowMethod,
    /// The Farneback parameters, used when `method` is [`FlowMethod::Farneback`].
    pub farneback: FarnebackParams,
    /// A pixel is "moving" when its flow magnitude is strictly above this, in pixels per frame.
    ///
    /// 0.5 px/frame by default: at 320×240 and 22 Hz a still scene gives Farneback magnitudes of
    /// a few hundredths to ~0.2 px from sensor noise and compression, while a hand or forearm in
    /// transport moves several px per frame; 0.5 sits well between and still catches the slow
    /// start of a reach (≈ 11 px/s).
    pub magnitude_threshold: f32,
    /// Frame rate the low-pass is designed for, in Hz.
    pub frame_rate_hz: f64,
    /// Order of the Butterworth low-pass on (u, v).
    pub lowpass_order: usize,
    /// Cut-off of the low-pass in Hz.
    pub lowpass_cutoff_hz: f64,
    /// The size the flow is computed at: an image of another size is first brought to it with
    /// OpenCV's `resize` (`INTER_AREA`); `None`, or an image of this size: as it arrives.
    pub size: Option<(u32, u32)>,
}

impl Default for FlowParams {
    fn default() -> Self {
        FlowParams {
            method: FlowMethod::Farneback,
            farneback: FarnebackParams::default(),
            magnitude_threshold: 0.5,
            frame_rate_hz: CAMERA_RATE_HZ,
            lowpass_order: 2,
            lowpass_cutoff_hz: 4.0,
            size: None,
        }
    }
}

impl FlowParams {
    /// The low-pass these parameters describe.
    pub fn lowpass(&self) -> Result<Sos, FlowError> {
        Ok(butter_lowpass(
            self.lowpass_order,
            self.lowpass_cutoff_hz,
            self.frame_rate_hz,
        )?)
    }

    fn check(&self) -> Result<(), FlowError> {
        self.farneback.check()?;
        if let Some((w, h)) = self.size.filter(|&(w, h)| w == 0 || h == 0) {
            return Err(FlowError::BadParam {
                field: "size",
                value: format!("{w}x{h}"),
            });
        }
        if !(self.magnitude_threshold >= 0.0 && self.magnitude_threshold.is_finite()) {
            return Err(FlowError::BadParam {
                field: "magnitude_threshold",
                value: self.magnitude_threshold.to_string(),
            });
        }
        Ok(())
    }
}

/// Why the flow of a frame could not be computed.
#[derive(Debug, thiserror::Error)]
pub enum FlowError {
    /// A pixel format the flow stage cannot turn into grey.
    #[error(
        "image pixel format {0:?} not supported by the flow stage (rgb, bgr, rgba, bgra, mono are)"
    )]
    UnsupportedPixels(PixelCode),
    /// An image with no pixels.
    #[error("empty image ({width}x{height})")]
    EmptyImage {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
    /// An image whose size differs from the previous frame's; the stage restarts from it.
    #[error("frame size changed from {from:?} to {to:?}; flow restarts from this frame")]
    SizeChanged {
        /// Previous (width, height).
        from: (u32, u32),
        /// New (width, height).
        to: (u32, u32),
    },
    /// An image whose pixel buffer is shorter than its header says.
    #[error("image data holds {have} bytes, {need} needed for its size")]
    ShortData {
        /// Bytes present.
        have: usize,
        /// Bytes needed.
        need: usize,
    },
    /// A grey output buffer whose length is not width × height.
    #[error("grey buffer holds {have} bytes, the image needs {need}")]
    GreyBufferSize {
        /// Bytes in the buffer.
        have: usize,
        /// Bytes needed.
        need: usize,
    },
    /// A frame time that is not finite or not after the previous frame's; the frame is dropped.
    #[error("frame time {t} is not finite or not after the previous frame ({previous})")]
    BadTime {
        /// The offending time.
        t: f64,
        /// The previous frame's time.
        previous: f64,
    },
    /// A parameter out of its range.
    #[error("bad flow parameter {field} = {value}")]
    BadParam {
        /// Which parameter.
        field: &'static str,
        /// Its value.
        value: String,
    },
    /// The low-pass could not be designed or applied.
    #[error("flow low-pass: {0}")]
    Filter(#[from] DspError),
    /// An OpenCV call failed.
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
}

/// The mean flow of one frame pair over its moving region (before the low-pass).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameFlow {
    /// Mean horizontal flow over the moving pixels, px/frame (0 when none moves).
    pub u: f64,
    /// Mean vertical flow over the moving pixels, px/frame, y down (0 when none moves).
    pub v: f64,
    /// How many pixels passed the magnitude threshold.
    pub moving_pixels: usize,
    /// How many pixels the frame has.
    pub total_pixels: usize,
}

impl FrameFlow {
    /// Whether any pixel passed the threshold. When not, `u` and `v` are defined as 0: nothing
    /// in the scene moves, which is what the classifier should see, not a gap.
    pub fn moving(&self) -> bool {
        self.moving_pixels > 0
    }

    /// Fraction of the frame that moves.
    pub fn moving_fraction(&self) -> f64 {
        if self.total_pixels == 0 {
            0.0
        } else {
            self.moving_pixels as f64 / self.total_pixels as f64
        }
    }
}

/// The dense flow of a [`FlowMethod`], ready to run.
enum DenseFlow {
    Farneback(FarnebackParams),
    /// DIS keeps its buffers between calls.
    Dis(opencv::core::Ptr<opencv::video::DISOpticalFlow>),
}

/// Dense flow between consecutive frames, reduced to a [`FrameFlow`] each.
pub struct FlowEstimator {
    dense: DenseFlow,
    threshold: f32,
    prev: Mat,
    next: Mat,
    flow: Mat,
    size: Option<(u32, u32)>,
    have_prev: bool,
    /// The size the flow is computed at ([`FlowParams::size`]).
    target: Option<(u32, u32)>,
    /// The grey image at its arriving size, before the resize (reused).
    arriving: Mat,
}

impl FlowEstimator {
    /// An estimator with the given Farneback parameters and magnitude threshold (px/frame).
    pub fn new(farneback: FarnebackParams, magnitude_threshold: f32) -> Result<Self, FlowError> {
        FlowEstimator::for_params(&FlowParams {
            farneback,
            magnitude_threshold,
            ..FlowParams::default()
        })
    }

    /// An estimator for the method, Farneback parameters and threshold of `params`.
    pub fn for_params(params: &FlowParams) -> Result<Self, FlowError> {
        params.check()?;
        let dense = match params.method {
            FlowMethod::Farneback => DenseFlow::Farneback(params.farneback),
            FlowMethod::Dis => DenseFlow::Dis(opencv::video::DISOpticalFlow::create(
                opencv::video::DISOpticalFlow_PRESET_ULTRAFAST,
            )?),
        };
        Ok(FlowEstimator {
            dense,
            threshold: params.magnitude_threshold,
            prev: Mat::default(),
            next: Mat::default(),
            flow: Mat::default(),
            size: None,
            have_prev: false,
            target: params.size,
            arriving: Mat::default(),
        })
    }

    /// Forgets the previous frame (the next frame starts a new sequence).
    pub fn reset(&mut self) {
        self.have_prev = false;
    }

    /// Takes the next frame; returns the flow from the previous frame to it, `None` for the
    /// first frame of a sequence. On a size change the frame becomes the new first frame and
    /// [`FlowError::SizeChanged`] is returned.
    pub fn push(&mut self, image: &Image) -> Result<Option<FrameFlow>, FlowError> {
        let (w, h) = (image.width, image.height);
        if w == 0 || h == 0 {
            return Err(FlowError::EmptyImage {
                width: w,
                height: h,
            });
        }
        let need = image.stride() * h as usize;
        if image.data.len() < need {
            return Err(FlowError::ShortData {
                have: image.data.len(),
                need,
            });
        }
        // The flow's size; the size check below is on it, so arriving sizes that resize to the
        // same never restart the flow.
        let resize = self.target.filter(|&t| t != (w, h));
        let (fw, fh) = resize.unwrap_or((w, h));
        let changed = match self.size {
            Some(s) if s != (fw, fh) => Some(s),
            _ => None,
        };
        if self.size != Some((fw, fh)) {
            let zero = Scalar::all(0.0);
            let (r, c) = (fh as i32, fw as i32);
            self.prev = Mat::new_rows_cols_with_default(r, c, CV_8UC1, zero)?;
            self.next = Mat::new_rows_cols_with_default(r, c, CV_8UC1, zero)?;
            self.flow = Mat::new_rows_cols_with_default(r, c, CV_32FC2, zero)?;
            self.size = Some((fw, fh));
            self.have_prev = false;
        }
        if resize.is_some() {
            let (r, c) = (self.arriving.rows(), self.arriving.cols());
            if (r, c) != (h as i32, w as i32) {
                let zero = Scalar::all(0.0);
                self.arriving = Mat::new_rows_cols_with_default(h as i32, w as i32, CV_8UC1, zero)?;
            }
            gray_into(image, self.arriving.data_bytes_mut()?)?;
            // INTER_AREA averages the pixels each output pixel covers: no aliasing on the way
            // down, which the flow of a textured scene would take for motion.
            opencv::imgproc::resize(
                &self.arriving,
                &mut self.next,
                opencv::core::Size::new(fw as i32, fh as i32),
                0.0,
                0.0,
                opencv::imgproc::INTER_AREA,
            )?;
        } else {
            gray_into(image, self.next.data_bytes_mut()?)?;
        }
        if let Some(from) = changed {
            std::mem::swap(&mut self.prev, &mut self.next);
            self.have_prev = true;
            return Err(FlowError::SizeChanged { from, to: (w, h) });
        }
        if !self.have_prev {
            std::mem::swap(&mut self.prev, &mut self.next);
            self.have_prev = true;
            return Ok(None);
        }
        match &mut self.dense {
            DenseFlow::Farneback(p) => p.calc(&self.prev, &self.next, &mut self.flow)?,
            DenseFlow::Dis(dis) => {
                use opencv::video::DenseOpticalFlowTrait as _;
                dis.calc(&self.prev, &self.next, &mut self.flow)?
            }
        }
        std::mem::swap(&mut self.prev, &mut self.next);
        let field = self.flow.data_typed::<Vec2f>()?;
        Ok(Some(moving_mean(field, self.threshold)))
    }

    /// The dense flow field of the last frame pair (CV_32FC2, px/frame), for drawing or checks.
    pub fn field(&self) -> &Mat {
        &self.flow
    }
}

/// Mean of the flow vectors whose magnitude is strictly above `threshold`.
pub fn moving_mean(field: &[Vec2f], threshold: f32) -> FrameFlow {
    let t2 = threshold * threshold;
    let (mut su, mut sv, mut n) = (0.0f64, 0.0f64, 0usize);
    for f in field {
        let (u, v) = (f[0], f[1]);
        if u * u + v * v > t2 {
            su += u as f64;
            sv += v as f64;
            n += 1;
        }
    }
    let (u, v) = if n == 0 {
        (0.0, 0.0)
    } else {
        (su / n as f64, sv / n as f64)
    };
    FrameFlow {
        u,
        v,
        moving_pixels: n,
        total_pixels: field.len(),
    }
}

/// Writes `image` as tightly packed 8-bit grey into `out` (width × height bytes), top row first,
/// with the same BT.601 integer weights as [`Image::to_gray8`], so a mono image made by
/// `to_gray8` gives exactly the grey of its colour original. No allocation.
pub fn gray_into(image: &Image, out: &mut [u8]) -> Result<(), FlowError> {
    let (w, h) = (image.width as usize, image.height as usize);
    if out.len() != w * h {
        return Err(FlowError::GreyBufferSize {
            have: out.len(),
            need: w * h,
        });
    }
    let (ri, bi) = match image.code {
        PixelCode::MONO => (0, 0),
        PixelCode::RGB | PixelCode::RGBA => (0, 2),
        PixelCode::BGR | PixelCode::BGRA => (2, 0),
        other => return Err(FlowError::UnsupportedPixels(other)),
    };
    let depth = image.depth;
    let expected = image.code.depth().unwrap_or(depth);
    if depth != expected {
        return Err(FlowError::UnsupportedPixels(image.code));
    }
    for (y, dst) in out.chunks_exact_mut(w).take(h).enumerate() {
        let src = if image.bottom_up {
            image.row(h - 1 - y)
        } else {
            image.row(y)
        };
        if depth == 1 {
            dst.copy_from_slice(src);
        } else {
            for (d, p) in dst.iter_mut().zip(src.chunks_exact(depth)) {
                let (r, g, b) = (p[ri] as u32, p[1] as u32, p[bi] as u32);
                *d = ((299 * r + 587 * g + 114 * b + 500) / 1000) as u8;
            }
        }
    }
    Ok(())
}

/// One output of the online flow stage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlowSample {
    /// Time of the newer frame of the pair, seconds.
    pub t: f64,
    /// Time from the older frame to the newer, seconds.
    pub dt: f64,
    /// The unfiltered mean flow.
    pub raw: FrameFlow,
    /// Low-passed horizontal flow, px/frame.
    pub u: f64,
    /// Low-passed vertical flow, px/frame.
    pub v: f64,
}

impl FlowSample {
    /// Norm of the filtered flow, px/frame (the flow's "speed").
    pub fn speed(&self) -> f64 {
        self.u.hypot(self.v)
    }
}

/// The online flow stage: frames with times in, filtered motion vectors out, causally.
///
/// The low-pass starts in its steady state for the first flow value (no start-up transient),
/// and runs at one step per frame pair: it assumes the frames come at `frame_rate_hz`; a dropped
/// frame shows up as a larger `dt`, not as a correction of the filter.
pub struct FlowStage {
    params: FlowParams,
    estimator: FlowEstimator,
    sos: Sos,
    filters: Option<(CausalFilter, CausalFilter)>,
    last_t: Option<f64>,
}

impl FlowStage {
    /// A stage with the given parameters.
    pub fn new(params: FlowParams) -> Result<Self, FlowError> {
        Ok(FlowStage {
            params,
            estimator: FlowEstimator::for_params(&params)?,
            sos: params.lowpass()?,
            filters: None,
            last_t: None,
        })
    }

    /// The parameters in use.
    pub fn params(&self) -> &FlowParams {
        &self.params
    }

    /// The dense flow field of the last frame pair (CV_32FC2, px/frame, at the flow's size).
    pub fn field(&self) -> &Mat {
        self.estimator.field()
    }

    /// Starts over: no previous frame, filter state forgotten.
    pub fn reset(&mut self) {
        self.estimator.reset();
        self.filters = None;
        self.last_t = None;
    }

    /// Takes the frame taken at time `t` (seconds); returns the filtered flow from the previous
    /// frame, or `None` for the first frame. A frame with a bad time is refused untouched; a
    /// frame of a new size restarts the stage from it (see [`FlowEstimator::push`]).
    pub fn push(&mut self, image: &Image, t: f64) -> Result<Option<FlowSample>, FlowError> {
        if let Some(previous) = self.last_t {
            if !(t.is_finite() && t > previous) {
                return Err(FlowError::BadTime { t, previous });
            }
        } else if !t.is_finite() {
            return Err(FlowError::BadTime {
                t,
                previous: f64::NAN,
            });
        }
        let pushed = self.estimator.push(image);
        let previous = self.last_t.replace(t);
        let raw = match pushed {
            Ok(Some(raw)) => raw,
            Ok(None) => return Ok(None),
            Err(e) => {
                if matches!(e, FlowError::SizeChanged { .. }) {
                    self.filters = None;
                } else {
                    self.last_t = previous;
                }
                return Err(e);
            }
        };
        let (fu, fv) = self.filters.get_or_insert_with(|| {
            (
                CausalFilter::with_steady_state(&self.sos, raw.u),
                CausalFilter::with_steady_state(&self.sos, raw.v),
            )
        });
        Ok(Some(FlowSample {
            t,
            dt: t - previous.unwrap_or(t),
            raw,
            u: fu.step(raw.u),
            v: fv.step(raw.v),
        }))
    }
}

/// The flow of a whole trial, filtered with zero phase.
#[derive(Debug, Clone, PartialEq)]
pub struct FlowTrack {
    /// Time of each flow sample (the newer frame of each pair), seconds.
    pub t: Vec<f64>,
    /// Unfiltered per-pair mean flow.
    pub raw: Vec<FrameFlow>,
    /// Zero-phase low-passed horizontal flow, px/frame.
    pub u: Vec<f64>,
    /// Zero-phase low-passed vertical flow, px/frame.
    pub v: Vec<f64>,
}

impl FlowTrack {
    /// Norm of the filtered flow per sample, px/frame.
    pub fn speed(&self) -> Vec<f64> {
        self.u
            .iter()
            .zip(&self.v)
            .map(|(u, v)| u.hypot(*v))
            .collect()
    }
}

/// Offline flow of a trial: the same per-frame estimate as [`FlowStage`], then the low-pass run
/// forward and backward (`sosfiltfilt`, SciPy's padding) over the whole trial.
///
/// Frames must share one size and come with increasing times. A trial too short for the
/// filter's padding is an error ([`FlowError::Filter`]).
pub fn flow_offline<'a, I>(frames: I, params: &FlowParams) -> Result<FlowTrack, FlowError>
where
    I: IntoIterator<Item = (&'a Image, f64)>,
{
    let mut est = FlowEstimator::for_params(params)?;
    let sos = params.lowpass()?;
    let (mut t, mut raw) = (Vec::new(), Vec::new());
    let mut last: Option<f64> = None;
    for (image, ti) in frames {
        let previous = last.unwrap_or(f64::NEG_INFINITY);
        if !(ti.is_finite() && ti > previous) {
            return Err(FlowError::BadTime { t: ti, previous });
        }
        last = Some(ti);
        if let Some(f) = est.push(image)? {
            t.push(ti);
            raw.push(f);
        }
    }
    let u: Vec<f64> = raw.iter().map(|f| f.u).collect();
    let v: Vec<f64> = raw.iter().map(|f| f.v).collect();
    Ok(FlowTrack {
        t,
        u: sosfiltfilt(&sos, &u)?,
        v: sosfiltfilt(&sos, &v)?,
        raw,
    })
}
