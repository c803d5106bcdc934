//! The core's one error type. Every variant about a file names it, so that a message reaching an
//! animator or a log says which file and what is wrong with it.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A WAV that cannot be decoded: corrupt, truncated, empty, or not a WAV at all.
    #[error("{}: not a usable WAV file: {reason}", path.display())]
    Wav { path: PathBuf, reason: String },
    /// A file of one of our formats (or an input format) with bad content.
    #[error("{}: {reason}", path.display())]
    Format { path: PathBuf, reason: String },
    /// Bad arguments or data not tied to a single file.
    #[error("{0}")]
    Invalid(String),
    /// Training stopped because its caller asked (see `nets::Progress::stop`); says where.
    #[error("training stopped at {0}")]
    Stopped(String),
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
}

impl Error {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
    pub fn wav(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Error::Wav {
            path: path.into(),
            reason: reason.into(),
        }
    }
    pub fn format(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Error::Format {
            path: path.into(),
            reason: reason.into(),
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;
