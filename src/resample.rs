//! Re-sampling of sequences: linear interpolation with MATLAB `interp1` semantics, MoCap stamps to
//! camera stamps, transport to a fixed number of frames, and zero-padding with a mask.
//!
//! Interpolation rules ([`interp1`]):
//! - sample times must be strictly ascending and finite (an error otherwise, never a re-sort);
//! - a query exactly at a sample time returns that sample's value;
//! - a query inside an interval whose ends include a NaN returns NaN (NaN never spreads further);
//! - a query outside `[t_first, t_last]` follows [`Extrapolation`] (MATLAB's default is NaN);
//! - a NaN query returns NaN.

/// Errors from re-sampling.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ResampleError {
    /// Sample times and values differ in length.
    #[error("{times} sample times but {values} values")]
    LengthMismatch {
        /// Number of sample times.
        times: usize,
        /// Number of values.
        values: usize,
    },
    /// There are no samples to interpolate from.
    #[error("no samples to interpolate from")]
    Empty,
    /// Sample times are not strictly ascending (or not finite) at this index.
    #[error("sample times must be finite and strictly ascending; time[{index}] = {value} after {previous}")]
    NotAscending {
        /// Index of the offending time.
        index: usize,
        /// Its value.
        value: f64,
        /// The time before it.
        previous: f64,
    },
    /// The requested number of output frames is zero.
    #[error("the target length must be at least 1 frame")]
    ZeroLength,
    /// A sequence is longer than the padded length and the policy says not to drop frames.
    #[error("sequence has {len} frames, more than the padded length {max}; refusing to truncate")]
    TooLong {
        /// Frames in the sequence.
        len: usize,
        /// The padded length.
        max: usize,
    },
}

/// What [`interp1`] returns for queries outside the sampled time range.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Extrapolation {
    /// NaN, as MATLAB's `interp1(..., 'linear')`.
    #[default]
    Nan,
    /// The nearest end value, as `numpy.interp`.
    Clamp,
    /// Linear continuation of the first or last interval, as `interp1(..., 'linear', 'extrap')`.
    Linear,
}

/// Checks that sample times are finite, strictly ascending and as many as the values.
fn check_times(t: &[f64], n_values: usize) -> Result<(), ResampleError> {
    if t.len() != n_values {
        return Err(ResampleError::LengthMismatch {
            times: t.len(),
            values: n_values,
        });
    }
    if t.is_empty() {
        return Err(ResampleError::Empty);
    }
    for i in 0..t.len() {
        let ok = t[i].is_finite() && (i == 0 || t[i] > t[i - 1]);
        if !ok {
            return Err(ResampleError::NotAscending {
                index: i,
                value: t[i],
                previous: if i == 0 { f64::NAN } else { t[i - 1] },
            });
        }
    }
    Ok(())
}

/// Linear interpolation of `y` sampled at ascending times `t`, at each query time, with
/// MATLAB `interp1` semantics (see the module docs).
pub fn interp1(
    t: &[f64],
    y: &[f64],
    queries: &[f64],
    extrapolation: Extrapolation,
) -> Result<Vec<f64>, ResampleError> {
    check_times(t, y.len())?;
    Ok(queries
        .iter()
        .map(|&q| interp_checked(t, y, q, extrapolation))
        .collect())
}

/// Value of a two-point line through `(t0, y0)`, `(t1, y1)` at `q`.
#[inline]
fn lerp(t0: f64, y0: f64, t1: f64, y1: f64, q: f64) -> f64 {
    if q == t0 {
        return y0;
    }
    if q == t1 {
        return y1;
    }
    let w = (q - t0) / (t1 - t0);
    y0 + w * (y1 - y0)
}

/// One query against already-validated sample times.
fn interp_checked(t: &[f64], y: &[f64], q: f64, extrapolation: Extrapolation) -> f64 {
    let n = t.len();
    if q.is_nan() {
        return f64::NAN;
    }
    if q < t[0] || q > t[n - 1] {
        return match extrapolation {
            Extrapolation::Nan => f64::NAN,
            Extrapolation::Clamp => {
                if q < t[0] {
                    y[0]
                } else {
                    y[n - 1]
                }
            }
            Extrapolation::Linear if n == 1 => y[0],
            Extrapolation::Linear => {
                if q < t[0] {
                    lerp(t[0], y[0], t[1], y[1], q)
                } else {
                    lerp(t[n - 2], y[n - 2], t[n - 1], y[n - 1], q)
                }
            }
        };
    }
    // First index with t[i] >= q.
    let i = t.partition_point(|&ti| ti < q);
    if t[i] == q {
        return y[i];
    }
    lerp(t[i - 1], y[i - 1], t[i], y[i], q)
}

/// Re-samples rows of `D` values (e.g. positions at 100 Hz) from `src_times` to `dst_times`
/// (e.g. the camera's 22 Hz stamps), interpolating each column with [`interp1`].
pub fn resample_rows<const D: usize>(
    src_times: &[f64],
    rows: &[[f64; D]],
    dst_times: &[f64],
    extrapolation: Extrapolation,
) -> Result<Vec<[f64; D]>, ResampleError> {
    check_times(src_times, rows.len())?;
    let columns: Vec<Vec<f64>> = (0..D)
        .map(|d| rows.iter().map(|r| r[d]).collect())
        .collect();
    Ok(dst_times
        .iter()
        .map(|&q| {
            let mut out = [0.0; D];
            for (d, col) in columns.iter().enumerate() {
                out[d] = interp_checked(src_times, col, q, extrapolation);
            }
            out
        })
        .collect())
}

/// Number of frames the fixed-length sequence form uses (the median W1C1 transport length).
pub const FIXED_FRAMES: usize = 32;

/// Number of frames the padded sequence form uses.
pub const PADDED_FRAMES: usize = 132;

/// Stretches or shrinks a sequence to exactly `n` frames by linear interpolation, keeping its
/// first and last frames: output frame `k` is the input at fractional index `k (L-1)/(n-1)`
/// (MATLAB `interp1(1:L, x, linspace(1, L, n))`). A one-frame input is repeated.
pub fn to_fixed_length<const D: usize>(
    frames: &[[f32; D]],
    n: usize,
) -> Result<Vec<[f32; D]>, ResampleError> {
    if n == 0 {
        return Err(ResampleError::ZeroLength);
    }
    if frames.is_empty() {
        return Err(ResampleError::Empty);
    }
    let len = frames.len();
    if len == 1 || n == 1 {
        return Ok(vec![frames[0]; n]);
    }
    Ok((0..n)
        .map(|k| {
            let pos = k as f64 * (len - 1) as f64 / (n - 1) as f64;
            let i = (pos.floor() as usize).min(len - 2);
            let w = pos - i as f64;
            let mut out = [0.0f32; D];
            for (d, o) in out.iter_mut().enumerate() {
                let a = f64::from(frames[i][d]);
                let b = f64::from(frames[i + 1][d]);
                *o = if w == 0.0 {
                    a as f32
                } else {
                    (a + w * (b - a)) as f32
                };
            }
            if k == n - 1 {
                out = frames[len - 1];
            }
            out
        })
        .collect())
}

/// What [`pad`] does with a sequence longer than the padded length.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Overflow {
    /// Refuse with [`ResampleError::TooLong`].
    #[default]
    Error,
    /// Keep the newest frames (for online use while a long transport goes on); the number
    /// dropped is reported in [`Padded::dropped`].
    KeepLast,
}

/// Which end of a padded sequence gets the zero frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PadSide {
    /// Real frames first, zeros after (Keras `padding='post'`).
    #[default]
    End,
    /// Zeros first, real frames after (Keras `padding='pre'`).
    Start,
}

/// A sequence zero-padded to a fixed length, with a mask of which frames are real.
#[derive(Debug, Clone, PartialEq)]
pub struct Padded<const D: usize = 4> {
    /// Exactly the padded length of frames; padding frames are all zeros.
    pub frames: Vec<[f32; D]>,
    /// `true` for a real frame, `false` for padding; same length as `frames`.
    pub mask: Vec<bool>,
    /// Frames dropped from the start under [`Overflow::KeepLast`]; 0 otherwise.
    pub dropped: usize,
}

/// Zero-pads a sequence to `len` frames with a mask. Longer sequences follow `overflow`: an
/// error by default, never a silent truncation.
pub fn pad<const D: usize>(
    frames: &[[f32; D]],
    len: usize,
    side: PadSide,
    overflow: Overflow,
) -> Result<Padded<D>, ResampleError> {
    if len == 0 {
        return Err(ResampleError::ZeroLength);
    }
    let (kept, dropped) = if frames.len() > len {
        match overflow {
            Overflow::Error => {
                return Err(ResampleError::TooLong {
                    len: frames.len(),
                    max: len,
                })
            }
            Overflow::KeepLast => (&frames[frames.len() - len..], frames.len() - len),
        }
    } else {
        (frames, 0)
    };
    let zeros = len - kept.len();
    let mut out = Padded {
        frames: Vec::with_capacity(len),
        mask: Vec::with_capacity(len),
        dropped,
    };
    let pad_block = std::iter::repeat_n(([0.0f32; D], false), zeros);
    let real = kept.iter().map(|f| (*f, true));
    let all: Box<dyn Iterator<Item = ([f32; D], bool)>> = match side {
        PadSide::End => Box::new(real.chain(pad_block)),
        PadSide::Start => Box::new(pad_block.chain(real)),
    };
    for (f, m) in all {
        out.frames.push(f);
        out.mask.push(m);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interp1_nan_rules() {
        let t = [0.0, 1.0, 2.0, 3.0];
        let y = [0.0, 10.0, f64::NAN, 30.0];
        let q = [-0.5, 0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, f64::NAN];
        let got = interp1(&t, &y, &q, Extrapolation::Nan).unwrap();
        let want = [
            f64::NAN,
            0.0,
            5.0,
            10.0,
            f64::NAN,
            f64::NAN,
            f64::NAN,
            30.0,
            f64::NAN,
            f64::NAN,
        ];
        for (g, w) in got.iter().zip(want) {
            assert!(g == &w || (g.is_nan() && w.is_nan()), "{got:?}");
        }
    }

    #[test]
    fn extrapolation_modes() {
        let t = [0.0, 1.0];
        let y = [1.0, 3.0];
        let q = [-1.0, 2.0];
        assert_eq!(
            interp1(&t, &y, &q, Extrapolation::Clamp).unwrap(),
            vec![1.0, 3.0]
        );
        assert_eq!(
            interp1(&t, &y, &q, Extrapolation::Linear).unwrap(),
            vec![-1.0, 5.0]
        );
    }

    #[test]
    fn rejects_unordered_times() {
        let err = interp1(&[0.0, 1.0, 1.0], &[1.0; 3], &[0.5], Extrapolation::Nan).unwrap_err();
        assert!(matches!(err, ResampleError::NotAscending { index: 2, .. }));
        let err = interp1(&[0.0, 1.0], &[1.0; 3], &[0.5], Extrapolation::Nan).unwrap_err();
        assert_eq!(
            err,
            ResampleError::LengthMismatch {
                times: 2,
                values: 3
            }
        );
    }

    #[test]
    fn fixed_length_keeps_ends_and_is_linear() {
        let frames: Vec<[f32; 1]> = (0..10).map(|i| [i as f32 * 2.0]).collect();
        let out = to_fixed_length(&frames, 19).unwrap();
        assert_eq!(out.len(), 19);
        for (k, f) in out.iter().enumerate() {
            assert!((f[0] - k as f32).abs() < 1e-5, "{k}: {f:?}");
        }
        assert_eq!(to_fixed_length(&frames, 1).unwrap(), vec![[0.0]]);
        assert_eq!(to_fixed_length(&[[5.0f32]], 3).unwrap(), vec![[5.0]; 3]);
        assert_eq!(
            to_fixed_length::<1>(&[], 3).unwrap_err(),
            ResampleError::Empty
        );
    }

    #[test]
    fn padding_masks_and_refuses_to_truncate() {
        let frames = vec![[1.0f32; 4]; 3];
        let p = pad(&frames, 5, PadSide::End, Overflow::Error).unwrap();
        assert_eq!(p.mask, vec![true, true, true, false, false]);
        assert_eq!(p.frames[4], [0.0; 4]);
        let p = pad(&frames, 5, PadSide::Start, Overflow::Error).unwrap();
        assert_eq!(p.mask, vec![false, false, true, true, true]);
        let long: Vec<[f32; 4]> = (0..140).map(|i| [i as f32; 4]).collect();
        assert_eq!(
            pad(&long, PADDED_FRAMES, PadSide::End, Overflow::Error).unwrap_err(),
            ResampleError::TooLong { len: 140, max: 132 }
        );
        let p = pad(&long, PADDED_FRAMES, PadSide::End, Overflow::KeepLast).unwrap();
        assert_eq!(p.dropped, 8);
        assert_eq!(p.frames[0], [8.0; 4]);
        assert!(p.mask.iter().all(|&m| m));
    }
}
