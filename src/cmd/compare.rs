//! `sitecap compare`: the arguments and printing of an A/B comparison; the comparison itself
//! is `scoring::compare`'s.

use super::signing::{self, SignArgs};
use anyhow::Result;
use scoring::compare::{self, Bootstrap, Side};
use scoring::compare_dir;
use scoring::layers::read_layers;
use std::path::PathBuf;
use std::process::ExitCode;

/// Compare two sets of runs (A and B: two model versions over the same sessions) against the
/// same annotations.
///
/// Every metric side by side (COCO AP, AP50, AP75, VOC 11-point mAP, proximity MADE and MAPE,
/// verdict accuracy, missed-hazard and false-alarm rates) with its delta B − A and a paired
/// bootstrap 95% confidence interval over sessions and frames (seeded; the seed is
/// recorded). Writes DIR/compare_summary.parquet, DIR/regressions.parquet (objects A found and
/// B missed and the reverse, new and fixed false positives, verdicts that changed),
/// DIR/compare.json and a manifest of every input and output (signed with --sign-key). The
/// terminal summary says which version is better on what, and whether it is significant.
#[derive(clap::Args)]
pub struct Args {
    /// Runs of version A (one per session).
    #[arg(long = "a", value_name = "RUN", required = true, num_args = 1..)]
    a: Vec<PathBuf>,
    /// Runs of version B, over the same sessions.
    #[arg(long = "b", value_name = "RUN", required = true, num_args = 1..)]
    b: Vec<PathBuf>,
    /// The annotation layers of those sessions (one per session).
    #[arg(long, value_name = "GT", required = true, num_args = 1..)]
    gt: Vec<PathBuf>,
    /// Output directory (must not exist yet, or be empty).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Bootstrap resamples.
    #[arg(long, default_value_t = 1000)]
    resamples: usize,
    /// Seed of the bootstrap's draws (recorded in the outputs).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print the comparison as JSON.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    sign: SignArgs,
}

pub fn run(args: Args) -> Result<ExitCode> {
    audit::check_out_dir(&args.out)?;
    let key = args.sign.key()?;
    let mut sink = archive::output::Sink::open(args.sign.archive.as_deref())?;
    let a = Side::new("A", read_layers(&archive::input::local_all(&args.a)?)?)?;
    let b = Side::new("B", read_layers(&archive::input::local_all(&args.b)?)?)?;
    let gt = compare::truths(read_layers(&archive::input::local_all(&args.gt)?)?)?;
    let boot = Bootstrap {
        resamples: args.resamples,
        seed: args.seed,
    };
    let c = compare::compare(&a, &b, &gt, boot)?;
    let inputs = compare_dir::inputs(&a, &b, &gt)?;
    signing::write_dir(&args.out, "compare", key.as_ref(), inputs, |dir| {
        Ok(compare_dir::write(dir, &c, &a, &b)?)
    })?;
    sink.push(&[&args.out])?;
    let summary = compare_dir::summary_json(&c, &a, &b)?;
    super::emit(args.json, &summary, |_| c.text(&a, &b))?;
    println!("{}", args.out.display());
    Ok(ExitCode::SUCCESS)
}
