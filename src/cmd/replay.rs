//! `sitecap replay`: re-run a pipeline over archived sessions.

use anyhow::Result;
use replay::pipeline::LoadedPipeline;
use replay::registry::Registry;
use std::path::PathBuf;
use std::process::ExitCode;

/// Run a pipeline (detect, track, rectify, localize, proximity) over sessions into run files.
///
/// Writes DIR/<run-id>.mcap per session: every stage's output per frame on /run/<camera>/...,
/// and the run's provenance (run id, session id, the pipeline verbatim and its sha256, every
/// model's name, version and sha256, sitecap and ONNX Runtime versions, threads). The run id
/// hashes session, pipeline, models and sitecap version, so the same inputs name the same run.
/// The last line of stdout lists the run files.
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
}

fn default_models() -> PathBuf {
    let cwd = PathBuf::from("models");
    if cwd.is_dir() {
        return cwd;
    }
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models")
}

pub fn run(a: Args) -> Result<ExitCode> {
    let p = LoadedPipeline::load(&a.pipeline)?;
    let registry = Registry::new(a.models.unwrap_or_else(default_models));
    let mut paths = Vec::new();
    for s in &a.sessions {
        let started = std::time::Instant::now();
        let r = replay::engine::replay(s, &p, &registry, &a.out)?;
        let secs = started.elapsed().as_secs_f64();
        eprintln!(
            "replayed {} frames of session {} in {secs:.1} s ({:.1} frames/s): run {}",
            r.frames,
            r.session_id,
            r.frames as f64 / secs.max(1e-9),
            r.run_id
        );
        paths.push(r.path.display().to_string());
    }
    println!("{}", paths.join(" "));
    Ok(ExitCode::SUCCESS)
}
