//! `sitecap report`: the self-contained HTML audit report of a metrics (and compare) directory.

use super::signing::{self, SignArgs};
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Render one self-contained HTML report (inline SVG, no network) of a metrics directory and,
/// optionally, a compare directory.
///
/// Sections: summary, per-class AP bars, precision–recall curves, proximity over time against
/// ground truth, prediction error against horizon, verdict confusion, A/B deltas with their
/// intervals, and a provenance table with every session, annotation, model, configuration and
/// binary hash. The report's directory (the parent of --out, which must be new or empty)
/// gets a manifest of the report and of every input file, signed with --sign-key.
#[derive(clap::Args)]
pub struct Args {
    /// A directory written by `sitecap metrics --out`.
    #[arg(long, value_name = "DIR")]
    metrics: PathBuf,
    /// A directory written by `sitecap compare --out`.
    #[arg(long, value_name = "DIR")]
    compare: Option<PathBuf>,
    /// The HTML file to write, e.g. report/report.html (its directory must be new or empty).
    #[arg(long, value_name = "FILE.html")]
    out: PathBuf,
    #[command(flatten)]
    sign: SignArgs,
}

pub fn run(a: Args) -> Result<ExitCode> {
    let Some(name) = a.out.file_name().map(|n| n.to_string_lossy().into_owned()) else {
        bail!("--out {} names no file", a.out.display());
    };
    let dir = a
        .out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    audit::check_out_dir(&dir)
        .context("the report's directory holds the report and its manifest alone")?;
    let key = a.sign.key()?;
    let mut sink = archive::output::Sink::open(a.sign.archive.as_deref())?;
    let html = report::render(&a.metrics, a.compare.as_deref())?;
    let mut inputs = audit::InputEntry::all_in("metrics", &a.metrics)?;
    if let Some(c) = &a.compare {
        inputs.extend(audit::InputEntry::all_in("compare", c)?);
    }
    signing::write_dir(&dir, "report", key.as_ref(), inputs, |tmp| {
        std::fs::write(tmp.join(&name), html.as_bytes()).with_context(|| format!("writing {name}"))
    })?;
    sink.push(&[&dir])?;
    eprintln!(
        "report {} ({} KiB){}",
        a.out.display(),
        html.len() / 1024,
        if key.is_some() {
            ", manifest signed"
        } else {
            ""
        }
    );
    println!("{}", a.out.display());
    Ok(ExitCode::SUCCESS)
}
