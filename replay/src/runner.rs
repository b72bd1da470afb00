//! The engine: frames in, each frame's records out, with no file or MCAP I/O. A frame is
//! decoded and detected (the stateless part; a batch of frames runs it in parallel, each
//! thread on its own detector session), then goes through the pipeline's [`Stage`]s one by
//! one in push order, each timed. The file-driving `engine::replay` is one
//! caller; a live monitor pushing frames one at a time is another. The same frames give the
//! same records whichever way they are pushed.

use crate::classes::{ClassCheck, ClassMap};
use crate::detect::{DetectError, Detection};
use crate::frame::{FrameContext, FrameInput, FrameOutput, FramePool, Image, PooledMat, Site};
use crate::keypoints::Person;
use crate::models::{DetectorPool, KeypointPool, Models};
use crate::pipeline::LoadedPipeline;
use crate::stage::{Stage, StageError, StageTimes};
use crate::stages;
use prost::Message;
use rayon::prelude::*;
use schemas::foxglove_types::CompressedImage;
use schemas::proto::FrameRef;
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    #[error("{0}")]
    Detect(#[from] DetectError),
    #[error("{0}")]
    Model(#[from] crate::onnx_model::ModelError),
    #[error("frames before /session/info")]
    NoSite,
    /// A stage failed on a frame.
    #[error("camera {camera}, frame {frame}: {source}")]
    Stage {
        camera: String,
        frame: u64,
        source: StageError,
    },
}

/// How the engine is set up beyond the pipeline.
#[derive(Debug, Clone, Copy, Default)]
pub struct EngineOptions {
    /// Frames carry true tracks ([`FrameInput::tracks`]) that replace detect, track,
    /// rectify and localize (`replay --tracks-from`).
    pub true_tracks: bool,
}

/// A frame after the stateless part: its pixels and detections, or why it has none.
enum Decoded {
    Ok {
        mat: PooledMat,
        detections: Vec<Detection>,
        /// The keypoint model's people (None without a keypoint stage).
        people: Option<Vec<Person>>,
    },
    Failed(String),
}

/// What the stateless part gives a frame, with the seconds it took.
struct Prepared {
    input: FrameInput,
    frame: FrameRef,
    decoded: Result<Decoded, EngineError>,
    /// Model class ids that `[detect.classes]` dropped.
    dropped: Vec<usize>,
    decode: Duration,
    detect: Duration,
    keypoints: Duration,
}

/// A pipeline's stages over a stream of frames.
///
/// ```
/// use replay::frame::{FrameInput, Image, Site};
/// use replay::models::Models;
/// use replay::pipeline::LoadedPipeline;
/// use replay::runner::{Engine, EngineOptions};
///
/// let p = LoadedPipeline::parse("[pipeline]\nname = \"demo\"\n[detect]\nmodel = \"det@1\"\n", "demo.toml").unwrap();
/// // No detector loaded: frames are decoded and go through the stages with no detections.
/// let mut engine = Engine::new(&p, Models::default(), EngineOptions::default());
/// engine.set_site(Site::default());
/// use opencv::core::{Mat, Scalar, CV_8UC3};
/// let mat = Mat::new_rows_cols_with_default(48, 64, CV_8UC3, Scalar::all(0.0)).unwrap();
/// let out = engine.push_frame(FrameInput::new("cam", 1_000, Image::Decoded(mat))).unwrap();
/// assert_eq!(out.frame.frame_index, 0);
/// assert!(out.objects.objects.is_empty() && out.failure.is_empty());
/// // A frame that does not decode is recorded as failed, with every record saying why.
/// let out = engine.push_frame(FrameInput::new("cam", 2_000, Image::Encoded(b"junk".to_vec()))).unwrap();
/// assert_eq!(out.frame.frame_index, 1);
/// assert!(out.failure.contains("not a foxglove.CompressedImage"));
/// assert_eq!(engine.frames(), (2, 1));
/// ```
pub struct Engine {
    classes: Vec<String>,
    class_check: Option<ClassCheck>,
    /// Detections `[detect.classes]` dropped so far, by model class.
    dropped: BTreeMap<String, u64>,
    detector: Option<DetectorPool>,
    keypoints: Option<KeypointPool>,
    stages: Vec<Box<dyn Stage>>,
    site: Option<Site>,
    /// Per camera: frames pushed, and frames that decoded.
    cameras: BTreeMap<String, (u64, u64)>,
    frames: u64,
    failed: u64,
    times: StageTimes,
    /// The BGR24 buffers video pictures are converted into (reused frame after frame).
    pictures: Arc<FramePool>,
}

impl Engine {
    /// The pipeline's stages over `models` (see [`Models::load`]).
    pub fn new(p: &LoadedPipeline, models: Models, options: EngineOptions) -> Engine {
        Engine {
            classes: models.classes,
            class_check: models.class_check,
            dropped: BTreeMap::new(),
            detector: models.detector,
            keypoints: models.keypoints,
            stages: stages::build(p, models.stages, options.true_tracks),
            site: None,
            cameras: BTreeMap::new(),
            frames: 0,
            failed: 0,
            times: StageTimes::default(),
            pictures: FramePool::new(),
        }
    }

    /// The stateless part's model sessions, for the next run of the same pipeline and
    /// models (`crate::warm`); the engine is done with them.
    pub fn into_pools(self) -> crate::warm::Pools {
        crate::warm::Pools {
            detector: self.detector,
            keypoints: self.keypoints,
        }
    }

    /// The site the frames from now on are seen in (a session's `/session/info`).
    pub fn set_site(&mut self, site: Site) {
        self.site = Some(site);
    }

    /// Checks the detector's classes against `site` (see [`ClassCheck`]); a caller that
    /// takes sites from sessions checks each before [`set_site`](Self::set_site).
    pub fn check_site(&self, site: &Site) -> Result<(), String> {
        match &self.class_check {
            Some(c) => c.check(&site.classes),
            None => Ok(()),
        }
    }

    /// The class mapping, with the detections it dropped so far per model class; None
    /// without `[detect.classes]`.
    pub fn class_mapping(&self) -> Option<(&ClassMap, &BTreeMap<String, u64>)> {
        let map = self.class_check.as_ref()?.map.as_ref()?;
        Some((map, &self.dropped))
    }

    /// The names of the stages, in the order they run.
    pub fn stage_names(&self) -> Vec<&'static str> {
        self.stages.iter().map(|s| s.name()).collect()
    }

    /// Runs `stage` before the stage at `index` (after the last with `index` = the number of
    /// stages): a stage added by the caller, timed like the others.
    pub fn insert_stage(&mut self, index: usize, stage: Box<dyn Stage>) {
        let at = index.min(self.stages.len());
        self.stages.insert(at, stage);
    }

    /// Frames pushed so far, and how many of them failed to decode.
    pub fn frames(&self) -> (u64, u64) {
        (self.frames, self.failed)
    }

    /// Seconds spent so far in each stage (read and write are the caller's).
    pub fn stage_times(&self) -> &StageTimes {
        &self.times
    }

    /// The caller's own time (reading, writing) added to the stage totals.
    pub fn add_time(&mut self, stage: &'static str, secs: f64) {
        self.times.add(stage, secs);
    }

    /// One frame through the engine: its records. Frames pushed one at a time give the
    /// same records as the same frames pushed as a batch.
    ///
    /// ```
    /// use opencv::core::{Mat, Scalar, CV_8UC3};
    /// use replay::{Engine, EngineOptions, FrameInput, Image, Site};
    /// let p = replay::pipeline::LoadedPipeline::parse("[pipeline]\nname = \"p\"\n[detect]\nmodel = \"d@1\"\n", "p.toml").unwrap();
    /// let frame = |t| {
    ///     let mat = Mat::new_rows_cols_with_default(24, 32, CV_8UC3, Scalar::all(9.0)).unwrap();
    ///     FrameInput::new("cam", t, Image::Decoded(mat))
    /// };
    /// let engine = || {
    ///     let mut e = Engine::new(&p, Default::default(), EngineOptions::default());
    ///     e.set_site(Site::default());
    ///     e
    /// };
    /// let mut one = engine();
    /// let a: Vec<_> = (1..=3).map(|t| one.push_frame(frame(t)).unwrap()).collect();
    /// let b = engine().push_batch((1..=3).map(frame).collect()).unwrap();
    /// assert_eq!(format!("{a:?}"), format!("{b:?}"));
    /// assert_eq!(b[2].frame.frame_index, 2);
    /// ```
    pub fn push_frame(&mut self, frame: FrameInput) -> Result<FrameOutput, EngineError> {
        let mut out = self.push_batch(vec![frame])?;
        out.pop().ok_or(EngineError::NoSite)
    }

    /// Frames through the engine: decoded and detected in parallel, then through the stages
    /// in the order given. Their records, in the same order; the first error stops the batch.
    pub fn push_batch(&mut self, frames: Vec<FrameInput>) -> Result<Vec<FrameOutput>, EngineError> {
        if frames.is_empty() {
            return Ok(Vec::new());
        }
        let site = self.site.take().ok_or(EngineError::NoSite)?;
        let refs: Vec<FrameRef> = frames.iter().map(|f| self.next_ref(f)).collect();
        let pool = self.detector.as_ref();
        let kpool = self.keypoints.as_ref();
        let pictures = &self.pictures;
        let per_run = pool.map_or(1, DetectorPool::batch);
        // Chunks by position in the push, so a chunk's frames never depend on thread count.
        let mut chunks: Vec<Vec<(FrameInput, FrameRef)>> = Vec::new();
        for (i, f) in frames.into_iter().zip(refs).enumerate() {
            if i % per_run == 0 {
                chunks.push(Vec::with_capacity(per_run));
            }
            if let Some(c) = chunks.last_mut() {
                c.push(f);
            }
        }
        let prepared: Vec<Prepared> = chunks
            .into_par_iter()
            .map(|chunk| prepare(pool, pictures, chunk))
            .map(|chunk| with_keypoints(kpool, chunk))
            .flatten()
            .collect();
        let mut out = Vec::with_capacity(prepared.len());
        let mut result = Ok(());
        for p in prepared {
            match self.stateful(&site, p) {
                Ok(o) => out.push(o),
                Err(e) => {
                    result = Err(e);
                    break;
                }
            }
        }
        self.site = Some(site);
        result.map(|()| out)
    }

    /// The frame's camera, time and index among its camera's frames.
    fn next_ref(&mut self, f: &FrameInput) -> FrameRef {
        let (pushed, _) = self.cameras.entry(f.camera.clone()).or_default();
        let index = *pushed;
        *pushed += 1;
        FrameRef {
            camera: f.camera.clone(),
            timestamp_ns: f.log_time,
            frame_index: index as u32,
        }
    }

    /// The stateful stages of one prepared frame, in order, each timed.
    fn stateful(&mut self, site: &Site, p: Prepared) -> Result<FrameOutput, EngineError> {
        self.times.add("decode", p.decode.as_secs_f64());
        self.times.add("detect", p.detect.as_secs_f64());
        if self.keypoints.is_some() {
            self.times.add("keypoints", p.keypoints.as_secs_f64());
        }
        self.frames += 1;
        if let Some(map) = self.class_check.as_ref().and_then(|c| c.map.as_ref()) {
            for id in &p.dropped {
                let name = map.model.get(*id).cloned().unwrap_or_default();
                *self.dropped.entry(name).or_default() += 1;
            }
        }
        let (mat, detections, people) = match p.decoded? {
            Decoded::Ok {
                mat,
                detections,
                people,
            } => (mat, detections, people),
            Decoded::Failed(why) => {
                self.failed += 1;
                return Ok(FrameOutput::failed(p.frame, why));
            }
        };
        let counts = self.cameras.entry(p.frame.camera.clone()).or_default();
        let decoded_index = counts.1;
        counts.1 += 1;
        let mut ctx = FrameContext::new(site, &self.classes, p.frame, &mat);
        ctx.decoded_index = decoded_index;
        ctx.detections = detections;
        ctx.people = people;
        ctx.true_tracks = p.input.tracks.as_ref();
        ctx.true_keypoints = p.input.keypoints.as_ref();
        ctx.telemetry = &p.input.telemetry;
        for stage in &mut self.stages {
            let started = Instant::now();
            stage.run(&mut ctx).map_err(|source| EngineError::Stage {
                camera: ctx.frame.camera.clone(),
                frame: u64::from(ctx.frame.frame_index),
                source,
            })?;
            self.times
                .add(stage.name(), started.elapsed().as_secs_f64());
        }
        Ok(ctx.into_output())
    }
}

/// The stateless part of a chunk of frames (one detector batch): each image decoded, then
/// the objects of those that decoded detected in one model run. A frame that does not
/// decode is not an error: it is recorded as failed.
fn prepare(
    pool: Option<&DetectorPool>,
    pictures: &Arc<FramePool>,
    chunk: Vec<(FrameInput, FrameRef)>,
) -> Vec<Prepared> {
    let mut mats = Vec::with_capacity(chunk.len());
    let mut out = Vec::with_capacity(chunk.len());
    for (mut input, frame) in chunk {
        let started = Instant::now();
        let image = std::mem::replace(&mut input.image, Image::Encoded(Vec::new()));
        let mat = match image {
            Image::Decoded(mat) => Ok(PooledMat::from(mat)),
            Image::Pooled(mat) => Ok(mat),
            Image::Encoded(data) => decode_image(&data).map(PooledMat::from),
            Image::Picture(p) => pictures
                .bgr_of(&p)
                .map_err(|why| crate::session::failure(&input.camera, p.index, p.pts_ns, &why)),
            Image::Failed(why) => Err(why),
        };
        mats.push(mat);
        out.push(Prepared {
            input,
            frame,
            decoded: Ok(Decoded::Failed(String::new())),
            dropped: Vec::new(),
            decode: started.elapsed(),
            detect: Duration::ZERO,
            keypoints: Duration::ZERO,
        });
    }
    let started = Instant::now();
    let ok: Vec<&opencv::core::Mat> = mats
        .iter()
        .filter_map(|m| m.as_ref().ok().map(|m| &**m))
        .collect();
    let first = out
        .iter()
        .zip(&mats)
        .find(|(_, m)| m.is_ok())
        .map(|(p, _)| u64::from(p.frame.frame_index))
        .unwrap_or(0);
    let detected = match pool {
        Some(pool) if !ok.is_empty() => pool.detect_many(&ok, first).map(Some),
        _ => Ok(None),
    };
    let detect = match pool {
        Some(_) => started.elapsed() / out.len().max(1) as u32,
        None => Duration::ZERO,
    };
    let mut detected = match detected {
        Ok(d) => d.map(Vec::into_iter),
        Err(e) => {
            // The batch's error goes to its first frame that decoded (the engine stops
            // there); the frames before it failed to decode, and say why.
            let at = mats.iter().position(Result::is_ok).unwrap_or(0);
            for (p, mat) in out.iter_mut().zip(mats).take(at) {
                p.decoded = Ok(Decoded::Failed(mat.err().unwrap_or_default()));
            }
            out[at].decoded = Err(e.into());
            return out;
        }
    };
    for (p, mat) in out.iter_mut().zip(mats) {
        p.detect = detect;
        p.decoded = match mat {
            Err(why) => Ok(Decoded::Failed(why)),
            Ok(mat) => {
                // With true tracks (or no detector) nothing is detected.
                let (detections, dropped) = detected
                    .as_mut()
                    .and_then(Iterator::next)
                    .unwrap_or_default();
                p.dropped = dropped;
                Ok(Decoded::Ok {
                    mat,
                    detections,
                    people: None,
                })
            }
        };
    }
    out
}

/// The keypoint model's people of each decoded frame of a prepared chunk (on the same
/// thread, after detection); a model error goes to its frame, where the engine stops.
fn with_keypoints(pool: Option<&KeypointPool>, mut chunk: Vec<Prepared>) -> Vec<Prepared> {
    let Some(pool) = pool else { return chunk };
    for p in &mut chunk {
        let started = Instant::now();
        let frame = u64::from(p.frame.frame_index);
        if let Ok(Decoded::Ok { mat, people, .. }) = &mut p.decoded {
            match pool.run(mat, frame) {
                Ok(found) => *people = Some(found),
                Err(e) => p.decoded = Err(EngineError::Model(e)),
            }
        }
        p.keypoints = started.elapsed();
    }
    chunk
}

/// The pixels of a serialized `foxglove.CompressedImage`, or why there are none.
pub fn decode_image(data: &[u8]) -> Result<opencv::core::Mat, String> {
    use opencv::prelude::MatTraitConst;
    let img = CompressedImage::decode(data)
        .map_err(|e| format!("not a foxglove.CompressedImage: {e}"))?;
    let mat = opencv::imgcodecs::imdecode(
        &opencv::core::Vector::<u8>::from_slice(&img.data),
        opencv::imgcodecs::IMREAD_COLOR,
    )
    .map_err(|e| format!("the {} image does not decode: {e}", img.format))?;
    if mat.empty() {
        return Err(format!(
            "the {} image ({} bytes) does not decode",
            img.format,
            img.data.len()
        ));
    }
    Ok(mat)
}
