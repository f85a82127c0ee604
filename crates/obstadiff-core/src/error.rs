//! The one error type of the core crate: every public function returns it instead of panicking.

use std::path::PathBuf;

/// Result with the core [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What went wrong, with enough context to name the offending input.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A pose vector was not 7 finite numbers with a non-zero quaternion.
    #[error("invalid pose: {0}")]
    InvalidPose(String),
    /// An array or image had the wrong size.
    #[error("wrong shape for {what}: expected {expected}, got {got}")]
    Shape {
        what: String,
        expected: String,
        got: String,
    },
    /// An image or list that must not be empty was empty.
    #[error("{0} is empty")]
    Empty(String),
    /// A bounding box was inverted, not finite, or not inside the image.
    #[error("invalid box {bbox:?} for a {width}×{height} image: {reason}")]
    InvalidBox {
        bbox: [f32; 4],
        width: u32,
        height: u32,
        reason: &'static str,
    },
    /// A value outside its allowed range (a parameter, a label, a NaN).
    #[error("invalid value: {0}")]
    InvalidValue(String),
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A file was read but its content is not what it should be.
    #[error("{}: {message}", path.display())]
    Parse { path: PathBuf, message: String },
    /// A configuration key or override is wrong.
    #[error("config: {0}")]
    Config(String),
}

impl Error {
    pub(crate) fn shape(
        what: impl Into<String>,
        expected: impl ToString,
        got: impl ToString,
    ) -> Self {
        Error::Shape {
            what: what.into(),
            expected: expected.to_string(),
            got: got.to_string(),
        }
    }

    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn parse(path: impl Into<PathBuf>, message: impl ToString) -> Self {
        Error::Parse {
            path: path.into(),
            message: message.to_string(),
        }
    }
}
