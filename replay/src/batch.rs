//! Several sessions through one pipeline: the checks a batch needs before any work (an
//! annotation layer given for the tracks or keypoints belongs to one session, so such a
//! batch has one session), then every session replayed in parallel on the rayon pool, each
//! timed, with its progress reported to a [`Watch`]. Results come back in session order,
//! failures included, so a caller reports every session. The detector's and keypoint
//! model's sessions are kept from one session's run to the next (`crate::warm`), as the
//! fleet's long-lived worker keeps them, so a batch loads them once per parallel lane.

use crate::engine::{ReplayError, ReplayOptions, RunResult};
use crate::pipeline::{LoadedPipeline, PipelineError};
use crate::registry::Registry;
use crate::session::Stored;
use crate::warm::ModelCache;
use archive::input::{self, Named};
use archive::remote::{ChunkCache, Fetched, RangeSource, StoreObject};
use archive::ArchiveError;
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

/// One pipeline over `sessions` into run files under `out_dir`.
#[derive(Debug, Clone)]
pub struct BatchRequest {
    pub sessions: Vec<PathBuf>,
    /// Pipeline configuration (TOML).
    pub pipeline: PathBuf,
    /// Model registry root.
    pub models: PathBuf,
    pub out_dir: PathBuf,
    /// The commit the sitecap binary was built from (recorded in each run's provenance).
    pub git_commit: String,
    /// An annotation layer whose tracks replace detect, track, rectify and localize.
    pub tracks_from: Option<PathBuf>,
    /// An annotation layer with the 2D keypoints the pose stage lifts.
    pub keypoints_from: Option<PathBuf>,
    /// Only these cameras (all when empty). A stored session (`s3://…`, a store id) is
    /// then read in place, fetching only the chunks that hold them; a replay of all
    /// cameras fetches it whole (verified) into the object cache.
    pub cameras: Vec<String>,
}

/// A session's run and how long it took (seconds, wall clock).
#[derive(Debug, Clone)]
pub struct TimedRun {
    pub run: RunResult,
    pub seconds: f64,
    /// What a session read in place fetched from its store.
    pub fetched: Option<Fetched>,
}

impl TimedRun {
    /// Frames replayed per second of wall clock.
    pub fn frames_per_second(&self) -> f64 {
        self.run.frames as f64 / self.seconds.max(1e-9)
    }

    /// What `sitecap replay` says of the run on stderr.
    pub fn summary(&self) -> String {
        let (r, secs, fps) = (&self.run, self.seconds, self.frames_per_second());
        let failed = if r.failed_frames > 0 {
            format!(", {} frames failed to decode", r.failed_frames)
        } else {
            String::new()
        };
        let fetched = self.fetched.map_or(String::new(), |f| {
            format!(
                "; read in place: fetched {} of {} bytes in {} requests ({} from the chunk cache)",
                f.bytes, f.object_bytes, f.requests, f.cache_hits
            )
        });
        format!(
            "replayed {} frames of session {} in {secs:.1} s ({fps:.1} frames/s{failed}): run {}{fetched}",
            r.frames, r.session_id, r.run_id
        )
    }

    /// The run's line of `sitecap replay --json`: paths, frames, seconds, frames per second
    /// and seconds per stage (keys sorted); `fetched` for a session read in place.
    pub fn json(&self) -> serde_json::Value {
        let r = &self.run;
        let mut j = serde_json::json!({
            "run": r.path,
            "run_id": r.run_id,
            "session_id": r.session_id,
            "frames": r.frames,
            "failed_frames": r.failed_frames,
            "seconds": self.seconds,
            "frames_per_second": self.frames_per_second(),
            "stage_seconds": r.stage_times,
        });
        if let Some(f) = self.fetched {
            j["fetched"] = serde_json::json!(f);
        }
        j
    }
}

#[derive(Debug, thiserror::Error)]
pub enum BatchError {
    #[error("--tracks-from and --keypoints-from name one session's annotation layer; replay one session at a time with them")]
    OneSessionOnly,
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    /// One session's replay failed.
    #[error("replay of {session} failed")]
    Session {
        session: String,
        #[source]
        source: ReplayError,
    },
}

/// Hears how far each session's replay has read (a progress bar per session, say).
pub trait Watch: Sync {
    /// What follows one session.
    type Token: Sync;
    /// A session's replay starts.
    fn start(&self, session: &Path) -> Self::Token;
    /// `bytes` of the session have been read.
    fn read(&self, token: &Self::Token, bytes: u64);
    /// The session's replay is over (done or failed).
    fn finish(&self, token: Self::Token);
}

/// A [`Watch`] that hears nothing.
pub struct Unwatched;

impl Watch for Unwatched {
    type Token = ();
    fn start(&self, _: &Path) {}
    fn read(&self, _: &(), _: u64) {}
    fn finish(&self, _: ()) {}
}

/// Checks the request, loads the pipeline, and replays every session (in parallel); the
/// outer error is one that stops the batch before any session runs.
///
/// ```no_run
/// use replay::batch::{run, BatchRequest, Unwatched};
/// let req = BatchRequest {
///     sessions: vec!["s.mcap".into()],
///     pipeline: "examples/pipeline-v1.toml".into(),
///     models: "models".into(),
///     out_dir: "runs".into(),
///     git_commit: String::new(),
///     tracks_from: None,
///     keypoints_from: None,
///     cameras: Vec::new(),
/// };
/// for r in run(&req, &Unwatched)? {
///     println!("{}", r?.run.path.display());
/// }
/// # Ok::<(), replay::batch::BatchError>(())
/// ```
pub fn run(
    req: &BatchRequest,
    watch: &impl Watch,
) -> Result<Vec<Result<TimedRun, BatchError>>, BatchError> {
    check(req)?;
    let pipeline = LoadedPipeline::load(&req.pipeline)?;
    let registry = Registry::new(&req.models);
    let kept = KeptModels::default();
    Ok(req
        .sessions
        .par_iter()
        .map(|s| kept.with(|cache| replay_one(req, &pipeline, &registry, s, watch, cache)))
        .collect())
}

/// One [`ModelCache`] per session replaying at once: a session takes a free one (or a new,
/// empty one) and gives it back when done. A cache is never shared by two runs at a time,
/// and kept sessions write the same run bytes as fresh ones.
#[derive(Default)]
struct KeptModels(Mutex<Vec<ModelCache>>);

impl KeptModels {
    fn with<R>(&self, f: impl FnOnce(&mut ModelCache) -> R) -> R {
        let taken = self.0.lock().ok().and_then(|mut free| free.pop());
        let mut cache = taken.unwrap_or_default();
        let r = f(&mut cache);
        if let Ok(mut free) = self.0.lock() {
            free.push(cache);
        }
        r
    }
}

/// Refuses what no session of the batch could do.
fn check(req: &BatchRequest) -> Result<(), BatchError> {
    let one_layer = req.tracks_from.is_some() || req.keypoints_from.is_some();
    if one_layer && req.sessions.len() > 1 {
        return Err(BatchError::OneSessionOnly);
    }
    Ok(())
}

fn replay_one(
    req: &BatchRequest,
    pipeline: &LoadedPipeline,
    registry: &Registry,
    session: &Path,
    watch: &impl Watch,
    cache: &mut ModelCache,
) -> Result<TimedRun, BatchError> {
    let failed = |source: ReplayError| BatchError::Session {
        session: session.display().to_string(),
        source,
    };
    let archived = |e: ArchiveError| {
        failed(ReplayError::Session {
            path: session.display().to_string(),
            message: e.to_string(),
        })
    };
    let token = watch.start(session);
    let report = |bytes: u64| watch.read(&token, bytes);
    let mut opts = ReplayOptions {
        git_commit: req.git_commit.clone(),
        progress: Some(&report),
        tracks_from: req.tracks_from.clone(),
        keypoints_from: req.keypoints_from.clone(),
        cameras: req.cameras.clone(),
        stored: None,
    };
    let started = Instant::now();
    let mut replay = |path: &Path, opts: &ReplayOptions<'_>| {
        crate::engine::replay_warm(path, pipeline, registry, &req.out_dir, opts, cache)
    };
    let r = match input::name(session).map_err(archived)? {
        Named::Stored { store, object } if !req.cameras.is_empty() => {
            let (store, kind, sha) = input::resolve(&store, &object).map_err(archived)?;
            let object =
                StoreObject::open(&store, kind, &sha, ChunkCache::from_env()).map_err(archived)?;
            let stored = Stored::open(&object, sha).map_err(failed)?;
            opts.stored = Some(&stored);
            replay(session, &opts).map(|run| (run, Some(object.fetched())))
        }
        _ => {
            let path = input::local(session).map_err(archived)?;
            replay(&path, &opts).map(|run| (run, None))
        }
    };
    watch.finish(token);
    let (run, fetched) = r.map_err(failed)?;
    Ok(TimedRun {
        run,
        seconds: started.elapsed().as_secs_f64(),
        fetched,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(sessions: usize, tracks: bool) -> BatchRequest {
        BatchRequest {
            sessions: (0..sessions).map(|i| format!("s{i}.mcap").into()).collect(),
            pipeline: "/nonexistent/p.toml".into(),
            models: "/nonexistent/models".into(),
            out_dir: "/nonexistent/out".into(),
            git_commit: String::new(),
            tracks_from: tracks.then(|| "gt.mcap".into()),
            keypoints_from: None,
            cameras: Vec::new(),
        }
    }

    #[test]
    fn a_layer_of_tracks_is_for_one_session_only() {
        let e = run(&request(2, true), &Unwatched).unwrap_err();
        assert!(matches!(e, BatchError::OneSessionOnly), "{e}");
        assert!(check(&request(1, true)).is_ok());
        assert!(check(&request(3, false)).is_ok());
    }

    #[test]
    fn a_missing_pipeline_stops_the_batch_with_its_own_message() {
        let e = run(&request(1, false), &Unwatched).unwrap_err();
        let BatchError::Pipeline(p) = &e else {
            panic!("expected a pipeline error, got {e}");
        };
        assert_eq!(e.to_string(), p.to_string());
    }

    /// Counts starts and finishes, so every session is seen through.
    #[derive(Default)]
    struct Counting(
        std::sync::atomic::AtomicUsize,
        std::sync::atomic::AtomicUsize,
    );

    impl Watch for Counting {
        type Token = ();
        fn start(&self, _: &Path) {
            self.0.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        }
        fn read(&self, _: &(), _: u64) {}
        fn finish(&self, _: ()) {
            self.1.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        }
    }

    #[test]
    fn a_failed_session_is_named_and_still_finished() {
        let tmp = tempfile::tempdir().unwrap();
        let pipeline = tmp.path().join("p.toml");
        std::fs::copy(
            concat!(env!("CARGO_MANIFEST_DIR"), "/../examples/pipeline-v1.toml"),
            &pipeline,
        )
        .unwrap();
        let mut req = request(2, false);
        req.pipeline = pipeline;
        let watch = Counting::default();
        let results = run(&req, &watch).unwrap();
        assert_eq!(results.len(), 2);
        for (i, r) in results.iter().enumerate() {
            let e = r.as_ref().unwrap_err();
            assert_eq!(e.to_string(), format!("replay of s{i}.mcap failed"));
        }
        assert_eq!(watch.0.into_inner(), 2);
        assert_eq!(watch.1.into_inner(), 2);
    }

    #[test]
    fn frames_per_second_survives_a_zero_time() {
        let t = TimedRun {
            run: RunResult {
                path: "r.mcap".into(),
                run_id: String::new(),
                session_id: String::new(),
                frames: 10,
                failed_frames: 0,
                stage_times: Default::default(),
            },
            seconds: 2.0,
            fetched: None,
        };
        assert_eq!(t.frames_per_second(), 5.0);
        let zero = TimedRun { seconds: 0.0, ..t };
        assert!(zero.frames_per_second().is_finite());
    }
}
