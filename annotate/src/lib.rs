//! The annotation layer: ground truth that refers to a session id. Importers map the files
//! people already have (COCO, YOLO, MOT, ETH/UCY, CVAT, relation and 3D pose tables) onto a
//! session's frames; exporters write a session's annotations back out for labelling tools;
//! the validator checks a layer or a source file against its session.

pub mod export;
pub mod formats;
pub mod import;
pub mod model;
pub mod session_frames;
pub mod validate;
mod video_frames;

pub use model::{Annotations, FrameAnnotations};

use schemas::layer::{layer_record, Layer};
use std::collections::BTreeMap;

/// The metadata entries that mark an annotation layer for `session_id`.
pub fn layer_entries(session_id: &str, name: &str) -> BTreeMap<String, String> {
    layer_record(
        Layer::Annotations,
        &[
            ("session_id", session_id.to_string()),
            ("name", name.to_string()),
        ],
    )
}

/// A problem in an input file, with where it is.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    pub file: String,
    /// 1-based line (or record number for formats without lines), when known.
    pub line: Option<usize>,
    pub message: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.line {
            Some(l) => write!(f, "{}:{l}: {}", self.file, self.message),
            None => write!(f, "{}: {}", self.file, self.message),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum AnnotateError {
    /// Every problem found, so a user fixes them all in one go.
    #[error("{} problem(s); nothing was written:\n{}", .0.len(), .0.iter().map(|p| format!("  {p}")).collect::<Vec<_>>().join("\n"))]
    Problems(Vec<Problem>),
    #[error("{0}")]
    Session(String),
    #[error("{0}")]
    Usage(String),
    /// An export that failed, with the directory it was writing.
    #[error("exporting to {dir}")]
    Export {
        dir: String,
        source: Box<AnnotateError>,
    },
    #[error("{0}")]
    Write(#[from] schemas::writer::WriteError),
    #[error("cannot read {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
}

#[cfg(test)]
mod tests {
    #[test]
    fn annotation_layer_names_its_session() {
        let m = super::layer_entries("abc", "gt");
        assert_eq!(m.get("layer").map(String::as_str), Some("annotations"));
        assert_eq!(m.get("session_id").map(String::as_str), Some("abc"));
    }
}
