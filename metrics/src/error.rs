//! The library's one error type. Input errors name the file and the record, so that the
//! command line can print them as they are.

use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read or written.
    #[error("{file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    /// A file's content is wrong; `what` names the record (e.g. `annotation 17 (id 903): ...`).
    #[error("{file}: {what}")]
    Input { file: String, what: String },
    /// A value handed to a metric is unusable (NaN, negative size, mismatched shapes...).
    #[error("{0}")]
    Invalid(String),
    /// Two states cannot be merged (different parameters, or the same key twice).
    #[error("cannot merge metric states: {0}")]
    Merge(String),
    /// Writing a Parquet report failed.
    #[error("{file}: writing Parquet: {what}")]
    Report { file: String, what: String },
}

pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    pub fn io(file: &Path, source: std::io::Error) -> Self {
        Error::Io {
            file: file.display().to_string(),
            source,
        }
    }

    pub fn input(file: &Path, what: impl Into<String>) -> Self {
        Error::Input {
            file: file.display().to_string(),
            what: what.into(),
        }
    }

    /// Attaches a file name to an `Invalid` error raised while reading that file.
    pub fn in_file(self, file: &Path) -> Self {
        match self {
            Error::Invalid(what) => Error::input(file, what),
            other => other,
        }
    }
}

/// Rejects NaN and infinities with a message naming the value.
pub fn finite(v: f64, what: &str) -> Result<f64> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(Error::Invalid(format!("{what} is not finite ({v})")))
    }
}
