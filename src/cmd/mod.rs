//! One module per subcommand.

pub mod annotate;
pub mod archive;
pub mod compare;
pub mod doctor;
pub mod export_video;
pub mod ingest;
pub mod inspect;
pub mod metrics;
pub mod models;
pub mod monitor;
pub mod recover;
pub mod replay;
pub mod report;
pub mod signing;
pub mod simulate;
pub mod verify;

/// Prints `value` as pretty JSON with `--json`, else its text (whole lines).
pub fn emit<T: serde::Serialize + ?Sized>(
    json: bool,
    value: &T,
    text: impl FnOnce(&T) -> String,
) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(value)?);
    } else {
        print!("{}", text(value));
    }
    Ok(())
}

/// `sitecap record` (docs/recording.md): the summary on stderr, each segment's path on stdout.
pub fn record(req: record::RecordRequest) -> anyhow::Result<std::process::ExitCode> {
    let run = |feeds| record::record(&req, feeds, Default::default());
    let (s, live) = liveview::with_live(req.live, run)?;
    eprint!("{}", live.map(|l| l.render()).unwrap_or_default());
    let s = s?;
    eprint!("{}", s.render());
    print!("{}", s.paths());
    Ok(std::process::ExitCode::SUCCESS)
}
