//! `sitecap metrics`: the arguments and printing of scoring run layers against annotation
//! layers and of the standalone evaluators; the scoring itself is the `scoring` crate's.

use anyhow::{bail, Result};
use scoring::files;
use scoring::layers;
use std::path::PathBuf;
use std::process::ExitCode;

/// Accuracy metrics: of run layers against annotation layers (`--run ... --gt ...`), or of
/// files people already have (`coco`, `traj`, `pose`).
///
/// With --run and --gt, each run is joined with the annotation layer of its session on
/// (camera, frame timestamp); frames on one side only are counted and reported, never
/// silently dropped; a run whose session has no annotations is refused, naming both ids.
/// Parquet tables go to DIR/<run-id>/ (docs/reports.md), with DIR/manifest.json listing the
/// sha256 of every table and input, signed with --sign-key (`sitecap verify-report`). DIR
/// must be new (or empty): it is written whole or not at all.
///
/// Bad input (NaN, negative box sizes, unknown ids, malformed files) is an error naming the
/// file and the record, with exit code 1.
#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct Args {
    #[command(subcommand)]
    what: Option<What>,
    /// Run layers (RUN.mcap) to evaluate.
    #[arg(long = "run", value_name = "RUN.mcap", num_args = 1..)]
    runs: Vec<PathBuf>,
    /// Annotation layers (GT.mcap) of the runs' sessions.
    #[arg(long = "gt", value_name = "GT.mcap", num_args = 1..)]
    gts: Vec<PathBuf>,
    /// Directory for the Parquet tables, one folder per run.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Print the results as JSON.
    #[arg(long)]
    json: bool,
    /// Score the one run apart into FILE (a state for a later --states merge) instead.
    #[arg(long, value_name = "FILE", requires = "runs")]
    state_out: Option<PathBuf>,
    /// Merge runs scored apart (--state-out), in session-id order, instead of --run/--gt.
    #[arg(long, value_name = "FILE", num_args = 1.., conflicts_with_all = ["runs", "gts"])]
    states: Vec<PathBuf>,
    #[command(flatten)]
    sign: super::signing::SignArgs,
}

#[derive(clap::Subcommand)]
enum What {
    Coco(files::CocoFiles),
    Traj(files::TrajFiles),
    Pose(files::PoseFiles),
}

pub fn run(a: Args) -> Result<ExitCode> {
    match a.what {
        Some(What::Coco(c)) => {
            let r = c.evaluate()?;
            super::emit(c.json, &serde_json::to_value(r.json())?, |_| r.text())
        }
        Some(What::Traj(t)) => {
            let r = t.evaluate()?;
            super::emit(t.json, &serde_json::to_value(&r)?, |_| r.text())
        }
        Some(What::Pose(p)) => {
            let r = p.evaluate()?;
            super::emit(p.json, &serde_json::to_value(&r.summary)?, |_| r.text())
        }
        None if !a.states.is_empty() => {
            let (records, inputs) = layers::merge_scored(layers::read_scored(&a.states)?)?;
            write_and_print(&a, &records, || Ok(inputs))
        }
        None if !a.runs.is_empty() && !a.gts.is_empty() => run_layers(&a),
        None => bail!("give --run RUN.mcap... with --gt GT.mcap..., or one of the coco, traj and pose commands (see --help)"),
    }?;
    Ok(ExitCode::SUCCESS)
}

/// Scores each run against its session's annotations (`scoring::layers`), writes the
/// tables of each with --out, and prints each run's results in the order given.
fn run_layers(a: &Args) -> Result<()> {
    let truths = layers::read_layers(&archive::input::local_all(&a.gts)?)?;
    let runs = layers::read_layers(&archive::input::local_all(&a.runs)?)?;
    if let Some(file) = &a.state_out {
        let ([run], [gt]) = (&a.runs[..], &a.gts[..]) else {
            bail!("--state-out scores one run: give one --run and its --gt");
        };
        return Ok(layers::write_apart(file, &runs, &truths, run, gt)?);
    }
    let records = layers::score_runs(&runs, &truths)?;
    write_and_print(a, &records, || Ok(layers::inputs(&runs, &truths)?))
}

/// Writes the tables of `records` with --out (a manifest of `inputs`), and prints them.
fn write_and_print(
    a: &Args,
    records: &[scoring::RunRecord],
    inputs: impl FnOnce() -> Result<Vec<audit::InputEntry>>,
) -> Result<()> {
    if let Some(dir) = &a.out {
        audit::check_out_dir(dir)?;
    }
    let key = a.sign.key()?;
    let mut sink = archive::output::Sink::open(a.sign.archive.as_deref())?;
    if let Some(dir) = &a.out {
        super::signing::write_dir(dir, "metrics", key.as_ref(), inputs()?, |tmp| {
            Ok(scoring::tables::write_runs(tmp, records)?)
        })?;
        sink.push(&[dir])?;
    }
    // Through a `Value`, so the keys print sorted.
    super::emit(a.json, &serde_json::to_value(records)?, |_| {
        records.iter().map(|r| r.scores.headline()).collect()
    })
}
