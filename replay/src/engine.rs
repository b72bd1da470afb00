//! The file driver: one session through one pipeline into one run file. Frames are read in
//! file order (one stream, never the whole session in memory) and pushed into the
//! [`Engine`] in batches, which decodes and detects a batch in parallel and runs the
//! stateful stages frame by frame in file order; each frame's records are written as they
//! come back. Every stage's output is written for every frame — with a status and reason
//! where a stage could not do its work — so the run can be reviewed and scored frame by
//! frame. The run id hashes the session id, the pipeline text, every model's sha256 and the
//! sitecap version.

use crate::annotations::Feed;
use crate::frame::{FrameInput, Site};
use crate::models::{LocatedModels, Models};
use crate::onnx_runtime;
use crate::pipeline::LoadedPipeline;
use crate::record;
use crate::registry::{Located, Registry};
use crate::runner::{EngineError, EngineOptions};
use crate::session::{Event, BATCH};
use crate::stage::StageError;
use crate::warm::ModelCache;
use schemas::layer::{layer_record, Layer, LAYER_RECORD};
use schemas::proto;
use schemas::topics;
use schemas::writer::{LayerOptions, LayerWriter};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

pub use crate::error::ReplayError;
pub use crate::runner::Engine;
pub use crate::stage::StageTimes;

/// What the caller adds to the run and wants to hear while it runs.
#[derive(Default)]
pub struct ReplayOptions<'a> {
    /// The commit the sitecap binary was built from (recorded in the provenance).
    pub git_commit: String,
    /// Called with the bytes of the session read so far.
    pub progress: Option<&'a (dyn Fn(u64) + Sync)>,
    /// An annotation layer whose tracks replace detect, track, rectify and localize.
    pub tracks_from: Option<PathBuf>,
    /// An annotation layer with the 2D keypoints the pose stage lifts.
    pub keypoints_from: Option<PathBuf>,
    /// Only these cameras (all when empty): recorded in the run id and the provenance.
    pub cameras: Vec<String>,
    /// The session is this stored object, read in place (the path only names it).
    pub stored: Option<&'a crate::session::Stored<'a>>,
}

impl ReplayOptions<'_> {
    /// Where the session's frames are read from.
    pub fn read_from(&self) -> crate::session::ReadFrom<'_> {
        crate::session::ReadFrom {
            cameras: &self.cameras,
            stored: self.stored,
        }
    }
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct RunResult {
    pub path: PathBuf,
    pub run_id: String,
    pub session_id: String,
    pub frames: u64,
    /// Frames recorded as failed (they did not decode).
    pub failed_frames: u64,
    pub stage_times: StageTimes,
}

/// Replays one session into `out_dir/<run-id>.mcap`.
pub fn replay(
    session: &Path,
    p: &LoadedPipeline,
    registry: &Registry,
    out_dir: &Path,
    opts: &ReplayOptions<'_>,
) -> Result<RunResult, ReplayError> {
    replay_warm(
        session,
        p,
        registry,
        out_dir,
        opts,
        &mut ModelCache::default(),
    )
}

/// [`replay`], on the model sessions `cache` kept from an earlier run of the same pipeline
/// and models (loading them when it has none), and keeping them there afterwards, so a
/// process replaying session after session loads them once (`crate::warm`). The run file
/// is the same either way.
pub fn replay_warm(
    session: &Path,
    p: &LoadedPipeline,
    registry: &Registry,
    out_dir: &Path,
    opts: &ReplayOptions<'_>,
    cache: &mut ModelCache,
) -> Result<RunResult, ReplayError> {
    let located = LocatedModels::locate(p, registry)?;
    let head = RunHead::new(session, p, &located, opts)?;
    // With true tracks nothing is detected, so no detector session is made.
    let detect = opts.tracks_from.is_none();
    let key = crate::warm::key(p, &located, detect);
    let models = Models::load_with(p, &located, detect, cache.take(&key))?;
    let feeds = Feeds {
        tracks: opts
            .tracks_from
            .as_deref()
            .map(|g| Feed::open(g, &head.session_id))
            .transpose()?,
        keypoints: opts
            .keypoints_from
            .as_deref()
            .map(|g| Feed::open(g, &head.session_id))
            .transpose()?,
    };
    let (run_id, session_id) = (head.run_id.clone(), head.session_id.clone());
    let decoders = head.decoders.clone();
    let mut file = RunFile::create(out_dir, head, p)?;
    let mut run = Run {
        session,
        from: opts.read_from(),
        engine: Engine::new(p, models, engine_options(opts)),
        has_site: false,
        pending_site: None,
        feeds,
        file: &mut file,
        decoders,
    };
    let outcome = run.scan(opts.progress);
    let engine = run.engine;
    if let Err(e) = outcome {
        file.discard();
        cache.put(key, engine.into_pools());
        return Err(e);
    }
    let finished = file.finish(&engine);
    let (frames, failed) = engine.frames();
    let stage_times = engine.stage_times().clone();
    cache.put(key, engine.into_pools());
    Ok(RunResult {
        path: finished?,
        run_id,
        session_id,
        frames,
        failed_frames: failed,
        stage_times,
    })
}

/// The engine's options for a run with `opts`.
pub fn engine_options(opts: &ReplayOptions<'_>) -> EngineOptions {
    EngineOptions {
        true_tracks: opts.tracks_from.is_some(),
    }
}

/// What names a run of one session and what its provenance says, known from the session
/// file, the pipeline and its models before any frame: every driver of a run (the file
/// driver, the live monitor) makes its run file from one, so the same inputs give the same
/// bytes.
pub struct RunHead {
    pub run_id: String,
    /// The sha256 of the session file.
    pub session_id: String,
    info: proto::RunInfo,
    /// The provenance's video decoder of each camera.
    pub decoders: BTreeMap<String, String>,
    /// The cameras of a run of some cameras (comma-separated, sorted).
    cameras: Option<String>,
}

impl RunHead {
    pub fn new(
        session: &Path,
        p: &LoadedPipeline,
        located: &LocatedModels,
        opts: &ReplayOptions<'_>,
    ) -> Result<RunHead, ReplayError> {
        // A stored object's name is its sha256, verified when it was pushed.
        let (session_id, mut decoders) = match opts.stored {
            Some(stored) => (
                stored.sha256.clone(),
                crate::session::stored_video_decoders(stored, session)?,
            ),
            None => (
                schemas::writer::sha256_file(session).map_err(|e| ReplayError::Session {
                    path: session.display().to_string(),
                    message: format!("cannot read: {e}"),
                })?,
                crate::session::video_decoders(session)?,
            ),
        };
        let from = opts.read_from();
        decoders.retain(|camera, _| from.reads(camera));
        let inputs = input_layers(p, opts)?;
        let ort = onnx_runtime::info()?;
        let all = located.all();
        let run_id = run_id(&session_id, p, &all, &inputs, &opts.cameras);
        let mut info = run_info(&run_id, &session_id, p, &all, &ort.version, opts);
        info.inputs = inputs;
        Ok(RunHead {
            run_id,
            session_id,
            info,
            decoders,
            cameras: cameras_key(&opts.cameras).map(|k| k["cameras:".len()..].to_string()),
        })
    }
}

/// A run file being written: the provenance first, then each frame's records in the order
/// given, then the run info, linked to `<run-id>.mcap` only when finished.
pub struct RunFile {
    w: LayerWriter,
    head: RunHead,
    out_dir: PathBuf,
    first_ts: Option<u64>,
}

impl RunFile {
    /// Starts `out_dir/<run-id>.mcap` (made whole by [`finish`](Self::finish)).
    pub fn create(
        out_dir: &Path,
        head: RunHead,
        p: &LoadedPipeline,
    ) -> Result<RunFile, ReplayError> {
        std::fs::create_dir_all(out_dir).map_err(|e| ReplayError::Session {
            path: out_dir.display().to_string(),
            message: format!("cannot create the run directory: {e}"),
        })?;
        let mut w = LayerWriter::create(out_dir, "run", &LayerOptions::default())?;
        write_provenance(&mut w, &head, p.pipeline.detect.batch)?;
        Ok(RunFile {
            w,
            head,
            out_dir: out_dir.to_path_buf(),
            first_ts: None,
        })
    }

    /// Writes one frame's records ([`record::records`]).
    pub fn write(&mut self, records: &[record::Record]) -> Result<(), ReplayError> {
        if let Some(first) = records.first() {
            self.first_ts.get_or_insert(first.log_time);
        }
        record::write(&mut self.w, records)?;
        Ok(())
    }

    /// Ends the run with what `engine` (which ran its frames) says of it: the class
    /// mapping's counts and the run info; the path of the finished file.
    pub fn finish(mut self, engine: &Engine) -> Result<PathBuf, ReplayError> {
        let classes = engine
            .class_mapping()
            .map(|(map, dropped)| class_provenance(map, dropped));
        if let Some(classes) = classes {
            self.w.metadata("sitecap.classes", classes)?;
        }
        // After the frames, stamped with the first one's time, so the run spans the session.
        let ch = self.w.sitecap_channel::<proto::RunInfo>(topics::RUN_INFO)?;
        self.w
            .write_sitecap(ch, self.first_ts.unwrap_or(0), &self.head.info)?;
        let done = self.w.finish()?;
        let dest = self.out_dir.join(format!("{}.mcap", self.head.run_id));
        Ok(done.persist(&dest)?)
    }

    /// Drops the unfinished file: nothing is left under a final name.
    pub fn discard(self) {
        if let Ok(done) = self.w.finish() {
            done.discard();
        }
    }
}

/// The `sitecap.classes` metadata of a run whose pipeline maps classes: every model class
/// with the site class it became, or the detections of it that were dropped.
fn class_provenance(
    map: &crate::classes::ClassMap,
    dropped: &BTreeMap<String, u64>,
) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    for c in &map.model {
        let v = match map.pairs.get(c) {
            Some(site) => format!("mapped to {site}"),
            None => format!("dropped {}", dropped.get(c).copied().unwrap_or(0)),
        };
        out.insert(c.clone(), v);
    }
    let total: u64 = dropped.values().sum();
    out.insert("detections_dropped".into(), total.to_string());
    out
}

fn run_info(
    run_id: &str,
    session_id: &str,
    p: &LoadedPipeline,
    models: &[&Located],
    ort_version: &str,
    opts: &ReplayOptions<'_>,
) -> proto::RunInfo {
    proto::RunInfo {
        run_id: run_id.to_string(),
        session_id: session_id.to_string(),
        pipeline_toml: p.text.clone(),
        pipeline_sha256: p.sha256.clone(),
        models: models
            .iter()
            .map(|m| proto::ModelRef {
                stage: m.card.task.clone(),
                name: m.card.name.clone(),
                version: m.card.version.clone(),
                sha256: m.card.sha256.clone(),
            })
            .collect(),
        sitecap_version: schemas::SITECAP_VERSION.into(),
        git_commit: opts.git_commit.clone(),
        onnxruntime_version: ort_version.to_string(),
        intra_op_threads: p.pipeline.detect.threads as u32,
        inputs: Vec::new(),
    }
}

/// The annotation layers the run reads, hashed for the run id and the provenance. The pose
/// stage's keypoints come from one, so it is required when the pipeline has that stage.
fn input_layers(
    p: &LoadedPipeline,
    opts: &ReplayOptions<'_>,
) -> Result<Vec<proto::InputLayer>, ReplayError> {
    let from_layer = p.pose.is_some() && p.pipeline.pose.keypoints == "annotations";
    if from_layer && opts.keypoints_from.is_none() {
        return Err(ReplayError::Pipeline {
            path: p.path.display().to_string(),
            message: "[pose] takes its 2D keypoints from an annotation layer: pass --keypoints-from GT.mcap".into(),
        });
    }
    if !from_layer && opts.keypoints_from.is_some() {
        let why = match p.pose {
            None => "has no [pose] stage to use it",
            Some(_) => "takes its keypoints from its keypoint model ([pose] keypoints = \"model\")",
        };
        return Err(ReplayError::Pipeline {
            path: p.path.display().to_string(),
            message: format!("--keypoints-from is given but the pipeline {why}"),
        });
    }
    let mut out = Vec::new();
    for (role, path) in [
        ("tracks", &opts.tracks_from),
        ("keypoints", &opts.keypoints_from),
    ] {
        let Some(path) = path else { continue };
        let sha256 = schemas::writer::sha256_file(path).map_err(|e| {
            crate::annotations::AnnotationError {
                path: path.clone(),
                message: format!("cannot read: {e}"),
            }
        })?;
        // The file name only: the same layer given by another path makes the same run.
        let name = path.file_name().unwrap_or_default().to_string_lossy();
        out.push(proto::InputLayer {
            role: role.into(),
            sha256,
            path: name.into_owned(),
        });
    }
    Ok(out)
}

/// The layer record and the `sitecap.run` metadata. Only settings that can change the output
/// are recorded: the intra-op thread count and the batch size, not the size of the frame
/// thread pool, which does not (tested: RAYON_NUM_THREADS=1 and 2 give the same file).
/// A session with a camera's own video adds `video_decoder` (each such camera's decoder);
/// it is not in `sitecap.RunInfo`, whose schema (and so every run file) would change with it.
fn write_provenance(
    w: &mut LayerWriter,
    head: &RunHead,
    detect_batch: usize,
) -> Result<(), ReplayError> {
    let (info, decoders) = (&head.info, &head.decoders);
    let model = info.models.first().cloned().unwrap_or_default();
    let model_version = format!("{}@{}", model.name, model.version);
    w.metadata(
        LAYER_RECORD,
        layer_record(
            Layer::Run,
            &[
                ("session_id", info.session_id.clone()),
                ("run_id", info.run_id.clone()),
                ("model_version", model_version.clone()),
            ],
        ),
    )?;
    let mut prov = BTreeMap::new();
    prov.insert("pipeline_toml".to_string(), info.pipeline_toml.clone());
    prov.insert("pipeline_sha256".to_string(), info.pipeline_sha256.clone());
    prov.insert(
        "detector".to_string(),
        format!("{model_version} sha256 {}", model.sha256),
    );
    for m in info.models.iter().skip(1) {
        prov.insert(
            m.stage.clone(),
            format!("{}@{} sha256 {}", m.name, m.version, m.sha256),
        );
    }
    prov.insert("sitecap_version".to_string(), info.sitecap_version.clone());
    prov.insert("git_commit".to_string(), info.git_commit.clone());
    prov.insert(
        "onnxruntime_version".to_string(),
        info.onnxruntime_version.clone(),
    );
    prov.insert(
        "intra_op_threads".to_string(),
        info.intra_op_threads.to_string(),
    );
    prov.insert("frame_batch".to_string(), BATCH.to_string());
    // Only sessions with a camera's own video have it, so runs of JPEG sessions keep their
    // bytes.
    if !decoders.is_empty() {
        let named: Vec<String> = decoders.iter().map(|(c, d)| format!("{c}: {d}")).collect();
        prov.insert("video_decoder".to_string(), named.join(", "));
    }
    // Only where set: runs without it keep their bytes.
    if detect_batch != 1 {
        prov.insert("detect_batch".to_string(), detect_batch.to_string());
    }
    // Only a run of some cameras: runs of all keep their bytes.
    if let Some(cameras) = &head.cameras {
        prov.insert("cameras".to_string(), cameras.clone());
    }
    for i in &info.inputs {
        prov.insert(
            format!("{}_from", i.role),
            format!("{} sha256 {}", i.path, i.sha256),
        );
    }
    w.metadata("sitecap.run", prov)?;
    Ok(())
}

/// The cameras a run of some cameras reads, sorted, as its id and provenance name them.
fn cameras_key(cameras: &[String]) -> Option<String> {
    let mut sorted: Vec<&str> = cameras.iter().map(String::as_str).collect();
    sorted.sort_unstable();
    sorted.dedup();
    (!sorted.is_empty()).then(|| format!("cameras:{}", sorted.join(",")))
}

fn run_id(
    session_id: &str,
    p: &LoadedPipeline,
    models: &[&Located],
    inputs: &[proto::InputLayer],
    cameras: &[String],
) -> String {
    let mut h = Sha256::new();
    // Session, pipeline, detector and version as ever (a detector-only pipeline keeps its
    // run ids), then any further model.
    let detector = models.first().map(|m| m.card.sha256.as_str()).unwrap_or("");
    let mut parts = vec![
        session_id,
        p.sha256.as_str(),
        detector,
        schemas::SITECAP_VERSION,
    ];
    parts.extend(models.iter().skip(1).map(|m| m.card.sha256.as_str()));
    let roles: Vec<String> = inputs
        .iter()
        .map(|i| format!("{}:{}", i.role, i.sha256))
        .collect();
    parts.extend(roles.iter().map(String::as_str));
    // Only a run of some cameras names them: a run of all keeps its id.
    let cameras = cameras_key(cameras);
    parts.extend(cameras.as_deref());
    for part in parts {
        h.update(part.as_bytes());
        h.update([0]);
    }
    hex::encode(h.finalize())
}

/// The annotation layers a run reads alongside the session.
struct Feeds {
    tracks: Option<Feed>,
    keypoints: Option<Feed>,
}

struct Run<'a> {
    session: &'a Path,
    from: crate::session::ReadFrom<'a>,
    engine: Engine,
    /// Whether the engine has a site yet.
    has_site: bool,
    /// The latest `/session/info`, handed to the engine with the next batch.
    pending_site: Option<Site>,
    feeds: Feeds,
    file: &'a mut RunFile,
    /// The provenance's video decoder of each camera.
    decoders: BTreeMap<String, String>,
}

impl Run<'_> {
    fn session_err(&self, message: String) -> ReplayError {
        ReplayError::Session {
            path: self.session.display().to_string(),
            message,
        }
    }

    /// Streams the session's frames (`session::read`) through the engine.
    fn scan(&mut self, progress: Option<&(dyn Fn(u64) + Sync)>) -> Result<(), ReplayError> {
        let session = self.session;
        let from = self.from;
        let cameras = crate::session::read_from(session, from, progress, |event| match event {
            Event::Site(site) => {
                self.pending_site = Some(site);
                Ok(())
            }
            Event::Frames {
                frames,
                read_s,
                video_decode_s,
            } => {
                self.engine.add_time("read", read_s);
                if video_decode_s > 0.0 {
                    self.engine.add_time("decode", video_decode_s);
                }
                self.process(frames)
            }
        })?;
        // The provenance names each camera's decoder from the session's summary, written
        // before the frames; a camera it missed would be a run that hides its decoder.
        let missing: Vec<&String> = cameras
            .iter()
            .filter(|c| !self.decoders.contains_key(*c))
            .collect();
        if !missing.is_empty() {
            return Err(self.session_err(format!(
                "the video of camera(s) {missing:?} is not in the session's summary; run `sitecap recover` on it"
            )));
        }
        Ok(())
    }

    /// The annotation layers' ground truth of the frame, where the run reads them.
    fn feed(&mut self, f: &mut FrameInput) -> Result<(), ReplayError> {
        if let Some(feed) = self.feeds.tracks.as_mut() {
            f.tracks = Some(feed.frame(&f.camera, f.log_time)?);
        }
        if let Some(feed) = self.feeds.keypoints.as_mut() {
            f.keypoints = Some(feed.frame(&f.camera, f.log_time)?);
        }
        Ok(())
    }

    /// Pushes a batch through the engine and writes every frame's records.
    fn process(&mut self, mut batch: Vec<FrameInput>) -> Result<(), ReplayError> {
        if batch.is_empty() {
            return Ok(());
        }
        for f in &mut batch {
            self.feed(f)?;
        }
        if let Some(site) = self.pending_site.take() {
            self.engine
                .check_site(&site)
                .map_err(|e| self.session_err(e))?;
            self.engine.set_site(site);
            self.has_site = true;
        }
        if !self.has_site {
            return Err(self.session_err("frames before /session/info".into()));
        }
        let outputs = self
            .engine
            .push_batch(batch)
            .map_err(|e| self.engine_err(e))?;
        for out in outputs {
            let started = Instant::now();
            self.file.write(&record::records(&out))?;
            self.engine
                .add_time("write", started.elapsed().as_secs_f64());
        }
        Ok(())
    }

    fn engine_err(&self, e: EngineError) -> ReplayError {
        match e {
            EngineError::Detect(e) => ReplayError::Detect(e),
            EngineError::Model(e) => ReplayError::Model(e),
            EngineError::NoSite => self.session_err("frames before /session/info".into()),
            EngineError::Stage {
                source: StageError::Relate(e),
                ..
            } => ReplayError::Relate(e),
            EngineError::Stage {
                source: StageError::Model(e),
                ..
            } => ReplayError::Model(e),
            EngineError::Stage {
                camera,
                frame,
                source,
            } => ReplayError::Frame {
                path: self.session.display().to_string(),
                camera,
                frame,
                message: source.to_string(),
            },
        }
    }
}
