//! A video file as one camera's stream: decoded by OpenCV, each frame re-encoded to JPEG
//! at the camera's quality, timed by the container's timestamps.

use crate::{Frame, FrameSource, IngestError};
use opencv::core::{Mat, Vector};
use opencv::prelude::*;
use opencv::{imgcodecs, videoio};
use std::path::{Path, PathBuf};

pub struct VideoSource {
    camera: String,
    path: PathBuf,
    cap: videoio::VideoCapture,
    quality: i32,
    fps: f64,
    fixed_rate: bool,
    frame_count: Option<u64>,
    index: u64,
    last_ns: Option<u64>,
    sha256: String,
    bytes: u64,
    mat: Mat,
    record: Option<std::collections::BTreeMap<String, String>>,
}

fn input_err(path: &Path, message: impl Into<String>) -> IngestError {
    IngestError::Input {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

impl VideoSource {
    /// Opens `path` with OpenCV. With `fps` given, frame times are index / fps; otherwise
    /// they come from the container (and its frame rate where it gives none).
    pub fn open(
        camera: &str,
        path: &Path,
        quality: u8,
        fps: Option<f64>,
    ) -> Result<Self, IngestError> {
        let meta =
            std::fs::metadata(path).map_err(|e| input_err(path, format!("cannot read: {e}")))?;
        // Hash the file before decoding: the session records exactly which bytes it came from.
        let sha256 = schemas::writer::sha256_file(path)
            .map_err(|e| input_err(path, format!("cannot read: {e}")))?;
        let path_str = path
            .to_str()
            .ok_or_else(|| input_err(path, "the path is not valid UTF-8, which OpenCV needs"))?;
        // Always the FFmpeg backend: the same decoder for every file, on every machine.
        let cap = videoio::VideoCapture::from_file(path_str, videoio::CAP_FFMPEG)
            .map_err(|e| input_err(path, format!("OpenCV cannot open it as a video: {e}")))?;
        if !cap.is_opened().unwrap_or(false) {
            return Err(input_err(
                path,
                "OpenCV cannot open it as a video (unknown container or codec); give a video file or a folder of JPEG/PNG frames",
            ));
        }
        let container_fps = cap.get(videoio::CAP_PROP_FPS).unwrap_or(0.0);
        let (fps, fixed_rate) = match fps {
            Some(f) => {
                crate::folder::fixed_rate(f, 1).map_err(|m| input_err(path, m))?;
                (f, true)
            }
            None if container_fps.is_finite() && container_fps > 0.0 => (container_fps, false),
            None => {
                return Err(input_err(
                    path,
                    "the video states no frame rate; pass --fps N",
                ));
            }
        };
        let count = cap.get(videoio::CAP_PROP_FRAME_COUNT).unwrap_or(0.0);
        Ok(VideoSource {
            camera: camera.to_string(),
            path: path.to_path_buf(),
            cap,
            quality: i32::from(quality),
            fps,
            fixed_rate,
            frame_count: (count.is_finite() && count > 0.0).then_some(count as u64),
            index: 0,
            last_ns: None,
            sha256,
            bytes: meta.len(),
            mat: Mat::default(),
            record: None,
        })
    }

    /// Records the stream's description (`sitecap.video.<camera>`), marked re-encoded.
    pub fn recorded_as(mut self, record: std::collections::BTreeMap<String, String>) -> Self {
        self.record = Some(record);
        self
    }

    /// The frame's time: the container's position when it is usable (present and strictly
    /// increasing), otherwise one frame period after the previous frame.
    fn frame_time(&self) -> u64 {
        let by_rate = (self.index as f64 * 1e9 / self.fps).round() as u64;
        if self.fixed_rate {
            return by_rate;
        }
        let pos_ms = self.cap.get(videoio::CAP_PROP_POS_MSEC).unwrap_or(f64::NAN);
        let from_container =
            (pos_ms.is_finite() && pos_ms >= 0.0).then(|| (pos_ms * 1e6).round() as u64);
        let step = (1e9 / self.fps).round() as u64;
        match (from_container, self.last_ns) {
            (Some(t), Some(last)) if t > last => t,
            (Some(t), None) => t,
            (_, Some(last)) => last + step.max(1),
            (None, None) => by_rate,
        }
    }

    fn encode(&mut self) -> Result<Frame, IngestError> {
        let origin = format!("{} frame {}", self.path.display(), self.index);
        let frame_err = |m: String| IngestError::Frame {
            path: self.path.clone(),
            message: format!("frame {}: {m}", self.index),
        };
        let params = Vector::<i32>::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, self.quality]);
        let mut buf = Vector::<u8>::new();
        imgcodecs::imencode(".jpg", &self.mat, &mut buf, &params)
            .map_err(|e| frame_err(format!("JPEG encoding failed: {e}")))?;
        let offset_ns = self.frame_time();
        self.last_ns = Some(offset_ns);
        Ok(Frame {
            offset_ns,
            data: crate::framing::with_head_room(buf.as_slice()),
            image_at: crate::framing::HEAD_ROOM,
            format: "jpeg",
            width: self.mat.cols() as u32,
            height: self.mat.rows() as u32,
            origin,
            telemetry: Vec::new(),
        })
    }
}

impl FrameSource for VideoSource {
    fn camera(&self) -> &str {
        &self.camera
    }

    fn len_hint(&self) -> Option<u64> {
        self.frame_count
    }

    fn next_frame(&mut self) -> Option<Result<Frame, IngestError>> {
        match self.cap.read(&mut self.mat) {
            Ok(true) if !self.mat.empty() => {}
            Ok(_) => return None,
            Err(e) => {
                return Some(Err(IngestError::Frame {
                    path: self.path.clone(),
                    message: format!("frame {}: cannot decode: {e}", self.index),
                }))
            }
        }
        let frame = self.encode();
        self.index += 1;
        Some(frame)
    }

    fn source_file(&self) -> schemas::proto::SourceFile {
        schemas::proto::SourceFile {
            camera: self.camera.clone(),
            path: self.path.display().to_string(),
            kind: "video".into(),
            sha256: self.sha256.clone(),
            bytes: self.bytes,
            frames: self.index as u32,
        }
    }

    fn video_metadata(&self) -> Option<std::collections::BTreeMap<String, String>> {
        let mut m = self.record.clone()?;
        m.insert("frames".into(), self.index.to_string());
        m.insert("source_sha256".into(), self.sha256.clone());
        m.insert("source_path".into(), self.path.display().to_string());
        Some(m)
    }
}
