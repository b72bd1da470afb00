//! `export-video`: a camera's archived H.264/H.265 stream back into an MP4 file, stream
//! copy, no re-encoding: what an auditor gets. Two streaming passes over the session (the
//! presentation times first, for MP4's decode times; then the data), never the whole file.

use crate::IngestError;
use prost::Message;
use schemas::foxglove_types::CompressedVideo;
use schemas::reader::{scan_topics, Flow, Item};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use video::{Codec, ExportStream, ExportUnit, VideoError};

/// What an export wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Exported {
    pub path: PathBuf,
    pub camera: String,
    pub codec: String,
    pub frames: u64,
}

fn session_err(session: &Path, message: impl Into<String>) -> IngestError {
    IngestError::Input {
        path: session.to_path_buf(),
        message: message.into(),
    }
}

/// Remuxes camera `camera`'s video of `session` into `out` (MP4), which must not exist.
///
/// ```no_run
/// let done = ingest::export::export_video(
///     std::path::Path::new("archive/5e68.mcap"),
///     "cctv1",
///     std::path::Path::new("cctv1.mp4"),
/// )?;
/// println!("{} frames of {}", done.frames, done.codec);
/// # Ok::<(), ingest::IngestError>(())
/// ```
pub fn export_video(session: &Path, camera: &str, out: &Path) -> Result<Exported, IngestError> {
    let topic = schemas::topics::camera_video(camera);
    let (mut pts, record) = first_pass(session, &topic, camera)?;
    // The session's log times are absolute; the MP4 counts from the first picture shown,
    // as the source did.
    let first = pts.iter().copied().min().unwrap_or(0);
    pts.iter_mut().for_each(|t| *t -= first);
    let stream = export_stream(session, camera, &record)?;
    let keyframes = keyframe_indices(&record);
    let (tx, rx) = std::sync::mpsc::sync_channel::<Result<ExportUnit, VideoError>>(16);
    let path = session.to_path_buf();
    let reader = std::thread::spawn(move || stream_units(&path, &topic, &keyframes, &tx));
    let written = video::write_mp4(out, &stream.0, &pts, rx);
    // The reader stops once the channel closes.
    let read = reader
        .join()
        .map_err(|_| session_err(session, "the session reader panicked"))?;
    let frames = written.map_err(video_to_ingest)?;
    read?;
    Ok(Exported {
        path: out.to_path_buf(),
        camera: camera.to_string(),
        codec: stream.1,
        frames,
    })
}

fn video_to_ingest(e: VideoError) -> IngestError {
    match e {
        VideoError::Input { path, message } | VideoError::NotVideo { path, message } => {
            IngestError::Input { path, message }
        }
        VideoError::Library(m) => IngestError::Usage(m),
    }
}

type FirstPass = (Vec<u64>, BTreeMap<String, String>);

/// Every unit's presentation time (decode order) and the camera's video record.
fn first_pass(session: &Path, topic: &str, camera: &str) -> Result<FirstPass, IngestError> {
    let file = std::fs::File::open(session)
        .map_err(|e| session_err(session, format!("cannot open: {e}")))?;
    let meta_name = schemas::topics::video_metadata(camera);
    let mut pts = Vec::new();
    let mut record = BTreeMap::new();
    let end = scan_topics(std::io::BufReader::new(file), |_, item| {
        match item {
            Item::Message {
                topic: t, header, ..
            } if t == topic => pts.push(header.log_time),
            Item::Record(mcap::records::Record::Metadata(m)) if m.name == meta_name => {
                record = m.metadata.clone();
            }
            _ => {}
        }
        Ok::<_, IngestError>(Flow::Continue)
    })?;
    end.map_err(|e| session_err(session, e.to_string()))?;
    if pts.is_empty() {
        return Err(session_err(
            session,
            format!("has no {topic} messages: camera {camera:?} was not archived as video (see sitecap inspect; JPEG sessions have no camera bitstream to export)"),
        ));
    }
    Ok((pts, record))
}

/// The message indices of the keyframes, from the record's keyframe index.
fn keyframe_indices(record: &BTreeMap<String, String>) -> std::collections::BTreeSet<u64> {
    record
        .get("keyframes")
        .map(|k| {
            k.split(',')
                .filter_map(|e| e.split_once(':')?.0.parse().ok())
                .collect()
        })
        .unwrap_or_default()
}

fn export_stream(
    session: &Path,
    camera: &str,
    record: &BTreeMap<String, String>,
) -> Result<(ExportStream, String), IngestError> {
    let missing = |k: &str| {
        session_err(
            session,
            format!("its sitecap.video.{camera} record lacks {k:?}; the session was not written by sitecap ingest"),
        )
    };
    let codec_name = record.get("codec").ok_or_else(|| missing("codec"))?;
    let codec = match codec_name.as_str() {
        "h264" => Codec::H264,
        "hevc" => Codec::H265,
        other => {
            return Err(session_err(
                session,
                format!("camera {camera:?} holds {other}, which export-video does not remux"),
            ))
        }
    };
    let num = |k: &str| -> Result<u32, IngestError> {
        record
            .get(k)
            .and_then(|v| v.parse().ok())
            .ok_or_else(|| missing(k))
    };
    let time_base = record
        .get("time_base")
        .and_then(|v| v.split_once('/'))
        .and_then(|(a, b)| Some((a.parse().ok()?, b.parse().ok()?)))
        .ok_or_else(|| missing("time_base"))?;
    Ok((
        ExportStream {
            codec,
            width: num("width")?,
            height: num("height")?,
            time_base,
        },
        codec_name.clone(),
    ))
}

fn stream_units(
    session: &Path,
    topic: &str,
    keyframes: &std::collections::BTreeSet<u64>,
    tx: &std::sync::mpsc::SyncSender<Result<ExportUnit, VideoError>>,
) -> Result<(), IngestError> {
    let file = std::fs::File::open(session)
        .map_err(|e| session_err(session, format!("cannot open: {e}")))?;
    let mut index = 0u64;
    let end = scan_topics(std::io::BufReader::new(file), |_, item| {
        let Item::Message { topic: t, data, .. } = item else {
            return Ok(Flow::Continue);
        };
        if t != topic {
            return Ok(Flow::Continue);
        }
        let msg = CompressedVideo::decode(data).map_err(|e| {
            session_err(
                session,
                format!("{topic} message {index} is not a foxglove.CompressedVideo: {e}"),
            )
        })?;
        let keyframe = keyframes.contains(&index);
        let unit = ExportUnit {
            pts_ns: 0,
            keyframe,
            data: msg.data.to_vec(),
        };
        index += 1;
        if tx.send(Ok(unit)).is_err() {
            return Ok(Flow::Stop);
        }
        Ok::<_, IngestError>(Flow::Continue)
    })?;
    end.map_err(|e| session_err(session, e.to_string()))?;
    Ok(())
}
