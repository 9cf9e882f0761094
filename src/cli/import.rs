//! `careful import`: the published Multi-modal Objects Manipulation Dataset → sessions.

use crate::session::import::{import, ImportPlan};
use clap::Args;
use std::path::PathBuf;

/// Arguments of `careful import`.
#[derive(Args, Debug)]
pub struct ImportArgs {
    /// Folder of MoCap CSV files, one sub-folder per subject, one file per trial.
    #[arg(long)]
    pub mocap: PathBuf,
    /// Folder of the cameras' dumper folders, one sub-folder per subject (`cam_0` = iCub).
    #[arg(long)]
    pub cameras: Option<PathBuf>,
    /// The trial table (`trial-sequence.csv`).
    #[arg(long)]
    pub trials: PathBuf,
    /// Where the sessions go (`subject_NN/` each).
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `careful import`.
pub fn run(args: &ImportArgs) -> anyhow::Result<()> {
    let plan = ImportPlan {
        mocap: args.mocap.clone(),
        cameras: args.cameras.clone(),
        trials: args.trials.clone(),
        out: args.out.clone(),
    };
    for r in import(&plan)? {
        let cams: Vec<String> = r
            .camera_frames
            .iter()
            .map(|(k, n)| format!("cam_{k}: {n}"))
            .collect();
        println!(
            "subject {:2}: {} trials, {} marker frames, cameras [{}] → {}",
            r.subject,
            r.trials,
            r.mocap_frames,
            cams.join(", "),
            r.dir.display()
        );
    }
    Ok(())
}
