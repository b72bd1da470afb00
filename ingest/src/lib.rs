//! Ingest: camera recordings into session MCAP files. A video file (anything OpenCV's
//! VideoCapture opens) is decoded and re-encoded to JPEG; a folder of JPEG/PNG frames is
//! kept byte for byte. Several inputs (one per camera) merge into one session, frames in
//! time order, with the site's metadata and every source file's sha256.

pub mod folder;
pub mod image_header;
pub mod session;
pub mod site;
pub mod video;

pub use session::{ingest, write_session, IngestOptions, IngestResult, InputSpec, SessionSpec};

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum IngestError {
    #[error("{0}")]
    Site(#[from] site::SiteError),
    #[error("input {path}: {message}")]
    Input { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    Frame { path: PathBuf, message: String },
    #[error("{0}")]
    Usage(String),
    #[error("{0}")]
    Write(#[from] schemas::writer::WriteError),
}

/// One camera frame, ready to archive.
#[derive(Debug)]
pub struct Frame {
    /// Time since the start of the source, nanoseconds.
    pub offset_ns: u64,
    pub data: Vec<u8>,
    /// "jpeg", "png" or "webp", as foxglove.CompressedImage names formats.
    pub format: &'static str,
    pub width: u32,
    pub height: u32,
    /// Where the frame came from, for error messages: a file path or "video.mp4 frame 12".
    pub origin: String,
    /// Robot telemetry at the frame's time (a simulator's arms), written beside the frame.
    pub telemetry: Vec<schemas::proto::RobotState>,
}

/// A camera's stream of frames. Sources run on their own thread during ingest (reading,
/// hashing or decoding ahead of the writer), hence `Send`.
pub trait FrameSource: Send {
    fn camera(&self) -> &str;
    /// Expected number of frames, for the progress bar.
    fn len_hint(&self) -> Option<u64>;
    fn next_frame(&mut self) -> Option<Result<Frame, IngestError>>;
    /// Provenance of the source, complete once every frame has been read.
    fn source_file(&self) -> schemas::proto::SourceFile;
    /// For image folders, the `sha256sum`-style manifest of every frame file.
    fn manifest(&self) -> Option<&str> {
        None
    }
}
