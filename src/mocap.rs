//! Optotrak marker frames: decoding from Bottles and dataset rows, choice of the hand marker,
//! and occlusion gap filling (offline linear and smoothing in-painting, online causal rule).
//!
//! A frame holds 15 markers. Accepted layouts (see `docs/design.md`, "Ports and messages"):
//! - 60 numbers, `x y z visible` per marker, `visible` 0 = seen, 1 = occluded (the dataset CSV);
//! - 45 numbers, `x y z` per marker, occlusion as NaN or Optotrak's missing value (about
//!   −3.7e28; any |v| > 1e20 counts as missing);
//! - 15 nested lists of 3 or 4 numbers with the same meanings.
//!
//! Element indices in error messages are 0-based, as `Bottle::get`.

pub use crate::experiment::markers::{HAND_MARKERS, MARKERS, MISSING_ABOVE};
use crate::resample::{interp1, Extrapolation, ResampleError};
use yarp_proto::bottle::{Bottle, Value};

/// Default longest occlusion, in seconds, that [`OnlineGapFiller`] bridges.
pub const DEFAULT_MAX_GAP_S: f64 = 0.1;

/// Errors decoding a marker frame or filling gaps.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MocapError {
    /// A flat frame has the wrong number of values.
    #[error("expected 45 or 60 numbers, got {0}")]
    WrongCount(usize),
    /// A nested frame has the wrong number of markers.
    #[error("expected {MARKERS} marker lists, got {0}")]
    WrongMarkerCount(usize),
    /// A nested marker list has the wrong number of values.
    #[error("marker {marker}: expected 3 or 4 numbers, got {got}")]
    WrongMarkerLen {
        /// Marker index (0-based).
        marker: usize,
        /// Values found.
        got: usize,
    },
    /// An element is not a number.
    #[error("{at} is {found}, expected a number")]
    NotANumber {
        /// Where: `element 7` or `marker 2 element 1`.
        at: String,
        /// What was found, e.g. `a string "abc"`.
        found: String,
    },
    /// A visibility flag is neither 0 nor 1.
    #[error("marker {marker}: visibility is {value}, expected 0 (seen) or 1 (occluded)")]
    BadVisibility {
        /// Marker index (0-based).
        marker: usize,
        /// The value found.
        value: f64,
    },
    /// A nested frame mixes lists and plain numbers.
    #[error("element {0} is not a list, but other elements are (the nested layout is 15 lists)")]
    MixedLayout(usize),
    /// A track has no seen sample at all, so there is nothing to fill from.
    #[error("the marker is never seen in this track; nothing to fill gaps from")]
    NeverSeen,
    /// Times and samples do not line up.
    #[error(transparent)]
    Times(#[from] ResampleError),
}

/// One marker in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Marker {
    /// Position as received; NaN where the coordinate was missing.
    pub xyz: [f64; 3],
    /// Whether the camera saw the marker (visibility flag 0, and all coordinates present).
    pub visible: bool,
}

impl Marker {
    /// The position, if the marker was seen.
    pub fn position(&self) -> Option<[f64; 3]> {
        self.visible.then_some(self.xyz)
    }
}

/// One Optotrak frame: 15 markers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarkerFrame {
    /// The markers, index 0 = marker 1.
    pub markers: [Marker; MARKERS],
}

/// A coordinate as stored: NaN for Optotrak's missing value or a non-finite number.
fn coordinate(v: f64) -> f64 {
    if v.is_finite() && v.abs() <= MISSING_ABOVE {
        v
    } else {
        f64::NAN
    }
}

/// Builds a marker from `x y z` and an optional visibility flag.
fn marker(marker_index: usize, xyz: [f64; 3], flag: Option<f64>) -> Result<Marker, MocapError> {
    let xyz = xyz.map(coordinate);
    let complete = xyz.iter().all(|c| !c.is_nan());
    let seen_flag = match flag {
        None => true,
        Some(0.0) => true,
        Some(1.0) => false,
        Some(value) => {
            return Err(MocapError::BadVisibility {
                marker: marker_index,
                value,
            })
        }
    };
    Ok(Marker {
        xyz,
        visible: seen_flag && complete,
    })
}

/// Describes a non-numeric Bottle element for an error message.
fn describe(v: &Value) -> String {
    match v {
        Value::String(s) => format!("a string {s:?}"),
        Value::Vocab(v) => format!("a vocab [{}]", v.as_string()),
        Value::Blob(b) => format!("a blob of {} bytes", b.len()),
        Value::List(_) => "a list".to_string(),
        Value::Dict(_) => "a dict".to_string(),
        other => format!("{other:?}"),
    }
}

/// The numeric value of an element, or an error naming where it is.
fn number(v: &Value, at: impl FnOnce() -> String) -> Result<f64, MocapError> {
    v.as_f64().ok_or_else(|| MocapError::NotANumber {
        at: at(),
        found: describe(v),
    })
}

impl MarkerFrame {
    /// Decodes a flat row of 60 (`x y z visible` × 15) or 45 (`x y z` × 15) values, e.g. one row
    /// of the dataset CSV without its `ID` and `timestamp_yarp` columns.
    pub fn from_values(values: &[f64]) -> Result<MarkerFrame, MocapError> {
        let stride = match values.len() {
            60 => 4,
            45 => 3,
            n => return Err(MocapError::WrongCount(n)),
        };
        let mut markers = [Marker {
            xyz: [f64::NAN; 3],
            visible: false,
        }; MARKERS];
        for (i, m) in markers.iter_mut().enumerate() {
            let v = &values[i * stride..(i + 1) * stride];
            *m = marker(i, [v[0], v[1], v[2]], (stride == 4).then(|| v[3]))?;
        }
        Ok(MarkerFrame { markers })
    }

    /// Decodes a frame from a Bottle in any of the layouts in the module docs.
    pub fn from_bottle(b: &Bottle) -> Result<MarkerFrame, MocapError> {
        let nested = b.iter().any(|v| v.as_list().is_some());
        if !nested {
            if b.len() != 45 && b.len() != 60 {
                return Err(MocapError::WrongCount(b.len()));
            }
            // A fixed buffer: this runs once per Optotrak frame, 100 times a second.
            let mut values = [0.0f64; 60];
            for (i, v) in b.iter().enumerate() {
                values[i] = number(v, || format!("element {i}"))?;
            }
            return MarkerFrame::from_values(&values[..b.len()]);
        }
        if let Some(i) = b.iter().position(|v| v.as_list().is_none()) {
            return Err(MocapError::MixedLayout(i));
        }
        if b.len() != MARKERS {
            return Err(MocapError::WrongMarkerCount(b.len()));
        }
        let mut markers = [Marker {
            xyz: [f64::NAN; 3],
            visible: false,
        }; MARKERS];
        for (i, (m, v)) in markers.iter_mut().zip(b.iter()).enumerate() {
            let list = v.as_list().expect("checked above");
            if list.len() != 3 && list.len() != 4 {
                return Err(MocapError::WrongMarkerLen {
                    marker: i,
                    got: list.len(),
                });
            }
            let mut vals = [0.0; 4];
            for (j, e) in list.iter().enumerate() {
                vals[j] = number(e, || format!("marker {i} element {j}"))?;
            }
            *m = marker(
                i,
                [vals[0], vals[1], vals[2]],
                (list.len() == 4).then_some(vals[3]),
            )?;
        }
        Ok(MarkerFrame { markers })
    }

    /// The position of marker `index` (0-based), if it was seen in this frame.
    pub fn position(&self, index: usize) -> Option<[f64; 3]> {
        self.markers.get(index).and_then(Marker::position)
    }
}

/// The hand marker (0-based index among [`HAND_MARKERS`]) seen in the most frames of a trial;
/// ties go to the lower marker number. `None` if none of them is ever seen.
pub fn choose_hand_marker(frames: &[MarkerFrame]) -> Option<usize> {
    let mut best: Option<(usize, usize)> = None;
    for &m in &HAND_MARKERS {
        let seen = frames.iter().filter(|f| f.markers[m].visible).count();
        if seen > 0 && best.is_none_or(|(_, b)| seen > b) {
            best = Some((m, seen));
        }
    }
    best.map(|(m, _)| m)
}

/// The track of one marker over a trial: its position per frame, NaN where it was not seen.
pub fn marker_track(frames: &[MarkerFrame], index: usize) -> Vec<[f64; 3]> {
    frames
        .iter()
        .map(|f| f.position(index).unwrap_or([f64::NAN; 3]))
        .collect()
}

/// What gap filling does before the first and after the last seen sample, where there is
/// nothing to interpolate between.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum EdgeGaps {
    /// Hold the nearest seen value (the trial's first or last seen position).
    #[default]
    HoldNearest,
    /// Leave them NaN, for the caller to trim or report.
    LeaveMissing,
}

/// Runs of missing (NaN) samples, as index ranges.
pub fn gaps(y: &[f64]) -> Vec<std::ops::Range<usize>> {
    let mut out = Vec::new();
    let mut start = None;
    for (i, v) in y.iter().enumerate() {
        match (v.is_nan(), start) {
            (true, None) => start = Some(i),
            (false, Some(s)) => {
                out.push(s..i);
                start = None;
            }
            _ => {}
        }
    }
    if let Some(s) = start {
        out.push(s..y.len());
    }
    out
}

/// Applies the edge policy to leading and trailing NaN runs in place.
fn fill_edges(y: &mut [f64], edges: EdgeGaps) {
    if edges == EdgeGaps::LeaveMissing {
        return;
    }
    if let (Some(first), Some(last)) = (
        y.iter().position(|v| !v.is_nan()),
        y.iter().rposition(|v| !v.is_nan()),
    ) {
        let (a, b) = (y[first], y[last]);
        y[..first].fill(a);
        y[last + 1..].fill(b);
    }
}

/// Fills occlusion gaps (NaN) of one coordinate by linear interpolation in time between the
/// seen samples around them (MATLAB `interp1` over the seen samples); edges per `edges`.
pub fn fill_gaps_linear(t: &[f64], y: &[f64], edges: EdgeGaps) -> Result<Vec<f64>, MocapError> {
    if t.len() != y.len() {
        return Err(ResampleError::LengthMismatch {
            times: t.len(),
            values: y.len(),
        }
        .into());
    }
    let (ts, ys): (Vec<f64>, Vec<f64>) = t
        .iter()
        .zip(y)
        .filter(|(_, v)| !v.is_nan())
        .map(|(a, b)| (*a, *b))
        .unzip();
    if ts.is_empty() {
        return Err(MocapError::NeverSeen);
    }
    // Validate all stamps (not only the seen ones) so a bad stamp inside a gap is reported.
    interp1(t, y, &[], Extrapolation::Nan)?;
    let mut out = interp1(&ts, &ys, t, Extrapolation::Nan)?;
    fill_edges(&mut out, edges);
    Ok(out)
}

/// Fills the gaps of a 3-D track coordinate by coordinate with [`fill_gaps_linear`]. A sample
/// counts as missing when any coordinate is NaN.
pub fn fill_track_linear(
    t: &[f64],
    track: &[[f64; 3]],
    edges: EdgeGaps,
) -> Result<Vec<[f64; 3]>, MocapError> {
    fill_track(track, |col| fill_gaps_linear(t, col, edges))
}

/// Fills the gaps of a 3-D track coordinate by coordinate with [`inpaint`].
pub fn fill_track_inpaint(
    track: &[[f64; 3]],
    edges: EdgeGaps,
) -> Result<Vec<[f64; 3]>, MocapError> {
    fill_track(track, |col| inpaint(col, edges))
}

/// Runs a 1-D filler on each coordinate of a track, with whole samples marked missing.
fn fill_track(
    track: &[[f64; 3]],
    fill: impl Fn(&[f64]) -> Result<Vec<f64>, MocapError>,
) -> Result<Vec<[f64; 3]>, MocapError> {
    let missing = |p: &[f64; 3]| p.iter().any(|c| c.is_nan());
    let mut cols = Vec::with_capacity(3);
    for d in 0..3 {
        let col: Vec<f64> = track
            .iter()
            .map(|p| if missing(p) { f64::NAN } else { p[d] })
            .collect();
        cols.push(fill(&col)?);
    }
    Ok((0..track.len())
        .map(|i| [cols[0][i], cols[1][i], cols[2][i]])
        .collect())
}

/// Smoothing in-painting of the gaps of a uniformly sampled 1-D signal, in the spirit of
/// Garcia's `inpaintn`: the penalised least-squares solution with a second-difference penalty in
/// the limit of vanishing smoothing. Seen samples are kept exactly; the missing ones minimise
/// `Σ (y[i-1] - 2 y[i] + y[i+1])²`, which bridges each gap with the discrete cubic spline that
/// continues the slope and curvature on both sides (a curved path stays curved, where linear
/// filling cuts corners). Solved directly: the normal equations restricted to the missing samples
/// form a positive definite pentadiagonal system (two seen samples suffice), factored in O(n).
///
/// Edge gaps follow `edges` (the penalised solution would extrapolate linearly without bound).
/// A signal seen at one sample only is filled with that value.
pub fn inpaint(y: &[f64], edges: EdgeGaps) -> Result<Vec<f64>, MocapError> {
    let first = y
        .iter()
        .position(|v| !v.is_nan())
        .ok_or(MocapError::NeverSeen)?;
    let last = y.iter().rposition(|v| !v.is_nan()).expect("first exists");
    let mut out = y.to_vec();
    let span = &mut out[first..=last];
    let unknown: Vec<usize> = (0..span.len()).filter(|&i| span[i].is_nan()).collect();
    if !unknown.is_empty() {
        // Compressed index of every unknown sample.
        let mut slot = vec![usize::MAX; span.len()];
        for (k, &i) in unknown.iter().enumerate() {
            slot[i] = k;
        }
        let m = unknown.len();
        // Symmetric pentadiagonal matrix: diagonal, first and second super-diagonals.
        let mut band = vec![[0.0f64; 3]; m];
        let mut rhs = vec![0.0f64; m];
        const D2: [f64; 3] = [1.0, -2.0, 1.0];
        for r in 0..span.len().saturating_sub(2) {
            for (a, ca) in D2.iter().enumerate() {
                let ia = r + a;
                let Some(ka) = (slot[ia] != usize::MAX).then_some(slot[ia]) else {
                    continue;
                };
                for (b, cb) in D2.iter().enumerate() {
                    let ib = r + b;
                    let c = ca * cb;
                    if slot[ib] == usize::MAX {
                        rhs[ka] -= c * span[ib];
                    } else if slot[ib] >= ka {
                        band[ka][slot[ib] - ka] += c;
                    }
                }
            }
        }
        let x = solve_pentadiagonal(&band, &mut rhs);
        for (k, &i) in unknown.iter().enumerate() {
            span[i] = x[k];
        }
    }
    fill_edges(&mut out, edges);
    Ok(out)
}

/// Solves a symmetric positive definite pentadiagonal system by LDLᵀ factorisation in place.
/// `band[i] = [A(i,i), A(i,i+1), A(i,i+2)]`.
fn solve_pentadiagonal(band: &[[f64; 3]], rhs: &mut [f64]) -> Vec<f64> {
    let n = band.len();
    // L has unit diagonal with sub-diagonals l1[i] = L(i+1,i), l2[i] = L(i+2,i); d = D.
    let mut d = vec![0.0; n];
    let mut l1 = vec![0.0; n];
    let mut l2 = vec![0.0; n];
    for i in 0..n {
        let mut di = band[i][0];
        if i >= 1 {
            di -= l1[i - 1] * l1[i - 1] * d[i - 1];
        }
        if i >= 2 {
            di -= l2[i - 2] * l2[i - 2] * d[i - 2];
        }
        d[i] = di;
        if i + 1 < n {
            let mut a = band[i][1];
            if i >= 1 {
                a -= l2[i - 1] * l1[i - 1] * d[i - 1];
            }
            l1[i] = a / di;
        }
        if i + 2 < n {
            l2[i] = band[i][2] / di;
        }
    }
    // Forward: L z = b.
    for i in 0..n {
        if i >= 1 {
            rhs[i] -= l1[i - 1] * rhs[i - 1];
        }
        if i >= 2 {
            rhs[i] -= l2[i - 2] * rhs[i - 2];
        }
    }
    // Diagonal and backward: Lᵀ x = D⁻¹ z.
    let mut x: Vec<f64> = rhs.iter().zip(&d).map(|(z, d)| z / d).collect();
    for i in (0..n).rev() {
        if i + 1 < n {
            x[i] -= l1[i] * x[i + 1];
        }
        if i + 2 < n {
            x[i] -= l2[i] * x[i + 2];
        }
    }
    x
}

/// How a sample leaving [`OnlineGapFiller`] was obtained.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GapSample {
    /// The marker was seen at this time.
    Seen([f64; 3]),
    /// The marker was occluded; the position is interpolated between the seen samples around a
    /// short gap (reported late, when the marker reappeared).
    Filled([f64; 3]),
    /// The marker was occluded longer than the maximum gap (or before it was first seen): no
    /// position is invented.
    Missing,
}

impl GapSample {
    /// The position, seen or filled.
    pub fn position(&self) -> Option<[f64; 3]> {
        match *self {
            GapSample::Seen(p) | GapSample::Filled(p) => Some(p),
            GapSample::Missing => None,
        }
    }
}

/// A sample leaving [`OnlineGapFiller`], with its acquisition time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimedSample {
    /// Acquisition time, seconds.
    pub t: f64,
    /// The position or its absence.
    pub sample: GapSample,
}

/// Errors of the online gap rule.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum GapError {
    /// A sample's time is not after the previous one; the sample was ignored.
    #[error("sample time {t} is not after the previous sample time {previous}; sample ignored")]
    NotAfterPrevious {
        /// The offending time.
        t: f64,
        /// The previous accepted time.
        previous: f64,
    },
}

/// Most occluded samples held while waiting for a marker to reappear, whatever the stamps say.
pub const MAX_PENDING: usize = 1024;

/// The online, causal gap rule for one marker.
///
/// Seen samples pass through at once. Occluded samples are held back: if the marker reappears
/// within `max_gap_s` of its last seen sample (measured between the two seen samples around the
/// gap), the held samples are released, linearly interpolated in time (the same values as the
/// offline [`fill_gaps_linear`], so online and offline features agree), followed by the new seen
/// sample. As soon as the gap grows beyond `max_gap_s` the held samples are released as
/// [`GapSample::Missing`], and so is every further occluded sample until the marker is seen again:
/// beyond the maximum gap nothing is invented. Before the first seen sample, occluded samples
/// are missing at once.
///
/// The cost of this rule is latency: a bridged sample is reported up to `max_gap_s` late.
#[derive(Debug, Clone)]
pub struct OnlineGapFiller {
    max_gap_s: f64,
    last_seen: Option<(f64, [f64; 3])>,
    last_t: Option<f64>,
    pending: Vec<f64>,
    /// True once the current gap has exceeded the maximum and been released as missing.
    overflowed: bool,
}

impl Default for OnlineGapFiller {
    fn default() -> Self {
        OnlineGapFiller::new(DEFAULT_MAX_GAP_S)
    }
}

impl OnlineGapFiller {
    /// A gap filler bridging occlusions up to `max_gap_s` seconds (negative or NaN means 0).
    pub fn new(max_gap_s: f64) -> OnlineGapFiller {
        OnlineGapFiller {
            max_gap_s: if max_gap_s > 0.0 { max_gap_s } else { 0.0 },
            last_seen: None,
            last_t: None,
            pending: Vec::new(),
            overflowed: false,
        }
    }

    /// The longest bridged gap, seconds.
    pub fn max_gap_s(&self) -> f64 {
        self.max_gap_s
    }

    /// Number of occluded samples currently held back.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// Takes one sample (`None` = occluded) and appends to `out` the samples now decided, in
    /// time order: none while a short gap is open, several when it closes.
    pub fn push(
        &mut self,
        t: f64,
        position: Option<[f64; 3]>,
        out: &mut Vec<TimedSample>,
    ) -> Result<(), GapError> {
        if let Some(previous) = self.last_t {
            if t.partial_cmp(&previous) != Some(std::cmp::Ordering::Greater) {
                return Err(GapError::NotAfterPrevious { t, previous });
            }
        } else if !t.is_finite() {
            return Err(GapError::NotAfterPrevious {
                t,
                previous: f64::NEG_INFINITY,
            });
        }
        self.last_t = Some(t);
        match position {
            Some(p) if p.iter().all(|c| c.is_finite()) => {
                if let Some((t0, p0)) = self.last_seen {
                    if !self.pending.is_empty() && t - t0 <= self.max_gap_s {
                        for &tp in &self.pending {
                            let w = (tp - t0) / (t - t0);
                            let q = [0, 1, 2].map(|d| p0[d] + w * (p[d] - p0[d]));
                            out.push(TimedSample {
                                t: tp,
                                sample: GapSample::Filled(q),
                            });
                        }
                    } else {
                        self.release_missing(out);
                    }
                }
                self.pending.clear();
                self.overflowed = false;
                self.last_seen = Some((t, p));
                out.push(TimedSample {
                    t,
                    sample: GapSample::Seen(p),
                });
            }
            _ => {
                let can_bridge = match self.last_seen {
                    Some((t0, _)) => {
                        !self.overflowed
                            && t - t0 <= self.max_gap_s
                            && self.pending.len() < MAX_PENDING
                    }
                    None => false,
                };
                if can_bridge {
                    self.pending.push(t);
                } else {
                    self.release_missing(out);
                    self.overflowed = true;
                    out.push(TimedSample {
                        t,
                        sample: GapSample::Missing,
                    });
                }
            }
        }
        Ok(())
    }

    /// Ends the stream: held samples are released as missing (the marker never came back).
    pub fn flush(&mut self, out: &mut Vec<TimedSample>) {
        self.release_missing(out);
    }

    /// Forgets everything (a new trial).
    pub fn reset(&mut self) {
        *self = OnlineGapFiller::new(self.max_gap_s);
    }

    /// Releases held samples as missing.
    fn release_missing(&mut self, out: &mut Vec<TimedSample>) {
        out.extend(self.pending.drain(..).map(|t| TimedSample {
            t,
            sample: GapSample::Missing,
        }));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use yarp_proto::bottle::Vocab;

    /// 15 markers of `x y z visible`, marker i at (i, 10 i, 100 i), marker 2 occluded.
    fn flat60() -> Vec<f64> {
        (0..MARKERS)
            .flat_map(|i| {
                let i = i as f64;
                [i, 10.0 * i, 100.0 * i, if i == 2.0 { 1.0 } else { 0.0 }]
            })
            .collect()
    }

    #[test]
    fn decodes_flat_60_with_visibility_flags() {
        let b = Bottle(flat60().into_iter().map(Value::Float64).collect());
        let f = MarkerFrame::from_bottle(&b).unwrap();
        assert_eq!(f.position(1), Some([1.0, 10.0, 100.0]));
        assert_eq!(f.position(2), None);
        assert_eq!(f.position(14), Some([14.0, 140.0, 1400.0]));
        assert_eq!(f, MarkerFrame::from_values(&flat60()).unwrap());
    }

    #[test]
    fn decodes_flat_45_with_nan_and_optotrak_missing_value() {
        let mut v: Vec<f64> = (0..45).map(|i| i as f64).collect();
        v[3] = f64::NAN; // marker 1 x
        v[3 * 5 + 2] = -3.697314e28; // marker 5 z
        let b = Bottle(v.iter().map(|&x| Value::Float64(x)).collect());
        let f = MarkerFrame::from_bottle(&b).unwrap();
        assert_eq!(f.position(0), Some([0.0, 1.0, 2.0]));
        assert_eq!(f.position(1), None);
        assert_eq!(f.position(5), None);
        assert!(f.markers[5].xyz[2].is_nan());
        assert_eq!(f.position(6), Some([18.0, 19.0, 20.0]));
    }

    #[test]
    fn decodes_nested_lists_of_3_and_4_and_integers() {
        let mut b = Bottle::new();
        for i in 0..MARKERS {
            let mut m = Bottle::new().with(i as i32).with(2.5).with(-1.0);
            if i % 2 == 0 {
                m.push(if i == 4 { 1 } else { 0 });
            }
            b.push(m);
        }
        let f = MarkerFrame::from_bottle(&b).unwrap();
        assert_eq!(f.position(3), Some([3.0, 2.5, -1.0]));
        assert_eq!(f.position(4), None);
        assert_eq!(f.position(6), Some([6.0, 2.5, -1.0]));
    }

    #[test]
    fn errors_name_the_problem() {
        let short = Bottle((0..44).map(|i| Value::Float64(i as f64)).collect());
        assert_eq!(
            MarkerFrame::from_bottle(&short).unwrap_err().to_string(),
            "expected 45 or 60 numbers, got 44"
        );
        let mut v: Vec<Value> = (0..45).map(|i| Value::Float64(i as f64)).collect();
        v[7] = Value::String("abc".into());
        assert_eq!(
            MarkerFrame::from_bottle(&Bottle(v))
                .unwrap_err()
                .to_string(),
            "element 7 is a string \"abc\", expected a number"
        );
        let mut v: Vec<Value> = (0..60).map(|_| Value::Float64(0.0)).collect();
        v[4 * 3 + 3] = Value::Float64(0.5);
        assert_eq!(
            MarkerFrame::from_bottle(&Bottle(v))
                .unwrap_err()
                .to_string(),
            "marker 3: visibility is 0.5, expected 0 (seen) or 1 (occluded)"
        );
        let mut nested = Bottle::new();
        for i in 0..MARKERS {
            nested.push(if i == 9 {
                Bottle::new().with(1.0).with(2.0)
            } else {
                Bottle::new().with(1.0).with(2.0).with(3.0)
            });
        }
        assert_eq!(
            MarkerFrame::from_bottle(&nested).unwrap_err().to_string(),
            "marker 9: expected 3 or 4 numbers, got 2"
        );
        let mut nested = Bottle::new();
        for _ in 0..MARKERS {
            nested.push(Bottle::new().with(1.0).with(Vocab::new("ok")).with(3.0));
        }
        assert_eq!(
            MarkerFrame::from_bottle(&nested).unwrap_err().to_string(),
            "marker 0 element 1 is a vocab [ok], expected a number"
        );
        let mixed = Bottle::new().with(Bottle::new().with(1.0)).with(2.0);
        assert_eq!(
            MarkerFrame::from_bottle(&mixed).unwrap_err(),
            MocapError::MixedLayout(1)
        );
        assert_eq!(
            MarkerFrame::from_values(&[0.0; 3]).unwrap_err(),
            MocapError::WrongCount(3)
        );
    }

    fn frame_with_visible(visible: &[usize]) -> MarkerFrame {
        let v: Vec<f64> = (0..MARKERS)
            .flat_map(|i| [1.0, 2.0, 3.0, if visible.contains(&i) { 0.0 } else { 1.0 }])
            .collect();
        MarkerFrame::from_values(&v).unwrap()
    }

    #[test]
    fn chooses_the_most_visible_hand_marker() {
        let frames = vec![
            frame_with_visible(&[0, 2, 5]),
            frame_with_visible(&[2, 5]),
            frame_with_visible(&[1, 2, 5]),
            frame_with_visible(&[1, 5]),
        ];
        // Marker 6 (index 5) is seen most but is not a hand marker.
        assert_eq!(choose_hand_marker(&frames), Some(2));
        // Tie between indices 1 and 2 goes to the lower marker.
        let tie = vec![frame_with_visible(&[1]), frame_with_visible(&[2])];
        assert_eq!(choose_hand_marker(&tie), Some(1));
        assert_eq!(choose_hand_marker(&[frame_with_visible(&[7])]), None);
        let track = marker_track(&frames, 0);
        assert_eq!(track[0], [1.0, 2.0, 3.0]);
        assert!(track[1][0].is_nan());
    }

    #[test]
    fn linear_fill_edges_and_errors() {
        let t = [0.0, 1.0, 2.0, 4.0, 5.0];
        let y = [f64::NAN, 1.0, f64::NAN, 5.0, f64::NAN];
        let held = fill_gaps_linear(&t, &y, EdgeGaps::HoldNearest).unwrap();
        let want = [1.0, 1.0, 1.0 + 4.0 / 3.0, 5.0, 5.0];
        for (h, w) in held.iter().zip(want) {
            assert!((h - w).abs() < 1e-12, "{held:?}");
        }
        let left = fill_gaps_linear(&t, &y, EdgeGaps::LeaveMissing).unwrap();
        assert!(left[0].is_nan() && left[4].is_nan());
        assert!((left[2] - (1.0 + 4.0 / 3.0)).abs() < 1e-12);
        assert_eq!(
            fill_gaps_linear(&t, &[f64::NAN; 5], EdgeGaps::HoldNearest),
            Err(MocapError::NeverSeen)
        );
        assert_eq!(gaps(&y), vec![0..1, 2..3, 4..5]);
        let track = [[0.0, 0.0, 0.0], [f64::NAN, 9.0, 9.0], [2.0, 4.0, 6.0]];
        let filled = fill_track_linear(&[0.0, 1.0, 2.0], &track, EdgeGaps::HoldNearest).unwrap();
        assert_eq!(
            filled[1],
            [1.0, 2.0, 3.0],
            "a partly missing sample is wholly missing"
        );
    }

    #[test]
    fn inpaint_is_exact_on_cubics_and_keeps_seen_samples() {
        // A cubic has zero fourth difference, so it solves the normal equations of the
        // second-difference penalty: a gap away from the ends is filled exactly, where linear
        // filling would cut the curve.
        let truth: Vec<f64> = (0..40)
            .map(|i| {
                let x = i as f64 / 10.0;
                3.0 - 0.5 * x + 2.0 * x * x - 0.7 * x * x * x
            })
            .collect();
        let mut y = truth.clone();
        for v in &mut y[10..25] {
            *v = f64::NAN;
        }
        let out = inpaint(&y, EdgeGaps::HoldNearest).unwrap();
        for (i, (o, t)) in out.iter().zip(&truth).enumerate() {
            assert!((o - t).abs() < 1e-9, "{i}: {o} vs {t}");
            if !y[i].is_nan() {
                assert_eq!(o, t, "seen samples are kept exactly");
            }
        }
        // One seen sample: constant.
        let out = inpaint(&[f64::NAN, 2.0, f64::NAN], EdgeGaps::HoldNearest).unwrap();
        assert_eq!(out, vec![2.0; 3]);
        assert_eq!(
            inpaint(&[f64::NAN; 4], EdgeGaps::HoldNearest),
            Err(MocapError::NeverSeen)
        );
    }

    fn run(filler: &mut OnlineGapFiller, samples: &[(f64, Option<f64>)]) -> Vec<Vec<TimedSample>> {
        samples
            .iter()
            .map(|&(t, x)| {
                let mut out = Vec::new();
                filler.push(t, x.map(|x| [x, 0.0, 0.0]), &mut out).unwrap();
                out
            })
            .collect()
    }

    #[test]
    fn online_short_gap_is_bridged_late_with_linear_values() {
        let mut g = OnlineGapFiller::new(0.1);
        let outs = run(
            &mut g,
            &[
                (0.00, Some(0.0)),
                (0.01, None),
                (0.02, None),
                (0.03, Some(3.0)),
            ],
        );
        assert_eq!(outs[0].len(), 1);
        assert!(outs[1].is_empty() && outs[2].is_empty());
        assert_eq!(g.pending(), 0);
        let closing = &outs[3];
        assert_eq!(closing.len(), 3);
        assert_eq!(closing[0].t, 0.01);
        let x1 = closing[0].sample.position().unwrap()[0];
        let x2 = closing[1].sample.position().unwrap()[0];
        assert!((x1 - 1.0).abs() < 1e-9 && (x2 - 2.0).abs() < 1e-9);
        assert!(matches!(closing[0].sample, GapSample::Filled(_)));
        assert_eq!(closing[2].sample, GapSample::Seen([3.0, 0.0, 0.0]));
    }

    #[test]
    fn online_long_gap_is_reported_missing_never_invented() {
        let mut g = OnlineGapFiller::new(0.05);
        let mut samples = vec![(0.0, Some(0.0))];
        for i in 1..=8 {
            samples.push((i as f64 * 0.01, None));
        }
        samples.push((0.09, Some(9.0)));
        let outs = run(&mut g, &samples);
        let all: Vec<TimedSample> = outs.concat();
        assert_eq!(
            all.len(),
            samples.len(),
            "every sample is reported exactly once"
        );
        for (s, o) in samples.iter().zip(&all) {
            assert_eq!(s.0, o.t, "time order kept");
        }
        for o in &all[1..9] {
            assert_eq!(o.sample, GapSample::Missing);
        }
        // The gap is declared missing as soon as it exceeds 0.05 s, not when it ends.
        assert!(outs[6].iter().any(|o| o.sample == GapSample::Missing));
        assert_eq!(all[9].sample, GapSample::Seen([9.0, 0.0, 0.0]));
    }

    #[test]
    fn online_gap_before_first_sight_flush_and_bad_times() {
        let mut g = OnlineGapFiller::default();
        let outs = run(&mut g, &[(0.0, None), (0.01, Some(1.0)), (0.02, None)]);
        assert_eq!(outs[0][0].sample, GapSample::Missing);
        assert!(outs[2].is_empty());
        let mut out = Vec::new();
        g.flush(&mut out);
        assert_eq!(
            out,
            vec![TimedSample {
                t: 0.02,
                sample: GapSample::Missing
            }]
        );
        let err = g.push(0.02, Some([0.0; 3]), &mut out).unwrap_err();
        assert_eq!(
            err,
            GapError::NotAfterPrevious {
                t: 0.02,
                previous: 0.02
            }
        );
        let mut fresh = OnlineGapFiller::default();
        assert!(fresh.push(f64::NAN, None, &mut out).is_err());
    }
}

#[cfg(test)]
mod properties {
    use super::*;
    use proptest::prelude::*;

    /// A sample stream: strictly increasing times near 100 Hz, occluded with some probability.
    fn stream() -> impl Strategy<Value = Vec<(f64, Option<f64>)>> {
        prop::collection::vec(
            (
                0.005f64..0.02,
                prop::option::weighted(0.7, -500.0f64..500.0),
            ),
            1..200,
        )
        .prop_map(|steps| {
            let mut t = 0.0;
            steps
                .into_iter()
                .map(|(dt, x)| {
                    t += dt;
                    (t, x)
                })
                .collect()
        })
    }

    proptest! {
        #[test]
        fn online_rule_reports_every_sample_once_in_order(samples in stream(), max_gap in 0.0f64..0.2) {
            let mut g = OnlineGapFiller::new(max_gap);
            let mut out = Vec::new();
            for &(t, x) in &samples {
                g.push(t, x.map(|x| [x, -x, 1.0]), &mut out).unwrap();
            }
            g.flush(&mut out);
            prop_assert_eq!(out.len(), samples.len());
            for (s, o) in samples.iter().zip(&out) {
                prop_assert_eq!(s.0, o.t);
                match (s.1, o.sample) {
                    (Some(x), GapSample::Seen(p)) => prop_assert_eq!(p, [x, -x, 1.0]),
                    (None, GapSample::Filled(_)) | (None, GapSample::Missing) => {}
                    (a, b) => prop_assert!(false, "input {:?} became {:?}", a, b),
                }
            }
        }

        #[test]
        fn online_bridging_equals_offline_linear_fill(samples in stream()) {
            // With a gap limit longer than the recording, every interior gap is bridged and
            // the online values are the offline interp1 values.
            let mut g = OnlineGapFiller::new(1e9);
            let mut out = Vec::new();
            for &(t, x) in &samples {
                g.push(t, x.map(|x| [x, 0.0, 0.0]), &mut out).unwrap();
            }
            g.flush(&mut out);
            let t: Vec<f64> = samples.iter().map(|s| s.0).collect();
            let y: Vec<f64> = samples.iter().map(|s| s.1.unwrap_or(f64::NAN)).collect();
            if let Ok(offline) = fill_gaps_linear(&t, &y, EdgeGaps::LeaveMissing) {
                for (o, want) in out.iter().zip(&offline) {
                    match o.sample.position() {
                        Some(p) => prop_assert!((p[0] - want).abs() <= 1e-9 * want.abs().max(1.0)),
                        None => prop_assert!(want.is_nan()),
                    }
                }
            }
        }

        #[test]
        fn decoding_arbitrary_numbers_never_panics(v in prop::collection::vec(prop::num::f64::ANY, 0..70)) {
            let b = Bottle(v.iter().map(|&x| Value::Float64(x)).collect());
            let r = MarkerFrame::from_bottle(&b);
            prop_assert_eq!(r.is_ok(), MarkerFrame::from_values(&v).is_ok());
            if let Ok(f) = r {
                for m in &f.markers {
                    if let Some(p) = m.position() {
                        prop_assert!(p.iter().all(|c| c.is_finite() && c.abs() <= MISSING_ABOVE));
                    }
                }
            }
        }

        #[test]
        fn inpaint_keeps_seen_samples_and_fills_all(y in prop::collection::vec(prop::option::weighted(0.6, -1e3f64..1e3), 1..300)) {
            let y: Vec<f64> = y.into_iter().map(|v| v.unwrap_or(f64::NAN)).collect();
            match inpaint(&y, EdgeGaps::HoldNearest) {
                Ok(out) => {
                    for (o, v) in out.iter().zip(&y) {
                        prop_assert!(o.is_finite());
                        if !v.is_nan() {
                            prop_assert_eq!(o, v);
                        }
                    }
                }
                Err(e) => {
                    prop_assert_eq!(e, MocapError::NeverSeen);
                    prop_assert!(y.iter().all(|v| v.is_nan()));
                }
            }
        }
    }
}
