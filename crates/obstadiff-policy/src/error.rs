//! The error type of the policy crate.

use std::path::PathBuf;

/// Result with the policy [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What went wrong while building, training, saving or running a policy.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A configuration value is out of range or inconsistent.
    #[error("policy config: {0}")]
    Config(String),
    /// Training data or an observation has the wrong shape or content.
    #[error("data: {0}")]
    Data(String),
    /// A checkpoint was made with a different configuration than the one asked for.
    #[error("checkpoint {} does not match the config: {mismatch}", path.display())]
    ConfigMismatch { path: PathBuf, mismatch: String },
    /// A checkpoint file is unreadable or incomplete.
    #[error("checkpoint {}: {message}", path.display())]
    Checkpoint { path: PathBuf, message: String },
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// An error of the core crate (poses, sampler, atomic writes).
    #[error(transparent)]
    Core(#[from] obstadiff_core::Error),
}

impl Error {
    pub(crate) fn checkpoint(path: impl Into<PathBuf>, message: impl ToString) -> Self {
        Error::Checkpoint {
            path: path.into(),
            message: message.to_string(),
        }
    }

    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}
