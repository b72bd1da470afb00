//! What can stop a replay of a session file: its own module so that both the file driver
//! (`engine`) and the session reader (`session`) use it without importing each other.

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("{0}")]
    Registry(#[from] crate::registry::RegistryError),
    #[error("{0}")]
    Detect(#[from] crate::detect::DetectError),
    #[error("{0}")]
    Write(#[from] schemas::writer::WriteError),
    #[error("{0}")]
    Runtime(#[from] crate::onnx_runtime::RuntimeError),
    #[error("{0}")]
    Relate(#[from] crate::relate::RelateError),
    #[error("{0}")]
    Model(#[from] crate::onnx_model::ModelError),
    #[error("{0}")]
    Annotations(#[from] crate::annotations::AnnotationError),
    #[error("{0}")]
    Load(#[from] crate::models::LoadError),
    #[error("pipeline {path}: {message}")]
    Pipeline { path: String, message: String },
    #[error("session {path}: {message}")]
    Session { path: String, message: String },
    #[error("session {path}, frame {frame} of camera {camera}: {message}")]
    Frame {
        path: String,
        camera: String,
        frame: u64,
        message: String,
    },
}
