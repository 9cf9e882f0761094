//! Evaluation of recorded sessions above the pipeline: every trial through the live paths and the
//! offline rule ([`run`]), the distributions `careful segment-report` prints ([`summary`]), and
//! the service's answers to a replayed session scored against its truth ([`online`]).
//!
//! Nothing here segments by itself: the numbers come from [`crate::pipeline`], the code the
//! service and the demo run.

pub mod online;
pub mod run;
pub mod summary;

pub use run::{
    evaluate_subject, run_session, subject_folders, trial_series, EvalError, EvalParams,
    OnlineBounds, Refusal, SourceResult, TrialResult, TrialView,
};
pub use summary::{summarise, Excluded, SessionEvaluation, SourceSummary, Stats};

use std::path::Path;

/// Runs every subject folder of `dir` (see [`subject_folders`]), subjects in parallel, and
/// summarises.
pub fn evaluate_session(dir: &Path, params: &EvalParams) -> Result<SessionEvaluation, EvalError> {
    Ok(summarise(run_session(dir, params)?))
}
