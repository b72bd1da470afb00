//! `sitecap replay`: re-run a pipeline over archived sessions.

use anyhow::{Context, Result};
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use rayon::prelude::*;
use replay::engine::{ReplayOptions, RunResult};
use replay::pipeline::LoadedPipeline;
use replay::registry::Registry;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

/// Run a pipeline (detect, track, rectify, localize, proximity, and predict, relate, pose and
/// the force check where the pipeline has them) over sessions into run files.
///
/// Writes DIR/<run-id>.mcap per session: every stage's output per frame on /run/<camera>/...,
/// a Foxglove image overlay on /cam/<camera>/overlay and a ground-plane scene on
/// /run/<camera>/scene, and the run's provenance (run id, session id, the pipeline verbatim
/// and its sha256, every model's name, version and sha256, sitecap version and git commit,
/// ONNX Runtime version, threads). The run id hashes session, pipeline, models and sitecap
/// version, so the same inputs name the same run, and the file is the same byte for byte at
/// any thread count. Sessions run in parallel (RAYON_NUM_THREADS sets the pool; frames of a
/// session are decoded and detected on the same pool). The last line of stdout lists the run
/// files.
#[derive(clap::Args)]
pub struct Args {
    /// Session files to replay.
    #[arg(long = "session", value_name = "S.mcap", required = true, num_args = 1..)]
    sessions: Vec<PathBuf>,
    /// Pipeline configuration (TOML); see examples/pipeline-v1.toml.
    #[arg(long, value_name = "P.toml")]
    pipeline: PathBuf,
    /// Directory for the run files.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Model registry (default: models/ of the sitecap checkout).
    #[arg(long, value_name = "DIR")]
    models: Option<PathBuf>,
    /// Print one JSON object per run (paths, frames, seconds, frames per second, seconds per
    /// stage) before the last line.
    #[arg(long)]
    json: bool,
    /// Take the tracks (boxes, classes, track ids, world positions) from this annotation
    /// layer of the session instead of detect, track, rectify and localize: to score the
    /// later stages (a predictor, say) alone. One session only.
    #[arg(long, value_name = "GT.mcap")]
    tracks_from: Option<PathBuf>,
    /// The 2D keypoints of the pose stage (`[pose] keypoints = "annotations"`), from this
    /// annotation layer of the session, matched to the run's workers by box overlap. One
    /// session only.
    #[arg(long, value_name = "GT.mcap")]
    keypoints_from: Option<PathBuf>,
}

pub fn default_models() -> PathBuf {
    let cwd = PathBuf::from("models");
    if cwd.is_dir() {
        return cwd;
    }
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models")
}

fn bar(bars: &MultiProgress, session: &Path) -> ProgressBar {
    let len = std::fs::metadata(session).map(|m| m.len()).unwrap_or(0);
    let bar = bars.add(ProgressBar::new(len));
    if let Ok(style) = ProgressStyle::with_template(
        "{spinner} replay {msg} [{bar:30}] {bytes}/{total_bytes} {bytes_per_sec} eta {eta}",
    ) {
        bar.set_style(style.progress_chars("=> "));
    }
    let name = session.file_name().unwrap_or_default().to_string_lossy();
    bar.set_message(name.chars().take(16).collect::<String>());
    bar
}

pub fn run(a: Args) -> Result<ExitCode> {
    if (a.tracks_from.is_some() || a.keypoints_from.is_some()) && a.sessions.len() > 1 {
        anyhow::bail!(
            "--tracks-from and --keypoints-from name one session's annotation layer; replay one session at a time with them"
        );
    }
    let p = LoadedPipeline::load(&a.pipeline)?;
    let registry = Registry::new(a.models.unwrap_or_else(default_models));
    let bars = MultiProgress::new();
    if !std::io::stderr().is_terminal() {
        bars.set_draw_target(ProgressDrawTarget::hidden());
    }
    let results: Vec<Result<(RunResult, f64)>> = a
        .sessions
        .par_iter()
        .map(|s| {
            let bar = bar(&bars, s);
            let report = |bytes: u64| bar.set_position(bytes);
            let opts = ReplayOptions {
                git_commit: env!("SITECAP_GIT_COMMIT").to_string(),
                progress: Some(&report),
                tracks_from: a.tracks_from.clone(),
                keypoints_from: a.keypoints_from.clone(),
            };
            let started = Instant::now();
            let r = replay::engine::replay(s, &p, &registry, &a.out, &opts)
                .with_context(|| format!("replay of {} failed", s.display()));
            bar.finish_and_clear();
            r.map(|r| (r, started.elapsed().as_secs_f64()))
        })
        .collect();
    let mut paths = Vec::new();
    let mut first_error = None;
    for r in results {
        match r {
            Ok((r, secs)) => {
                report(&r, secs, a.json);
                paths.push(r.path.display().to_string());
            }
            Err(e) => {
                eprintln!("error: {e:#}");
                first_error.get_or_insert(e);
            }
        }
    }
    if let Some(e) = first_error {
        return Err(e);
    }
    println!("{}", paths.join(" "));
    Ok(ExitCode::SUCCESS)
}

fn report(r: &RunResult, secs: f64, json: bool) {
    let fps = r.frames as f64 / secs.max(1e-9);
    eprintln!(
        "replayed {} frames of session {} in {secs:.1} s ({fps:.1} frames/s{}): run {}",
        r.frames,
        r.session_id,
        if r.failed_frames > 0 {
            format!(", {} frames failed to decode", r.failed_frames)
        } else {
            String::new()
        },
        r.run_id
    );
    if json {
        let v = serde_json::json!({
            "run": r.path,
            "run_id": r.run_id,
            "session_id": r.session_id,
            "frames": r.frames,
            "failed_frames": r.failed_frames,
            "seconds": secs,
            "frames_per_second": fps,
            "stage_seconds": r.stage_times,
        });
        println!("{v}");
    }
}
