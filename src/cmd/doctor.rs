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
    if a.json {
        let v = serde_json::json!({
            "sitecap_version": schemas::SITECAP_VERSION,
            "onnxruntime_version": info.version,
            "onnxruntime_path": info.path,
            "onnxruntime_build": info.build_info,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!("sitecap      {}", schemas::SITECAP_VERSION);
        println!("onnxruntime  {} ({})", info.version, info.path.display());
    }
    if info.version != replay::onnx_runtime::ORT_VERSION {
        eprintln!(
            "warning: sitecap is tested with ONNX Runtime {}, this is {}",
            replay::onnx_runtime::ORT_VERSION,
            info.version
        );
    }
    Ok(ExitCode::SUCCESS)
}
