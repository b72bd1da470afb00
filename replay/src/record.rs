//! A frame's records as a run file holds them: each stage's message on its
//! `/run/<camera>/...` topic, a failure record where the frame did not decode, the Foxglove
//! image overlay and the ground-plane scene, all stamped with the frame's time and in one
//! fixed order. [`records`] builds them without I/O; [`write`] puts them in a layer file.

use crate::frame::FrameOutput;
use crate::overlay;
use schemas::descriptor::NamedMessage;
use schemas::foxglove_types::{Encode, ImageAnnotations, SceneUpdate};
use schemas::proto;
use schemas::topics;
use schemas::writer::{LayerWriter, WriteError};

/// One message of a run, typed.
#[derive(Debug, Clone)]
pub enum Message {
    Objects(proto::FrameObjects),
    Rectification(proto::Rectification),
    Proximities(proto::FrameProximities),
    Verdicts(proto::FrameVerdicts),
    Relations(proto::FrameRelations),
    Trajectories(proto::FrameTrajectories),
    Poses(proto::FramePoses),
    Keypoints(proto::FrameKeypoints),
    Failure(proto::FrameFailure),
    Overlay(ImageAnnotations),
    Scene(SceneUpdate),
}

impl Message {
    /// The message's bytes as a run file holds them (protobuf; Foxglove's encoding for the
    /// overlay and the scene).
    pub fn encode(&self) -> Result<Vec<u8>, EncodeError> {
        use prost::Message as _;
        Ok(match self {
            Message::Objects(m) => m.encode_to_vec(),
            Message::Rectification(m) => m.encode_to_vec(),
            Message::Proximities(m) => m.encode_to_vec(),
            Message::Verdicts(m) => m.encode_to_vec(),
            Message::Relations(m) => m.encode_to_vec(),
            Message::Trajectories(m) => m.encode_to_vec(),
            Message::Poses(m) => m.encode_to_vec(),
            Message::Keypoints(m) => m.encode_to_vec(),
            Message::Failure(m) => m.encode_to_vec(),
            Message::Overlay(m) => foxglove_bytes(m)?,
            Message::Scene(m) => foxglove_bytes(m)?,
        })
    }
}

/// A Foxglove message that would not encode.
#[derive(Debug, thiserror::Error)]
#[error("cannot encode a Foxglove message: {0}")]
pub struct EncodeError(String);

fn foxglove_bytes<T: Encode>(m: &T) -> Result<Vec<u8>, EncodeError> {
    let mut buf = Vec::with_capacity(m.encoded_len().unwrap_or(0));
    m.encode(&mut buf).map_err(|e| EncodeError(e.to_string()))?;
    Ok(buf)
}

/// A message with its topic and time.
#[derive(Debug, Clone)]
pub struct Record {
    pub topic: String,
    pub log_time: u64,
    pub message: Message,
}

/// Every record of a frame, in the order a run file holds them.
pub fn records(out: &FrameOutput) -> Vec<Record> {
    let cam = out.frame.camera.as_str();
    let ts = out.frame.timestamp_ns;
    let mut r = vec![
        (
            topics::run_objects(cam),
            Message::Objects(out.objects.clone()),
        ),
        (
            topics::run_rectification(cam),
            Message::Rectification(out.rectification.clone()),
        ),
        (
            topics::run_proximities(cam),
            Message::Proximities(out.proximities.clone()),
        ),
        (
            topics::run_verdicts(cam),
            Message::Verdicts(out.verdicts.clone()),
        ),
    ];
    if let Some(x) = &out.relations {
        r.push((topics::run_relations(cam), Message::Relations(x.clone())));
    }
    if let Some(x) = &out.trajectories {
        r.push((
            topics::run_trajectories(cam),
            Message::Trajectories(x.clone()),
        ));
    }
    if let Some(x) = &out.keypoints {
        r.push((topics::run_keypoints(cam), Message::Keypoints(x.clone())));
    }
    if let Some(x) = &out.poses {
        r.push((topics::run_poses(cam), Message::Poses(x.clone())));
    }
    if !out.failure.is_empty() {
        let failure = proto::FrameFailure {
            frame: out.objects.frame.clone(),
            stage: "decode".into(),
            reason: out.failure.clone(),
        };
        r.push((topics::run_failures(cam), Message::Failure(failure)));
    }
    r.push((
        topics::run_overlay(cam),
        Message::Overlay(overlay::image_annotations(ts, out)),
    ));
    r.push((
        topics::run_scene(cam),
        Message::Scene(overlay::scene_update(cam, ts, out)),
    ));
    r.into_iter()
        .map(|(topic, message)| Record {
            topic,
            log_time: ts,
            message,
        })
        .collect()
}

/// Writes records into a run file: sitecap messages as protobuf with their schema, the
/// overlay and scene as Foxglove's.
pub fn write(w: &mut LayerWriter, records: &[Record]) -> Result<(), WriteError> {
    let mut scratch = Vec::new();
    for r in records {
        let (topic, ts) = (r.topic.as_str(), r.log_time);
        match &r.message {
            Message::Objects(m) => sitecap(w, topic, ts, m)?,
            Message::Rectification(m) => sitecap(w, topic, ts, m)?,
            Message::Proximities(m) => sitecap(w, topic, ts, m)?,
            Message::Verdicts(m) => sitecap(w, topic, ts, m)?,
            Message::Relations(m) => sitecap(w, topic, ts, m)?,
            Message::Trajectories(m) => sitecap(w, topic, ts, m)?,
            Message::Poses(m) => sitecap(w, topic, ts, m)?,
            Message::Keypoints(m) => sitecap(w, topic, ts, m)?,
            Message::Failure(m) => sitecap(w, topic, ts, m)?,
            Message::Overlay(m) => {
                let ch = w.foxglove_channel::<ImageAnnotations>(topic)?;
                w.write_foxglove(ch, ts, m, &mut scratch)?;
            }
            Message::Scene(m) => {
                let ch = w.foxglove_channel::<SceneUpdate>(topic)?;
                w.write_foxglove(ch, ts, m, &mut scratch)?;
            }
        }
    }
    Ok(())
}

fn sitecap<T: NamedMessage>(
    w: &mut LayerWriter,
    topic: &str,
    ts: u64,
    m: &T,
) -> Result<(), WriteError> {
    let ch = w.sitecap_channel::<T>(topic)?;
    w.write_sitecap(ch, ts, m)
}
