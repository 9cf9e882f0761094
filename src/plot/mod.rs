//! Plots, drawn with `plotters` to SVG or PNG (by the output's extension):
//!
//! - [`trial`]: a trial as the paper's Fig. 3, hand speed from MoCap and optical flow over time,
//!   its phases shaded and its transport bounds marked (`careful plot trial`);
//! - [`answers`]: what the service answered during a trial, read back from a recording of
//!   `/careful/prediction:o`: P(careful) and P(heavy) over time per source, the partials as a
//!   line, the early and final answers as marks, the true and online transport bounds
//!   (`careful plot answers`).
//!
//! [`figure`] holds what both share: the font, the colours and the two outputs.

pub mod answers;
pub mod figure;
pub mod trial;

pub use trial::{read_trial_csv, SourcePlot, SpeedSeries, TrialPlot, TrialSeries};

/// Why a plot could not be read or drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// A CSV line that does not follow the format.
    #[error("{file}:{line}: {what}")]
    Csv {
        /// The file (as given).
        file: String,
        /// Line number, from 1.
        line: usize,
        /// What is wrong.
        what: String,
    },
    /// A recording that cannot be read, or a message in it that is not a Prediction (the
    /// message names the file, line and field).
    #[error("{0}")]
    Recording(String),
    /// The session given for the truth cannot be read.
    #[error("{0}")]
    Session(String),
    /// The trials asked for are not in the recording.
    #[error("{0}")]
    NoTrial(String),
    /// Nothing to draw.
    #[error("{0}: no samples of either source")]
    Empty(String),
    /// An output name whose extension is neither `.svg` nor `.png`.
    #[error("output {0}: extension must be .svg or .png")]
    OutputKind(String),
    /// A figure size too small to draw in, or too large to allocate.
    #[error("size {0}")]
    Size(String),
    /// No font for the text (how to install one is in the message).
    #[error("{0}")]
    Font(String),
    /// plotters failed to draw.
    #[error("drawing: {0}")]
    Draw(String),
    /// Reading or writing a file.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: String,
        /// The error.
        source: std::io::Error,
    },
    /// OpenCV failed to encode or write the PNG.
    #[error("PNG output: {0}")]
    OpenCv(#[from] opencv::Error),
}
