//! `sitecap verify`: re-run a run from its provenance and compare, byte for byte
//! (`replay::verify` does the work; this parses, prints and names the options).

use anyhow::{bail, Context, Result};
use replay::registry::Registry;
use replay::verify::VerifyRequest;
use std::path::PathBuf;
use std::process::ExitCode;

/// Re-run a run from its provenance (the same session, pipeline and models) and say whether
/// it reproduces.
///
/// Reads the run's `sitecap.RunInfo`, finds its session (by id: `<session-id>.mcap` beside the
/// run, in the run's parent directory or its subdirectories, or `--session`), checks every
/// model it names is in the registry with the same sha256, replays into a temporary
/// directory and compares: "reproduced bit for bit", or the first message that differs.
/// Exit code 1 when it does not reproduce or cannot be re-run.
#[derive(clap::Args)]
pub struct Args {
    /// The run file to verify.
    #[arg(value_name = "RUN.mcap")]
    run: PathBuf,
    /// The session file (default: found by its id near the run).
    #[arg(long, value_name = "S.mcap")]
    session: Option<PathBuf>,
    /// Model registry (default: models/ of the sitecap checkout).
    #[arg(long, value_name = "DIR")]
    models: Option<PathBuf>,
    /// The annotation layer the run took its tracks from (default: found by its recorded
    /// file name near the run or the session, and checked against its recorded sha256).
    #[arg(long, value_name = "GT.mcap")]
    tracks_from: Option<PathBuf>,
    /// The annotation layer the run took its 2D keypoints from (found likewise).
    #[arg(long, value_name = "GT.mcap")]
    keypoints_from: Option<PathBuf>,
}

pub fn run(a: Args) -> Result<ExitCode> {
    let registry = Registry::new(a.models.unwrap_or_else(super::replay::default_models));
    let scratch = tempfile::tempdir().context("creating a temporary directory")?;
    let request = VerifyRequest {
        run: &archive::input::local(&a.run)?,
        session: archive::input::local_opt(a.session)?,
        registry: &registry,
        tracks_from: archive::input::local_opt(a.tracks_from)?,
        keypoints_from: archive::input::local_opt(a.keypoints_from)?,
        git_commit: env!("SITECAP_GIT_COMMIT").to_string(),
        scratch: scratch.path(),
    };
    let v = replay::verify::verify(&request)?;
    match v.difference {
        None => println!(
            "reproduced bit for bit: run {} of session {} ({} frames)",
            v.run_id, v.session_id, v.frames
        ),
        Some(d) => bail!(
            "not reproduced: run {} differs from its re-run: {d}",
            v.run_id
        ),
    }
    Ok(ExitCode::SUCCESS)
}
