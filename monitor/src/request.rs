//! `sitecap monitor` as one call: its options ([`MonitorRequest`], the command line) and
//! [`run`], which records the cameras (through `record::record`, the monitor one of its
//! watchers) or plays the source file into the monitor's feed on a thread of its own, and
//! runs the monitor on it until the recording ends.

use crate::alert::{AlertUrl, Alerter};
use crate::latency::LatencyLog;
use crate::segment::Setup;
use crate::{Monitor, MonitorError, SegmentRun, VerdictChange};
use livefeed::{feed, Feed, WhenFull};
use std::path::{Path, PathBuf};

/// Run a pipeline live on a recording: each verdict change as a JSON line on stdout, the run
/// of each segment written beside it when it closes (byte for byte what `sitecap replay` of
/// the segment writes). docs/monitor.md describes the JSON keys, the alerts and what
/// happens when the monitor falls behind.
#[derive(Debug, Clone, clap::Args)]
// The recorder's options are required by `sitecap record`; here only without --source.
#[command(
    mut_arg("site", |a| a.required(false).required_unless_present("source")),
    mut_arg("out", |a| a.required(false).required_unless_present("source")),
    mut_arg("cameras", |a| a.required(false).required_unless_present("source"))
)]
pub struct MonitorRequest {
    /// Pipeline configuration (TOML); see examples/pipeline-v1.toml.
    #[arg(long, value_name = "P.toml")]
    pub pipeline: PathBuf,
    /// A session file played as the recording (one segment), instead of cameras.
    #[arg(
        long,
        value_name = "SESSION.mcap",
        required_unless_present = "cameras",
        conflicts_with = "cameras"
    )]
    pub source: Option<PathBuf>,
    /// Play the source at its own rate (else as fast as it reads: the monitor then falls
    /// behind and catches up from the file).
    #[arg(long)]
    pub realtime: bool,
    /// Directory for the run files (default: beside each segment).
    #[arg(long, value_name = "DIR")]
    pub runs: Option<PathBuf>,
    /// Model registry (default: models/ of the sitecap checkout).
    #[arg(long, value_name = "DIR")]
    pub models: Option<PathBuf>,
    /// POST each verdict change's JSON here (http://HOST:PORT/PATH), retried on its own
    /// thread, never holding up the pipeline.
    #[arg(long, value_name = "URL")]
    pub alert_url: Option<AlertUrl>,
    /// Events the monitor's feed holds before it rejects units (and falls back to the file).
    #[arg(long, value_name = "N", default_value_t = 512)]
    pub buffer: usize,
    /// Write each frame's latency here: from its unit handed to the feed to its verdict
    /// record (a tab-separated line per frame; docs/monitor.md, bench/monitor).
    #[arg(long, value_name = "FILE")]
    pub latency_log: Option<PathBuf>,
    /// Live cameras, recorded exactly as `sitecap record` does (its options: --site, --out,
    /// --segment, --live, CAMERA=SOURCE), each segment's run written beside it.
    #[command(flatten)]
    pub record: Option<record::RecordRequest>,
}

/// Where the monitor's events come from.
enum Input<'a> {
    File(&'a Path),
    Cameras(&'a record::RecordRequest),
}

/// What the monitor did.
#[derive(Debug, serde::Serialize)]
pub struct MonitorSummary {
    /// What the recorder wrote (cameras only) and what the live view served.
    pub recording: Option<record::Summary>,
    pub live: Option<liveview::LiveStats>,
    pub runs: Vec<SegmentRun>,
    pub changes: u64,
    pub alerts: Option<crate::alert::AlertCounts>,
}

impl MonitorSummary {
    /// The lines the command prints on stderr at the end.
    pub fn render(&self) -> String {
        let mut s = String::new();
        if let Some(r) = &self.recording {
            s += &r.render();
        }
        if let Some(l) = &self.live {
            s += &l.render();
        }
        for r in &self.runs {
            let how = match &r.replayed_because {
                None => "live".to_string(),
                Some(why) => format!("replayed from the file: {why}"),
            };
            s += &format!(
                "segment {} {}: run {} ({how})\n",
                r.index,
                r.segment.display(),
                r.run.display()
            );
        }
        s += &format!("{} verdict changes", self.changes);
        if let Some(a) = &self.alerts {
            s += &format!(
                "; alerts: {} delivered, {} given up, {} dropped (queue full)",
                a.delivered, a.failed, a.dropped
            );
        }
        s + "\n"
    }
}

/// Runs the request; `print` hears each verdict change.
pub fn run(
    req: &MonitorRequest,
    default_models: &Path,
    git_commit: &str,
    print: &mut dyn FnMut(&VerdictChange),
) -> Result<MonitorSummary, MonitorError> {
    let models = req
        .models
        .clone()
        .unwrap_or_else(|| default_models.to_path_buf());
    let setup = Setup::load(&req.pipeline, &models, git_commit)?;
    let input = match (&req.source, &req.record) {
        (Some(file), None) => Input::File(file),
        (None, Some(r)) => Input::Cameras(r),
        _ => {
            return Err(MonitorError::Usage(
                "give --source FILE or cameras (--site, --out, CAMERA=SOURCE), not both".into(),
            ))
        }
    };
    let site = match input {
        Input::File(file) => crate::source::site_of(file)?,
        Input::Cameras(r) => recording_site(r)?,
    };
    let alerter = req.alert_url.clone().map(|u| Alerter::start(u, 256));
    let mut changes = 0u64;
    let mut on_change = |c: &VerdictChange| {
        changes += 1;
        print(c);
        if let Some(a) = &alerter {
            a.send(c.json());
        }
    };
    let latency = match &req.latency_log {
        Some(p) => Some(LatencyLog::create(p).map_err(|e| MonitorError::Source {
            path: p.clone(),
            message: format!("cannot create the latency log: {e}"),
        })?),
        None => None,
    };
    let (tx, rx) = feed(req.buffer, WhenFull::RejectNewest);
    let (runs, played) = std::thread::scope(|s| {
        let player = s.spawn(|| {
            let r = play(input, &tx, req.realtime);
            tx.close();
            r
        });
        let mut m = Monitor::new(setup, Some(site), req.runs.clone(), &mut on_change);
        m.latency = latency;
        let watched = crate::watch(&rx, req.buffer, &mut m);
        let played = player
            .join()
            .unwrap_or_else(|_| Err(MonitorError::Engine("the recording thread panicked".into())));
        watched.map(|()| (m.runs, played))
    })?;
    let (recording, live) = played?;
    Ok(MonitorSummary {
        recording,
        live,
        runs,
        changes,
        alerts: alerter.map(Alerter::finish),
    })
}

type Played = (Option<record::Summary>, Option<liveview::LiveStats>);

/// Plays the file, or records the cameras (with the live view of `--live`), into `tx`.
fn play(input: Input<'_>, tx: &Feed, realtime: bool) -> Result<Played, MonitorError> {
    match input {
        Input::File(file) => crate::source::play(file, tx, realtime).map(|()| (None, None)),
        Input::Cameras(r) => {
            let rec = |mut feeds: Vec<Feed>| {
                feeds.push(tx.clone());
                record::record(r, feeds, Default::default())
            };
            let (summary, live) = liveview::with_live(r.live, rec)?;
            Ok((Some(summary?), live))
        }
    }
}

/// The site the recorder writes into each segment's `/session/info`, as the engine sees it.
fn recording_site(r: &record::RecordRequest) -> Result<replay::Site, MonitorError> {
    let site = ingest::site::LoadedSite::load(&r.site).map_err(record::RecordError::from)?;
    // The engine's site does not depend on the frame sizes, only on which cameras there are.
    let cams: Vec<(String, u32, u32)> =
        r.cameras.iter().map(|c| (c.camera.clone(), 0, 0)).collect();
    Ok(replay::Site::from_info(&site.to_proto(
        0,
        "recording",
        &cams,
    )))
}
