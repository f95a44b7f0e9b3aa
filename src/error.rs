//! The library's one error type. Every variant carries what a user needs to
//! find the problem: the file, the place in it, what was expected and what
//! was found.

use std::path::PathBuf;

/// Result alias used across the library.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Where in an input a problem was found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Location {
    /// A 1-based line of a text file.
    Line(usize),
    /// A byte offset into a binary file (or binary payload).
    Byte(u64),
    /// A 0-based element index (vertex, face, point).
    Element {
        /// Kind of element ("vertex", "face", "point").
        kind: &'static str,
        /// 0-based index.
        index: usize,
    },
    /// The header of a file.
    Header,
}

impl std::fmt::Display for Location {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Location::Line(l) => write!(f, "line {l}"),
            Location::Byte(b) => write!(f, "byte {b}"),
            Location::Element { kind, index } => write!(f, "{kind} {index}"),
            Location::Header => write!(f, "header"),
        }
    }
}

/// Errors of the scantag library.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An I/O operation on a named file failed.
    ///
    /// The message already holds the I/O error, so it is not also given as
    /// [`std::error::Error::source`] (a field named `source` would be):
    /// `anyhow`'s `{:#}` would print it twice.
    #[error("{}: {error}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        error: std::io::Error,
    },
    /// A file's content is malformed.
    #[error("{}: {location}: {message}", path.display())]
    Parse {
        /// The file (or a pseudo-path such as `<memory>`).
        path: PathBuf,
        /// Where the problem is.
        location: Location,
        /// What is wrong.
        message: String,
    },
    /// The file's extension or header names a format we do not read.
    #[error("{}: unsupported format: {message}", path.display())]
    UnsupportedFormat {
        /// The file.
        path: PathBuf,
        /// What is unsupported.
        message: String,
    },
    /// A parameter is outside its valid range.
    #[error("invalid parameter `{name}`: {message}")]
    InvalidParameter {
        /// Parameter name as the user spells it.
        name: &'static str,
        /// Why it is invalid.
        message: String,
    },
    /// A model folder is missing a file, or its ONNX graphs disagree with
    /// its `model.json`, or inference failed.
    #[error("model {}: {message}", path.display())]
    Model {
        /// The model folder or file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A remote service (a `scantag serve` daemon) failed or refused a request.
    #[error("{url}: {message}")]
    Remote {
        /// The request URL.
        url: String,
        /// HTTP status and the service's message, or the transport error.
        message: String,
    },
    /// A device answered, but not as the protocol says (a refused command,
    /// no answer within the handshake timeout, an unexpected frame, a link
    /// that dropped mid-handshake). I/O errors of the link itself stay
    /// [`Error::Io`].
    #[error("{}: protocol: {message}", device.display())]
    Protocol {
        /// The device path.
        device: PathBuf,
        /// What the device did.
        message: String,
    },
    /// One sensor of several (a booth) failed; `error` is its own error,
    /// kept typed. As with [`Error::Io`], the message already holds it, so
    /// it is not also the [`std::error::Error::source`].
    #[error("sensor `{sensor}`: {error}")]
    Sensor {
        /// The sensor's id.
        sensor: String,
        /// What the sensor's source failed with.
        error: Box<Error>,
    },
    /// The input is valid but the operation cannot be applied to it.
    #[error("{operation}: {message}")]
    Unprocessable {
        /// The operation ("voxel_downsample", ...).
        operation: &'static str,
        /// Why.
        message: String,
    },
}

impl Error {
    /// Builds a [`Error::Parse`].
    pub fn parse(path: impl Into<PathBuf>, location: Location, message: impl Into<String>) -> Self {
        Error::Parse {
            path: path.into(),
            location,
            message: message.into(),
        }
    }

    /// Builds a [`Error::Io`].
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            error: source,
        }
    }

    /// Builds a [`Error::InvalidParameter`].
    pub fn invalid(name: &'static str, message: impl Into<String>) -> Self {
        Error::InvalidParameter {
            name,
            message: message.into(),
        }
    }
}
