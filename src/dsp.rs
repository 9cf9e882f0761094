//! Butterworth filter design and filtering in second-order sections, matching SciPy.
//!
//! Design follows `scipy.signal.butter(N, Wn, btype, fs=fs, output='sos')` step by step: the
//! analog prototype poles (`buttap`), scaling to the pre-warped cutoff (`lp2lp_zpk` /
//! `lp2hp_zpk`), the bilinear transform (`bilinear_zpk`) and the pole–zero pairing of `zpk2sos`
//! with `pairing='nearest'`, so the *sections* match SciPy's (same order, same split of the
//! gain), not only the overall response. The filters are SciPy's too: `sosfilt` (transposed
//! direct form II per section), `sosfilt_zi`, and `sosfiltfilt` with its default odd padding.
//!
//! [`CausalFilter`] is the online form: one sample in, one sample out, state carried between
//! calls; it runs the same recurrence as [`sosfilt`], so batch and streaming outputs agree to the
//! last bit.
//!
//! NaN in the input propagates through the recurrence (as in SciPy): fill gaps before filtering.

use nalgebra::Complex;

/// Complex number used during design.
type C64 = Complex<f64>;

/// Highest filter order [`butter`] accepts; far beyond any use here, it bounds allocation.
pub const MAX_ORDER: usize = 64;

/// Errors from filter design and zero-phase filtering.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DspError {
    /// The order is zero or above [`MAX_ORDER`].
    #[error("filter order must be between 1 and {MAX_ORDER}, got {0}")]
    BadOrder(usize),
    /// The sample rate is not a positive finite number.
    #[error("sample rate must be a positive finite number of Hz, got {0}")]
    BadSampleRate(f64),
    /// The cutoff is not strictly between 0 and the Nyquist frequency.
    #[error("cutoff must satisfy 0 < cutoff < fs/2 = {nyquist_hz} Hz, got {cutoff_hz} Hz")]
    BadCutoff {
        /// The requested cutoff.
        cutoff_hz: f64,
        /// Half the sample rate.
        nyquist_hz: f64,
    },
    /// `sosfiltfilt` needs more samples than the padding it adds at each end.
    #[error(
        "signal has {len} samples but zero-phase filtering pads {padlen} at each end and needs \
         more than {padlen} samples (SciPy raises ValueError here too)"
    )]
    SignalTooShort {
        /// Number of input samples.
        len: usize,
        /// Padding length the filter needs.
        padlen: usize,
    },
    /// The filter has no sections.
    #[error("second-order-section filter has no sections")]
    EmptySos,
    /// A section has a zero or non-finite leading denominator coefficient, or non-finite values.
    #[error("section {section} is invalid: {why}")]
    BadSection {
        /// Index of the offending section.
        section: usize,
        /// What is wrong with it.
        why: &'static str,
    },
    /// Zero-phase filtering met a NaN or infinite sample (it would spread over the whole output).
    #[error("sample {index} is {value}; fill gaps before zero-phase filtering")]
    NotFinite {
        /// Index of the first non-finite sample.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// A filter state has a different number of sections than the filter.
    #[error("filter has {sections} sections but the state has {state}")]
    StateLength {
        /// Sections in the filter.
        sections: usize,
        /// Entries in the state.
        state: usize,
    },
    /// A section's steady state is undefined (its denominator sums to zero: a pole at z = 1).
    #[error("section {0} has a pole at z = 1, so it has no steady state for a constant input")]
    NoSteadyState(usize),
}

/// A filter as cascaded second-order sections `[b0, b1, b2, a0, a1, a2]`, SciPy's `sos` layout.
#[derive(Debug, Clone, PartialEq)]
pub struct Sos(pub Vec<[f64; 6]>);

impl Sos {
    /// Builds a filter from sections, checking values are finite and `a0 != 0`, and normalising
    /// every section so `a0 == 1` (the form SciPy's filters require).
    pub fn new(sections: Vec<[f64; 6]>) -> Result<Sos, DspError> {
        if sections.is_empty() {
            return Err(DspError::EmptySos);
        }
        let mut out = Vec::with_capacity(sections.len());
        for (i, s) in sections.iter().enumerate() {
            if s.iter().any(|v| !v.is_finite()) {
                return Err(DspError::BadSection {
                    section: i,
                    why: "a coefficient is not finite",
                });
            }
            if s[3] == 0.0 {
                return Err(DspError::BadSection {
                    section: i,
                    why: "leading denominator coefficient a0 is zero",
                });
            }
            let a0 = s[3];
            out.push([s[0] / a0, s[1] / a0, s[2] / a0, 1.0, s[4] / a0, s[5] / a0]);
        }
        Ok(Sos(out))
    }

    /// Number of sections.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// True when there are no sections.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Padding length `sosfiltfilt` uses by default, computed exactly as SciPy does:
    /// `3 * (2 * n_sections + 1 - min(#(b2 == 0), #(a2 == 0)))`.
    pub fn default_padlen(&self) -> usize {
        let b2_zero = self.0.iter().filter(|s| s[2] == 0.0).count();
        let a2_zero = self.0.iter().filter(|s| s[5] == 0.0).count();
        let ntaps = 2 * self.0.len() + 1 - b2_zero.min(a2_zero);
        3 * ntaps
    }

    /// Gain at DC (z = 1): product over sections of `sum(b) / sum(a)`.
    pub fn dc_gain(&self) -> f64 {
        self.0
            .iter()
            .map(|s| (s[0] + s[1] + s[2]) / (s[3] + s[4] + s[5]))
            .product()
    }
}

/// Which band a Butterworth filter passes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BandType {
    /// Passes frequencies below the cutoff.
    Lowpass,
    /// Passes frequencies above the cutoff.
    Highpass,
}

/// Designs a digital Butterworth low-pass as SciPy's `butter(order, cutoff_hz, 'low', fs=fs_hz,
/// output='sos')`.
pub fn butter_lowpass(order: usize, cutoff_hz: f64, fs_hz: f64) -> Result<Sos, DspError> {
    butter(order, cutoff_hz, fs_hz, BandType::Lowpass)
}

/// Designs a digital Butterworth high-pass as SciPy's `butter(order, cutoff_hz, 'high',
/// fs=fs_hz, output='sos')`.
pub fn butter_highpass(order: usize, cutoff_hz: f64, fs_hz: f64) -> Result<Sos, DspError> {
    butter(order, cutoff_hz, fs_hz, BandType::Highpass)
}

/// Designs a digital Butterworth filter of any order in second-order sections, as SciPy's
/// `butter(order, cutoff_hz, btype, fs=fs_hz, output='sos')`.
///
/// Unlike SciPy, order 0 (a pass-through gain) is rejected as a mistake.
pub fn butter(order: usize, cutoff_hz: f64, fs_hz: f64, band: BandType) -> Result<Sos, DspError> {
    if order == 0 || order > MAX_ORDER {
        return Err(DspError::BadOrder(order));
    }
    if !(fs_hz.is_finite() && fs_hz > 0.0) {
        return Err(DspError::BadSampleRate(fs_hz));
    }
    let nyquist_hz = fs_hz / 2.0;
    let wn = cutoff_hz / nyquist_hz;
    if !(wn > 0.0 && wn < 1.0) {
        return Err(DspError::BadCutoff {
            cutoff_hz,
            nyquist_hz,
        });
    }
    let (z, p, k) = butter_zpk(order, wn, band);
    Ok(zpk2sos(z, p, k))
}

/// Digital zeros, poles and gain of a Butterworth filter at normalised cutoff `wn` (1 = Nyquist).
fn butter_zpk(order: usize, wn: f64, band: BandType) -> (Vec<C64>, Vec<C64>, f64) {
    // Analog prototype (buttap): poles -exp(i*pi*m/(2N)), m = -N+1, -N+3, ..., N-1.
    let n = order as f64;
    let proto: Vec<C64> = (0..order)
        .map(|i| {
            let m = -(n - 1.0) + 2.0 * i as f64;
            let theta = std::f64::consts::PI * m / (2.0 * n);
            -C64::new(theta.cos(), theta.sin())
        })
        .collect();
    // Pre-warp with SciPy's normalised fs = 2.
    let fs = 2.0;
    let warped = 2.0 * fs * (std::f64::consts::PI * wn / fs).tan();
    let (z_analog, p_analog, k_analog) = match band {
        BandType::Lowpass => {
            // lp2lp_zpk: scale radially; gain times wo^degree (degree = N, no zeros).
            let p: Vec<C64> = proto.iter().map(|p| p * warped).collect();
            (Vec::new(), p, warped.powi(order as i32))
        }
        BandType::Highpass => {
            // lp2hp_zpk: invert about the unit circle; zeros at infinity go to the origin.
            let p: Vec<C64> = proto.iter().map(|p| C64::new(warped, 0.0) / p).collect();
            let prod_neg_p: C64 = proto.iter().map(|p| -p).product();
            let k = (C64::new(1.0, 0.0) / prod_neg_p).re;
            (vec![C64::new(0.0, 0.0); order], p, k)
        }
    };
    // bilinear_zpk with fs = 2 (fs2 = 4).
    let fs2 = 2.0 * fs;
    let degree = p_analog.len() - z_analog.len();
    let mut z: Vec<C64> = z_analog.iter().map(|z| (fs2 + z) / (fs2 - z)).collect();
    z.extend(std::iter::repeat_n(C64::new(-1.0, 0.0), degree));
    let p: Vec<C64> = p_analog.iter().map(|p| (fs2 + p) / (fs2 - p)).collect();
    let num: C64 = z_analog.iter().map(|z| fs2 - z).product();
    let den: C64 = p_analog.iter().map(|p| fs2 - p).product();
    let k = k_analog * (num / den).re;
    (z, p, k)
}

/// Splits into complex values with positive imaginary part (one per conjugate pair) followed by
/// real values, each group sorted as SciPy's `_cplxreal` does (by real part, then |imag|).
fn cplxreal(v: &[C64]) -> Vec<C64> {
    let tol = 100.0 * f64::EPSILON;
    let mut sorted = v.to_vec();
    sorted.sort_by(|a, b| {
        a.re.total_cmp(&b.re)
            .then(a.im.abs().total_cmp(&b.im.abs()))
    });
    let is_real = |c: &C64| c.im.abs() <= tol * c.norm();
    let mut reals: Vec<C64> = sorted
        .iter()
        .filter(|c| is_real(c))
        .map(|c| C64::new(c.re, 0.0))
        .collect();
    let positive: Vec<C64> = sorted
        .iter()
        .filter(|c| !is_real(c) && c.im > 0.0)
        .copied()
        .collect();
    let mut negative: Vec<C64> = sorted
        .iter()
        .filter(|c| !is_real(c) && c.im < 0.0)
        .copied()
        .collect();
    // Average each positive half with its nearest conjugate, as SciPy averages out rounding.
    let mut out: Vec<C64> = positive
        .iter()
        .map(|zp| {
            let best = negative
                .iter()
                .enumerate()
                .min_by(|(_, a), (_, b)| {
                    (*a - zp.conj()).norm().total_cmp(&(*b - zp.conj()).norm())
                })
                .map(|(i, _)| i);
            match best {
                Some(i) => {
                    let zn = negative.remove(i);
                    (zp + zn.conj()) / 2.0
                }
                None => *zp,
            }
        })
        .collect();
    out.append(&mut reals);
    out
}

/// `np.isreal`: imaginary part exactly zero.
fn is_real(c: &C64) -> bool {
    c.im == 0.0
}

/// Which kind of value `nearest_idx` may return.
#[derive(Clone, Copy, PartialEq)]
enum Which {
    Real,
    Complex,
    Any,
}

/// Index in `from` of the value nearest `to` of the requested kind (SciPy's
/// `_nearest_real_complex_idx`; stable order on ties).
fn nearest_idx(from: &[C64], to: C64, which: Which) -> Option<usize> {
    let mut order: Vec<usize> = (0..from.len()).collect();
    order.sort_by(|&a, &b| (from[a] - to).norm().total_cmp(&(from[b] - to).norm()));
    order.into_iter().find(|&i| match which {
        Which::Any => true,
        Which::Real => is_real(&from[i]),
        Which::Complex => !is_real(&from[i]),
    })
}

/// Index of the pole nearest the unit circle (first on ties, like `np.argmin`).
fn idx_worst(p: &[C64]) -> usize {
    let mut best = 0;
    let mut best_d = f64::INFINITY;
    for (i, c) in p.iter().enumerate() {
        let d = (1.0 - c.norm()).abs();
        if d < best_d {
            best_d = d;
            best = i;
        }
    }
    best
}

/// Real coefficients of the monic polynomial with the given roots (of `np.poly`), highest power
/// first.
fn poly(roots: &[C64]) -> Vec<f64> {
    let mut c = vec![C64::new(1.0, 0.0)];
    for r in roots {
        let mut next = vec![C64::new(0.0, 0.0); c.len() + 1];
        for (i, ci) in c.iter().enumerate() {
            next[i] += ci;
            next[i + 1] -= ci * r;
        }
        c = next;
    }
    c.into_iter().map(|v| v.re).collect()
}

/// One section from up to two zeros and poles, right-aligned as SciPy's `_single_zpksos`.
fn single_section(z: &[C64], p: &[C64]) -> [f64; 6] {
    let mut s = [0.0; 6];
    let b = poly(z);
    let a = poly(p);
    s[3 - b.len()..3].copy_from_slice(&b);
    s[6 - a.len()..6].copy_from_slice(&a);
    s
}

/// SciPy's digital `zpk2sos(z, p, k, pairing='nearest')` for real-coefficient filters.
fn zpk2sos(mut z: Vec<C64>, mut p: Vec<C64>, k: f64) -> Sos {
    let zero = C64::new(0.0, 0.0);
    if z.is_empty() && p.is_empty() {
        return Sos(vec![[k, 0.0, 0.0, 1.0, 0.0, 0.0]]);
    }
    // Same number of poles and zeros, padded at the origin; an odd count gets one more pair.
    while p.len() < z.len() {
        p.push(zero);
    }
    while z.len() < p.len() {
        z.push(zero);
    }
    let n_sections = p.len().div_ceil(2);
    if p.len() % 2 == 1 {
        p.push(zero);
        z.push(zero);
    }
    let mut z = cplxreal(&z);
    let mut p = cplxreal(&p);
    let mut sos = vec![[0.0; 6]; n_sections];

    // Build from the last section back, so the poles nearest the unit circle come last.
    for si in (0..n_sections).rev() {
        let p1 = p.remove(idx_worst(&p));
        let reals_left = p.iter().filter(|c| is_real(c)).count();
        if is_real(&p1) && reals_left == 0 {
            // Last remaining real pole: pair with the nearest real zero, plus the origin.
            let zi = nearest_idx(&z, p1, Which::Real).expect("a real zero remains for a real pole");
            let z1 = z.remove(zi);
            sos[si] = single_section(&[z1, zero], &[p1, zero]);
        } else if p.len() + 1 == z.len()
            && !is_real(&p1)
            && reals_left == 1
            && z.iter().filter(|c| is_real(c)).count() == 1
        {
            // One real pole and one real zero left: this complex pole must take a complex zero.
            let zi = nearest_idx(&z, p1, Which::Complex).expect("a complex zero remains");
            let z1 = z.remove(zi);
            sos[si] = single_section(&[z1, z1.conj()], &[p1, p1.conj()]);
        } else {
            let p2 = if is_real(&p1) {
                let real_idx: Vec<usize> = (0..p.len()).filter(|&i| is_real(&p[i])).collect();
                let real_poles: Vec<C64> = real_idx.iter().map(|&i| p[i]).collect();
                p.remove(real_idx[idx_worst(&real_poles)])
            } else {
                p1.conj()
            };
            if let Some(zi) = nearest_idx(&z, p1, Which::Any) {
                let z1 = z.remove(zi);
                if !is_real(&z1) {
                    sos[si] = single_section(&[z1, z1.conj()], &[p1, p2]);
                } else if let Some(zi2) = nearest_idx(&z, p1, Which::Real) {
                    let z2 = z.remove(zi2);
                    sos[si] = single_section(&[z1, z2], &[p1, p2]);
                } else {
                    sos[si] = single_section(&[z1], &[p1, p2]);
                }
            } else {
                sos[si] = single_section(&[], &[p1, p2]);
            }
        }
    }
    for c in &mut sos[0][..3] {
        *c *= k;
    }
    Sos(sos)
}

/// One step of a transposed direct form II section; `a0` is taken as 1.
#[inline]
fn section_step(s: &[f64; 6], state: &mut [f64; 2], x: f64) -> f64 {
    let y = s[0] * x + state[0];
    state[0] = s[1] * x - s[4] * y + state[1];
    state[1] = s[2] * x - s[5] * y;
    y
}

/// The sections with `a0 == 1`, borrowed when they already are (as every design here is).
fn normalised(sos: &Sos) -> std::borrow::Cow<'_, [[f64; 6]]> {
    if sos.0.iter().all(|s| s[3] == 1.0) {
        std::borrow::Cow::Borrowed(&sos.0)
    } else {
        std::borrow::Cow::Owned(
            sos.0
                .iter()
                .map(|s| {
                    let a0 = s[3];
                    [s[0] / a0, s[1] / a0, s[2] / a0, 1.0, s[4] / a0, s[5] / a0]
                })
                .collect(),
        )
    }
}

/// Runs the cascade over `x` from the given per-section state, updating it (SciPy's
/// `sosfilt(sos, x, zi=state)` returning `zf` in `state`). Sections with `a0 != 1` are
/// normalised first (SciPy refuses them); `a0 == 0` is refused by [`Sos::new`], not here.
pub fn sosfilt_with_state(
    sos: &Sos,
    x: &[f64],
    state: &mut [[f64; 2]],
) -> Result<Vec<f64>, DspError> {
    if state.len() != sos.0.len() {
        return Err(DspError::StateLength {
            sections: sos.0.len(),
            state: state.len(),
        });
    }
    let sections = normalised(sos);
    Ok(x.iter()
        .map(|&xn| {
            sections
                .iter()
                .zip(state.iter_mut())
                .fold(xn, |v, (s, st)| section_step(s, st, v))
        })
        .collect())
}

/// Causal filtering from rest, as SciPy's `sosfilt(sos, x)`.
pub fn sosfilt(sos: &Sos, x: &[f64]) -> Vec<f64> {
    let mut state = vec![[0.0; 2]; sos.0.len()];
    sosfilt_with_state(sos, x, &mut state).expect("state sized to the sections")
}

/// Per-section state for the steady response to a unit step, as SciPy's `sosfilt_zi(sos)`.
///
/// Multiply by the first input sample to start a filter without its transient.
pub fn sosfilt_zi(sos: &Sos) -> Result<Vec<[f64; 2]>, DspError> {
    let mut scale = 1.0;
    let mut zi = Vec::with_capacity(sos.0.len());
    for (i, s) in sos.0.iter().enumerate() {
        // lfilter_zi for b = s[0..3], a = [1, a1, a2] normalised by a0: solve
        // (I - companion(a)^T) zi = b[1:] - a[1:] * b[0] in closed form.
        let a0 = s[3];
        let (b0, b1, b2) = (s[0] / a0, s[1] / a0, s[2] / a0);
        let (a1, a2) = (s[4] / a0, s[5] / a0);
        let a_sum = 1.0 + a1 + a2;
        if a_sum == 0.0 || !a_sum.is_finite() {
            return Err(DspError::NoSteadyState(i));
        }
        let rhs0 = b1 - a1 * b0;
        let rhs1 = b2 - a2 * b0;
        let z0 = (rhs0 + rhs1) / a_sum;
        let z1 = rhs1 - a2 * z0;
        zi.push([scale * z0, scale * z1]);
        scale *= (b0 + b1 + b2) / a_sum;
    }
    Ok(zi)
}

/// Zero-phase filtering as SciPy's `sosfiltfilt(sos, x)` with its defaults: odd extension of
/// [`Sos::default_padlen`] samples at each end, forward and backward passes started from
/// [`sosfilt_zi`] scaled by the edge values.
///
/// SciPy raises `ValueError` when `len(x) <= padlen`; so do we ([`DspError::SignalTooShort`]),
/// never silently shortening the padding. Use [`sosfiltfilt_padded`] to choose a shorter pad.
/// A NaN or infinite sample is refused ([`DspError::NotFinite`]) where SciPy would return all
/// NaN: the backward pass spreads it over the whole output.
pub fn sosfiltfilt(sos: &Sos, x: &[f64]) -> Result<Vec<f64>, DspError> {
    sosfiltfilt_padded(sos, x, sos.default_padlen())
}

/// Zero-phase filtering with an explicit odd-extension length (SciPy's `padlen=` argument;
/// 0 means no padding). Errors when `x.len() <= padlen`, as SciPy does.
pub fn sosfiltfilt_padded(sos: &Sos, x: &[f64], padlen: usize) -> Result<Vec<f64>, DspError> {
    if sos.is_empty() {
        return Err(DspError::EmptySos);
    }
    let n = x.len();
    if n <= padlen {
        return Err(DspError::SignalTooShort { len: n, padlen });
    }
    if let Some(index) = x.iter().position(|v| !v.is_finite()) {
        return Err(DspError::NotFinite {
            index,
            value: x[index],
        });
    }
    let zi = sosfilt_zi(sos)?;
    // Odd extension: 2*x[0] - x[padlen..0:-1], x, 2*x[-1] - x[-2..-(padlen+2):-1].
    let mut ext = Vec::with_capacity(n + 2 * padlen);
    ext.extend((1..=padlen).rev().map(|i| 2.0 * x[0] - x[i]));
    ext.extend_from_slice(x);
    ext.extend((1..=padlen).map(|i| 2.0 * x[n - 1] - x[n - 1 - i]));

    let scaled = |v: f64| -> Vec<[f64; 2]> { zi.iter().map(|z| [z[0] * v, z[1] * v]).collect() };
    let mut state = scaled(ext[0]);
    let mut y = sosfilt_with_state(sos, &ext, &mut state)?;
    y.reverse();
    let mut state = scaled(y[0]);
    let mut y = sosfilt_with_state(sos, &y, &mut state)?;
    y.reverse();
    Ok(y[padlen..padlen + n].to_vec())
}

/// A causal filter for online use: fed one sample at a time, it carries its state between calls.
#[derive(Debug, Clone)]
pub struct CausalFilter {
    sections: Vec<[f64; 6]>,
    state: Vec<[f64; 2]>,
}

impl CausalFilter {
    /// A filter starting from rest (zero state), as `sosfilt(sos, x)`.
    /// Sections with `a0 != 1` are normalised.
    pub fn new(sos: &Sos) -> CausalFilter {
        CausalFilter {
            sections: normalised(sos).into_owned(),
            state: vec![[0.0; 2]; sos.0.len()],
        }
    }

    /// A filter starting in the steady state for a constant input `x0` (`sosfilt_zi(sos) * x0`),
    /// so a signal that starts at `x0` has no start-up transient.
    ///
    /// A section with a pole at z = 1 has no steady state; for it (never for a Butterworth
    /// design) the filter starts from rest instead.
    pub fn with_steady_state(sos: &Sos, x0: f64) -> CausalFilter {
        let mut f = CausalFilter::new(sos);
        f.set_steady_state(x0);
        f
    }

    /// Puts the filter in the steady state for a constant input `x0` (see
    /// [`CausalFilter::with_steady_state`]).
    pub fn set_steady_state(&mut self, x0: f64) {
        let sos = Sos(self.sections.clone());
        match sosfilt_zi(&sos) {
            Ok(zi) => {
                for (st, z) in self.state.iter_mut().zip(zi) {
                    *st = [z[0] * x0, z[1] * x0];
                }
            }
            Err(_) => self.reset(),
        }
    }

    /// Filters one sample.
    #[inline]
    pub fn step(&mut self, x: f64) -> f64 {
        self.sections
            .iter()
            .zip(self.state.iter_mut())
            .fold(x, |v, (s, st)| section_step(s, st, v))
    }

    /// Returns the filter to rest (zero state), as after [`CausalFilter::new`].
    pub fn reset(&mut self) {
        for st in &mut self.state {
            *st = [0.0; 2];
        }
    }

    /// The current per-section state (SciPy's `zf`).
    pub fn state(&self) -> &[[f64; 2]] {
        &self.state
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lowpass_has_unit_dc_gain_and_zero_nyquist_gain() {
        for order in 1..=7 {
            let sos = butter_lowpass(order, 10.0, 100.0).unwrap();
            assert_eq!(sos.len(), order.div_ceil(2));
            assert!((sos.dc_gain() - 1.0).abs() < 1e-12, "order {order}");
            // H(-1) = prod sum((-1)^k b_k) / sum((-1)^k a_k)
            let nyq: f64 = sos
                .0
                .iter()
                .map(|s| (s[0] - s[1] + s[2]) / (s[3] - s[4] + s[5]))
                .product();
            assert!(nyq.abs() < 1e-12, "order {order}: {nyq}");
        }
    }

    #[test]
    fn highpass_blocks_dc() {
        let sos = butter_highpass(3, 5.0, 100.0).unwrap();
        assert!(sos.dc_gain().abs() < 1e-12);
    }

    #[test]
    fn rejects_bad_design_parameters() {
        assert_eq!(butter_lowpass(0, 10.0, 100.0), Err(DspError::BadOrder(0)));
        assert!(matches!(
            butter_lowpass(2, 50.0, 100.0),
            Err(DspError::BadCutoff { .. })
        ));
        assert!(matches!(
            butter_lowpass(2, -1.0, 100.0),
            Err(DspError::BadCutoff { .. })
        ));
        assert!(matches!(
            butter_lowpass(2, 1.0, f64::NAN),
            Err(DspError::BadSampleRate(_))
        ));
    }

    #[test]
    fn padlen_follows_scipy_formula() {
        assert_eq!(butter_lowpass(2, 10.0, 100.0).unwrap().default_padlen(), 9);
        assert_eq!(butter_lowpass(4, 5.0, 100.0).unwrap().default_padlen(), 15);
        // One first-order section: b2 == 0 and a2 == 0 once, so ntaps = 2.
        assert_eq!(butter_lowpass(1, 5.0, 100.0).unwrap().default_padlen(), 6);
    }

    #[test]
    fn short_signal_is_an_error_not_a_truncation() {
        let sos = butter_lowpass(2, 10.0, 100.0).unwrap();
        let err = sosfiltfilt(&sos, &[1.0; 9]).unwrap_err();
        assert_eq!(err, DspError::SignalTooShort { len: 9, padlen: 9 });
        assert_eq!(sosfiltfilt(&sos, &[1.0; 10]).unwrap().len(), 10);
        let mut x = [1.0; 20];
        x[13] = f64::NAN;
        assert!(matches!(
            sosfiltfilt(&sos, &x),
            Err(DspError::NotFinite { index: 13, .. })
        ));
    }

    #[test]
    fn steady_state_filter_passes_a_constant_unchanged() {
        let sos = butter_lowpass(4, 5.0, 100.0).unwrap();
        let mut f = CausalFilter::with_steady_state(&sos, 3.5);
        for _ in 0..50 {
            assert!((f.step(3.5) - 3.5).abs() < 1e-12);
        }
        f.reset();
        assert!(f.state().iter().all(|s| s == &[0.0, 0.0]));
    }

    #[test]
    fn streaming_matches_batch_bit_for_bit() {
        let sos = butter_lowpass(3, 7.0, 100.0).unwrap();
        let x: Vec<f64> = (0..200).map(|i| ((i * 37 % 101) as f64).sin()).collect();
        let batch = sosfilt(&sos, &x);
        let mut f = CausalFilter::new(&sos);
        let online: Vec<f64> = x.iter().map(|&v| f.step(v)).collect();
        assert_eq!(batch, online);
    }

    #[test]
    fn unnormalised_sections_filter_like_normalised_ones() {
        let sos = butter_lowpass(4, 5.0, 100.0).unwrap();
        let scaled = Sos(sos.0.iter().map(|s| s.map(|c| 3.0 * c)).collect());
        let x: Vec<f64> = (0..60).map(|i| (i as f64 * 0.37).cos()).collect();
        let want = sosfilt(&sos, &x);
        let got = sosfilt(&scaled, &x);
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-12);
        }
        let mut f = CausalFilter::new(&scaled);
        assert!((f.step(x[0]) - want[0]).abs() < 1e-12);
        let mut short_state = vec![[0.0; 2]; 1];
        assert_eq!(
            sosfilt_with_state(&sos, &x, &mut short_state),
            Err(DspError::StateLength {
                sections: 2,
                state: 1
            })
        );
    }

    #[test]
    fn sos_new_normalises_and_validates() {
        let sos = Sos::new(vec![[2.0, 0.0, 0.0, 2.0, -1.0, 0.0]]).unwrap();
        assert_eq!(sos.0[0], [1.0, 0.0, 0.0, 1.0, -0.5, 0.0]);
        assert!(matches!(
            Sos::new(vec![[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]]),
            Err(DspError::BadSection { section: 0, .. })
        ));
        assert_eq!(Sos::new(vec![]), Err(DspError::EmptySos));
    }
}
