//! The archive's errors: each names the store or file, the object, and what to do.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum ArchiveError {
    #[error("{uri}: {message}")]
    Uri { uri: String, message: String },
    #[error("{store}: {message}")]
    Store { store: String, message: String },
    #[error("{store}: {key}: {message}")]
    Object {
        store: String,
        key: String,
        message: String,
    },
    #[error("{path}: {message}")]
    File { path: PathBuf, message: String },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("catalog {path}: {message}")]
    Catalog { path: PathBuf, message: String },
    #[error("{0}")]
    Other(String),
}

impl ArchiveError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        ArchiveError::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn file(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        ArchiveError::File {
            path: path.into(),
            message: message.into(),
        }
    }
}
