//! A video file archived as recorded: H.264/H.265 access units (Annex B) for
//! `/cam/<camera>/video`, MJPEG frames byte for byte for `/cam/<camera>/image`, and the
//! record of the camera's stream (`sitecap.video.<camera>` metadata): the source container,
//! its sha256, the stream's parameters and the keyframe index.

use crate::{Frame, FrameSource, IngestError};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use video::{Demuxer, Stored, StreamInfo};

/// What ingest does with a video's bitstream (`--video`).
pub use video::Policy as VideoPolicy;

pub struct PassthroughSource {
    camera: String,
    path: PathBuf,
    demuxer: Demuxer,
    /// The source's sha256, hashed from the bytes the demuxer reads (a second read of the
    /// file, on a thread of its own, was a fifth of the kernel's copying and a core's worth
    /// of hashing beside it), complete when the last frame has been read.
    hashed: bool,
    sha256: String,
    bytes: u64,
    frames: u64,
    data_bytes: u64,
    /// (message index, presentation time) of every keyframe: where a reader can start decoding.
    keyframes: Vec<(u64, u64)>,
    last_pts: u64,
}

fn video_err(e: video::VideoError) -> IngestError {
    match e {
        video::VideoError::Input { path, message } => IngestError::Input { path, message },
        video::VideoError::NotVideo { path, message } => IngestError::Input { path, message },
        video::VideoError::Library(m) => IngestError::Usage(m),
    }
}

/// How a video file is opened for its camera: kept as recorded, or re-encoded by OpenCV
/// (with the stream's description when libavformat could read it).
pub enum Opened {
    Kept(Box<PassthroughSource>),
    Reencode(Option<StreamInfo>),
}

/// Decides how `path` is archived under `policy`. Errors name the file and the fix: a
/// truncated MP4 without its index, a codec passthrough cannot keep, a pixel format replay
/// cannot decode.
pub fn open(camera: &str, path: &Path, policy: VideoPolicy) -> Result<Opened, IngestError> {
    let demuxer = match Demuxer::open_hashing(path, policy) {
        Ok(d) => d,
        // Not a file libavformat reads: OpenCV gets its chance, and names its own error.
        Err(video::VideoError::NotVideo { .. }) if policy != VideoPolicy::Passthrough => {
            return Ok(Opened::Reencode(None))
        }
        Err(e) => return Err(video_err(e)),
    };
    if demuxer.info().stored == Stored::Reencoded {
        return Ok(Opened::Reencode(Some(demuxer.info().clone())));
    }
    let meta = std::fs::metadata(path).map_err(|e| IngestError::Input {
        path: path.to_path_buf(),
        message: format!("cannot read: {e}"),
    })?;
    Ok(Opened::Kept(Box::new(PassthroughSource {
        camera: camera.to_string(),
        path: path.to_path_buf(),
        demuxer,
        hashed: false,
        sha256: String::new(),
        bytes: meta.len(),
        frames: 0,
        data_bytes: 0,
        keyframes: Vec::new(),
        last_pts: 0,
    })))
}

/// The stream's description as session metadata, for a kept or a re-encoded stream.
pub fn describe(info: &StreamInfo, stored: &str) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert("stored".into(), stored.to_string());
    m.insert("container".into(), info.container.clone());
    m.insert("codec".into(), info.codec_name.clone());
    m.insert("profile".into(), info.profile.clone());
    m.insert("pixel_format".into(), info.pixel_format.clone());
    m.insert("bit_depth".into(), info.bit_depth.to_string());
    m.insert("chroma".into(), info.chroma.clone());
    m.insert("width".into(), info.width.to_string());
    m.insert("height".into(), info.height.to_string());
    m.insert(
        "time_base".into(),
        format!("{}/{}", info.time_base.0, info.time_base.1),
    );
    m.insert(
        "frame_rate".into(),
        format!("{}/{}", info.frame_rate.0, info.frame_rate.1),
    );
    let audio = if info.audio.is_empty() {
        String::new()
    } else {
        format!("{} (not archived)", info.audio.join(", "))
    };
    m.insert("audio".into(), audio);
    m
}

impl PassthroughSource {
    /// Completes the source's sha256 (once).
    fn hashed(&mut self) -> Result<(), IngestError> {
        if std::mem::replace(&mut self.hashed, true) {
            return Ok(());
        }
        self.sha256 = self
            .demuxer
            .sha256()
            .map_err(video_err)?
            .unwrap_or_default();
        Ok(())
    }

    fn format(&self) -> &'static str {
        match self.demuxer.info().stored {
            Stored::Video(codec) => codec.format(),
            _ => "jpeg",
        }
    }
}

impl FrameSource for PassthroughSource {
    fn camera(&self) -> &str {
        &self.camera
    }

    fn len_hint(&self) -> Option<u64> {
        self.demuxer.info().frames
    }

    fn next_frame(&mut self) -> Option<Result<Frame, IngestError>> {
        let unit = match self.demuxer.next_unit() {
            Some(Ok(u)) => u,
            Some(Err(e)) => return Some(Err(video_err(e))),
            // The stream is over: the source's hash is due.
            None => return self.hashed().err().map(Err),
        };
        if unit.keyframe {
            self.keyframes.push((unit.index, unit.pts_ns));
        }
        self.frames += 1;
        self.data_bytes += unit.data.len() as u64;
        self.last_pts = self.last_pts.max(unit.pts_ns);
        let info = self.demuxer.info();
        let format = self.format();
        // JPEG frames are framed in place by the writer; video units are encoded as usual.
        let (data, image_at) = if format == "jpeg" {
            (
                crate::framing::with_head_room(&unit.data),
                crate::framing::HEAD_ROOM,
            )
        } else {
            (unit.data, 0)
        };
        Some(Ok(Frame {
            offset_ns: unit.pts_ns,
            data,
            image_at,
            format,
            width: info.width,
            height: info.height,
            origin: format!("{} video packet {}", self.path.display(), unit.index),
            telemetry: Vec::new(),
        }))
    }

    fn source_file(&self) -> schemas::proto::SourceFile {
        schemas::proto::SourceFile {
            camera: self.camera.clone(),
            path: self.path.display().to_string(),
            kind: "video".into(),
            sha256: self.sha256.clone(),
            bytes: self.bytes,
            frames: self.frames as u32,
        }
    }

    fn video_metadata(&self) -> Option<BTreeMap<String, String>> {
        let info = self.demuxer.info();
        let mut m = describe(info, info.stored.name());
        m.insert("source_path".into(), self.path.display().to_string());
        m.insert("source_sha256".into(), self.sha256.clone());
        m.insert("source_bytes".into(), self.bytes.to_string());
        m.insert("frames".into(), self.frames.to_string());
        m.insert("keyframe_count".into(), self.keyframes.len().to_string());
        let index: Vec<String> = self
            .keyframes
            .iter()
            .map(|(i, t)| format!("{i}:{t}"))
            .collect();
        // "message index:presentation ns" per keyframe, the index counting the camera's
        // messages in file (decode) order: seek by time without scanning.
        m.insert("keyframes".into(), index.join(","));
        let gop = self
            .keyframes
            .windows(2)
            .map(|w| w[1].0 - w[0].0)
            .chain(self.keyframes.last().map(|(i, _)| self.frames - i))
            .max()
            .unwrap_or(0);
        m.insert("gop_max".into(), gop.to_string());
        let secs = self.last_pts as f64 / 1e9;
        if secs > 0.0 && self.frames > 1 {
            // Over the frames' span plus one frame period.
            let span = secs * self.frames as f64 / (self.frames - 1) as f64;
            m.insert(
                "bitrate_bps".into(),
                format!("{:.0}", self.data_bytes as f64 * 8.0 / span),
            );
        }
        m.insert("data_bytes".into(), self.data_bytes.to_string());
        m.insert(
            "skipped_leading".into(),
            self.demuxer.skipped_leading().to_string(),
        );
        if let Some(t) = self.demuxer.truncation() {
            m.insert("truncated".into(), t.to_string());
        }
        Some(m)
    }

    fn finished(&self) -> Option<String> {
        self.demuxer
            .truncation()
            .map(|t| format!("{}: {t}", self.path.display()))
    }
}
