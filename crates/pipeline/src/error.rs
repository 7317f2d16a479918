//! The pipeline's error type (one enum per layer; the I/O layer has [`crate::io::IoError`]).

/// Why a pipeline stage could not run.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The cloud is too small to segment.
    #[error("the cloud has {points} points; at least {min} are needed")]
    TooFewPoints {
        /// Points in the cloud.
        points: usize,
        /// The minimum.
        min: usize,
    },
    /// A parameter is out of range.
    #[error("{0}")]
    InvalidParams(String),
    /// The geometry does not allow the stage (flat, zero extent, nothing visible).
    #[error("{0}")]
    Degenerate(String),
    /// The prompt mask cannot be used.
    #[error("prompt mask: {0}")]
    Prompt(String),
    /// A view could not be segmented.
    #[error("segmenting view {view}: {message}")]
    Segmenter {
        /// The view.
        view: usize,
        /// What the segmenter said.
        message: String,
    },
    /// The caller cancelled the run.
    #[error("cancelled")]
    Cancelled,
}

/// Result alias of the pipeline.
pub type Result<T> = std::result::Result<T, Error>;
