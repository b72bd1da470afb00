//! `sitecap monitor` as one call: its options ([`MonitorRequest`], the command line) and
//! [`run`], which plays the source into the monitor's feed on a thread of its own and runs
//! the monitor on it until the source ends.

use crate::alert::{AlertUrl, Alerter};
use crate::segment::Setup;
use crate::{Monitor, MonitorError, SegmentRun, VerdictChange};
use livefeed::{feed, WhenFull};
use std::path::{Path, PathBuf};

/// Run a pipeline live on a recording: each verdict change as a JSON line on stdout, the run
/// of each segment written beside it when it closes (byte for byte what `sitecap replay` of
/// the segment writes). docs/monitor.md describes the JSON keys, the alerts and what
/// happens when the monitor falls behind.
#[derive(Debug, Clone, clap::Args)]
pub struct MonitorRequest {
    /// Pipeline configuration (TOML); see examples/pipeline-v1.toml.
    #[arg(long, value_name = "P.toml")]
    pub pipeline: PathBuf,
    /// A session file played as the recording (one segment), until the recorder's sources
    /// are wired in.
    #[arg(long, value_name = "SESSION.mcap")]
    pub source: PathBuf,
    /// Play the source at its own rate (else as fast as it reads: the monitor then falls
    /// behind and catches up from the file).
    #[arg(long)]
    pub realtime: bool,
    /// Directory for the run files (default: beside each segment).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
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
}

/// What the monitor did.
#[derive(Debug, serde::Serialize)]
pub struct MonitorSummary {
    pub runs: Vec<SegmentRun>,
    pub changes: u64,
    pub alerts: Option<crate::alert::AlertCounts>,
}

impl MonitorSummary {
    /// The lines the command prints on stderr at the end.
    pub fn render(&self) -> String {
        let mut s = String::new();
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
    let site = crate::source::site_of(&req.source)?;
    let alerter = req.alert_url.clone().map(|u| Alerter::start(u, 256));
    let mut changes = 0u64;
    let mut on_change = |c: &VerdictChange| {
        changes += 1;
        print(c);
        if let Some(a) = &alerter {
            a.send(c.json());
        }
    };
    let (tx, rx) = feed(req.buffer, WhenFull::RejectNewest);
    let runs = std::thread::scope(|s| {
        let player = s.spawn(|| {
            let r = crate::source::play(&req.source, &tx, req.realtime);
            tx.close();
            r
        });
        let mut m = Monitor::new(setup, Some(site), req.out.clone(), &mut on_change);
        let watched = crate::watch(&rx, req.buffer, &mut m);
        let played = player.join().unwrap_or_else(|_| {
            Err(MonitorError::Source {
                path: req.source.clone(),
                message: "the player thread panicked".into(),
            })
        });
        watched.and(played).map(|()| m.runs)
    })?;
    Ok(MonitorSummary {
        runs,
        changes,
        alerts: alerter.map(Alerter::finish),
    })
}
