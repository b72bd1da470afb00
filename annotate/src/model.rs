//! Annotations in memory, keyed by (camera, frame timestamp), and their MCAP form.

use crate::AnnotateError;
use prost::Message;
use schemas::layer::LAYER_RECORD;
use schemas::proto::{self, DetectedObject, FrameRef, Pose, Proximity, Relation, Verdict};
use schemas::reader::{self, Flow, Item};
use schemas::topics;
use schemas::writer::{LayerOptions, LayerWriter};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Default, PartialEq)]
pub struct FrameAnnotations {
    pub frame_index: u32,
    pub objects: Vec<DetectedObject>,
    pub relations: Vec<Relation>,
    pub poses: Vec<Pose>,
    pub proximities: Vec<Proximity>,
    pub verdicts: Vec<Verdict>,
    /// A run's predicted trajectories (the predict stage), with its predicted proximities.
    pub trajectories: Option<proto::FrameTrajectories>,
    /// A run's 2D keypoints of its tracked workers (the keypoint stage).
    pub keypoints: Option<proto::FrameKeypoints>,
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct Annotations {
    /// The session the frames belong to; empty for trajectory-only layers.
    pub session_id: String,
    pub name: String,
    pub source_format: String,
    pub source_files: Vec<String>,
    pub source_sha256: Vec<String>,
    pub frames: BTreeMap<(String, u64), FrameAnnotations>,
    /// For a run layer read as boxes: its run id and model versions (from its `sitecap`
    /// metadata record); empty for annotation layers.
    pub run_id: String,
    pub model_version: String,
    /// A run's provenance record (`/run/info`), when the layer is a run with one.
    pub run_info: Option<proto::RunInfo>,
    /// Each frame's rectification: the true homography of an annotation layer
    /// (`/gt/<camera>/rectification`) or a run's own (`/run/<camera>/rectification`). Kept
    /// beside the frames, so that a rectification alone never makes a frame.
    pub rectifications: BTreeMap<(String, u64), proto::Rectification>,
}

impl Annotations {
    pub fn frame(&mut self, camera: &str, ts: u64, index: u32) -> &mut FrameAnnotations {
        self.frames
            .entry((camera.to_string(), ts))
            .or_insert_with(|| FrameAnnotations {
                frame_index: index,
                ..Default::default()
            })
    }

    pub fn object_count(&self) -> usize {
        self.frames.values().map(|f| f.objects.len()).sum()
    }

    /// Writes the layer to `out` (never over an existing file).
    pub fn write(&self, out: &Path) -> Result<PathBuf, AnnotateError> {
        let dir = out
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        std::fs::create_dir_all(dir)
            .map_err(|e| AnnotateError::Usage(format!("cannot create {}: {e}", dir.display())))?;
        if out.exists() {
            return Err(AnnotateError::Usage(format!(
                "{} already exists; annotation layers are never overwritten",
                out.display()
            )));
        }
        let mut w = LayerWriter::create(dir, "annotations", &LayerOptions::default())?;
        let mut entries = crate::layer_entries(&self.session_id, &self.name);
        if self.session_id.is_empty() {
            entries.insert("trajectory_only".into(), "true".into());
        }
        w.metadata(LAYER_RECORD, entries)?;
        let first_ts = self.frames.keys().map(|(_, t)| *t).min().unwrap_or(0);
        let info = proto::AnnotationInfo {
            session_id: self.session_id.clone(),
            name: self.name.clone(),
            source_format: self.source_format.clone(),
            source_files: self.source_files.clone(),
            source_sha256: self.source_sha256.clone(),
            sitecap_version: schemas::SITECAP_VERSION.into(),
        };
        let ch = w.sitecap_channel::<proto::AnnotationInfo>(topics::GT_INFO)?;
        w.write_sitecap(ch, first_ts, &info)?;
        // Frames in time order across cameras, then camera name: a fixed order for a fixed layer.
        let mut keys: Vec<&(String, u64)> = self.frames.keys().collect();
        keys.sort_by(|a, b| a.1.cmp(&b.1).then(a.0.cmp(&b.0)));
        for key in keys {
            let (cam, ts) = key;
            let f = &self.frames[key];
            let fr = FrameRef {
                camera: cam.clone(),
                timestamp_ns: *ts,
                frame_index: f.frame_index,
            };
            if !f.objects.is_empty() {
                let ch = w.sitecap_channel::<proto::FrameObjects>(&topics::gt_objects(cam))?;
                w.write_sitecap(
                    ch,
                    *ts,
                    &proto::FrameObjects {
                        frame: Some(fr.clone()),
                        objects: f.objects.clone(),
                    },
                )?;
            }
            if !f.relations.is_empty() {
                let ch = w.sitecap_channel::<proto::FrameRelations>(&topics::gt_relations(cam))?;
                w.write_sitecap(
                    ch,
                    *ts,
                    &proto::FrameRelations {
                        frame: Some(fr.clone()),
                        relations: f.relations.clone(),
                    },
                )?;
            }
            if !f.poses.is_empty() {
                let ch = w.sitecap_channel::<proto::FramePoses>(&topics::gt_poses(cam))?;
                w.write_sitecap(
                    ch,
                    *ts,
                    &proto::FramePoses {
                        frame: Some(fr.clone()),
                        poses: f.poses.clone(),
                    },
                )?;
            }
            if !f.proximities.is_empty() {
                let ch =
                    w.sitecap_channel::<proto::FrameProximities>(&topics::gt_proximities(cam))?;
                let m = proto::FrameProximities {
                    frame: Some(fr.clone()),
                    pairs: f.proximities.clone(),
                };
                w.write_sitecap(ch, *ts, &m)?;
            }
            if !f.verdicts.is_empty() {
                let ch = w.sitecap_channel::<proto::FrameVerdicts>(&topics::gt_verdicts(cam))?;
                let m = proto::FrameVerdicts {
                    frame: Some(fr.clone()),
                    verdicts: f.verdicts.clone(),
                };
                w.write_sitecap(ch, *ts, &m)?;
            }
        }
        Ok(w.finish()?.persist(out)?)
    }

    /// Reads an annotation layer (objects, relations, poses, and its provenance), or the
    /// objects of a run layer.
    pub fn read(path: &Path) -> Result<Self, AnnotateError> {
        let file = std::fs::File::open(path).map_err(|source| AnnotateError::Read {
            path: path.display().to_string(),
            source,
        })?;
        let mut a = Annotations::default();
        let mut bad: Option<String> = None;
        let end = reader::scan_topics(file, |_, item| {
            match item {
                Item::Record(mcap::records::Record::Metadata(m)) if m.name == LAYER_RECORD => {
                    let get = |k: &str| m.metadata.get(k).cloned().unwrap_or_default();
                    if get("layer") == "run" {
                        a.session_id = get("session_id");
                        a.run_id = get("run_id");
                        a.model_version = get("model_version");
                    }
                }
                Item::Message {
                    topic,
                    header,
                    data,
                } => {
                    if let Err(e) = a.absorb(topic, data) {
                        bad = Some(format!(
                            "{}: message on {topic} at {}: {e}",
                            path.display(),
                            header.log_time
                        ));
                        return Ok::<_, ()>(Flow::Stop);
                    }
                }
                Item::Record(_) => {}
            }
            Ok(Flow::Continue)
        })
        .map_err(|_| AnnotateError::Session(format!("{}: unreadable", path.display())))?;
        if let Some(b) = bad {
            return Err(AnnotateError::Session(b));
        }
        end.map_err(|e| AnnotateError::Session(format!("{}: {e}", path.display())))?;
        Ok(a)
    }

    /// What an auditor needs to know of a run layer beside its file's hash: its session,
    /// pipeline and models with their sha256, and the binary that made it.
    ///
    /// ```
    /// let run = annotate::Annotations::default();
    /// assert_eq!(run.provenance_note(), "a run layer without a /run/info provenance record");
    /// ```
    pub fn provenance_note(&self) -> String {
        // Run layers written by other tools may lack the record; their hash still stands.
        let Some(i) = &self.run_info else {
            return "a run layer without a /run/info provenance record".into();
        };
        let models: Vec<String> = i
            .models
            .iter()
            .map(|m| format!("{}@{} sha256 {}", m.name, m.version, m.sha256))
            .collect();
        format!(
            "run {} of session {}; pipeline sha256 {}; models {}; sitecap {} commit {}",
            i.run_id,
            i.session_id,
            i.pipeline_sha256,
            models.join(", "),
            i.sitecap_version,
            if i.git_commit.is_empty() {
                "unknown"
            } else {
                &i.git_commit
            }
        )
    }

    fn absorb(&mut self, topic: &str, data: &[u8]) -> Result<(), prost::DecodeError> {
        let kind = topic.rsplit('/').next().unwrap_or("");
        if topic == topics::GT_INFO {
            let i = proto::AnnotationInfo::decode(data)?;
            self.session_id = i.session_id;
            self.name = i.name;
            self.source_format = i.source_format;
            self.source_files = i.source_files;
            self.source_sha256 = i.source_sha256;
            return Ok(());
        }
        if topic == topics::RUN_INFO {
            self.run_info = Some(proto::RunInfo::decode(data)?);
            return Ok(());
        }
        // A run's detections have the same form as ground truth, so runs read as boxes too.
        if !(topic.starts_with("/gt/") || topic.starts_with("/run/")) {
            return Ok(());
        }
        let key = |fr: &Option<FrameRef>| {
            fr.as_ref()
                .map(|f| (f.camera.clone(), f.timestamp_ns, f.frame_index))
                .unwrap_or_default()
        };
        match kind {
            "objects" => {
                let m = proto::FrameObjects::decode(data)?;
                let (c, t, i) = key(&m.frame);
                self.frame(&c, t, i).objects = m.objects;
            }
            "relations" => {
                let m = proto::FrameRelations::decode(data)?;
                let (c, t, i) = key(&m.frame);
                self.frame(&c, t, i).relations = m.relations;
            }
            "poses" => {
                let m = proto::FramePoses::decode(data)?;
                let (c, t, i) = key(&m.frame);
                self.frame(&c, t, i).poses = m.poses;
            }
            "proximities" => {
                let m = proto::FrameProximities::decode(data)?;
                let (c, t, i) = key(&m.frame);
                self.frame(&c, t, i).proximities = m.pairs;
            }
            "verdicts" => {
                let m = proto::FrameVerdicts::decode(data)?;
                let (c, t, i) = key(&m.frame);
                self.frame(&c, t, i).verdicts = m.verdicts;
            }
            "trajectories" => {
                let m = proto::FrameTrajectories::decode(data)?;
                let (c, t, i) = key(&m.frame);
                self.frame(&c, t, i).trajectories = Some(m);
            }
            "keypoints" => {
                let m = proto::FrameKeypoints::decode(data)?;
                let (c, t, i) = key(&m.frame);
                self.frame(&c, t, i).keypoints = Some(m);
            }
            "rectification" => {
                let m = proto::Rectification::decode(data)?;
                let (c, t, _) = key(&m.frame);
                self.rectifications.insert((c, t), m);
            }
            _ => {}
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run_with(git_commit: &str) -> Annotations {
        let model = |stage: &str, name: &str| proto::ModelRef {
            stage: stage.into(),
            name: name.into(),
            version: "v2".into(),
            sha256: format!("{name}-sha"),
        };
        Annotations {
            run_info: Some(proto::RunInfo {
                run_id: "r1".into(),
                session_id: "s1".into(),
                pipeline_sha256: "p1".into(),
                models: vec![model("detect", "detector"), model("relate", "relation")],
                sitecap_version: "0.1.0".into(),
                git_commit: git_commit.into(),
                ..Default::default()
            }),
            ..Default::default()
        }
    }

    #[test]
    fn provenance_note_names_every_model_and_the_commit() {
        assert_eq!(
            run_with("abc123").provenance_note(),
            "run r1 of session s1; pipeline sha256 p1; models detector@v2 sha256 detector-sha, relation@v2 sha256 relation-sha; sitecap 0.1.0 commit abc123"
        );
        assert!(run_with("")
            .provenance_note()
            .ends_with("sitecap 0.1.0 commit unknown"));
    }

    #[test]
    fn a_layer_read_back_keeps_its_run_provenance() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("run.mcap");
        let info = run_with("abc").run_info.unwrap();
        let file = std::fs::File::create(&path).unwrap();
        let mut w = mcap::Writer::new(std::io::BufWriter::new(file)).unwrap();
        let ch = w
            .add_channel(0, topics::RUN_INFO, "protobuf", &Default::default())
            .unwrap();
        let header = mcap::records::MessageHeader {
            channel_id: ch,
            sequence: 0,
            log_time: 1,
            publish_time: 1,
        };
        w.write_to_known_channel(&header, &info.encode_to_vec())
            .unwrap();
        w.finish().unwrap();
        drop(w);
        assert_eq!(Annotations::read(&path).unwrap().run_info, Some(info));
    }
}
