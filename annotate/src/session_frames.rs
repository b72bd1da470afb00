//! The frames of a session, without their pixels: per camera, each frame's index, time,
//! size and (for image folders) file name, read in one streaming pass. A camera whose own
//! video the session keeps (`/cam/<c>/video`, access units in decode order, each stamped
//! with its presentation time) has its frames in presentation order, indexed as replay
//! indexes them, so layers, runs and exports join on the presentation time.

use crate::AnnotateError;
use prost::Message;
use schemas::layer::Layer;
use schemas::proto;
use schemas::reader::{self, Flow, Item};
use std::collections::BTreeMap;
use std::path::Path;

#[derive(Debug, Clone)]
pub struct FrameInfo {
    pub index: u32,
    pub timestamp_ns: u64,
    /// File name of the frame in its source folder (empty for video frames).
    pub file_name: String,
}

#[derive(Debug, Clone)]
pub struct CameraFrames {
    pub name: String,
    pub width: u32,
    pub height: u32,
    pub frames: Vec<FrameInfo>,
    /// The frames are the camera's own video (exported decoded, as PNG).
    pub video: bool,
}

#[derive(Debug, Clone)]
pub struct SessionFrames {
    pub session_id: String,
    pub path: String,
    pub cameras: Vec<CameraFrames>,
    /// Class names of the site, in id order.
    pub classes: Vec<String>,
}

impl SessionFrames {
    pub fn read(path: &Path) -> Result<Self, AnnotateError> {
        let report =
            schemas::inspect::inspect(path).map_err(|e| AnnotateError::Session(e.to_string()))?;
        if report.layer != Layer::Session {
            return Err(AnnotateError::Session(format!(
                "{} is a {} file, not a session (give the session with --session)",
                path.display(),
                report.layer.as_str()
            )));
        }
        let file = std::fs::File::open(path).map_err(|source| AnnotateError::Read {
            path: path.display().to_string(),
            source,
        })?;
        let mut per_camera: BTreeMap<String, Vec<u64>> = BTreeMap::new();
        let mut per_video: BTreeMap<String, Vec<u64>> = BTreeMap::new();
        let mut manifests: BTreeMap<String, Vec<String>> = BTreeMap::new();
        let mut info: Option<proto::SessionInfo> = None;
        let _ = reader::scan_topics(file, |_, item| {
            match item {
                Item::Message {
                    topic,
                    header,
                    data,
                } => {
                    if topic == schemas::topics::SESSION_INFO {
                        info = proto::SessionInfo::decode(data).ok()
                    } else if topic.starts_with("/cam/") && topic.ends_with("/image") {
                        if let Some(cam) = schemas::topics::camera_of(topic) {
                            per_camera
                                .entry(cam.to_string())
                                .or_default()
                                .push(header.log_time);
                        }
                    } else if topic.starts_with("/cam/") && topic.ends_with("/video") {
                        if let Some(cam) = schemas::topics::camera_of(topic) {
                            per_video
                                .entry(cam.to_string())
                                .or_default()
                                .push(header.log_time);
                        }
                    }
                }
                Item::Record(mcap::records::Record::Attachment { header, data, .. }) => {
                    if let Some(cam) = header
                        .name
                        .strip_prefix("sources/")
                        .and_then(|n| n.strip_suffix(".sha256"))
                    {
                        let names = String::from_utf8_lossy(data)
                            .lines()
                            .filter_map(|l| l.split_once("  ").map(|(_, n)| n.to_string()))
                            .collect();
                        manifests.insert(cam.to_string(), names);
                    }
                }
                _ => {}
            }
            Ok::<_, ()>(Flow::Continue)
        });
        let info = info.ok_or_else(|| {
            AnnotateError::Session(format!("{} has no /session/info message", path.display()))
        })?;
        let cameras = info
            .cameras
            .iter()
            .map(|c| {
                let (times, video) = match per_video.remove(&c.name) {
                    // Decode order in the file; presentation order for the frames.
                    Some(mut t) => {
                        t.sort_unstable();
                        (t, true)
                    }
                    None => (per_camera.remove(&c.name).unwrap_or_default(), false),
                };
                let names = manifests.remove(&c.name).unwrap_or_default();
                CameraFrames {
                    name: c.name.clone(),
                    width: c.width,
                    height: c.height,
                    frames: times
                        .iter()
                        .enumerate()
                        .map(|(i, t)| FrameInfo {
                            index: i as u32,
                            timestamp_ns: *t,
                            file_name: names.get(i).cloned().unwrap_or_default(),
                        })
                        .collect(),
                    video,
                }
            })
            .collect();
        Ok(SessionFrames {
            session_id: report.file_sha256,
            path: path.display().to_string(),
            cameras,
            classes: info.classes.iter().map(|c| c.name.clone()).collect(),
        })
    }

    /// The camera annotations go to: `name`, or the only one.
    pub fn camera(&self, name: Option<&str>) -> Result<&CameraFrames, AnnotateError> {
        match name {
            Some(n) => self.cameras.iter().find(|c| c.name == n).ok_or_else(|| {
                AnnotateError::Usage(format!("camera {n:?} is not in session {}", self.path))
            }),
            None if self.cameras.len() == 1 => Ok(&self.cameras[0]),
            None => Err(AnnotateError::Usage(format!(
                "session {} has several cameras ({}); choose one with --camera",
                self.path,
                self.cameras
                    .iter()
                    .map(|c| c.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ))),
        }
    }
}

impl CameraFrames {
    /// The frame a file name refers to: its own name in the folder (extension ignored), or
    /// `frame_<index>` as sitecap's exporters name video frames.
    pub fn by_file_name(&self, name: &str) -> Option<&FrameInfo> {
        let base = Path::new(name)
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or(name);
        let stem = stem(base);
        if let Some(f) = self
            .frames
            .iter()
            .find(|f| !f.file_name.is_empty() && stem_eq(&f.file_name, stem))
        {
            return Some(f);
        }
        let index: u32 = stem.strip_prefix("frame_")?.parse().ok()?;
        self.frames.get(index as usize)
    }

    pub fn by_index(&self, index: i64) -> Option<&FrameInfo> {
        usize::try_from(index).ok().and_then(|i| self.frames.get(i))
    }

    /// The name exporters give a frame: its source file name, or `frame_<index>.jpg`.
    pub fn export_name(&self, f: &FrameInfo) -> String {
        if self.video {
            format!("frame_{:06}.png", f.index)
        } else if f.file_name.is_empty() {
            format!("frame_{:06}.jpg", f.index)
        } else {
            f.file_name.clone()
        }
    }
}

fn stem(name: &str) -> &str {
    name.rsplit_once('.').map(|(s, _)| s).unwrap_or(name)
}

fn stem_eq(file: &str, s: &str) -> bool {
    stem(file) == s
}
