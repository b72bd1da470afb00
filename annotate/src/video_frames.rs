//! The pictures of a camera's own video for an export: the access units of
//! `/cam/<camera>/video` read in one streamed pass, decoded one group of pictures
//! (keyframe to keyframe) at a time by the same decoder replay uses (`video::decode_gop`,
//! so an exported picture is the one the detector saw), each written as a lossless PNG named
//! after its frame, which is found by its presentation time.

use crate::session_frames::CameraFrames;
use crate::AnnotateError;
use prost::Message;
use schemas::foxglove_types::CompressedVideo;
use schemas::reader::{self, Flow, Item};
use std::path::Path;
use video::{AccessUnit, Codec};

/// Writes every picture of `camera`'s video into `dir`; the number written. A picture that
/// does not decode stops the export, naming it (an exported set has every frame or none).
pub fn write_pngs(
    session: &Path,
    camera: &CameraFrames,
    dir: &Path,
) -> Result<usize, AnnotateError> {
    let topic = schemas::topics::camera_video(&camera.name);
    let file = std::fs::File::open(session).map_err(|source| AnnotateError::Read {
        path: session.display().to_string(),
        source,
    })?;
    let mut out = Writer {
        camera,
        dir,
        topic: &topic,
        codec: None,
        group: Vec::new(),
        next_index: 0,
        written: 0,
    };
    let end = reader::scan_topics(file, |_, item| {
        match item {
            Item::Message {
                topic: t,
                header,
                data,
            } if t == topic => out.unit(header.log_time, data)?,
            _ => {}
        }
        Ok::<_, AnnotateError>(Flow::Continue)
    })?;
    end.map_err(|e| AnnotateError::Session(format!("{}: {e}", session.display())))?;
    out.flush()?;
    Ok(out.written)
}

struct Writer<'a> {
    camera: &'a CameraFrames,
    dir: &'a Path,
    topic: &'a str,
    codec: Option<Codec>,
    group: Vec<AccessUnit>,
    next_index: u64,
    written: usize,
}

impl Writer<'_> {
    fn unit(&mut self, log_time: u64, data: &[u8]) -> Result<(), AnnotateError> {
        let bad =
            |m: String| AnnotateError::Session(format!("{} at {log_time} ns: {m}", self.topic));
        let msg = CompressedVideo::decode(data)
            .map_err(|e| bad(format!("not a foxglove.CompressedVideo: {e}")))?;
        let codec = Codec::from_format(&msg.format)
            .ok_or_else(|| bad(format!("format {:?} is not h264 or h265", msg.format)))?;
        if self.codec.is_some_and(|c| c != codec) {
            return Err(bad("the camera's codec changes mid-session".into()));
        }
        self.codec = Some(codec);
        let keyframe = video::decode::starts_group(codec, &msg.data);
        if keyframe && !self.group.is_empty() {
            self.flush()?;
        }
        self.group.push(AccessUnit {
            index: self.next_index,
            pts_ns: log_time,
            keyframe,
            data: msg.data.into(),
        });
        self.next_index += 1;
        Ok(())
    }

    /// Decodes the group read so far and writes its pictures.
    fn flush(&mut self) -> Result<(), AnnotateError> {
        let (Some(codec), false) = (self.codec, self.group.is_empty()) else {
            return Ok(());
        };
        let group = std::mem::take(&mut self.group);
        let pictures = video::decode_gop(codec, &group)
            .map_err(|e| AnnotateError::Session(format!("{}: {e}", self.topic)))?;
        for p in pictures {
            let name = |why: &str| {
                AnnotateError::Session(format!(
                    "{} access unit {} (presentation time {} ns): {why}; nothing is exported for a frame that does not decode",
                    self.topic, p.index, p.pts_ns
                ))
            };
            let frames = &self.camera.frames;
            let at = frames
                .binary_search_by_key(&p.pts_ns, |f| f.timestamp_ns)
                .map_err(|_| name("no frame of the session has its time"))?;
            let bgr = p.bgr.as_ref().map_err(|why| name(why))?;
            let png = encode_png(p.width, p.height, bgr).map_err(|why| name(&why))?;
            let path = self.dir.join(self.camera.export_name(&frames[at]));
            std::fs::write(&path, png).map_err(|source| AnnotateError::Read {
                path: path.display().to_string(),
                source,
            })?;
            self.written += 1;
        }
        Ok(())
    }
}

fn encode_png(width: u32, height: u32, bgr: &[u8]) -> Result<Vec<u8>, String> {
    use opencv::core::{Mat, Scalar, Vector, CV_8UC3};
    use opencv::prelude::*;
    let fail = |e: opencv::Error| format!("cannot encode it as PNG: {e}");
    let mut mat =
        Mat::new_rows_cols_with_default(height as i32, width as i32, CV_8UC3, Scalar::all(0.0))
            .map_err(fail)?;
    let dst = mat.data_bytes_mut().map_err(fail)?;
    if dst.len() != bgr.len() {
        return Err(format!(
            "{} bytes are not a {width}x{height} picture",
            bgr.len()
        ));
    }
    dst.copy_from_slice(bgr);
    let mut buf = Vector::<u8>::new();
    opencv::imgcodecs::imencode(".png", &mat, &mut buf, &Vector::new()).map_err(fail)?;
    Ok(buf.to_vec())
}
