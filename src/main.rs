//! `sitecap`: the command-line program. Each subcommand lives in `cmd/`; the libraries do
//! the work, this layer parses arguments, shows progress and turns errors into messages.

mod cmd;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "sitecap",
    version,
    about = "Record-and-replay data platform for visual hazard monitoring on co-robotic construction sites",
    long_about = "sitecap archives every camera stream of a site session in MCAP, re-runs perception \
models deterministically over archived sessions, and computes accuracy reports.\n\n\
Layers: a session (<session-id>.mcap, immutable camera frames and site metadata), annotations \
(<name>.gt.mcap, ground truth referring to a session id) and runs (<run-id>.mcap, every stage's \
output with its provenance)."
)]
struct Cli {
    /// More log output on stderr (-v info, -vv debug); SITECAP_LOG overrides.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    Ingest(cmd::ingest::Args),
    ExportVideo(cmd::export_video::Args),
    Annotate(cmd::annotate::Args),
    Inspect(cmd::inspect::Args),
    Recover(cmd::recover::Args),
    Metrics(cmd::metrics::Args),
    Simulate(cmd::simulate::Args),
    Replay(cmd::replay::Args),
    Monitor(monitor::MonitorRequest),
    Models(cmd::models::Args),
    Compare(cmd::compare::Args),
    Report(cmd::report::Args),
    Keygen(cmd::signing::KeygenArgs),
    VerifyReport(cmd::signing::VerifyReportArgs),
    Verify(cmd::verify::Args),
    Doctor(cmd::doctor::Args),
    Archive(cmd::archive::Args),
    /// Replay and score a store's sessions on a Ray cluster: runs `sitecap.fleet` of the
    /// Python package (pip install sitecap[fleet]; docs/fleet.md).
    #[command(disable_help_flag = true)]
    Fleet {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
    Record(record::RecordRequest),
    /// The fleet's long-lived worker: a JSON job a line on stdin, its answer a line on stdout.
    #[command(hide = true)]
    FleetWorker,
}

fn init_logging(verbose: u8) {
    let default = match verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_env("SITECAP_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .init();
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging(cli.verbose);
    let result = match cli.command {
        Command::Ingest(a) => cmd::ingest::run(a),
        Command::ExportVideo(a) => cmd::export_video::run(a),
        Command::Annotate(a) => cmd::annotate::run(a),
        Command::Inspect(a) => cmd::inspect::run(a),
        Command::Recover(a) => cmd::recover::run(a),
        Command::Metrics(a) => cmd::metrics::run(a),
        Command::Simulate(a) => cmd::simulate::run(a),
        Command::Replay(a) => cmd::replay::run(a),
        Command::Monitor(a) => cmd::monitor::run(a),
        Command::Models(a) => cmd::models::run(a),
        Command::Compare(a) => cmd::compare::run(a),
        Command::Report(a) => cmd::report::run(a),
        Command::Keygen(a) => cmd::signing::keygen(a),
        Command::VerifyReport(a) => cmd::signing::verify_report(a),
        Command::Verify(a) => cmd::verify::run(a),
        Command::Doctor(a) => cmd::doctor::run(a),
        Command::Archive(a) => cmd::archive::run(a),
        Command::Fleet { args } => fleet(args),
        Command::Record(r) => cmd::record(r),
        Command::FleetWorker => fleet::serve_stdio(env!("SITECAP_GIT_COMMIT"))
            .map(|()| ExitCode::SUCCESS)
            .map_err(Into::into),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// `sitecap fleet ...` runs the Python package's driver (installed beside this binary by
/// the wheel, else on PATH), telling it to use this binary.
fn fleet(args: Vec<std::ffi::OsString>) -> anyhow::Result<ExitCode> {
    // The driver is the Python package's `sitecap.fleet`, run by the Python of the
    // environment the wheel installed this binary into (its bin/ holds both), else by the
    // python3 on PATH. (A maturin "bin" wheel cannot also carry a console script.)
    let me = std::env::current_exe()?;
    let beside = me.with_file_name("python3");
    let python = if beside.is_file() {
        beside
    } else {
        "python3".into()
    };
    let mut c = std::process::Command::new(&python);
    c.args(["-m", "sitecap.fleet"]).args(args);
    let status = c.env("SITECAP_BIN", &me).status().map_err(|e| {
        let fix = "install the Python package: pip install 'sitecap[fleet]' (docs/fleet.md)";
        anyhow::anyhow!(
            "cannot run {} -m sitecap.fleet: {e}; {fix}",
            python.display()
        )
    })?;
    Ok(ExitCode::from(
        status.code().unwrap_or(1).clamp(0, 255) as u8
    ))
}
