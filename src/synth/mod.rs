//! Synthetic experiments that follow the real protocol: N subjects × the 80-trial table, each
//! trial a key press, reach, grasp, transport between the scale and a shelf slot, release and
//! return, recorded as the real set-up would record it.
//!
//! Output: **one session folder per subject** (`<out>/subject_01`, …), because the method is
//! evaluated leave-one-subject-out and the published dataset is organised per subject. Each
//! holds the dumper folders `mocap/` (Bottles of 60 or 45 values at 100 Hz), `keys/` (one
//! Bottle `key <n>` per press), optionally `camera/` (320×240 frames, about 22 a second), and
//! `session.toml` with the trial table, the ground truth of every trial's phases and every
//! parameter ([`params::SynthParams`]) and the seed, so the session can be made again exactly.
//!
//! Subjects run in parallel (one thread per core); the output does not depend on the thread
//! count. Cost measured in release on the shared 2-core machine (`cargo bench --bench synth`):
//! the full 15 subjects × 80 trials without camera (≈ 7 400 s of recording, 820 MB of text)
//! take about 11 s. The camera costs about 0.1 ms per render, and the default 20 ms exposure
//! renders five sub-frames per stored frame; a full 15-subject camera session stores about
//! 164 000 frames: 296 s of CPU (187 s on 2 cores) and 4.6 GB as JPEG, about ten times that as
//! PPM, so use `--trials` or a few `--subjects` for camera work.

pub mod camera;
pub mod motion;
pub mod params;

pub mod timing;

use crate::experiment::markers::{MarkerLayout, OPTOTRAK_MISSING};
use crate::experiment::ports::{CAMERA_PORT, KEYS_PORT, MOCAP_PORT};
use crate::experiment::protocol::{self, Protocol};
use crate::session::dumper::{DumpError, DumpOptions, DumpType, DumpWriter};
use crate::session::format::{
    SessionError, SessionFile, Source, StreamEntry, StreamKind, FORMAT_VERSION,
};
use motion::{MarkerSampler, SubjectTraits, Timeline};
use params::SynthParams;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use yarp_proto::bottle::{Bottle, Value};
use yarp_proto::floattext::FloatText;
use yarp_proto::stamp::Stamp;

/// What to synthesise.
#[derive(Clone, Debug)]
pub struct SynthConfig {
    /// Number of subjects (1-based numbering).
    pub subjects: u32,
    /// Seed of the whole experiment.
    pub seed: u64,
    /// Camera frames: `None` for no camera, else the dumper type (PPM, PNG or JPEG files).
    pub camera: Option<DumpType>,
    /// The trial table (possibly a selection of the standard one).
    pub protocol: Protocol,
    /// Effect sizes and constants.
    pub params: SynthParams,
}

impl SynthConfig {
    /// The standard experiment: 15 subjects, all 80 trials, default parameters, no camera.
    pub fn standard(seed: u64) -> SynthConfig {
        SynthConfig {
            subjects: 15,
            seed,
            camera: None,
            protocol: Protocol::standard(),
            params: SynthParams::default(),
        }
    }
}

/// What was written for one subject.
#[derive(Clone, Debug, PartialEq)]
pub struct SubjectReport {
    /// Subject number.
    pub subject: u32,
    /// The session folder.
    pub dir: PathBuf,
    /// Marker frames stored.
    pub mocap_frames: u64,
    /// Camera frames stored.
    pub camera_frames: u64,
    /// Key presses stored.
    pub key_presses: u64,
    /// Length of the recording in seconds.
    pub duration_s: f64,
    /// Median not-careful transport duration of the experimental trials, seconds, between the
    /// 5 %-of-peak bounds (what segmentation measures; [`SessionFile::median_transport_s`]).
    pub not_careful_median_s: Option<f64>,
    /// The same for the careful transports.
    pub careful_median_s: Option<f64>,
}

/// Why synthesis failed.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// Bad parameters.
    #[error("synthetic parameters: {0}")]
    Params(String),
    /// Writing a dumper folder failed.
    #[error(transparent)]
    Dump(#[from] DumpError),
    /// Writing `session.toml` failed.
    #[error(transparent)]
    Session(#[from] SessionError),
    /// The output folder is not usable.
    #[error("{}: {detail}", path.display())]
    Output {
        /// The folder.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
}

/// A seed for one purpose of one subject, derived from the experiment seed.
fn sub_seed(seed: u64, subject: u32, purpose: u64) -> u64 {
    let mut h = seed
        ^ (subject as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ purpose.wrapping_mul(0xD1B5_4A32_D192_ED03);
    h ^= h >> 33;
    h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h ^ (h >> 33)
}

/// The traits of every subject of an experiment.
pub fn subject_traits(cfg: &SynthConfig) -> Vec<SubjectTraits> {
    let mut rng = ChaCha8Rng::seed_from_u64(sub_seed(cfg.seed, 0, 0));
    motion::draw_subjects(&cfg.params, cfg.subjects, &mut rng)
}

/// The folder of a subject's session under `out`.
pub fn subject_dir(out: &Path, subject: u32) -> PathBuf {
    out.join(format!("subject_{subject:02}"))
}

/// Synthesises every subject into `out` (one session folder each).
pub fn synthesize(cfg: &SynthConfig, out: &Path) -> Result<Vec<SubjectReport>, SynthError> {
    cfg.params.validate().map_err(SynthError::Params)?;
    if cfg.subjects == 0 || cfg.subjects > 999 {
        return Err(SynthError::Params(format!(
            "{} subjects: expected 1..=999",
            cfg.subjects
        )));
    }
    if cfg.protocol.trials.is_empty() {
        return Err(SynthError::Params("no trials selected".into()));
    }
    let traits = subject_traits(cfg);
    // Subjects are independent (each has its own seeds), so they run on all cores; the result
    // does not depend on the number of threads.
    use rayon::prelude::*;
    (1..=cfg.subjects)
        .into_par_iter()
        .map(|s| synthesize_subject(cfg, s, &traits[s as usize - 1], out))
        .collect()
}

/// `dir`, created, unless it exists and is not empty.
fn empty_dir(dir: PathBuf) -> Result<PathBuf, SynthError> {
    if dir.exists()
        && std::fs::read_dir(&dir)
            .map(|mut d| d.next().is_some())
            .unwrap_or(true)
    {
        return Err(SynthError::Output {
            path: dir,
            detail: "already exists and is not empty; choose another --out".into(),
        });
    }
    std::fs::create_dir_all(&dir).map_err(|e| SynthError::Output {
        path: dir.clone(),
        detail: e.to_string(),
    })?;
    Ok(dir)
}

/// The streams a synthetic session records: MoCap, keys and, when asked for, the camera.
fn stream_entries(cfg: &SynthConfig) -> Vec<StreamEntry> {
    let p = &cfg.params;
    let mut streams = vec![
        StreamEntry {
            port: MOCAP_PORT.into(),
            folder: "mocap".into(),
            kind: StreamKind::Mocap,
            layout: Some(p.layout),
            rate_hz: Some(p.mocap.rate_hz),
        },
        StreamEntry {
            port: KEYS_PORT.into(),
            folder: "keys".into(),
            kind: StreamKind::Keys,
            layout: None,
            rate_hz: None,
        },
    ];
    if cfg.camera.is_some() {
        streams.push(StreamEntry {
            port: CAMERA_PORT.into(),
            folder: "camera".into(),
            kind: StreamKind::Camera,
            layout: None,
            rate_hz: Some(p.camera.rate_hz),
        });
    }
    streams
}

/// Synthesises one subject's session into `subject_dir(out, subject)`.
pub fn synthesize_subject(
    cfg: &SynthConfig,
    subject: u32,
    traits: &SubjectTraits,
    out: &Path,
) -> Result<SubjectReport, SynthError> {
    let p = &cfg.params;
    let dir = empty_dir(subject_dir(out, subject))?;

    let start = p.start_time + (subject as f64 - 1.0) * 3600.0;
    let mut plan_rng = ChaCha8Rng::seed_from_u64(sub_seed(cfg.seed, subject, 1));
    let timeline = Timeline::plan(p, traits, &cfg.protocol.trials, start + 1.0, &mut plan_rng);
    let end = timeline.end + 1.0;

    let window = Window {
        cfg,
        subject,
        tl: &timeline,
        start,
        end,
        dir: &dir,
    };
    let mocap_frames = write_mocap(&window)?;
    let key_presses = write_keys(&window)?;
    let camera_frames = match cfg.camera {
        Some(kind) => write_camera(&window, kind)?,
        None => 0,
    };

    let streams = stream_entries(cfg);
    let trials = cfg
        .protocol
        .trials
        .iter()
        .zip(&timeline.truth)
        .map(|(t, g)| protocol::Trial {
            truth: Some(*g),
            ..t.clone()
        })
        .collect::<Vec<_>>();
    let file = SessionFile {
        format: FORMAT_VERSION,
        subject: Some(subject),
        labels_known: true,
        source: Source::Synth {
            seed: cfg.seed,
            subjects: cfg.subjects,
            params: p.to_table(),
        },
        streams,
        trials,
    };
    file.write(&dir)?;

    Ok(SubjectReport {
        subject,
        dir,
        mocap_frames,
        camera_frames,
        key_presses,
        duration_s: end - start,
        not_careful_median_s: file.median_transport_s(protocol::Carefulness::NC),
        careful_median_s: file.median_transport_s(protocol::Carefulness::C),
    })
}

/// One subject's recording window: what every stream writer needs.
struct Window<'a> {
    cfg: &'a SynthConfig,
    subject: u32,
    tl: &'a Timeline,
    start: f64,
    end: f64,
    dir: &'a Path,
}

impl Window<'_> {
    /// The subject's random stream for one purpose (see [`sub_seed`]).
    fn rng(&self, purpose: u64) -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(sub_seed(self.cfg.seed, self.subject, purpose))
    }

    /// Opens the dumper folder `folder`, logging the connection from `port` half a second
    /// before the window starts.
    fn open(&self, folder: &str, port: &str, opts: DumpOptions) -> Result<DumpWriter, SynthError> {
        let mut w = DumpWriter::create_at(&self.dir.join(folder), opts)?;
        w.connection(self.start - 0.5, port, true)?;
        Ok(w)
    }

    /// Logs the disconnection from `port` half a second after the window and closes the folder.
    fn close(&self, mut w: DumpWriter, port: &str) -> Result<(), SynthError> {
        w.connection(self.end + 0.5, port, false)?;
        w.finish()?;
        Ok(())
    }
}

fn write_mocap(win: &Window) -> Result<u64, SynthError> {
    let (p, tl) = (&win.cfg.params, win.tl);
    let mut w = win.open("mocap", MOCAP_PORT, DumpOptions::bottles())?;
    // A generated session is read far more often than it is compared byte for byte with a real
    // dumper: the shortest exact floats make it ~20 % smaller and twice as fast to read.
    w.set_float_text(FloatText::Shortest);
    let mut tick_rng = win.rng(2);
    let mut marker_rng = win.rng(3);
    let mut sampler = MarkerSampler::new(p);
    let dt = 1.0 / p.mocap.rate_hz;
    let mut hint = 0usize;
    let mut stored = 0u64;
    let mut values = Vec::with_capacity(60);
    for tick in timing::TickSource::new(p.mocap, win.start, win.end, &mut tick_rng) {
        let (pos, att) = tl.hand(tick.acquired, &mut hint);
        let rows = sampler.sample(p, pos, &att, dt, &mut marker_rng);
        if tick.dropped {
            continue;
        }
        values.clear();
        for m in &rows {
            let hidden = m[3] != 0.0;
            match p.layout {
                MarkerLayout::XyzVisible => {
                    if hidden {
                        values.extend_from_slice(&[
                            OPTOTRAK_MISSING,
                            OPTOTRAK_MISSING,
                            OPTOTRAK_MISSING,
                            1.0,
                        ]);
                    } else {
                        values.extend_from_slice(m);
                    }
                }
                MarkerLayout::XyzNan => {
                    if hidden {
                        values.extend_from_slice(&[f64::NAN; 3]);
                    } else {
                        values.extend_from_slice(&m[..3]);
                    }
                }
            }
        }
        w.write_values(
            Some(Stamp::new(tick.count, tick.stamp)),
            tick.received,
            &values,
        )?;
        stored += 1;
    }
    win.close(w, MOCAP_PORT)?;
    Ok(stored)
}

fn write_keys(win: &Window) -> Result<u64, SynthError> {
    let (p, tl) = (&win.cfg.params, win.tl);
    let mut w = win.open("keys", KEYS_PORT, DumpOptions::bottles())?;
    let mut rng = win.rng(4);
    let mut presses: Vec<f64> = tl.truth.iter().map(|g| g.key_press).collect();
    if let Some(last) = tl.truth.last() {
        presses.push(last.next_key_press);
    }
    let jitter = rand_distr::Normal::new(0.0, p.keys.jitter_s.max(0.0))
        .map_err(|e| SynthError::Params(e.to_string()))?;
    for (n, t) in presses.iter().enumerate() {
        use rand::Rng;
        use rand_distr::Distribution;
        let sent = t + f64::abs(jitter.sample(&mut rng));
        let stamp = sent + p.keys.clock_offset_s;
        let received = sent + 2e-4 + p.keys.latency_s * rng.gen_range(0.5..1.5);
        let b = Bottle(vec![
            Value::String("key".into()),
            Value::Int32(n as i32 + 1),
        ]);
        w.write_bottle(Some(Stamp::new(n as i32, stamp)), received, &b)?;
    }
    win.close(w, KEYS_PORT)?;
    Ok(presses.len() as u64)
}

fn write_camera(win: &Window, kind: DumpType) -> Result<u64, SynthError> {
    let (p, tl) = (&win.cfg.params, win.tl);
    let opts = DumpOptions {
        kind,
        ..DumpOptions::images()
    };
    let mut w = win.open("camera", CAMERA_PORT, opts)?;
    let mut rng = win.rng(5);
    let mut noise_rng = win.rng(7);
    let renderer = camera::CameraRenderer::new(sub_seed(win.cfg.seed, win.subject, 6));
    let mut sensor = camera::Sensor::new(p.camera_noise_sd);
    let offsets = camera::Sensor::sample_offsets(p.camera_exposure_s);
    let mut frame = camera::CameraRenderer::new_frame();
    // One set of search hints per sub-frame instant, so that each moves forward in time.
    let mut hints = vec![(0usize, 0usize, 0usize); offsets.len()];
    let mut views = Vec::with_capacity(offsets.len());
    let mut stored = 0u64;
    for tick in timing::TickSource::new(p.camera, win.start, win.end, &mut rng) {
        if tick.dropped {
            continue;
        }
        views.clear();
        for (&offset, (hint, glass_hint, trial_hint)) in offsets.iter().zip(&mut hints) {
            let t = tick.acquired - offset;
            let (grasp, attitude) = tl.hand(t, hint);
            let glass = tl.glass(t, glass_hint, trial_hint);
            views.push(camera::View {
                grasp,
                attitude,
                glass,
            });
        }
        sensor.expose(&renderer, &views, noise_rng.gen(), &mut frame);
        w.write_image(
            Some(Stamp::new(tick.count, tick.stamp)),
            tick.received,
            &frame,
        )?;
        stored += 1;
    }
    win.close(w, CAMERA_PORT)?;
    Ok(stored)
}
