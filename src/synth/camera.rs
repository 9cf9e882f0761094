//! The iCub camera's view of a synthetic trial: 320×240 RGB from a fixed viewpoint across the
//! table, facing the person. A static textured background (wall, table, shelves, torso) and a
//! textured arm, hand and glass projected from the 3-D trajectory, so that dense optical flow
//! has texture to track and sees motion only where the arm and glass move.
//!
//! Rendering is plain pixel loops over each shape's bounding box into a caller-owned image; no
//! allocation per frame.

use super::motion::{Attitude, GlassState, Point, Scene, Vec3, TABLE_Z};
use yarp_proto::image::{Image, PixelCode};

/// Frame width in pixels.
pub const WIDTH: u32 = 320;
/// Frame height in pixels.
pub const HEIGHT: u32 = 240;

const TILE: usize = 64;

/// A pinhole camera.
#[derive(Clone, Copy, Debug)]
pub struct Pinhole {
    centre: Vec3,
    fwd: Vec3,
    right: Vec3,
    up: Vec3,
    focal: f64,
}

/// `a` scaled to length 1 (a zero vector stays near zero rather than dividing by 0).
fn unit(a: Vec3) -> Vec3 {
    a / a.norm().max(1e-12)
}

impl Pinhole {
    /// The robot's eye: across the table, looking back at the person's workspace.
    pub fn icub() -> Pinhole {
        let centre = Vec3::new(0.0, 1500.0, 1150.0);
        let target = Vec3::new(0.0, 350.0, 880.0);
        let fwd = unit(target - centre);
        let right = unit(fwd.cross(&Vec3::z()));
        let up = right.cross(&fwd);
        Pinhole {
            centre,
            fwd,
            right,
            up,
            focal: 240.0,
        }
    }

    /// Pixel coordinates and depth (mm) of a scene point; `None` behind the camera.
    pub fn project(&self, p: Vec3) -> Option<(f64, f64, f64)> {
        let d = p - self.centre;
        let z = d.dot(&self.fwd);
        if z < 50.0 {
            return None;
        }
        let u = WIDTH as f64 / 2.0 + self.focal * d.dot(&self.right) / z;
        let v = HEIGHT as f64 / 2.0 - self.focal * d.dot(&self.up) / z;
        Some((u, v, z))
    }
}

/// A deterministic hash of integer coordinates to 0..1.
fn hash(x: i64, y: i64, seed: u64) -> f64 {
    let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ seed;
    h ^= h >> 31;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 29;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Smooth value noise at (x, y) with lattice spacing `cell`.
fn value_noise(x: f64, y: f64, cell: f64, seed: u64) -> f64 {
    let (gx, gy) = (x / cell, y / cell);
    let (ix, iy) = (gx.floor() as i64, gy.floor() as i64);
    let (fx, fy) = (gx - ix as f64, gy - iy as f64);
    let s = |t: f64| t * t * (3.0 - 2.0 * t);
    let (sx, sy) = (s(fx), s(fy));
    let a = hash(ix, iy, seed) * (1.0 - sx) + hash(ix + 1, iy, seed) * sx;
    let b = hash(ix, iy + 1, seed) * (1.0 - sx) + hash(ix + 1, iy + 1, seed) * sx;
    a * (1.0 - sy) + b * sy
}

fn fractal(x: f64, y: f64, seed: u64) -> f64 {
    0.5 * value_noise(x, y, 16.0, seed)
        + 0.3 * value_noise(x, y, 6.0, seed ^ 1)
        + 0.2 * value_noise(x, y, 2.5, seed ^ 2)
}

/// A wrapping 64×64 RGB texture tile.
struct Tile(Vec<[u8; 3]>);

impl Tile {
    fn new(seed: u64, base: [f64; 3], contrast: f64, stripes: f64) -> Tile {
        let mut v = Vec::with_capacity(TILE * TILE);
        for y in 0..TILE {
            for x in 0..TILE {
                // The tile repeats with a visible seam; that is harmless, as the seam moves with
                // the surface like the rest of the texture.
                let n = fractal(x as f64, y as f64, seed) * 0.7
                    + 0.3 * hash(x as i64, y as i64, seed ^ 7);
                let st = if stripes > 0.0 {
                    0.5 + 0.5
                        * (2.0 * std::f64::consts::PI * x as f64 / TILE as f64 * stripes).sin()
                } else {
                    0.5
                };
                let k = 1.0 + contrast * (n - 0.5) + 0.25 * contrast * (st - 0.5);
                v.push([
                    (base[0] * k).clamp(0.0, 255.0) as u8,
                    (base[1] * k).clamp(0.0, 255.0) as u8,
                    (base[2] * k).clamp(0.0, 255.0) as u8,
                ]);
            }
        }
        Tile(v)
    }

    #[inline]
    fn at(&self, u: f64, v: f64) -> [u8; 3] {
        let x = (u.floor() as i64).rem_euclid(TILE as i64) as usize;
        let y = (v.floor() as i64).rem_euclid(TILE as i64) as usize;
        self.0[y * TILE + x]
    }
}

/// What the camera sees at one instant.
#[derive(Clone, Copy, Debug)]
pub struct View {
    /// Grasp point of the hand, mm.
    pub grasp: Point,
    /// Hand attitude.
    pub attitude: Attitude,
    /// The glass, if on the table.
    pub glass: Option<GlassState>,
}

/// Renders frames; owns the static background and the texture tiles.
pub struct CameraRenderer {
    cam: Pinhole,
    background: Vec<u8>,
    sleeve: Tile,
    skin: Tile,
    glass_tile: Tile,
}

impl CameraRenderer {
    /// A renderer whose textures depend on `seed`.
    pub fn new(seed: u64) -> CameraRenderer {
        let cam = Pinhole::icub();
        let mut r = CameraRenderer {
            cam,
            background: vec![0; (WIDTH * HEIGHT * 3) as usize],
            sleeve: Tile::new(seed ^ 0x51, [70.0, 90.0, 150.0], 0.9, 3.0),
            skin: Tile::new(seed ^ 0x52, [205.0, 160.0, 130.0], 0.6, 0.0),
            glass_tile: Tile::new(seed ^ 0x53, [190.0, 205.0, 215.0], 0.5, 2.0),
        };
        r.paint_background(seed);
        r
    }

    /// A new black frame of the right size and format.
    pub fn new_frame() -> Image {
        Image::new(PixelCode::RGB, WIDTH, HEIGHT).expect("rgb is a known format")
    }

    fn paint_background(&mut self, seed: u64) {
        let (w, h) = (WIDTH as usize, HEIGHT as usize);
        // The table's far edge (on the person's side) as an image row.
        let table_row = self
            .cam
            .project(Vec3::new(0.0, 0.0, TABLE_Z))
            .map(|p| p.1)
            .unwrap_or(h as f64 * 0.6);
        for y in 0..h {
            for x in 0..w {
                let (xf, yf) = (x as f64, y as f64);
                let px = if yf > table_row {
                    let n = fractal(xf * 1.5, yf * 0.4, seed ^ 0x11);
                    [150.0 + 70.0 * n, 110.0 + 50.0 * n, 70.0 + 30.0 * n]
                } else {
                    let n = fractal(xf, yf, seed ^ 0x12);
                    [120.0 + 90.0 * n, 125.0 + 85.0 * n, 115.0 + 80.0 * n]
                };
                let i = (y * w + x) * 3;
                for (dst, v) in self.background[i..i + 3].iter_mut().zip(px) {
                    *dst = v.clamp(0.0, 255.0) as u8;
                }
            }
        }
        // The person's torso behind the table, static.
        let torso = [
            Vec3::new(-180.0, -200.0, TABLE_Z),
            Vec3::new(180.0, -200.0, TABLE_Z + 520.0),
        ];
        self.fill_box(torso[0], torso[1], seed ^ 0x13, [90.0, 60.0, 60.0]);
        // Shelves: two boards per shelf, on the person's left and right.
        for (x0, x1) in [(-600.0, -140.0), (140.0, 600.0)] {
            for z in [TABLE_Z + 20.0, TABLE_Z + 320.0, TABLE_Z + 620.0] {
                self.fill_box(
                    Vec3::new(x0, 600.0, z),
                    Vec3::new(x1, 600.0, z + 20.0),
                    seed ^ 0x14,
                    [120.0, 80.0, 40.0],
                );
            }
            for x in [x0, x1] {
                self.fill_box(
                    Vec3::new(x - 10.0, 600.0, TABLE_Z),
                    Vec3::new(x + 10.0, 600.0, TABLE_Z + 640.0),
                    seed ^ 0x15,
                    [110.0, 75.0, 35.0],
                );
            }
        }
        // The scale.
        let s = Scene::scale();
        self.fill_box(
            Vec3::new(s[0] - 90.0, s[1], TABLE_Z),
            Vec3::new(s[0] + 90.0, s[1], TABLE_Z + 35.0),
            seed ^ 0x16,
            [60.0, 60.0, 65.0],
        );
    }

    /// Fills the image rectangle spanned by two scene points with a noise texture.
    fn fill_box(&mut self, a: Vec3, b: Vec3, seed: u64, base: [f64; 3]) {
        let (Some(pa), Some(pb)) = (self.cam.project(a), self.cam.project(b)) else {
            return;
        };
        let (x0, x1) = (
            pa.0.min(pb.0).max(0.0) as usize,
            (pa.0.max(pb.0).min(WIDTH as f64 - 1.0)) as usize,
        );
        let (y0, y1) = (
            pa.1.min(pb.1).max(0.0) as usize,
            (pa.1.max(pb.1).min(HEIGHT as f64 - 1.0)) as usize,
        );
        for y in y0..=y1 {
            for x in x0..=x1 {
                let n = 0.7 + 0.6 * fractal(x as f64 * 2.0, y as f64 * 2.0, seed);
                let i = (y * WIDTH as usize + x) * 3;
                for (dst, b) in self.background[i..i + 3].iter_mut().zip(base) {
                    *dst = (b * n).clamp(0.0, 255.0) as u8;
                }
            }
        }
    }

    /// Renders `view` into `frame` (an `rgb` 320×240 image from [`CameraRenderer::new_frame`]).
    pub fn render(&self, view: &View, frame: &mut Image) {
        debug_assert_eq!(
            (frame.width, frame.height, frame.code),
            (WIDTH, HEIGHT, PixelCode::RGB)
        );
        let stride = frame.stride();
        let row = WIDTH as usize * 3;
        for y in 0..HEIGHT as usize {
            frame.data[y * stride..y * stride + row]
                .copy_from_slice(&self.background[y * row..(y + 1) * row]);
        }
        let r = view.attitude.matrix();
        let grasp = Vec3::from(view.grasp);
        let at = |v: Vec3| grasp + r * v;
        let palm = at(Vec3::new(-50.0, -15.0, 0.0));
        let wrist = at(Vec3::new(-120.0, -15.0, 0.0));
        let shoulder = Scene::shoulder();
        let elbow = elbow(shoulder, wrist);
        if let Some(g) = view.glass {
            self.draw_glass(frame, &g);
        }
        self.draw_limb(frame, shoulder, elbow, 55.0, 45.0, &self.sleeve);
        self.draw_limb(frame, elbow, wrist, 42.0, 32.0, &self.sleeve);
        self.draw_hand(frame, palm, r * Vec3::x(), r * Vec3::z());
    }

    /// A tapered capsule between two scene points, textured along its axis.
    fn draw_limb(&self, frame: &mut Image, a: Vec3, b: Vec3, ra: f64, rb: f64, tile: &Tile) {
        let (Some(pa), Some(pb)) = (self.cam.project(a), self.cam.project(b)) else {
            return;
        };
        let (ra, rb) = (ra * self.cam.focal / pa.2, rb * self.cam.focal / pb.2);
        let (dx, dy) = (pb.0 - pa.0, pb.1 - pa.1);
        let len2 = (dx * dx + dy * dy).max(1e-9);
        let len = len2.sqrt();
        let length_mm = (b - a).norm();
        let rmax = ra.max(rb);
        let bbox = bounds(
            pa.0.min(pb.0) - rmax,
            pa.0.max(pb.0) + rmax,
            pa.1.min(pb.1) - rmax,
            pa.1.max(pb.1) + rmax,
        );
        let Some((x0, x1, y0, y1)) = bbox else { return };
        let stride = frame.stride();
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (px, py) = (x as f64 + 0.5 - pa.0, y as f64 + 0.5 - pa.1);
                let t = ((px * dx + py * dy) / len2).clamp(0.0, 1.0);
                let d = (px * dy - py * dx) / len;
                let (cx, cy) = (px - t * dx, py - t * dy);
                let dist = (cx * cx + cy * cy).sqrt();
                let rad = ra + (rb - ra) * t;
                if dist > rad {
                    continue;
                }
                let across = d / rad;
                let texel = tile.at(t * length_mm / 4.0, (across + 1.0) * 16.0);
                let shade = 1.0 - 0.45 * across * across;
                put(frame, stride, x, y, texel, shade);
            }
        }
    }

    /// The hand: an ellipse in the plane of its forward and up axes.
    fn draw_hand(&self, frame: &mut Image, palm: Vec3, fwd: Vec3, up: Vec3) {
        let Some(c) = self.cam.project(palm) else {
            return;
        };
        let axis = |v: Vec3, len: f64| {
            self.cam
                .project(palm + v * len)
                .map(|p| (p.0 - c.0, p.1 - c.1))
        };
        let (Some(mut e1), Some(mut e2)) = (axis(fwd, 55.0), axis(up, 42.0)) else {
            return;
        };
        let min_r = 18.0 * self.cam.focal / c.2;
        for e in [&mut e1, &mut e2] {
            let n = (e.0 * e.0 + e.1 * e.1).sqrt();
            if n < min_r {
                let k = if n > 1e-6 { min_r / n } else { 0.0 };
                *e = if k > 0.0 {
                    (e.0 * k, e.1 * k)
                } else {
                    (min_r, 0.0)
                };
            }
        }
        let det = e1.0 * e2.1 - e1.1 * e2.0;
        if det.abs() < 1e-3 {
            e2 = (-e1.1, e1.0);
        }
        let det = e1.0 * e2.1 - e1.1 * e2.0;
        let ext = (e1.0.abs() + e2.0.abs()).max(e1.1.abs() + e2.1.abs());
        let Some((x0, x1, y0, y1)) = bounds(c.0 - ext, c.0 + ext, c.1 - ext, c.1 + ext) else {
            return;
        };
        let stride = frame.stride();
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (px, py) = (x as f64 + 0.5 - c.0, y as f64 + 0.5 - c.1);
                let al = (px * e2.1 - py * e2.0) / det;
                let be = (e1.0 * py - e1.1 * px) / det;
                let r2 = al * al + be * be;
                if r2 > 1.0 {
                    continue;
                }
                let texel = self.skin.at(al * 24.0 + 32.0, be * 24.0 + 32.0);
                put(frame, stride, x, y, texel, 1.0 - 0.35 * r2);
            }
        }
    }

    /// The glass: an upright cylinder's silhouette, with water when full.
    fn draw_glass(&self, frame: &mut Image, g: &GlassState) {
        let centre = Vec3::from(g.centre);
        let top = centre + Vec3::new(0.0, 0.0, 55.0);
        let bottom = centre - Vec3::new(0.0, 0.0, 55.0);
        let (Some(pt), Some(pb)) = (self.cam.project(top), self.cam.project(bottom)) else {
            return;
        };
        let half = 36.0 * self.cam.focal / pt.2;
        let Some((x0, x1, y0, y1)) = bounds(
            pt.0.min(pb.0) - half,
            pt.0.max(pb.0) + half,
            pt.1.min(pb.1),
            pt.1.max(pb.1),
        ) else {
            return;
        };
        let height = (pb.1 - pt.1).max(1.0);
        let stride = frame.stride();
        for y in y0..=y1 {
            let vf = (y as f64 + 0.5 - pt.1) / height;
            let cx = pt.0 + (pb.0 - pt.0) * vf;
            for x in x0..=x1 {
                let uf = (x as f64 + 0.5 - cx) / half;
                if uf.abs() > 1.0 || !(0.0..=1.0).contains(&vf) {
                    continue;
                }
                let mut texel = self.glass_tile.at((uf + 1.0) * 20.0, vf * 64.0);
                if g.full && vf > 0.08 {
                    texel = [texel[0] / 2, texel[1] / 2 + 30, texel[2].saturating_add(40)];
                }
                // The heavy glass looks like the light one: the weight must come from the motion
                // alone. (A darker base drawn here once let the flow CNN-LSTM reach 68.9 % on
                // weight, against the paper's 54.5.)
                put(frame, stride, x, y, texel, 1.0 - 0.3 * uf * uf);
            }
        }
    }
}

/// The camera's sensor: integrates the rendered scene over the exposure and adds noise, so
/// that the flow sees what a real camera gives it (blurred fast movements, noisy still pixels)
/// rather than perfect instants.
pub struct Sensor {
    noise_sd: f64,
    sub: Image,
    sum: Vec<u16>,
}

/// Longest stretch of the exposure one sub-frame stands for, seconds.
const SUB_FRAME_S: f64 = 0.004;
/// Most sub-frames per exposure (a longer exposure is sampled more coarsely).
const MAX_SUB_FRAMES: usize = 8;

impl Sensor {
    /// A sensor with noise of standard deviation `noise_sd` grey levels per pixel and channel.
    pub fn new(noise_sd: f64) -> Sensor {
        Sensor {
            noise_sd: noise_sd.max(0.0),
            sub: CameraRenderer::new_frame(),
            sum: vec![0; (WIDTH * HEIGHT * 3) as usize],
        }
    }

    /// The instants (seconds before the frame's acquisition, oldest first) at which an
    /// exposure of `exposure_s` is sampled: the middles of equal sub-intervals.
    pub fn sample_offsets(exposure_s: f64) -> Vec<f64> {
        let exposure_s = exposure_s.max(0.0);
        let steps = ((exposure_s / SUB_FRAME_S).ceil() as usize).clamp(1, MAX_SUB_FRAMES);
        (0..steps)
            .map(|k| exposure_s * (1.0 - (k as f64 + 0.5) / steps as f64))
            .collect()
    }

    /// Renders `views` (the scene at [`Sensor::sample_offsets`], oldest first) into `frame` as
    /// their mean, then adds the sensor noise drawn from `noise_seed` (one seed per frame).
    pub fn expose(
        &mut self,
        renderer: &CameraRenderer,
        views: &[View],
        noise_seed: u64,
        frame: &mut Image,
    ) {
        let row = WIDTH as usize * 3;
        match views {
            [] => return,
            [only] => renderer.render(only, frame),
            _ => {
                self.sum.iter_mut().for_each(|v| *v = 0);
                for view in views {
                    renderer.render(view, &mut self.sub);
                    let stride = self.sub.stride();
                    for y in 0..HEIGHT as usize {
                        let src = &self.sub.data[y * stride..y * stride + row];
                        for (acc, &v) in self.sum[y * row..(y + 1) * row].iter_mut().zip(src) {
                            *acc += u16::from(v);
                        }
                    }
                }
                let n = views.len() as u16;
                let stride = frame.stride();
                for y in 0..HEIGHT as usize {
                    let dst = &mut frame.data[y * stride..y * stride + row];
                    for (d, &acc) in dst.iter_mut().zip(&self.sum[y * row..(y + 1) * row]) {
                        *d = ((acc + n / 2) / n) as u8;
                    }
                }
            }
        }
        if self.noise_sd > 0.0 {
            add_noise(frame, self.noise_sd, noise_seed);
        }
    }
}

/// Adds zero-mean noise of standard deviation `sd` to every channel of `frame`, drawn from
/// `seed` (Irwin–Hall: the sum of four uniforms, close to a Gaussian and cheap).
fn add_noise(frame: &mut Image, sd: f64, seed: u64) {
    // sqrt(12 / 4): four uniforms on 0..1 have variance 1/3.
    let k = sd * 3f64.sqrt() / 65536.0;
    for (i, px) in frame.data.iter_mut().enumerate() {
        let mut h = seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        h ^= h >> 30;
        h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h ^= h >> 27;
        h = h.wrapping_mul(0x94D0_49BB_1331_11EB);
        h ^= h >> 31;
        let s = (h & 0xFFFF) + ((h >> 16) & 0xFFFF) + ((h >> 32) & 0xFFFF) + (h >> 48);
        let n = (s as f64 - 2.0 * 65535.0) * k;
        *px = (f64::from(*px) + n).round().clamp(0.0, 255.0) as u8;
    }
}

/// The elbow of a two-link arm (upper arm 300 mm, forearm 270 mm), hanging down and out.
fn elbow(shoulder: Vec3, wrist: Vec3) -> Vec3 {
    let (l1, l2) = (300.0, 270.0);
    let d = wrist - shoulder;
    let dist = d.norm().clamp(40.0, l1 + l2 - 1.0);
    let dir = unit(d);
    let along = (l1 * l1 - l2 * l2 + dist * dist) / (2.0 * dist);
    let h = (l1 * l1 - along * along).max(0.0).sqrt();
    // The elbow bends toward down-and-right, orthogonal to the shoulder–wrist line.
    let pole = Vec3::new(0.6, 0.0, -1.0);
    let perp = unit(pole - dir * pole.dot(&dir));
    shoulder + dir * along + perp * h
}

/// Clips a pixel rectangle to the frame; `None` when it lies outside.
fn bounds(x0: f64, x1: f64, y0: f64, y1: f64) -> Option<(usize, usize, usize, usize)> {
    let (w, h) = (WIDTH as f64 - 1.0, HEIGHT as f64 - 1.0);
    if !(x0.is_finite() && x1.is_finite() && y0.is_finite() && y1.is_finite())
        || x1 < 0.0
        || y1 < 0.0
        || x0 > w
        || y0 > h
    {
        return None;
    }
    Some((
        x0.max(0.0) as usize,
        x1.min(w) as usize,
        y0.max(0.0) as usize,
        y1.min(h) as usize,
    ))
}

#[inline]
fn put(frame: &mut Image, stride: usize, x: usize, y: usize, texel: [u8; 3], shade: f64) {
    let i = y * stride + x * 3;
    let s = shade.clamp(0.0, 1.0);
    frame.data[i] = (texel[0] as f64 * s) as u8;
    frame.data[i + 1] = (texel[1] as f64 * s) as u8;
    frame.data[i + 2] = (texel[2] as f64 * s) as u8;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(grasp: Vec3) -> View {
        let grasp = grasp.into();
        View {
            grasp,
            attitude: Attitude {
                heading: 1.6,
                pitch: 0.0,
                roll: 0.0,
            },
            glass: Some(GlassState {
                centre: grasp,
                full: true,
                heavy: false,
            }),
        }
    }

    #[test]
    fn the_heavy_glass_looks_like_the_light_one_and_the_full_one_does_not() {
        let r = CameraRenderer::new(1);
        let frame = |full: bool, heavy: bool| {
            let mut v = view(Scene::scale());
            v.glass = Some(GlassState {
                centre: v.grasp,
                full,
                heavy,
            });
            let mut f = CameraRenderer::new_frame();
            r.render(&v, &mut f);
            f.data
        };
        for full in [false, true] {
            assert!(frame(full, true) == frame(full, false), "full {full}");
        }
        assert!(
            frame(true, false) != frame(false, false),
            "the water is visible"
        );
    }

    #[test]
    fn the_sensor_noise_has_the_asked_spread_and_changes_with_every_frame() {
        let r = CameraRenderer::new(1);
        let v = view(Scene::scale());
        let mut clean = CameraRenderer::new_frame();
        r.render(&v, &mut clean);
        let mut sensor = Sensor::new(4.0);
        let mut a = CameraRenderer::new_frame();
        let mut b = CameraRenderer::new_frame();
        sensor.expose(&r, &[v], 11, &mut a);
        sensor.expose(&r, &[v], 12, &mut b);
        // Away from saturation the difference to the clean frame is the noise itself.
        let d: Vec<f64> = a
            .data
            .iter()
            .zip(&clean.data)
            .filter(|(_, &c)| (20..=235).contains(&c))
            .map(|(&n, &c)| f64::from(n) - f64::from(c))
            .collect();
        let mean = d.iter().sum::<f64>() / d.len() as f64;
        let sd = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / d.len() as f64).sqrt();
        assert!(mean.abs() < 0.05, "zero mean: {mean}");
        assert!((sd - 4.0).abs() < 0.1, "sd {sd}");
        assert!(a.data != b.data, "new noise in every frame");
        let mut again = CameraRenderer::new_frame();
        sensor.expose(&r, &[v], 11, &mut again);
        assert!(again.data == a.data, "the same seed gives the same frame");
    }

    #[test]
    fn a_long_exposure_blurs_a_moving_hand_and_an_instant_does_not() {
        assert_eq!(Sensor::sample_offsets(0.0), vec![0.0]);
        let offsets = Sensor::sample_offsets(0.02);
        assert_eq!(offsets.len(), 5);
        assert!((offsets[0] - 0.018).abs() < 1e-12 && (offsets[4] - 0.002).abs() < 1e-12);
        let r = CameraRenderer::new(1);
        let (from, to) = (Scene::scale(), Vec3::new(60.0, 380.0, 835.0));
        let views: Vec<View> = (0..5)
            .map(|k| {
                let f = k as f64 / 4.0;
                view(from + (to - from) * f)
            })
            .collect();
        let mut sensor = Sensor::new(0.0);
        let mut blurred = CameraRenderer::new_frame();
        sensor.expose(&r, &views, 0, &mut blurred);
        let instants: Vec<Vec<u8>> = views
            .iter()
            .map(|v| {
                let mut f = CameraRenderer::new_frame();
                r.render(v, &mut f);
                f.data.to_vec()
            })
            .collect();
        let mut one = CameraRenderer::new_frame();
        sensor.expose(&r, &views[..1], 0, &mut one);
        assert!(
            one.data[..] == instants[0][..],
            "one view and no noise: the plain render"
        );
        // Where the hand passed, the blurred frame is neither the first nor the last instant;
        // the still background is untouched.
        let (mut between, mut moved) = (0, 0);
        for (i, &b) in blurred.data.iter().enumerate() {
            let (s, e) = (instants[0][i], instants[4][i]);
            if instants.iter().all(|f| f[i] == s) {
                assert_eq!(b, s, "still pixels stay");
            } else {
                moved += 1;
                between += usize::from(b != s && b != e);
            }
        }
        assert!(moved > 100, "{moved}");
        assert!(
            between * 2 > moved,
            "blurred: {between} of {moved} moving values in between"
        );
    }

    #[test]
    fn the_workspace_is_in_view() {
        let cam = Pinhole::icub();
        for p in [
            Scene::scale(),
            Scene::rest(),
            Vec3::new(480.0, 690.0, 815.0),
            Vec3::new(-480.0, 690.0, 1115.0),
        ] {
            let (u, v, _) = cam.project(p).unwrap();
            assert!(
                (0.0..320.0).contains(&u) && (0.0..240.0).contains(&v),
                "{p:?} → {u} {v}"
            );
        }
        // Facing the person: their right (+x) appears on the image's left.
        assert!(cam.project(Vec3::new(300.0, 400.0, 800.0)).unwrap().0 < 160.0);
    }

    #[test]
    fn moving_the_hand_changes_only_pixels_near_it() {
        let r = CameraRenderer::new(1);
        let mut a = CameraRenderer::new_frame();
        let mut b = CameraRenderer::new_frame();
        r.render(&view(Scene::scale()), &mut a);
        r.render(&view(Vec3::new(20.0, 380.0, 835.0)), &mut b);
        let changed = a.data.iter().zip(&b.data).filter(|(x, y)| x != y).count();
        assert!(changed > 100, "the hand moved in the image: {changed}");
        assert!(
            changed < a.data.len() / 4,
            "the background stays: {changed}"
        );
        // Textured: many distinct values in the frame.
        let mut seen = [false; 256];
        a.data.iter().for_each(|&v| seen[v as usize] = true);
        assert!(seen.iter().filter(|&&s| s).count() > 100);
    }
}
