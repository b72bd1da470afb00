//! Ground truth fed into a run, frame by frame: the objects (boxes, classes, track ids, world
//! positions) and 2D keypoints of an annotation layer, for `replay --tracks-from` (a
//! predictor scored on true tracks, as the seed did) and `--keypoints-from` (the pose
//! stage's 2D input). The layer is streamed on its own thread through a bounded channel and
//! joined with the session on (camera, frame time); it is read in file order, which is time
//! order for every layer sitecap writes. Its session id must be the replayed session's.
//!
//! Frames are asked for in time order per camera, but not across cameras: a session that
//! mixes JPEG cameras with a camera's own video hands the engine a video camera's group of
//! pictures after the JPEG frames read while the group was (the group ends at the next
//! keyframe), so its times run behind theirs by up to a GOP. The feed therefore drops a
//! camera's frames once that camera has asked for a later time, or once they are ten minutes
//! older than the latest frame asked for.

use prost::Message;
use schemas::layer::LAYER_RECORD;
use schemas::proto;
use schemas::reader::{self, Flow};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver};

#[derive(Debug, thiserror::Error)]
#[error("annotation layer {path}: {message}")]
pub struct AnnotationError {
    pub path: PathBuf,
    pub message: String,
}

/// One true object of a frame.
#[derive(Debug, Clone)]
pub struct TrueObject {
    pub track_id: u32,
    pub class_name: String,
    pub bbox: [f64; 4],
    pub world: Option<(f64, f64)>,
}

/// One frame's ground truth for a camera.
#[derive(Debug, Clone, Default)]
pub struct TrueFrame {
    pub objects: Vec<TrueObject>,
    /// 2D keypoints by track id (17, Human3.6M order, pixels).
    pub keypoints: BTreeMap<u32, crate::pose::Keypoints>,
}

/// How far behind the latest frame asked for a camera's frames may still be asked for: far
/// more than any group of pictures (x264's longest default is 250 frames, 10 s at 25 fps).
const LAG_NS: u64 = 600_000_000_000;

enum Item {
    Objects(String, u64, proto::FrameObjects),
    Poses(String, u64, proto::FramePoses),
    Failed(String),
}

/// The frames of an annotation layer, handed out in time order.
pub struct Feed {
    path: PathBuf,
    rx: Receiver<Item>,
    /// Frames read ahead of the one asked for, by camera and time.
    ahead: BTreeMap<String, BTreeMap<u64, TrueFrame>>,
    /// Latest time read so far.
    read_to: Option<u64>,
    /// The latest time asked for, any camera.
    latest: u64,
    done: bool,
}

impl Feed {
    /// Starts reading `path`; its layer record must name `session_id`.
    pub fn open(path: &Path, session_id: &str) -> Result<Feed, AnnotationError> {
        let err = |message: String| AnnotationError {
            path: path.to_path_buf(),
            message,
        };
        let file = std::fs::File::open(path).map_err(|e| err(format!("cannot read: {e}")))?;
        let (tx, rx) = sync_channel::<Item>(256);
        let want = session_id.to_string();
        std::thread::spawn(move || {
            let mut checked = false;
            let result = reader::scan_topics(file, |_, rec| {
                use mcap::records::Record;
                let item = match rec {
                    reader::Item::Record(Record::Metadata(m)) if m.name == LAYER_RECORD => {
                        checked = true;
                        layer_problem(&m.metadata, &want).map(Item::Failed)
                    }
                    reader::Item::Message {
                        topic,
                        header,
                        data,
                    } => decode(topic, header.log_time, data),
                    reader::Item::Record(_) => None,
                };
                let stop = matches!(item, Some(Item::Failed(_)));
                if let Some(item) = item {
                    if tx.send(item).is_err() {
                        return Ok::<_, String>(Flow::Stop);
                    }
                }
                Ok(if stop { Flow::Stop } else { Flow::Continue })
            });
            let failure = match result {
                Ok(Ok(_)) if !checked => Some("has no sitecap layer record; is it an annotation layer (`sitecap inspect` says)?".to_string()),
                Ok(Ok(_)) => None,
                Ok(Err(e)) => Some(e.to_string()),
                Err(e) => Some(e),
            };
            if let Some(why) = failure {
                let _ = tx.send(Item::Failed(why));
            }
        });
        Ok(Feed {
            path: path.to_path_buf(),
            rx,
            ahead: BTreeMap::new(),
            read_to: None,
            latest: 0,
            done: false,
        })
    }

    /// The ground truth of (camera, ts), reading on until a later frame shows up; the
    /// camera's frames before `ts` that it did not ask for are dropped. An empty frame when
    /// the layer has none.
    pub fn frame(&mut self, camera: &str, ts: u64) -> Result<TrueFrame, AnnotationError> {
        while !self.done && self.read_to.is_none_or(|t| t <= ts) {
            match self.rx.recv() {
                Ok(Item::Objects(cam, t, o)) => {
                    self.read_to = Some(self.read_to.map_or(t, |r| r.max(t)));
                    self.ahead
                        .entry(cam)
                        .or_default()
                        .entry(t)
                        .or_default()
                        .objects = objects(&o);
                }
                Ok(Item::Poses(cam, t, p)) => {
                    self.read_to = Some(self.read_to.map_or(t, |r| r.max(t)));
                    self.ahead
                        .entry(cam)
                        .or_default()
                        .entry(t)
                        .or_default()
                        .keypoints = keypoints(&p);
                }
                Ok(Item::Failed(message)) => {
                    self.done = true;
                    return Err(AnnotationError {
                        path: self.path.clone(),
                        message,
                    });
                }
                Err(_) => self.done = true,
            }
        }
        // Frames no camera will ask for: the camera's own before `ts`, and any camera's older
        // than LAG_NS before the latest time asked (a camera of the layer that the session
        // lacks is never asked; a camera that has not asked yet may be a GOP behind).
        self.latest = self.latest.max(ts);
        let floor = self.latest.saturating_sub(LAG_NS);
        for frames in self.ahead.values_mut() {
            *frames = frames.split_off(&floor);
        }
        let Some(frames) = self.ahead.get_mut(camera) else {
            return Ok(TrueFrame::default());
        };
        *frames = frames.split_off(&ts);
        Ok(frames.remove(&ts).unwrap_or_default())
    }
}

fn layer_problem(m: &BTreeMap<String, String>, want: &str) -> Option<String> {
    let layer = m.get("layer").map(String::as_str).unwrap_or("");
    if layer != "annotations" {
        return Some(format!(
            "is a {layer} layer, not an annotation layer (`sitecap simulate` and `sitecap annotate import` write those)"
        ));
    }
    let got = m.get("session_id").map(String::as_str).unwrap_or("");
    (got != want).then(|| {
        format!("belongs to session {got}, not to the replayed session {want}; pass the annotation layer of this session")
    })
}

fn decode(topic: &str, ts: u64, data: &[u8]) -> Option<Item> {
    let cam = schemas::topics::camera_of(topic)?.to_string();
    let fail = |what: &str, e: prost::DecodeError| {
        Item::Failed(format!("{topic} at {ts} ns: unreadable {what}: {e}"))
    };
    if topic == schemas::topics::gt_objects(&cam) {
        Some(match proto::FrameObjects::decode(data) {
            Ok(o) => Item::Objects(cam, ts, o),
            Err(e) => fail("sitecap.FrameObjects", e),
        })
    } else if topic == schemas::topics::gt_poses(&cam) {
        Some(match proto::FramePoses::decode(data) {
            Ok(p) => Item::Poses(cam, ts, p),
            Err(e) => fail("sitecap.FramePoses", e),
        })
    } else {
        None
    }
}

fn objects(o: &proto::FrameObjects) -> Vec<TrueObject> {
    o.objects
        .iter()
        .filter(|o| !o.ignore)
        .filter_map(|o| {
            let b = o.r#box.as_ref()?;
            Some(TrueObject {
                track_id: o.track_id,
                class_name: o.class_name.clone(),
                bbox: [b.x, b.y, b.width, b.height],
                world: o
                    .world_position
                    .as_ref()
                    .filter(|_| o.has_world_position)
                    .map(|p| (p.x, p.y)),
            })
        })
        .collect()
}

fn keypoints(p: &proto::FramePoses) -> BTreeMap<u32, crate::pose::Keypoints> {
    p.poses
        .iter()
        .filter(|p| p.keypoints_2d.len() == crate::pose::JOINTS)
        .map(|p| {
            let mut k = [[0.0; 2]; crate::pose::JOINTS];
            for (o, q) in k.iter_mut().zip(&p.keypoints_2d) {
                *o = [q.x, q.y];
            }
            (p.track_id, k)
        })
        .collect()
}
