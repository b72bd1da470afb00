//! The fleet worker (`sitecap fleet-worker`, hidden): one long-lived sitecap process per
//! Ray worker, so a session's task pays neither a process start nor a model load. The
//! Python driver's task (python/sitecap/fleet.py) writes one job a line on the process's
//! stdin, a JSON [`Job`]; the process answers one line on stdout, `{"ok": true, ...}` with
//! the run ([`Done`]) or `{"ok": false, "error": "..."}`, and reads the next. It ends at
//! the end of its input (the Ray worker gone).
//!
//! A job is what `sitecap replay --session S --pipeline P --models M --out DIR --archive
//! STORE` does: the session fetched from the store, replayed with `replay::engine`, the run
//! file pushed into the store. So the run file is that command's, byte for byte; only the
//! detector's and keypoint model's sessions are kept from one job to the next
//! (`replay::warm`), and the opened stores.

use archive::output::Sink;
use replay::engine::{replay_warm, ReplayOptions};
use replay::pipeline::LoadedPipeline;
use replay::registry::Registry;
use replay::warm::ModelCache;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::time::Instant;

/// One session to replay.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Job {
    /// The session: a local file, or a stored object (`STORE/sessions/<sha256>.mcap`).
    pub session: PathBuf,
    /// Pipeline configuration (TOML).
    pub pipeline: PathBuf,
    /// Model registry.
    pub models: PathBuf,
    /// Directory for the run file.
    pub out: PathBuf,
    /// The store the run file is pushed into (none: only written under `out`).
    #[serde(default)]
    pub archive: Option<String>,
}

/// A job's run, and where its time went (seconds).
#[derive(Debug, Clone, Serialize)]
pub struct Done {
    pub run: PathBuf,
    pub run_id: String,
    pub session_id: String,
    pub frames: u64,
    /// The replay's (as `sitecap replay --json` says it).
    pub seconds: f64,
    /// Fetching the session from the store.
    pub fetch_seconds: f64,
    /// Pushing the run into the store.
    pub push_seconds: f64,
    /// Whether the models were kept from an earlier job.
    pub models_kept: bool,
}

/// What a job's failure says: the error and every cause, as `sitecap` prints it.
#[derive(Debug)]
pub struct Failed(pub String);

fn failed(e: &(dyn std::error::Error + 'static)) -> Failed {
    let mut text = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        text.push_str(&format!(": {c}"));
        cause = c.source();
    }
    Failed(text)
}

/// The state a worker keeps from one job to the next.
pub struct Worker {
    git_commit: String,
    models: ModelCache,
    sinks: BTreeMap<String, Sink>,
}

impl Worker {
    /// A worker whose runs record `git_commit` (the binary's).
    pub fn new(git_commit: &str) -> Worker {
        Worker {
            git_commit: git_commit.to_string(),
            models: ModelCache::default(),
            sinks: BTreeMap::new(),
        }
    }

    /// Does one job.
    pub fn run(&mut self, job: &Job) -> Result<Done, Failed> {
        let started = Instant::now();
        let session = archive::input::local(&job.session).map_err(|e| failed(&e))?;
        let fetch_seconds = started.elapsed().as_secs_f64();
        // Opened before the replay, so an unreachable store costs no replay.
        self.open_sink(job.archive.as_deref())?;
        let p = LoadedPipeline::load(&job.pipeline).map_err(|e| failed(&e))?;
        let opts = ReplayOptions {
            git_commit: self.git_commit.clone(),
            ..Default::default()
        };
        let hits = self.models.hits;
        let started = Instant::now();
        let registry = Registry::new(&job.models);
        let run = replay_warm(&session, &p, &registry, &job.out, &opts, &mut self.models).map_err(
            |e| {
                let f = failed(&e);
                Failed(format!("replay of {} failed: {}", session.display(), f.0))
            },
        )?;
        let seconds = started.elapsed().as_secs_f64();
        let started = Instant::now();
        if let Some(sink) = job.archive.as_deref().and_then(|u| self.sinks.get_mut(u)) {
            sink.push(&[&run.path]).map_err(|e| failed(&e))?;
        }
        Ok(Done {
            run: run.path,
            run_id: run.run_id,
            session_id: run.session_id,
            frames: run.frames,
            seconds,
            fetch_seconds,
            push_seconds: started.elapsed().as_secs_f64(),
            models_kept: self.models.hits > hits,
        })
    }

    /// The store `uri` names, opened once (a store that cannot be reached is not kept, so
    /// the next try opens it again).
    fn open_sink(&mut self, uri: Option<&str>) -> Result<(), Failed> {
        let Some(uri) = uri else { return Ok(()) };
        if !self.sinks.contains_key(uri) {
            let sink = Sink::open(Some(uri)).map_err(|e| failed(&e))?;
            self.sinks.insert(uri.to_string(), sink);
        }
        Ok(())
    }

    /// A job line's answer line (no newline).
    pub fn answer(&mut self, line: &str) -> String {
        let reply = match serde_json::from_str::<Job>(line) {
            Ok(job) => self.run_caught(&job),
            Err(e) => Err(Failed(format!("a job line is not a job: {e}: {line}"))),
        };
        let value = match reply {
            Ok(done) => {
                let mut v = serde_json::to_value(done).unwrap_or_default();
                v["ok"] = true.into();
                v
            }
            Err(Failed(error)) => serde_json::json!({"ok": false, "error": error}),
        };
        value.to_string()
    }

    /// [`run`](Self::run), a panic answered as a failure so the process serves on (the
    /// models it held are dropped and loaded again by the next job).
    fn run_caught(&mut self, job: &Job) -> Result<Done, Failed> {
        let caught = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| self.run(job)));
        caught.unwrap_or_else(|panic| {
            let what = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            self.models = ModelCache::default();
            Err(Failed(format!(
                "the replay of {} panicked: {what}",
                job.session.display()
            )))
        })
    }
}

/// Answers every job line of `input` on `output`, until the input ends.
pub fn serve(
    input: impl BufRead,
    mut output: impl Write,
    worker: &mut Worker,
) -> std::io::Result<()> {
    for line in input.lines() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        writeln!(output, "{}", worker.answer(&line))?;
        output.flush()?;
    }
    Ok(())
}

/// [`serve`] on stdin and stdout: `sitecap fleet-worker`.
pub fn serve_stdio(git_commit: &str) -> std::io::Result<()> {
    serve(
        std::io::stdin().lock(),
        std::io::stdout().lock(),
        &mut Worker::new(git_commit),
    )
}
