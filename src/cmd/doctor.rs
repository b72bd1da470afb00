//! `sitecap doctor`: checks that the native parts sitecap needs are in place.

use anyhow::{Context, Result};
use std::process::ExitCode;

/// Check the set-up: ONNX Runtime's library is found and loads (and which version it is).
#[derive(clap::Args)]
pub struct Args {
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> Result<ExitCode> {
    let info = replay::onnx_runtime::info().context("ONNX Runtime is not usable")?;
    super::emit(a.json, &info.doctor_json(), |_| info.doctor_text())?;
    if let Some(w) = info.version_warning() {
        eprintln!("{w}");
    }
    Ok(ExitCode::SUCCESS)
}
