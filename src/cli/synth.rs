//! `careful synth`: writes synthetic sessions that follow the real protocol.

use crate::experiment::markers::MarkerLayout;
use crate::experiment::protocol::{parse_selection, Protocol};
use crate::session::dumper::DumpType;
use crate::synth::params::SynthParams;
use crate::synth::{synthesize, SubjectReport, SynthConfig};
use clap::{Args, ValueEnum};
use std::path::PathBuf;
use std::time::Instant;

/// Image files for the camera stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum CameraFormat {
    /// Binary PPM, as `yarpdatadumper --type image` (230 KB a frame).
    Ppm,
    /// PNG, as `--type image_png`.
    Png,
    /// JPEG, as `--type image_jpg`.
    Jpg,
}

/// Arguments of `careful synth`.
#[derive(Args, Debug)]
pub struct SynthArgs {
    /// Number of subjects.
    #[arg(long, default_value_t = 15)]
    pub subjects: u32,
    /// Output folder; one session folder per subject is made inside (`subject_01`, …).
    #[arg(long, required_unless_present = "print_params")]
    pub out: Option<PathBuf>,
    /// Seed of the whole experiment.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Also render the iCub camera (320×240; about 22 frames/s arrive, see `--print-params`).
    #[arg(long)]
    pub camera: bool,
    /// File format of camera frames.
    #[arg(long, value_enum, default_value_t = CameraFormat::Ppm)]
    pub camera_format: CameraFormat,
    /// Trials to run, e.g. `17-24,40` (default: all 80).
    #[arg(long)]
    pub trials: Option<String>,
    /// A trial table to use instead of the standard one.
    #[arg(long)]
    pub trial_table: Option<PathBuf>,
    /// Write 15 × (x y z) with NaN for occluded markers instead of 15 × (x y z visible).
    #[arg(long)]
    pub nan_layout: bool,
    /// A TOML file of `SynthParams` fields overriding the defaults (see `--print-params`).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Print the parameters (defaults, or as overridden) as TOML and exit.
    #[arg(long)]
    pub print_params: bool,
}

/// The line `careful synth` prints for a subject. The transport medians are those of the
/// experimental trials between the 5 %-of-peak-speed bounds, as the paper and the offline
/// segmentation measure them (not from the moment the glass leaves rest, which is longer).
pub fn subject_line(r: &SubjectReport) -> String {
    let median = |m: Option<f64>| m.map_or_else(|| "–".to_string(), |s| format!("{s:.2} s"));
    format!(
        "subject {:2}: {} marker frames, {} camera frames, {} key presses, {:.0} s; median transport (5 % bounds, trials 17–80) NC {}, C {} → {}",
        r.subject,
        r.mocap_frames,
        r.camera_frames,
        r.key_presses,
        r.duration_s,
        median(r.not_careful_median_s),
        median(r.careful_median_s),
        r.dir.display()
    )
}

/// Runs `careful synth`.
pub fn run(args: &SynthArgs) -> anyhow::Result<()> {
    let mut params = match &args.params {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            toml::from_str::<SynthParams>(&text)
                .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?
        }
        None => SynthParams::default(),
    };
    if args.nan_layout {
        params.layout = MarkerLayout::XyzNan;
    }
    if args.print_params {
        print!("{}", toml::to_string(&params)?);
        return Ok(());
    }
    let out = args
        .out
        .as_ref()
        .ok_or_else(|| anyhow::anyhow!("--out is required"))?;
    let mut protocol = match &args.trial_table {
        Some(path) => Protocol::read(path)?,
        None => Protocol::standard(),
    };
    if let Some(sel) = &args.trials {
        let numbers = parse_selection(sel).map_err(|e| anyhow::anyhow!("--trials: {e}"))?;
        protocol = protocol.select(&numbers);
    }
    let cfg = SynthConfig {
        subjects: args.subjects,
        seed: args.seed,
        camera: args.camera.then_some(match args.camera_format {
            CameraFormat::Ppm => DumpType::Image,
            CameraFormat::Png => DumpType::ImagePng,
            CameraFormat::Jpg => DumpType::ImageJpg,
        }),
        protocol,
        params,
    };
    let began = Instant::now();
    let reports = synthesize(&cfg, out)?;
    let wall = began.elapsed().as_secs_f64();
    let recorded: f64 = reports.iter().map(|r| r.duration_s).sum();
    for r in &reports {
        println!("{}", subject_line(r));
    }
    println!(
        "{} subjects, {:.0} s of recording in {:.1} s ({:.0}× real time)",
        reports.len(),
        recorded,
        wall,
        recorded / wall.max(1e-9)
    );
    Ok(())
}
