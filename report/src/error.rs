//! Errors of the report. Every variant names the file (or directory) it is about, and the
//! column where one is missing or of the wrong type, so a message alone says what to fix.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{}: {what} directory does not exist", path.display())]
    MissingDir { path: PathBuf, what: &'static str },

    #[error("{}: not a directory (expected a {what} directory)", path.display())]
    NotADir { path: PathBuf, what: &'static str },

    #[error(
        "{}: no run in this metrics directory (neither {file} nor <run>/{file})",
        path.display()
    )]
    NoRuns { path: PathBuf, file: &'static str },

    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },

    #[error("{}: not a readable Parquet file: {source}", path.display())]
    Parquet {
        path: PathBuf,
        source: parquet::errors::ParquetError,
    },

    #[error("{}: cannot decode Parquet data: {source}", path.display())]
    Arrow {
        path: PathBuf,
        source: arrow::error::ArrowError,
    },

    #[error("{}: missing column `{column}`", path.display())]
    MissingColumn { path: PathBuf, column: String },

    #[error(
        "{}: column `{column}` has type {found}, expected {expected}",
        path.display()
    )]
    ColumnType {
        path: PathBuf,
        column: String,
        expected: &'static str,
        found: String,
    },

    #[error("{}: column `{column}` row {row}: null where a value is required", path.display())]
    Null {
        path: PathBuf,
        column: String,
        row: usize,
    },

    #[error("{}: not a valid manifest: {source}", path.display())]
    Manifest {
        path: PathBuf,
        source: serde_json::Error,
    },
}

impl ReportError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        ReportError::Io {
            path: path.into(),
            source,
        }
    }
}
