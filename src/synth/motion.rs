//! Hand movement of one synthetic subject: trial by trial, a key press, a reach from rest to the
//! glass, the grasp, the transport between the scale and a shelf slot, the release and the
//! return to rest; then 15 markers rigidly attached to hand and wrist, sampled like an Optotrak
//! (mm, 100 Hz), with occlusions where the shelves hide the hand.
//!
//! Each movement follows a smooth spatial path (a centripetal Catmull–Rom curve through a lift
//! point, via-points in front of the shelf and a set-down point) traversed with a bell-shaped
//! speed profile `v(τ) ∝ τ^a (1−τ)^b` (minimum jerk for a = b = 2). `a/(a+b)` places the speed
//! peak; careful transports peak earlier and decelerate longer, heavy ones start more slowly.
//! Direction and slot change the movement too, more than weight does: a glass drawn out of a
//! slot starts slowly, one set into a slot decelerates longer, high slots and placing into a
//! slot take longer, and each subject has a habit per placement.
//!
//! Scene frame (mm): x to the person's right, y forward (away from the person), z up; the table
//! top is at z = 720.

use super::params::SynthParams;
use crate::experiment::protocol::{ShelfLevel, ShelfPosition, Start, Trial, TrialTruth};
use nalgebra::{Matrix3, Vector3};
use rand::Rng;
use rand_distr::{Distribution, Normal, StandardNormal};
use std::f64::consts::PI;

/// A 3-D point or vector in mm, for the scene's geometry.
pub type Vec3 = Vector3<f64>;

/// A point as plain coordinates (mm), the form handed to the camera and the marker sampler.
pub type Point = [f64; 3];

/// One Optotrak frame: 15 markers × (x, y, z, visible) with visible 0 = seen, 1 = occluded.
pub type MarkerRows = [[f64; 4]; 15];

/// Number of markers.
pub const MARKERS: usize = 15;

/// Table top height, mm.
pub const TABLE_Z: f64 = 720.0;
/// Height of the grasp point (glass centre) above the surface the glass stands on, mm.
pub const GRASP_HEIGHT: f64 = 55.0;
/// Distance from the front edge of the shelves to the person, mm (y of the shelf front).
pub const SHELF_FRONT_Y: f64 = 600.0;
/// Depth of a slot's centre, mm.
pub const SLOT_Y: f64 = 690.0;

/// Fixed scene geometry.
#[derive(Clone, Copy, Debug)]
pub struct Scene;

impl Scene {
    /// Hand rest position (grasp point with the hand flat on the table).
    pub fn rest() -> Vec3 {
        Vec3::new(170.0, 160.0, TABLE_Z + 30.0)
    }

    /// The grasp point when the glass stands on the scale.
    pub fn scale() -> Vec3 {
        Vec3::new(0.0, 380.0, TABLE_Z + 40.0 + GRASP_HEIGHT)
    }

    /// Surface height of a shelf level, mm.
    pub fn level_z(level: ShelfLevel) -> f64 {
        match level {
            ShelfLevel::Low => TABLE_Z + 40.0,
            ShelfLevel::High => TABLE_Z + 340.0,
        }
    }

    /// Lateral position of a slot, mm.
    pub fn slot_x(pos: ShelfPosition) -> f64 {
        [-480.0, -260.0, 260.0, 480.0][pos.index()]
    }

    /// The grasp point when the glass stands in a slot.
    pub fn slot(level: ShelfLevel, pos: ShelfPosition) -> Vec3 {
        Vec3::new(
            Scene::slot_x(pos),
            SLOT_Y,
            Scene::level_z(level) + GRASP_HEIGHT,
        )
    }

    /// The person's right shoulder.
    pub fn shoulder() -> Vec3 {
        Vec3::new(200.0, -120.0, TABLE_Z + 480.0)
    }

    /// The Optotrak's position (front right, above the workspace).
    pub fn optotrak() -> Vec3 {
        Vec3::new(1400.0, 1200.0, 1700.0)
    }
}

/// A bell-shaped speed profile `v(τ) ∝ τ^a (1−τ)^b` on τ ∈ [0, 1], tabulated.
#[derive(Clone, Debug)]
pub struct Profile {
    cum: Vec<f64>,
    speed: Vec<f64>,
}

const PROFILE_STEPS: usize = 400;

impl Profile {
    /// The profile with exponents `a` (onset) and `b` (offset).
    pub fn new(a: f64, b: f64) -> Profile {
        let n = PROFILE_STEPS;
        let f = |t: f64| t.powf(a) * (1.0 - t).powf(b);
        let mut speed = Vec::with_capacity(n + 1);
        let mut cum = Vec::with_capacity(n + 1);
        let mut acc = 0.0;
        let mut prev = 0.0;
        for i in 0..=n {
            let v = f(i as f64 / n as f64);
            if i > 0 {
                acc += 0.5 * (v + prev) / n as f64;
            }
            speed.push(v);
            cum.push(acc);
            prev = v;
        }
        for c in &mut cum {
            *c /= acc;
        }
        for s in &mut speed {
            *s /= acc;
        }
        Profile { cum, speed }
    }

    /// Progress along the path (0..1) at normalised time τ.
    pub fn progress(&self, tau: f64) -> f64 {
        let x = tau.clamp(0.0, 1.0) * PROFILE_STEPS as f64;
        let i = (x as usize).min(PROFILE_STEPS - 1);
        let w = x - i as f64;
        self.cum[i] * (1.0 - w) + self.cum[i + 1] * w
    }

    /// Where speed first rises above and last falls below `fraction` of its peak, in τ.
    pub fn threshold_bounds(&self, fraction: f64) -> (f64, f64) {
        let peak = self.speed.iter().cloned().fold(0.0, f64::max);
        let th = peak * fraction;
        let first = self.speed.iter().position(|&v| v >= th).unwrap_or(0);
        let last = self
            .speed
            .iter()
            .rposition(|&v| v >= th)
            .unwrap_or(PROFILE_STEPS);
        (
            first as f64 / PROFILE_STEPS as f64,
            last as f64 / PROFILE_STEPS as f64,
        )
    }
}

/// A smooth path through way-points, parameterised by arc length.
#[derive(Clone, Debug)]
pub struct Path {
    points: Vec<Vec3>,
    cum: Vec<f64>,
}

impl Path {
    /// A centripetal Catmull–Rom curve through `way` (at least two points), densely sampled.
    pub fn through(way: &[Vec3]) -> Path {
        let n = way.len();
        assert!(n >= 2, "a path needs two way-points");
        let mut pts = Vec::with_capacity((n - 1) * 40 + 1);
        for seg in 0..n - 1 {
            let p1 = way[seg];
            let p2 = way[seg + 1];
            let p0 = if seg == 0 {
                p1 * 2.0 - p2
            } else {
                way[seg - 1]
            };
            let p3 = if seg + 2 < n {
                way[seg + 2]
            } else {
                p2 * 2.0 - p1
            };
            let knot = |a: Vec3, b: Vec3| (b - a).norm().max(1e-6).sqrt();
            let t0 = 0.0;
            let t1 = t0 + knot(p0, p1);
            let t2 = t1 + knot(p1, p2);
            let t3 = t2 + knot(p2, p3);
            let steps = 40;
            for k in 0..steps {
                let t = t1 + (t2 - t1) * k as f64 / steps as f64;
                let lerp = |a: Vec3, b: Vec3, ta: f64, tb: f64| {
                    a * ((tb - t) / (tb - ta)) + b * ((t - ta) / (tb - ta))
                };
                let a1 = lerp(p0, p1, t0, t1);
                let a2 = lerp(p1, p2, t1, t2);
                let a3 = lerp(p2, p3, t2, t3);
                let b1 = lerp(a1, a2, t0, t2);
                let b2 = lerp(a2, a3, t1, t3);
                pts.push(lerp(b1, b2, t1, t2));
            }
        }
        pts.push(way[n - 1]);
        let mut cum = Vec::with_capacity(pts.len());
        let mut acc = 0.0;
        cum.push(0.0);
        for w in pts.windows(2) {
            acc += (w[1] - w[0]).norm();
            cum.push(acc);
        }
        Path { points: pts, cum }
    }

    /// Total length, mm.
    pub fn length(&self) -> f64 {
        *self.cum.last().unwrap_or(&0.0)
    }

    /// The point at fraction `s` (0..1) of the arc length.
    pub fn at(&self, s: f64) -> Vec3 {
        let target = s.clamp(0.0, 1.0) * self.length();
        let i = match self
            .cum
            .binary_search_by(|c| c.partial_cmp(&target).unwrap_or(std::cmp::Ordering::Less))
        {
            Ok(i) => return self.points[i],
            Err(i) => i.clamp(1, self.points.len() - 1),
        };
        let (c0, c1) = (self.cum[i - 1], self.cum[i]);
        let w = if c1 > c0 {
            (target - c0) / (c1 - c0)
        } else {
            0.0
        };
        self.points[i - 1] * (1.0 - w) + self.points[i] * w
    }
}

/// Hand attitude: heading of the fingers in the horizontal plane, pitch and roll (radians).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Attitude {
    /// Heading (0 = +x, π/2 = forward).
    pub heading: f64,
    /// Pitch (positive = fingers up).
    pub pitch: f64,
    /// Roll about the fingers' axis (0 = hand vertical, thumb up; negative = palm down).
    pub roll: f64,
}

impl Attitude {
    fn lerp(a: Attitude, b: Attitude, w: f64) -> Attitude {
        Attitude {
            heading: a.heading + (b.heading - a.heading) * w,
            pitch: a.pitch + (b.pitch - a.pitch) * w,
            roll: a.roll + (b.roll - a.roll) * w,
        }
    }

    /// Holding a glass at `p`: fingers pointing away from the shoulder.
    fn holding(p: Vec3) -> Attitude {
        let s = Scene::shoulder();
        Attitude {
            heading: (p[1] - s[1]).atan2(p[0] - s[0]),
            pitch: -0.1,
            roll: 0.0,
        }
    }

    fn resting() -> Attitude {
        Attitude {
            heading: 1.75,
            pitch: -0.05,
            roll: -1.2,
        }
    }

    /// Rotation matrix (columns = hand axes forward, left, up in scene coordinates).
    pub fn matrix(&self) -> Matrix3<f64> {
        let (sh, ch) = self.heading.sin_cos();
        let (sp, cp) = self.pitch.sin_cos();
        let (sr, cr) = self.roll.sin_cos();
        // R = Rz(heading) · Ry(−pitch) · Rx(roll)
        let rz = Matrix3::new(ch, -sh, 0.0, sh, ch, 0.0, 0.0, 0.0, 1.0);
        let ry = Matrix3::new(cp, 0.0, -sp, 0.0, 1.0, 0.0, sp, 0.0, cp);
        let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, cr, -sr, 0.0, sr, cr);
        rz * ry * rx
    }
}

/// What the hand does during one stretch of time.
#[derive(Clone, Debug)]
enum Motion {
    Hold {
        at: Vec3,
        attitude: Attitude,
    },
    Move {
        path: Path,
        profile: Profile,
        from: Attitude,
        to: Attitude,
    },
}

#[derive(Clone, Debug)]
struct Piece {
    t0: f64,
    t1: f64,
    motion: Motion,
    /// Whether the glass moves with the hand.
    carrying: bool,
}

/// Where the glass is, for the camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GlassState {
    /// Grasp point of the glass (its centre), mm.
    pub centre: Point,
    /// Whether it is full (careful trial).
    pub full: bool,
    /// Whether it is the heavy glass (drawn like the light one).
    pub heavy: bool,
}

/// A subject's traits drawn from the parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SubjectTraits {
    /// Median not-careful transport duration (5 %–5 % of peak speed), seconds.
    pub not_careful_median_s: f64,
    /// Median careful transport duration, seconds.
    pub careful_median_s: f64,
    /// Tremor amplitude, mm.
    pub tremor_mm: f64,
    /// Tremor frequency, Hz.
    pub tremor_hz: f64,
    /// How strongly weight shows in this subject's movements (1 = the parameters' size).
    pub weight_sensitivity: f64,
    /// This subject's habit per placement ([`placement_index`]): onset order offset and
    /// log duration factor (see `SynthParams::placement_onset_spread`).
    pub placement: [(f64, f64); PLACEMENTS],
    /// This subject's habitual lift height offset, mm (`SynthParams::subject_lift_spread_mm`).
    pub lift_offset_mm: f64,
}

/// The lowest lift height above the start surface a transport takes, mm.
pub const MIN_LIFT_MM: f64 = 10.0;

/// Number of placements: direction × shelf level × slot.
pub const PLACEMENTS: usize = 16;

/// A trial's placement, 0..16: direction (scale → shelf first), shelf level, slot.
pub fn placement_index(t: &Trial) -> usize {
    let direction = match t.start {
        Start::Scale => 0,
        Start::Shelf => 1,
    };
    let level = match t.shelf_level {
        ShelfLevel::Low => 0,
        ShelfLevel::High => 1,
    };
    direction * 8 + level * 4 + t.shelf_position.index()
}

/// Standard normal quantile (Acklam's rational approximation, relative error below 1.2e-9).
#[allow(clippy::excessive_precision)] // the published coefficients, as printed
fn normal_quantile(p: f64) -> f64 {
    let a = [
        -3.969683028665376e+01,
        2.209460984245205e+02,
        -2.759285104469687e+02,
        1.383577518672690e+02,
        -3.066479806614716e+01,
        2.506628277459239e+00,
    ];
    let b = [
        -5.447609879822406e+01,
        1.615858368580409e+02,
        -1.556989798598866e+02,
        6.680131188771972e+01,
        -1.328068155288572e+01,
    ];
    let c = [
        -7.784894002430293e-03,
        -3.223964580411365e-01,
        -2.400758277161838e+00,
        -2.549732539343734e+00,
        4.374664141464968e+00,
        2.938163982698783e+00,
    ];
    let d = [
        7.784695709041462e-03,
        3.224671290700398e-01,
        2.445134137142996e+00,
        3.754408661907416e+00,
    ];
    let pl = 0.02425;
    if p < pl {
        let q = (-2.0 * p.ln()).sqrt();
        (((((c[0] * q + c[1]) * q + c[2]) * q + c[3]) * q + c[4]) * q + c[5])
            / ((((d[0] * q + d[1]) * q + d[2]) * q + d[3]) * q + 1.0)
    } else if p <= 1.0 - pl {
        let q = p - 0.5;
        let r = q * q;
        (((((a[0] * r + a[1]) * r + a[2]) * r + a[3]) * r + a[4]) * r + a[5]) * q
            / (((((b[0] * r + b[1]) * r + b[2]) * r + b[3]) * r + b[4]) * r + 1.0)
    } else {
        -normal_quantile(1.0 - p)
    }
}

/// Draws every subject's traits. Median durations are placed on normal quantiles (shuffled by
/// the seed) so that the median over subjects is exactly the parameter; the always-careful
/// subject takes the slowest rank and then its own median. The placement habits are drawn after
/// every other trait, so that with zero spreads the other traits do not depend on them.
pub fn draw_subjects<R: Rng>(p: &SynthParams, n: u32, rng: &mut R) -> Vec<SubjectTraits> {
    let n = n as usize;
    let mut ranks: Vec<usize> = (0..n).collect();
    // Fisher–Yates with our rng so the result depends only on the seed.
    for i in (1..n).rev() {
        let j = rng.gen_range(0..=i);
        ranks.swap(i, j);
    }
    let special = p.always_careful_subject as usize;
    if (1..=n).contains(&special) {
        let top = ranks.iter().position(|&r| r == n - 1).unwrap_or(0);
        ranks.swap(top, special - 1);
    }
    let mut subjects: Vec<SubjectTraits> = (0..n)
        .map(|i| {
            let z = normal_quantile((ranks[i] as f64 + 0.5) / n as f64);
            let nc = (p.not_careful_median_s + p.subject_spread_s * z).max(0.5);
            let ratio: f64 =
                p.careful_ratio + p.careful_ratio_spread * rng.sample::<f64, _>(StandardNormal);
            let always = p.always_careful_subject == i as u32 + 1;
            let (nc, c) = if always {
                (p.always_careful_median_s, p.always_careful_median_s * 1.05)
            } else {
                (nc, nc * ratio.max(1.05))
            };
            SubjectTraits {
                not_careful_median_s: nc,
                careful_median_s: c,
                tremor_mm: p.tremor_mm * rng.gen_range(0.7..1.3),
                tremor_hz: rng.gen_range(p.tremor_min_hz..=p.tremor_max_hz),
                weight_sensitivity: 1.0 + p.weight_sensitivity_spread * rng.gen_range(-1.0..=1.0),
                placement: [(0.0, 0.0); PLACEMENTS],
                lift_offset_mm: 0.0,
            }
        })
        .collect();
    if p.placement_onset_spread > 0.0 || p.placement_duration_spread > 0.0 {
        for s in &mut subjects {
            for h in &mut s.placement {
                let onset: f64 = rng.sample(StandardNormal);
                let duration: f64 = rng.sample(StandardNormal);
                *h = (
                    p.placement_onset_spread * onset,
                    p.placement_duration_spread * duration,
                );
            }
            // Centre the log duration factors so the subject's median duration stays put.
            let mean = s.placement.iter().map(|h| h.1).sum::<f64>() / PLACEMENTS as f64;
            for h in &mut s.placement {
                h.1 -= mean;
            }
        }
    }
    if p.subject_lift_spread_mm > 0.0 {
        for s in &mut subjects {
            s.lift_offset_mm = p.subject_lift_spread_mm * rng.sample::<f64, _>(StandardNormal);
        }
    }
    subjects
}

/// Where the glass starts and ends in a trial.
pub fn trial_endpoints(t: &Trial) -> (Vec3, Vec3) {
    let slot = Scene::slot(t.shelf_level, t.shelf_position);
    match t.start {
        Start::Scale => (Scene::scale(), slot),
        Start::Shelf => (slot, Scene::scale()),
    }
}

/// Median straight-line transport distance of a protocol, mm (normalises distance effects).
pub fn median_distance(trials: &[Trial]) -> f64 {
    let mut d: Vec<f64> = trials
        .iter()
        .map(|t| {
            let (a, b) = trial_endpoints(t);
            (b - a).norm()
        })
        .collect();
    d.sort_by(|a, b| a.total_cmp(b));
    if d.is_empty() {
        1.0
    } else {
        d[d.len() / 2]
    }
}

/// The point in front of `p` from which the hand enters or leaves a slot or the scale.
fn approach(p: Vec3, up: f64) -> Vec3 {
    if p[1] > SHELF_FRONT_Y - 10.0 {
        // In a slot: come out straight to the front of the shelf.
        Vec3::new(p[0], SHELF_FRONT_Y - 80.0, p[2] + up)
    } else {
        Vec3::new(p[0], p[1] - 40.0, p[2] + up)
    }
}

fn lognormal<R: Rng>(rng: &mut R, spread: f64) -> f64 {
    (spread * rng.sample::<f64, _>(StandardNormal)).exp()
}

/// The hand's plan for a whole subject: pieces of holds and movements, with the ground truth.
#[derive(Clone, Debug)]
pub struct Timeline {
    pieces: Vec<Piece>,
    /// Ground truth per trial, on the session clock.
    pub truth: Vec<TrialTruth>,
    glass: Vec<(f64, f64, Vec3, Vec3, bool, bool)>,
    tremor: [(Vec3, f64, f64); 3],
    wobble: [(f64, f64); 3],
    wobble_amp: f64,
    /// End of the last piece.
    pub end: f64,
}

impl Timeline {
    /// Plans the trials of one subject starting at `start` (session clock, seconds).
    pub fn plan<R: Rng>(
        p: &SynthParams,
        traits: &SubjectTraits,
        trials: &[Trial],
        start: f64,
        rng: &mut R,
    ) -> Timeline {
        let ref_distance = median_distance(trials);
        let mut tl = Timeline {
            pieces: Vec::new(),
            truth: Vec::new(),
            glass: Vec::new(),
            tremor: [(Vec3::zeros(), 0.0, 0.0); 3],
            wobble: [(0.0, 0.0); 3],
            wobble_amp: p.orientation_wobble_rad,
            end: start,
        };
        for trial in trials {
            tl.end = tl.plan_trial(p, traits, trial, ref_distance, tl.end, rng);
        }
        for (k, tr) in tl.tremor.iter_mut().enumerate() {
            let dir = Vec3::from_fn(|_, _| rng.sample(StandardNormal));
            let n = dir.norm().max(1e-9);
            let amp = traits.tremor_mm * [1.0, 0.6, 0.4][k];
            let f = traits.tremor_hz * [1.0, 0.93, 1.08][k];
            *tr = (dir * (amp / n), f, rng.gen_range(0.0..2.0 * PI));
        }
        tl.wobble = [
            (rng.gen_range(0.25..0.45), rng.gen_range(0.0..2.0 * PI)),
            (rng.gen_range(0.6..0.9), rng.gen_range(0.0..2.0 * PI)),
            (rng.gen_range(0.15..0.3), rng.gen_range(0.0..2.0 * PI)),
        ];
        tl
    }

    /// Plans one trial from its key press at `t`: rest, reach, grasp, transport, release,
    /// return, rest; returns the next key press.
    fn plan_trial<R: Rng>(
        &mut self,
        p: &SynthParams,
        traits: &SubjectTraits,
        trial: &Trial,
        ref_distance: f64,
        t: f64,
        rng: &mut R,
    ) -> f64 {
        let phase = |rng: &mut R, median: f64| median * lognormal(rng, p.phase_spread);
        let rest = Scene::rest();
        let (from, to) = trial_endpoints(trial);
        let (grasp, release) = (Attitude::holding(from), Attitude::holding(to));
        // Reaction: at rest.
        let reach_start = t + phase(rng, p.reaction_s);
        self.pieces
            .push(hold(t, reach_start, rest, Attitude::resting()));
        // Reach from rest to the glass.
        let reach_end = reach_start + phase(rng, p.reach_s);
        let lifted = rest + Vec3::new(0.0, 0.0, 30.0);
        self.pieces.push(unladen(
            p,
            (reach_start, reach_end),
            &[rest, lifted, approach(from, 20.0), from],
            (Attitude::resting(), grasp),
        ));
        // Grasp.
        let transport_start = reach_end + phase(rng, p.grasp_s);
        self.pieces
            .push(hold(reach_end, transport_start, from, grasp));
        // Transport.
        let distance = (to - from).norm();
        let (profile, lo, hi, full) =
            transport_timing(p, traits, trial, distance / ref_distance, rng);
        let transport_end = transport_start + full;
        let way = transport_way(p, traits, trial, from, to, rng);
        self.pieces.push(Piece {
            t0: transport_start,
            t1: transport_end,
            motion: Motion::Move {
                path: Path::through(&way),
                profile,
                from: grasp,
                to: release,
            },
            carrying: true,
        });
        // Release.
        let return_start = transport_end + phase(rng, p.release_s);
        self.pieces
            .push(hold(transport_end, return_start, to, release));
        // Return to rest.
        let return_end = return_start + phase(rng, p.return_s);
        self.pieces.push(unladen(
            p,
            (return_start, return_end),
            &[to, approach(to, 20.0), lifted, rest],
            (release, Attitude::resting()),
        ));
        let next_key = return_end + phase(rng, p.rest_s);
        self.pieces
            .push(hold(return_end, next_key, rest, Attitude::resting()));
        let (careful, heavy) = (trial.careful(), trial.heavy());
        self.glass.push((t, next_key, from, to, careful, heavy));
        self.truth.push(TrialTruth {
            key_press: t,
            reach_start,
            reach_end,
            transport_start,
            transport_end,
            transport_start_5pc: transport_start + lo * full,
            transport_end_5pc: transport_start + hi * full,
            return_start,
            return_end,
            next_key_press: next_key,
            transport_path_mm: distance,
        });
        next_key
    }

    /// Finds the piece covering `t`, starting the search at `hint` (times usually increase).
    fn piece_at(&self, t: f64, hint: &mut usize) -> &Piece {
        let n = self.pieces.len();
        let mut i = (*hint).min(n - 1);
        while i > 0 && t < self.pieces[i].t0 {
            i -= 1;
        }
        while i + 1 < n && t >= self.pieces[i].t1 {
            i += 1;
        }
        *hint = i;
        &self.pieces[i]
    }

    /// The smooth hand pose at time `t` (grasp point and attitude), tremor included.
    pub fn hand(&self, t: f64, hint: &mut usize) -> (Point, Attitude) {
        let piece = self.piece_at(t, hint);
        // The slow orientation wobble belongs to moving hands: it fades in and out with each
        // movement and is absent while the hand rests or holds the glass still.
        let (mut pos, mut att, activity) = match &piece.motion {
            Motion::Hold { at, attitude } => (*at, *attitude, 0.0),
            Motion::Move {
                path,
                profile,
                from,
                to,
            } => {
                let tau = (t - piece.t0) / (piece.t1 - piece.t0);
                let s = profile.progress(tau);
                (
                    path.at(s),
                    Attitude::lerp(*from, *to, s),
                    (PI * tau).sin().powi(2),
                )
            }
        };
        for (dir, f, ph) in &self.tremor {
            // Tremor waxes and wanes slowly (about 0.5 Hz).
            let env = 0.75 + 0.25 * (2.0 * PI * 0.5 * t + ph).sin();
            pos += *dir * (env * (2.0 * PI * f * t + ph).sin());
        }
        let w = |k: usize| (2.0 * PI * self.wobble[k].0 * t + self.wobble[k].1).sin();
        let amp = self.wobble_amp * activity;
        att.heading += amp * w(0);
        att.roll += amp * 0.8 * w(1);
        att.pitch += amp * 0.5 * w(2);
        (pos.into(), att)
    }

    /// Where the glass is at time `t` (`None` between trials' glasses, never in practice).
    pub fn glass(&self, t: f64, hint: &mut usize, trial_hint: &mut usize) -> Option<GlassState> {
        let n = self.glass.len();
        let mut i = (*trial_hint).min(n.saturating_sub(1));
        while i + 1 < n && t >= self.glass[i].1 {
            i += 1;
        }
        *trial_hint = i;
        let &(_, _, from, to, full, heavy) = self.glass.get(i)?;
        let piece = self.piece_at(t, hint);
        let truth = &self.truth[i];
        let centre = if piece.carrying {
            self.hand(t, &mut hint.clone()).0
        } else if t < truth.transport_start {
            from.into()
        } else {
            to.into()
        };
        Some(GlassState {
            centre,
            full,
            heavy,
        })
    }
}

/// The transport's speed profile, its 5 %-of-peak bounds (fractions of the movement) and the
/// movement's whole duration, s; `relative_distance` is to the protocol's median distance.
fn transport_timing<R: Rng>(
    p: &SynthParams,
    traits: &SubjectTraits,
    trial: &Trial,
    relative_distance: f64,
    rng: &mut R,
) -> (Profile, f64, f64, f64) {
    let (careful, heavy) = (trial.careful(), trial.heavy());
    let peak = if careful {
        p.careful_peak_at
    } else {
        p.not_careful_peak_at
    };
    let order = p.profile_order + if careful { p.careful_extra_order } else { 0.0 };
    let total = 2.0 * order;
    let ws = traits.weight_sensitivity;
    let (habit_onset, habit_log_duration) = traits.placement[placement_index(trial)];
    let out_of_slot = trial.start == Start::Shelf;
    let mut a = total * peak;
    let mut b = total - a;
    // Natural variation of the onset and the subject's habit for this placement, then
    // the weight's (subject-scaled) slower lift-off.
    a = (a + p.onset_order_spread * rng.sample::<f64, _>(StandardNormal) + habit_onset).max(1.5);
    if out_of_slot {
        a += p.slot_exit_onset_order;
    } else {
        b += p.slot_entry_offset_order;
    }
    if heavy {
        a += p.heavy_onset_order * ws;
    }
    let profile = Profile::new(a, b);
    let (lo, hi) = profile.threshold_bounds(0.05);
    let median = if careful {
        traits.careful_median_s
    } else {
        traits.not_careful_median_s
    };
    let mut measured =
        median * lognormal(rng, p.trial_spread) * relative_distance.powf(p.distance_exponent);
    // Split the weight effect evenly so the median over both weights stays put.
    let half_ratio = p.heavy_duration_ratio.powf(0.5 * ws);
    measured *= if heavy { half_ratio } else { 1.0 / half_ratio };
    // Level, direction and the subject's placement habit, each split evenly likewise.
    let high = trial.shelf_level == ShelfLevel::High;
    measured *= p
        .high_shelf_duration_ratio
        .powf(if high { 0.5 } else { -0.5 });
    measured *= p
        .into_slot_duration_ratio
        .powf(if out_of_slot { -0.5 } else { 0.5 });
    measured *= habit_log_duration.exp();
    (profile, lo, hi, measured / (hi - lo))
}

/// The transport's way-points from `from` to `to`: up by the lift height, out of and into
/// slots in front of the shelves.
fn transport_way<R: Rng>(
    p: &SynthParams,
    traits: &SubjectTraits,
    trial: &Trial,
    from: Vec3,
    to: Vec3,
    rng: &mut R,
) -> Vec<Vec3> {
    let (careful, heavy) = (trial.careful(), trial.heavy());
    let ws = traits.weight_sensitivity;
    let mut lift = (if careful {
        p.careful_lift_mm
    } else {
        p.lift_mm
    }) + if heavy { p.heavy_lift_mm * ws } else { 0.0 }
        + traits.lift_offset_mm;
    // No one takes the same path twice: the lift height and every via-point vary from
    // trial to trial (drawn only when asked for, so zero spreads change nothing else).
    if p.lift_spread_mm > 0.0 {
        lift += p.lift_spread_mm * rng.sample::<f64, _>(StandardNormal);
    }
    let lift = lift.max(MIN_LIFT_MM);
    let mut via = |at: Vec3| {
        if p.path_spread_mm > 0.0 {
            let d = Vec3::from_fn(|_, _| rng.sample(StandardNormal));
            at + d * p.path_spread_mm
        } else {
            at
        }
    };
    let mut way = vec![from, via(from + Vec3::new(0.0, 0.0, lift))];
    if from[1] > SHELF_FRONT_Y {
        way.push(via(approach(from, lift)));
    }
    if to[1] > SHELF_FRONT_Y {
        way.push(via(approach(to, lift)));
    }
    way.push(via(to + Vec3::new(0.0, 0.0, lift)));
    way.push(to);
    way
}

/// A movement of the empty hand through `way` from `t.0` to `t.1` on the symmetric profile,
/// turning from `attitude.0` to `attitude.1` (the reach and the return).
fn unladen(p: &SynthParams, t: (f64, f64), way: &[Vec3], attitude: (Attitude, Attitude)) -> Piece {
    Piece {
        t0: t.0,
        t1: t.1,
        motion: Motion::Move {
            path: Path::through(way),
            profile: Profile::new(p.profile_order, p.profile_order),
            from: attitude.0,
            to: attitude.1,
        },
        carrying: false,
    }
}

fn hold(t0: f64, t1: f64, at: Vec3, attitude: Attitude) -> Piece {
    Piece {
        t0,
        t1,
        motion: Motion::Hold { at, attitude },
        carrying: false,
    }
}

/// Marker positions (mm, hand frame: forward, left, up, from the grasp point) and the outward
/// normal of the surface each sits on. 1–4: index knuckle, little-finger knuckle, third
/// metacarpal, radial styloid on the watch (the paper's hand markers); 5–15: wrist and the
/// back of the hand and forearm.
pub const MARKER_LAYOUT: [(Vec3, Vec3); MARKERS] = [
    (Vec3::new(-30.0, -28.0, 25.0), Vec3::new(0.3, -1.0, 0.3)),
    (Vec3::new(-40.0, -25.0, -40.0), Vec3::new(0.3, -1.0, -0.2)),
    (Vec3::new(-60.0, -32.0, -5.0), Vec3::new(0.0, -1.0, 0.0)),
    (Vec3::new(-110.0, -15.0, 20.0), Vec3::new(0.0, -0.7, 0.7)),
    (Vec3::new(-115.0, -25.0, -30.0), Vec3::new(0.0, -0.8, -0.5)),
    (Vec3::new(-125.0, -30.0, 5.0), Vec3::new(0.0, -1.0, 0.0)),
    (Vec3::new(-100.0, -33.0, -10.0), Vec3::new(0.0, -1.0, 0.0)),
    (Vec3::new(-25.0, -5.0, 45.0), Vec3::new(0.0, -0.3, 1.0)),
    (Vec3::new(-5.0, -30.0, 28.0), Vec3::new(0.5, -1.0, 0.0)),
    (Vec3::new(-55.0, -10.0, -50.0), Vec3::new(0.0, -0.3, -1.0)),
    (Vec3::new(-160.0, -20.0, 25.0), Vec3::new(0.0, -0.6, 0.8)),
    (Vec3::new(-165.0, -25.0, -30.0), Vec3::new(0.0, -0.8, -0.6)),
    (Vec3::new(-210.0, -35.0, 0.0), Vec3::new(0.0, -1.0, 0.0)),
    (Vec3::new(-215.0, -15.0, 30.0), Vec3::new(0.0, -0.5, 0.9)),
    (Vec3::new(-220.0, -20.0, -35.0), Vec3::new(0.0, -0.6, -0.8)),
];

/// How strongly a point is hidden by the shelves from the Optotrak, 0..1.
pub fn shelf_shadow(p: &SynthParams, x: Vec3) -> f64 {
    let depth = ((x[1] - (SHELF_FRONT_Y - 40.0)) / 110.0).clamp(0.0, 1.0);
    if depth == 0.0 || x[0] < 100.0 || x[0] > 650.0 {
        return 0.0;
    }
    let low_top = Scene::level_z(ShelfLevel::High) - 20.0;
    if x[2] < low_top {
        p.shelf_occlusion * depth
    } else if x[2] < low_top + 330.0 {
        p.upper_shelf_occlusion * depth
    } else {
        0.0
    }
}

/// Samples markers frame by frame, keeping each marker's occlusion state between frames.
pub struct MarkerSampler {
    hidden: [bool; MARKERS],
    noise: Normal<f64>,
    dropout_rate_hz: f64,
    dropout_s: f64,
}

impl MarkerSampler {
    /// A sampler with all markers visible.
    pub fn new(p: &SynthParams) -> MarkerSampler {
        MarkerSampler {
            hidden: [false; MARKERS],
            noise: Normal::new(0.0, p.marker_noise_mm.max(0.0)).expect("sd ≥ 0"),
            dropout_rate_hz: p.dropout_rate_hz,
            dropout_s: p.dropout_s,
        }
    }

    /// The markers of hand pose (`pos`, `att`), `dt` seconds after the previous frame.
    pub fn sample<R: Rng>(
        &mut self,
        p: &SynthParams,
        pos: Point,
        att: &Attitude,
        dt: f64,
        rng: &mut R,
    ) -> MarkerRows {
        let r = att.matrix();
        let sensor = Scene::optotrak();
        let mut out = [[0.0; 4]; MARKERS];
        let pos = Vec3::from(pos);
        for (i, (offset, normal)) in MARKER_LAYOUT.iter().enumerate() {
            let x = pos + r * offset;
            let n = r * normal;
            let to_sensor = sensor - x;
            let facing = n.dot(&to_sensor) / (n.norm() * to_sensor.norm()).max(1e-9);
            let self_hidden = if facing < -0.2 { 0.97 } else { 0.0 };
            let q = shelf_shadow(p, x).max(self_hidden);
            let enter = self.dropout_rate_hz * dt + q * dt / 0.04;
            let leave = (1.0 - q) * dt / self.dropout_s;
            let u: f64 = rng.gen();
            if self.hidden[i] {
                if u < leave.min(1.0) {
                    self.hidden[i] = false;
                }
            } else if u < enter.min(1.0) {
                self.hidden[i] = true;
            }
            out[i] = [
                x[0] + self.noise.sample(rng),
                x[1] + self.noise.sample(rng),
                x[2] + self.noise.sample(rng),
                if self.hidden[i] { 1.0 } else { 0.0 },
            ];
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn minimum_jerk_profile_is_symmetric_with_known_bounds() {
        let pr = Profile::new(2.0, 2.0);
        assert!((pr.progress(0.5) - 0.5).abs() < 1e-6);
        // Minimum jerk: s(τ) = 10τ³ − 15τ⁴ + 6τ⁵.
        for tau in [0.1f64, 0.3, 0.7] {
            let want = 10.0 * tau * tau * tau - 15.0 * tau.powi(4) + 6.0 * tau.powi(5);
            assert!((pr.progress(tau) - want).abs() < 1e-4, "{tau}");
        }
        let (lo, hi) = pr.threshold_bounds(0.05);
        assert!(
            (lo - 0.0593).abs() < 0.004 && (hi - 0.9407).abs() < 0.004,
            "{lo} {hi}"
        );
    }

    #[test]
    fn paths_pass_their_ends_and_are_arc_length() {
        let path = Path::through(&[
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(0.0, 0.0, 50.0),
            Vec3::new(300.0, 0.0, 50.0),
            Vec3::new(300.0, 0.0, 0.0),
        ]);
        assert_eq!(path.at(0.0), Vec3::new(0.0, 0.0, 0.0));
        assert_eq!(path.at(1.0), Vec3::new(300.0, 0.0, 0.0));
        assert!(path.length() > 400.0 && path.length() < 450.0);
        let a = path.at(0.25);
        let b = path.at(0.5);
        assert!(((b - a).norm() - 0.25 * path.length()).abs() < 0.1 * path.length());
    }

    #[test]
    fn quantiles() {
        assert!(normal_quantile(0.5).abs() < 1e-9);
        assert!((normal_quantile(0.975) - 1.959964).abs() < 1e-5);
        assert!((normal_quantile(0.01) + 2.326348).abs() < 1e-5);
    }

    #[test]
    fn subject_medians_sit_on_the_parameters() {
        let p = SynthParams::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let s = draw_subjects(&p, 15, &mut rng);
        let mut nc: Vec<f64> = s
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != 7)
            .map(|(_, t)| t.not_careful_median_s)
            .collect();
        nc.push(s[7].not_careful_median_s);
        nc.sort_by(f64::total_cmp);
        assert!((nc[7] - 1.47).abs() < 1e-9, "{nc:?}");
        assert_eq!(s[7].not_careful_median_s, 2.04);
        assert!(s
            .iter()
            .all(|t| t.careful_median_s > t.not_careful_median_s));
    }
}
