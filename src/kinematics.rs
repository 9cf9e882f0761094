//! The four per-frame motion features of the paper's Table 2, from a velocity sequence.
//!
//! With `V(t)` the velocity (the 3-D marker velocity for MoCap, `(u, v, Δt)` for optical flow)
//! and `A(t) = V(t) − V(t−1)`:
//! - tangential speed `|V|`,
//! - curvature `C = |V × A| / |V|³`,
//! - radius of curvature `R = 1 / C`,
//! - angular velocity `ω = |V| / R`.
//!
//! The formulas are the paper's, literally: `A` is a per-sample difference, not divided by the
//! sample interval. So for `V` in length per sample, `C` is the path curvature (1/length) and
//! `R` its radius; for `V` in length per second, `C` is the curvature times the sample interval
//! and `R` the radius divided by it. For a circle of radius `r` traversed by `θ` per sample, with
//! `V` the per-sample displacement, these give exactly `R = r / cos(θ/2)` and `ω = sin θ`.
//!
//! Never inf or NaN, by these rules (constants below, in the unit of the input):
//! - `|V| <= SPEED_EPSILON` (at rest): `C = 0`;
//! - `C` is at most [`CURVATURE_MAX`];
//! - `R = min(1 / C, RADIUS_MAX)`, so `C = 0` (a straight stretch) gives `R = RADIUS_MAX`;
//! - `ω = |V| / R` with the capped `R`;
//! - the first sample has `A = 0` (no previous velocity);
//! - a non-finite velocity sample is treated as rest (`|V| = 0`) and restarts `A`: the next
//!   sample has `A = 0`; so is a finite one whose norm overflows;
//! - `ω` saturates at `f64::MAX`.
//!
//! [`FeatureStream`] is the streaming form; [`features`] runs the same code over a batch.

use nalgebra::Vector3;

/// Speeds at or below this are "at rest": curvature is set to 0 rather than divided by ~0.
pub const SPEED_EPSILON: f64 = 1e-9;

/// Cap on the radius of curvature (a straight line has an infinite radius).
pub const RADIUS_MAX: f64 = 1e4;

/// Cap on the curvature (a turn on the spot would have an unbounded one).
pub const CURVATURE_MAX: f64 = 1e6;

/// Number of features per frame.
pub const FEATURE_COUNT: usize = 4;

/// Names of the features in the order of [`Features::to_array`].
pub const FEATURE_NAMES: [&str; FEATURE_COUNT] =
    ["speed", "curvature", "radius", "angular_velocity"];

/// The four features of one frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Features {
    /// Tangential speed `|V|`.
    pub speed: f64,
    /// Curvature `C = |V × A| / |V|³`.
    pub curvature: f64,
    /// Radius of curvature `R = 1 / C`, capped at [`RADIUS_MAX`].
    pub radius: f64,
    /// Angular velocity `ω = |V| / R`.
    pub angular_velocity: f64,
}

impl Features {
    /// The features as `[speed, curvature, radius, angular_velocity]` (see [`FEATURE_NAMES`]).
    pub fn to_array(&self) -> [f64; FEATURE_COUNT] {
        [
            self.speed,
            self.curvature,
            self.radius,
            self.angular_velocity,
        ]
    }

    /// The features as single precision, the models' input type.
    pub fn to_f32(&self) -> [f32; FEATURE_COUNT] {
        self.to_array().map(|v| v as f32)
    }
}

/// The velocity vector of an optical-flow frame: mean flow `(u, v)` and the frame interval.
pub fn flow_velocity(u: f64, v: f64, dt: f64) -> [f64; 3] {
    [u, v, dt]
}

/// Features of one frame from its velocity and acceleration (the shared implementation).
///
/// Computed on vectors scaled by their largest component, so huge (finite) inputs overflow
/// neither the cross product nor `|V|³`.
fn frame_features(v: Vector3<f64>, a: Vector3<f64>) -> Features {
    let scale = v.amax().max(a.amax());
    if scale == 0.0 {
        return at_rest();
    }
    let vs = v / scale;
    let as_ = a / scale;
    let speed_scaled = vs.norm();
    let speed = speed_scaled * scale;
    if !speed.is_finite() {
        return at_rest();
    }
    let curvature = if speed > SPEED_EPSILON {
        // |V x A| / |V|^3 = |vs x as| / (scale * |vs|^3)
        let c = vs.cross(&as_).norm() / (speed_scaled * speed_scaled * speed_scaled) / scale;
        if c.is_finite() {
            c.min(CURVATURE_MAX)
        } else {
            CURVATURE_MAX
        }
    } else {
        0.0
    };
    let radius = if curvature > 0.0 {
        (1.0 / curvature).min(RADIUS_MAX)
    } else {
        RADIUS_MAX
    };
    Features {
        speed,
        curvature,
        radius,
        angular_velocity: (speed / radius).min(f64::MAX),
    }
}

/// The features of a still point.
fn at_rest() -> Features {
    Features {
        speed: 0.0,
        curvature: 0.0,
        radius: RADIUS_MAX,
        angular_velocity: 0.0,
    }
}

/// Streaming features: one velocity sample in, one feature frame out.
#[derive(Debug, Clone, Default)]
pub struct FeatureStream {
    previous: Option<Vector3<f64>>,
}

impl FeatureStream {
    /// A stream with no previous sample.
    pub fn new() -> FeatureStream {
        FeatureStream::default()
    }

    /// Features of the next frame given its velocity.
    pub fn push(&mut self, v: [f64; 3]) -> Features {
        if !v.iter().all(|c| c.is_finite()) {
            self.previous = None;
            return at_rest();
        }
        let v = Vector3::from(v);
        let a = self.previous.map_or_else(Vector3::zeros, |p| v - p);
        self.previous = Some(v);
        frame_features(v, a)
    }

    /// Forgets the previous sample (a new trial).
    pub fn reset(&mut self) {
        self.previous = None;
    }
}

/// Features of a whole velocity sequence (the streaming form run over it).
pub fn features(velocities: &[[f64; 3]]) -> Vec<Features> {
    let mut s = FeatureStream::new();
    velocities.iter().map(|&v| s.push(v)).collect()
}

/// Velocities from positions by backward difference, `(p(t) − p(t−1)) / dt`, for samples 1 to
/// n−1 (the first position has no predecessor, as in [`VelocityStream`]): n−1 values.
/// A NaN position gives NaN velocities around it.
pub fn velocities(positions: &[[f64; 3]], dt: f64) -> Vec<[f64; 3]> {
    positions
        .windows(2)
        .map(|w| ((Vector3::from(w[1]) - Vector3::from(w[0])) / dt).into())
        .collect()
}

/// Streaming velocity by backward difference, one position in, one velocity out.
#[derive(Debug, Clone, Default)]
pub struct VelocityStream {
    previous: Option<[f64; 3]>,
}

impl VelocityStream {
    /// A stream with no previous position.
    pub fn new() -> VelocityStream {
        VelocityStream::default()
    }

    /// Velocity at the newest position (`None` for the first one, which has no predecessor).
    pub fn push(&mut self, p: [f64; 3], dt: f64) -> Option<[f64; 3]> {
        let v = self
            .previous
            .map(|q| ((Vector3::from(p) - Vector3::from(q)) / dt).into());
        self.previous = Some(p);
        v
    }

    /// Forgets the previous position.
    pub fn reset(&mut self) {
        self.previous = None;
    }
}
