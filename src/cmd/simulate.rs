//! `sitecap simulate`: synthetic sessions with exact ground truth.

use anyhow::{bail, Result};
use simulate::scenario::LoadedScenario;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

/// Render a synthetic site session and its exact ground truth.
///
/// Writes DIR/<session-id>.mcap (the session: camera frames and site metadata, as `ingest`
/// writes them) and DIR/<session-id>.gt.mcap (the annotation layer: boxes, tracks, world
/// positions, homographies, distances, relations, poses and true verdicts). The same
/// scenario and seed give byte-identical files. Scenario files are documented in
/// docs/scenarios.md; `--list` names the shipped ones.
#[derive(clap::Args)]
pub struct Args {
    /// A shipped scenario's name, or a scenario TOML file.
    #[arg(long, value_name = "NAME|FILE", required_unless_present = "list")]
    scenario: Option<String>,
    /// Seed of every random choice (textures, noise, camera jitter, dust).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Directory for the session and annotation files.
    #[arg(long, value_name = "DIR", required_unless_present = "list")]
    out: Option<PathBuf>,
    /// Store the frames as `jpeg` images or as `h264` video (libx264, deterministic).
    #[arg(long, value_name = "jpeg|h264", default_value = "jpeg")]
    video: simulate::SimVideo,
    /// Also write the frames and boxes as a YOLO training set (images/, labels/, data.yaml).
    #[arg(long, value_name = "DIR")]
    export_yolo: Option<PathBuf>,
    /// List the shipped scenarios and exit.
    #[arg(long)]
    list: bool,
    /// If identical files are already there, succeed with their paths.
    #[arg(long)]
    skip_existing: bool,
    /// Print the result as JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> Result<ExitCode> {
    if a.list {
        print!("{}", simulate::scenario::shipped_list()?);
        return Ok(ExitCode::SUCCESS);
    }
    let (Some(name), Some(out)) = (a.scenario, a.out) else {
        bail!("--scenario and --out are required")
    };
    let scenario = LoadedScenario::load(&name)?;
    let started = std::time::Instant::now();
    let r = simulate::simulate(simulate::SimulateOptions {
        scenario,
        video: a.video,
        seed: a.seed,
        out_dir: out,
        export_yolo: a.export_yolo,
        progress: std::io::stderr().is_terminal(),
        existing_ok: a.skip_existing,
    })?;
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        eprint!(
            "{}",
            r.summary(&name, a.seed, started.elapsed().as_secs_f64())
        );
    }
    println!("{}", r.session.display());
    println!("{}", r.annotations.display());
    Ok(ExitCode::SUCCESS)
}
