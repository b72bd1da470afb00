//! Ingest: camera recordings into session MCAP files. A video file (anything OpenCV's
//! VideoCapture opens) is decoded and re-encoded to JPEG; a folder of JPEG/PNG frames is
//! kept byte for byte. Several inputs (one per camera) merge into one session, frames in
//! time order, with the site's metadata and every source file's sha256.

pub mod export;
pub mod folder;
pub mod framing;
pub mod image_header;
pub mod passthrough;
pub mod session;
pub mod site;
pub mod video;

pub use passthrough::VideoPolicy;
pub use session::{ingest, write_session, IngestOptions, IngestResult, InputSpec, SessionSpec};

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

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
    /// The image is `data[image_at..]`; a source may leave room before it
    /// (`framing::HEAD_ROOM`) so the writer frames it without copying.
    pub data: Vec<u8>,
    pub image_at: usize,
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
    /// Where the writer hands frame buffers back once written, if the source reuses them.
    fn buffers(&self) -> Option<Arc<BufferPool>> {
        None
    }
    /// The `sitecap.video.<camera>` metadata record of a video source: how its stream was
    /// stored, its parameters and keyframe index.
    fn video_metadata(&self) -> Option<std::collections::BTreeMap<String, String>> {
        None
    }
    /// A problem to report once every frame has been read (a truncated file's lost frames).
    fn finished(&self) -> Option<String> {
        None
    }
}

/// Frame buffers going round between a source and the writer. Reading each frame into a
/// fresh allocation cost a page fault and a zeroed page per 4 KiB, a tenth of ingest's time
/// on 1080p folders (docs/decisions.md); a buffer that comes back is already mapped.
#[derive(Debug, Default)]
pub struct BufferPool {
    free: Mutex<Vec<Vec<u8>>>,
}

impl BufferPool {
    /// Buffers kept: the frames in flight between reader and writer, and a few more.
    const KEEP: usize = 16;

    /// An empty buffer, with the capacity of a frame that went before if there is one.
    pub fn take(&self) -> Vec<u8> {
        match self.free.lock() {
            Ok(mut free) => free.pop().unwrap_or_default(),
            Err(_) => Vec::new(),
        }
    }

    pub fn give(&self, mut buf: Vec<u8>) {
        buf.clear();
        if let Ok(mut free) = self.free.lock() {
            if free.len() < Self::KEEP {
                free.push(buf);
            }
        }
    }
}
