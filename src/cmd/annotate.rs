//! `sitecap annotate`: ground truth in and out, and its validation. The requests are the
//! `annotate` crate's own types, whose fields are the options (and whose comments their help).

use annotate::export::ExportRequest;
use annotate::import::ImportRequest;
use annotate::validate::ValidateRequest;
use anyhow::Result;
use std::process::ExitCode;

/// Import, export and validate ground truth (the annotation layer).
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand)]
enum Command {
    Import(ImportRequest),
    Export(ExportRequest),
    Validate(ValidateRequest),
}

pub fn run(a: Args) -> Result<ExitCode> {
    match a.command {
        Command::Import(req) => {
            let r = annotate::import::run(&req)?;
            eprintln!("{}", r.summary());
            println!("{}", r.path.display());
        }
        Command::Export(req) => {
            let summary = annotate::export::run(&req)?;
            eprintln!("{}", summary.summary());
            println!("{}", summary.dir.display());
        }
        Command::Validate(req) => return validate(&req),
    }
    Ok(ExitCode::SUCCESS)
}

fn validate(req: &ValidateRequest) -> Result<ExitCode> {
    let problems = annotate::validate::run(req)?;
    if problems.is_empty() {
        println!("ok: no problems found");
        return Ok(ExitCode::SUCCESS);
    }
    for p in &problems {
        println!("{p}");
    }
    eprintln!("{} problem(s)", problems.len());
    Ok(ExitCode::FAILURE)
}
