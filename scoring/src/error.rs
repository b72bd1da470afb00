//! The scoring library's one error type.

/// Why a layer could not be scored, a state not encoded or decoded, or a table not written.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A metric refused a value, two states would not merge, or a table write failed.
    #[error(transparent)]
    Metrics(#[from] metrics::Error),
    /// Encoded state bytes that are not a state of this library.
    #[error("not an encoded scoring state: {0}")]
    Encoding(String),
    /// An encoded state of another format version.
    #[error("scoring state of format version {found}; this build reads version {expected}")]
    Version { found: u64, expected: u64 },
    /// Layers that cannot be scored together (named in the message).
    #[error("{0}")]
    Input(String),
    /// A layer file that could not be read.
    #[error("reading {path}")]
    Read {
        path: String,
        #[source]
        source: annotate::AnnotateError,
    },
    /// An input that could not be hashed for a manifest.
    #[error(transparent)]
    Audit(#[from] audit::AuditError),
    /// A file of an output directory that could not be written.
    #[error("writing into {dir}")]
    Write {
        dir: String,
        #[source]
        source: std::io::Error,
    },
    /// A summary that would not serialize.
    #[error("serializing a summary: {0}")]
    Json(#[from] serde_json::Error),
    /// A folder for the tables could not be made.
    #[error("creating {dir}: {source}")]
    Io {
        dir: String,
        #[source]
        source: std::io::Error,
    },
}

pub type Result<T> = std::result::Result<T, Error>;
