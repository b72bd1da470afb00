//! `sitecap models`: import a user's ONNX detector into the registry, list it, show a card.

use anyhow::Result;
use replay::import::{self, ImportRequest};
use replay::registry::Registry;
use std::path::PathBuf;
use std::process::ExitCode;

/// The model registry: import an ONNX detector (its card written from the model), list, show.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: Sub,
    /// Model registry (default: models/ of the sitecap checkout).
    #[arg(long, value_name = "DIR", global = true)]
    registry: Option<PathBuf>,
    /// Print JSON.
    #[arg(long, global = true)]
    json: bool,
}

#[derive(clap::Subcommand)]
enum Sub {
    /// Copy FILE.onnx into the registry as NAME@VERSION with a card describing it: tensors,
    /// layout, classes (Ultralytics' `names` or --classes), input size, precision, sha256 and
    /// the source's metadata. Refuses what it cannot describe; never overwrites a version.
    Import(ImportRequest),
    /// List the registry's models.
    Ls,
    /// Print a model's card.
    Show { model: String },
}

pub fn run(a: Args) -> Result<ExitCode> {
    let reg = Registry::new(a.registry.unwrap_or_else(super::replay::default_models));
    let model = match a.command {
        Sub::Import(req) => {
            let dir = import::import(&reg, &req)?;
            eprintln!("{}", import::imported_line(&reg, &req)?);
            println!("{}", dir.display());
            return Ok(ExitCode::SUCCESS);
        }
        Sub::Ls => {
            for e in reg.entries() {
                match e {
                    Ok(e) if a.json => println!("{}", serde_json::to_string(&e)?),
                    Ok(e) => println!("{e}"),
                    Err(e) => eprintln!("error: {e}"),
                }
            }
            return Ok(ExitCode::SUCCESS);
        }
        Sub::Show { model } => model,
    };
    let (_, text) = reg.card(&model.parse()?)?;
    match a.json {
        true => println!("{}", import::card_json(&text)?),
        false => print!("{text}"),
    }
    Ok(ExitCode::SUCCESS)
}
