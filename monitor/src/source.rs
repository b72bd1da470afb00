//! A session file as a recording: its video units in file order with their log times, sent
//! into a feed as the recorder would (at their own rate with `realtime`), then the segment
//! closed and the recording stopped. For demos and tests until the recorder's file source
//! lands; and what the monitor checks a closed segment against.

use crate::MonitorError;
use livefeed::{Feed, LiveEvent, LiveUnit};
use prost::Message;
use schemas::foxglove_types::CompressedVideo;
use schemas::proto;
use schemas::reader::{scan_topics, Flow, Item};
use schemas::topics;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// What a closed segment holds that the live run depends on.
#[derive(Debug, Default)]
pub struct Outline {
    /// Its first `/session/info`.
    pub info: Option<proto::SessionInfo>,
    /// Video units per camera.
    pub units: BTreeMap<String, u64>,
    /// Whether it has anything a live run does not see: JPEG frames or robot telemetry.
    pub other_frames: bool,
}

fn err(path: &Path, message: String) -> MonitorError {
    MonitorError::Source {
        path: path.to_path_buf(),
        message,
    }
}

/// Streams the session at `path`: its info and each video unit, in file order.
fn scan(
    path: &Path,
    mut on_info: impl FnMut(proto::SessionInfo),
    mut on_unit: impl FnMut(LiveUnit) -> Result<(), MonitorError>,
    mut on_other: impl FnMut(),
) -> Result<(), MonitorError> {
    let file = std::fs::File::open(path).map_err(|e| err(path, format!("cannot read: {e}")))?;
    let end = scan_topics(file, |_, item| {
        let Item::Message {
            topic,
            header,
            data,
        } = item
        else {
            return Ok(Flow::Continue);
        };
        if topic == topics::SESSION_INFO {
            let info = proto::SessionInfo::decode(data)
                .map_err(|e| err(path, format!("unreadable session info: {e}")))?;
            on_info(info);
        } else if topics::robot_of(topic).is_some() {
            on_other();
        } else if let Some(camera) = topics::camera_of(topic) {
            if topic.ends_with("/image") {
                on_other();
            } else if topic.ends_with("/video") {
                let msg = CompressedVideo::decode(data)
                    .map_err(|e| err(path, format!("{topic} at {} ns: {e}", header.log_time)))?;
                let format = match msg.format.as_str() {
                    "h264" => "h264",
                    "h265" => "h265",
                    other => {
                        return Err(err(
                            path,
                            format!("{topic}: format {other:?} is not live video"),
                        ))
                    }
                };
                let keyframe = video::Codec::from_format(format)
                    .is_some_and(|c| video::decode::starts_group(c, &msg.data));
                on_unit(LiveUnit {
                    camera: camera.to_string(),
                    log_time: header.log_time,
                    format,
                    keyframe,
                    data: Arc::from(&msg.data[..]),
                    sent: Instant::now(),
                })?;
            }
        }
        Ok(Flow::Continue)
    })?;
    end.map(|_| ()).map_err(|e| err(path, e.to_string()))
}

/// What the segment at `path` holds (read in one pass, nothing decoded).
pub fn outline(path: &Path) -> Result<Outline, MonitorError> {
    let mut o = Outline::default();
    let mut other = false;
    scan(
        path,
        |info| {
            o.info.get_or_insert(info);
        },
        |u| {
            *o.units.entry(u.camera).or_default() += 1;
            Ok(())
        },
        || other = true,
    )?;
    o.other_frames = other;
    Ok(o)
}

/// The site a session's frames are seen in (its first `/session/info`).
pub fn site_of(path: &Path) -> Result<replay::Site, MonitorError> {
    let info = outline(path)?
        .info
        .ok_or_else(|| err(path, "no /session/info: not a session file".into()))?;
    Ok(replay::Site::from_info(&info))
}

/// Plays the session at `path` into `feed` as a one-segment recording: `Started`, each
/// video unit (at its own rate when `realtime`: the gaps between log times are kept),
/// `SegmentClosed` naming the file, `Stopped`; then the feed is closed.
pub fn play(path: &Path, feed: &Feed, realtime: bool) -> Result<(), MonitorError> {
    let session_id =
        schemas::writer::sha256_file(path).map_err(|e| err(path, format!("cannot read: {e}")))?;
    let cameras: Vec<String> = outline(path)?.units.keys().cloned().collect();
    feed.send(LiveEvent::Started {
        recording: session_id.clone(),
        cameras,
    });
    let started = Instant::now();
    let mut first: Option<u64> = None;
    scan(
        path,
        |_| {},
        |u| {
            if realtime {
                let t0 = *first.get_or_insert(u.log_time);
                let due = Duration::from_nanos(u.log_time.saturating_sub(t0));
                if let Some(wait) = due.checked_sub(started.elapsed()) {
                    std::thread::sleep(wait);
                }
            }
            feed.send(LiveEvent::Unit(LiveUnit {
                sent: Instant::now(),
                ..u
            }));
            Ok(())
        },
        || {},
    )?;
    feed.send(LiveEvent::SegmentClosed {
        index: 0,
        path: path.to_path_buf(),
        session_id,
        previous: None,
    });
    feed.send(LiveEvent::Stopped {
        reason: "end of the source file".into(),
    });
    feed.close();
    Ok(())
}
