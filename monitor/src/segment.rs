//! One segment run live: each camera's units decoded as they come ([`video::StreamDecoder`]),
//! every picture pushed into the engine at once (so verdicts come a frame's work after the
//! picture), and the frames' records kept in the order the offline file reader would hand
//! the same frames to the engine, so the run file written when the segment closes is the
//! offline replay's byte for byte.
//!
//! Why the order can differ live and still give the same bytes: every stage keeps its state
//! per camera and the detector none, so a frame's records depend only on the frames of its
//! own camera before it, which both drivers push in presentation order. Across cameras the
//! offline reader hands a camera's group of pictures on when the group closes (at that
//! camera's next keyframe in file order; at the end of the file, in camera name order);
//! the records are written in that order here too.

use crate::MonitorError;
use replay::engine::{ReplayOptions, RunFile, RunHead};
use replay::models::{LocatedModels, Models};
use replay::pipeline::LoadedPipeline;
use replay::record::{self, Record};
use replay::{Engine, FrameOutput, Site};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use video::{Codec, StreamDecoder};

/// A camera's stream within the segment.
struct Camera {
    codec: Codec,
    decoder: StreamDecoder,
    /// Records of the frames of the open group, in presentation order.
    group: Vec<Vec<Record>>,
    /// Units pushed.
    units: u64,
}

/// The live state of the open segment.
pub struct Segment {
    engine: Engine,
    cameras: BTreeMap<String, Camera>,
    /// Records of closed groups, in the offline reader's order.
    ordered: Vec<Vec<Record>>,
}

/// What a segment run needs of the monitor: the pipeline, its models, the run's options.
pub struct Setup {
    pub pipeline: LoadedPipeline,
    pub registry: replay::registry::Registry,
    pub located: LocatedModels,
    pub git_commit: String,
}

impl Setup {
    /// The pipeline at `pipeline` with its models found in the registry at `models`.
    pub fn load(pipeline: &Path, models: &Path, git_commit: &str) -> Result<Setup, MonitorError> {
        let pipeline = LoadedPipeline::load(pipeline)?;
        let registry = replay::registry::Registry {
            root: models.to_path_buf(),
        };
        let located = LocatedModels::locate(&pipeline, &registry)?;
        Ok(Setup {
            pipeline,
            registry,
            located,
            git_commit: git_commit.to_string(),
        })
    }

    fn options(&self) -> ReplayOptions<'static> {
        ReplayOptions {
            git_commit: self.git_commit.clone(),
            ..Default::default()
        }
    }

    /// A fresh engine (the models loaded again: a segment starts from nothing, like a
    /// replay of it).
    pub fn engine(&self, site: Site) -> Result<Engine, MonitorError> {
        let models = Models::load(&self.pipeline, &self.located, true)?;
        let mut engine = Engine::new(
            &self.pipeline,
            models,
            replay::engine::engine_options(&self.options()),
        );
        engine.check_site(&site).map_err(MonitorError::Site)?;
        engine.set_site(site);
        Ok(engine)
    }

    /// The offline replay of a segment (the monitor's fallback when its live view of the
    /// segment is incomplete); the run file's path.
    pub fn replay(&self, segment: &Path, out_dir: &Path) -> Result<PathBuf, MonitorError> {
        let r = replay::engine::replay(
            segment,
            &self.pipeline,
            &self.registry,
            out_dir,
            &self.options(),
        )?;
        Ok(r.path)
    }
}

impl Segment {
    pub fn new(engine: Engine) -> Segment {
        Segment {
            engine,
            cameras: BTreeMap::new(),
            ordered: Vec::new(),
        }
    }

    /// One access unit of `camera`: the outputs of the frames now ready, in push order.
    pub fn unit(
        &mut self,
        camera: &str,
        format: &str,
        pts_ns: u64,
        data: &[u8],
    ) -> Result<Vec<FrameOutput>, MonitorError> {
        let codec = Codec::from_format(format).ok_or_else(|| MonitorError::Unit {
            camera: camera.to_string(),
            message: format!("format {format:?} is not one the monitor decodes (h264, h265)"),
        })?;
        let cam = self
            .cameras
            .entry(camera.to_string())
            .or_insert_with(|| Camera {
                codec,
                decoder: StreamDecoder::new(codec),
                group: Vec::new(),
                units: 0,
            });
        if cam.codec != codec {
            return Err(MonitorError::Unit {
                camera: camera.to_string(),
                message: format!(
                    "the video changes from {} to {format} mid-segment",
                    cam.codec.format()
                ),
            });
        }
        cam.units += 1;
        let mut out = Vec::new();
        // A keyframe closes the camera's group first: its last pictures, then its place in
        // the order.
        if video::decode::starts_group(codec, data) && cam.decoder.is_open() {
            let rest = cam.decoder.finish();
            out.extend(self.pictures(camera, rest)?);
            self.close_group(camera);
        }
        let cam = self.cameras.get_mut(camera).ok_or(MonitorError::Lost)?;
        let pictures = cam
            .decoder
            .push(pts_ns, data)
            .map_err(|e| MonitorError::Unit {
                camera: camera.to_string(),
                message: e.to_string(),
            })?;
        out.extend(self.pictures(camera, pictures)?);
        Ok(out)
    }

    /// The segment's end: every camera's open group finished, in camera name order.
    pub fn close(&mut self) -> Result<Vec<FrameOutput>, MonitorError> {
        let names: Vec<String> = self.cameras.keys().cloned().collect();
        let mut out = Vec::new();
        for name in names {
            let cam = self.cameras.get_mut(&name).ok_or(MonitorError::Lost)?;
            let rest = cam.decoder.finish();
            out.extend(self.pictures(&name, rest)?);
            self.close_group(&name);
        }
        Ok(out)
    }

    /// Units pushed per camera.
    pub fn units(&self) -> BTreeMap<String, u64> {
        self.cameras
            .iter()
            .map(|(c, cam)| (c.clone(), cam.units))
            .collect()
    }

    /// Writes the run of the closed segment at `segment` into `out_dir`: the same file
    /// `sitecap replay` writes of it.
    pub fn write(
        self,
        setup: &Setup,
        segment: &Path,
        out_dir: &Path,
    ) -> Result<PathBuf, MonitorError> {
        let head = RunHead::new(segment, &setup.pipeline, &setup.located, &setup.options())?;
        let mut file = RunFile::create(out_dir, head, &setup.pipeline)?;
        for records in &self.ordered {
            if let Err(e) = file.write(records) {
                file.discard();
                return Err(e.into());
            }
        }
        Ok(file.finish(&self.engine)?)
    }

    fn pictures(
        &mut self,
        camera: &str,
        pictures: Vec<video::DecodedFrame>,
    ) -> Result<Vec<FrameOutput>, MonitorError> {
        let mut out = Vec::with_capacity(pictures.len());
        for p in pictures {
            let frame = replay::session::video_frame(camera, p);
            let output = self
                .engine
                .push_frame(frame)
                .map_err(|e| MonitorError::Engine(e.to_string()))?;
            if let Some(cam) = self.cameras.get_mut(camera) {
                cam.group.push(record::records(&output));
            }
            out.push(output);
        }
        Ok(out)
    }

    fn close_group(&mut self, camera: &str) {
        if let Some(cam) = self.cameras.get_mut(camera) {
            self.ordered.append(&mut cam.group);
        }
    }
}
