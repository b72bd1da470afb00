//! `sitecap monitor`: a pipeline run live on a recording's units as they are written.
//!
//! The recorder hands every watcher [`livefeed::LiveEvent`]s through a bounded feed. The
//! monitor decodes each camera's units as they come ([`video::StreamDecoder`]), pushes each
//! picture into the replay [`replay::Engine`] at once and reports every verdict change (a
//! JSON line; optionally POSTed, see [`alert`]). When a segment closes it writes the run of
//! that segment beside it — the same file, byte for byte, that `sitecap replay` of the
//! segment with the same pipeline writes ([`segment`] says why the bytes agree), so what
//! was alerted live is what an auditor reproduces.
//!
//! Falling behind: the monitor's feed is `WhenFull::RejectNewest` with a capacity of its
//! own. Lag (events waiting) is reported every second on stderr. Once the feed rejected an
//! event, the segment it belongs to is incomplete: the monitor says so, stops alerting for
//! it and, when it closes, replays it from its file, so its run file still exists and is
//! the offline one. The same fallback covers a segment whose file holds what the live
//! units did not show (another site, other frames). Nothing is dropped silently.

pub mod alert;
pub mod latency;
pub mod request;
pub mod segment;
pub mod source;
pub mod verdicts;

use livefeed::{LiveEvent, Watch};
pub use request::{run, MonitorRequest, MonitorSummary};
use segment::{Segment, Setup};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
pub use verdicts::VerdictChange;

#[derive(Debug, thiserror::Error)]
pub enum MonitorError {
    #[error("{0}")]
    Replay(#[from] replay::engine::ReplayError),
    #[error("{0}")]
    Load(#[from] replay::models::LoadError),
    #[error("{0}")]
    Registry(#[from] replay::registry::RegistryError),
    #[error("{0}")]
    Pipeline(#[from] replay::pipeline::PipelineError),
    #[error("the site does not fit the pipeline's detector: {0}")]
    Site(String),
    #[error("camera {camera}: {message}")]
    Unit { camera: String, message: String },
    #[error("the engine: {0}")]
    Engine(String),
    #[error("{path}: {message}")]
    Source { path: PathBuf, message: String },
    #[error("{0}")]
    Usage(String),
    #[error("{0}")]
    Record(#[from] record::RecordError),
    #[error("{0}")]
    Live(#[from] liveview::LiveError),
    #[error("a camera's state was lost (a bug)")]
    Lost,
}

/// What became of one closed segment.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SegmentRun {
    pub index: u64,
    pub segment: PathBuf,
    pub run: PathBuf,
    /// True when the run was made live; false when it was replayed from the file, and why.
    pub live: bool,
    pub replayed_because: Option<String>,
}

/// The monitor between events: the open segment's live state, or why it has none.
pub struct Monitor<'a> {
    setup: Setup,
    /// The site of the recording (the frames' `/session/info`); without one nothing runs
    /// live and every segment is replayed when it closes.
    site: Option<replay::Site>,
    out_dir: Option<PathBuf>,
    live: Option<Segment>,
    /// Why the open segment is not run live (set once it fell behind).
    not_live: Option<String>,
    /// The index and session id of the last closed segment seen.
    last_closed: Option<(u64, String)>,
    changes: verdicts::Changes,
    on_change: &'a mut dyn FnMut(&VerdictChange),
    pub runs: Vec<SegmentRun>,
    /// `--latency-log`: each frame's unit-to-verdict time.
    pub latency: Option<latency::LatencyLog>,
    /// The feed's backlog, as last seen by [`watch`] (for the latency log).
    backlog: usize,
}

impl<'a> Monitor<'a> {
    /// A monitor writing runs into `out_dir` (None: beside each segment).
    pub fn new(
        setup: Setup,
        site: Option<replay::Site>,
        out_dir: Option<PathBuf>,
        on_change: &'a mut dyn FnMut(&VerdictChange),
    ) -> Monitor<'a> {
        Monitor {
            setup,
            site,
            out_dir,
            live: None,
            not_live: None,
            last_closed: None,
            changes: verdicts::Changes::default(),
            on_change,
            runs: Vec::new(),
            latency: None,
            backlog: 0,
        }
    }

    /// Stops running the open segment live (its run comes from its file when it closes).
    pub fn fall_back(&mut self, why: String) {
        if self.not_live.is_none() {
            eprintln!("monitor: {why}; live verdicts stop for this segment, which is replayed from its file when it closes");
            self.not_live = Some(why);
        }
        self.live = None;
    }

    /// One event of the recording.
    pub fn event(&mut self, e: LiveEvent) -> Result<(), MonitorError> {
        match e {
            LiveEvent::Unit(u) => self.unit(&u),
            LiveEvent::SegmentClosed {
                index,
                path,
                session_id,
                previous,
            } => {
                self.missed(index, &path, previous)?;
                self.closed(index, &path)?;
                self.last_closed = Some((index, session_id));
                Ok(())
            }
            LiveEvent::Started { .. } | LiveEvent::Gap { .. } | LiveEvent::Stopped { .. } => Ok(()),
        }
    }

    fn segment_index(&self) -> u64 {
        self.last_closed.as_ref().map_or(0, |(i, _)| i + 1)
    }

    fn unit(&mut self, u: &livefeed::LiveUnit) -> Result<(), MonitorError> {
        if self.not_live.is_some() {
            return Ok(());
        }
        if self.live.is_none() {
            let Some(site) = self.site.clone() else {
                self.fall_back("no site for live frames".into());
                return Ok(());
            };
            self.live = Some(Segment::new(self.setup.engine(site)?));
        }
        let index = self.segment_index();
        let Some(seg) = self.live.as_mut() else {
            return Ok(());
        };
        if let Some(l) = self.latency.as_mut() {
            l.unit(&u.camera, u.log_time, u.sent);
        }
        let outputs = seg.unit(&u.camera, u.format, u.log_time, &u.data)?;
        self.report(index, &outputs);
        Ok(())
    }

    fn report(&mut self, index: u64, outputs: &[replay::FrameOutput]) {
        for out in outputs {
            if let Some(l) = self.latency.as_mut() {
                l.frame(&out.frame.camera, out.frame.timestamp_ns, self.backlog);
            }
            for change in self.changes.frame(index, &out.verdicts) {
                (self.on_change)(&change);
            }
        }
    }

    /// A segment whose `SegmentClosed` the feed rejected: the next one names it as its
    /// previous; it is replayed from its file beside the one that closed.
    fn missed(
        &mut self,
        index: u64,
        path: &Path,
        previous: Option<String>,
    ) -> Result<(), MonitorError> {
        let Some(prev) = previous else { return Ok(()) };
        if self.last_closed.as_ref().is_some_and(|(_, id)| *id == prev) {
            return Ok(());
        }
        let file = path.with_file_name(format!("{prev}.mcap"));
        if !file.is_file() {
            eprintln!(
                "monitor: segment {prev} closed while the monitor was behind and is not at {}; no run was made of it",
                file.display()
            );
            return Ok(());
        }
        let run = self.setup.replay(&file, &self.out_of(&file))?;
        self.runs.push(SegmentRun {
            index: index.saturating_sub(1),
            segment: file,
            run,
            live: false,
            replayed_because: Some("its close was not seen (the monitor was behind)".into()),
        });
        Ok(())
    }

    fn out_of(&self, segment: &Path) -> PathBuf {
        self.out_dir.clone().unwrap_or_else(|| {
            segment
                .parent()
                .map_or_else(|| PathBuf::from("."), Path::to_path_buf)
        })
    }

    /// The segment at `path` closed: its last pictures, then its run (live, or replayed
    /// from the file where the live view of it is incomplete).
    fn closed(&mut self, index: u64, path: &Path) -> Result<(), MonitorError> {
        let out_dir = self.out_of(path);
        let live = self.live.take();
        let why = match (live, self.not_live.take()) {
            (_, Some(why)) => Some(why),
            (None, None) => Some("no unit of it was seen".into()),
            (Some(mut seg), None) => {
                let outputs = seg.close()?;
                self.report(index, &outputs);
                match self.differs(&seg, path)? {
                    Some(why) => Some(why),
                    None => {
                        let run = seg.write(&self.setup, path, &out_dir)?;
                        self.done(index, path, run, None);
                        None
                    }
                }
            }
        };
        if let Some(why) = why {
            let run = self.setup.replay(path, &out_dir)?;
            self.done(index, path, run, Some(why));
        }
        self.changes = verdicts::Changes::default();
        if let Some(l) = self.latency.as_mut() {
            l.segment_closed();
        }
        Ok(())
    }

    fn done(&mut self, index: u64, path: &Path, run: PathBuf, why: Option<String>) {
        self.runs.push(SegmentRun {
            index,
            segment: path.to_path_buf(),
            run,
            live: why.is_none(),
            replayed_because: why,
        });
    }

    /// Why the closed file is not what the live run saw, if it is not: another site, other
    /// frames, another number of units.
    fn differs(&self, seg: &Segment, path: &Path) -> Result<Option<String>, MonitorError> {
        let o = source::outline(path)?;
        let site = o.info.as_ref().map(replay::Site::from_info);
        if format!("{site:?}") != format!("{:?}", self.site) {
            return Ok(Some(
                "the segment's /session/info is not the site the live frames used".into(),
            ));
        }
        if o.other_frames {
            return Ok(Some(
                "the segment has image frames or telemetry the live units do not carry".into(),
            ));
        }
        let live = seg.units();
        if o.units != live {
            return Ok(Some(format!(
                "the segment holds {:?} video units per camera, the live feed gave {live:?}",
                o.units
            )));
        }
        Ok(None)
    }
}

/// Runs `monitor` on `watch` until the feed ends: every event in order, the lag reported
/// every second on stderr while events wait, and an overflowing feed turning the segment it
/// hit into a replay from its file.
pub fn watch(
    watch: &Watch,
    capacity: usize,
    monitor: &mut Monitor<'_>,
) -> Result<(), MonitorError> {
    let done = AtomicBool::new(false);
    std::thread::scope(|s| {
        s.spawn(|| report_lag(watch, capacity, &done));
        let r = drain(watch, capacity, monitor);
        done.store(true, Ordering::Release);
        r
    })
}

fn drain(watch: &Watch, capacity: usize, monitor: &mut Monitor<'_>) -> Result<(), MonitorError> {
    let mut seen_dropped = 0;
    // Rejected events may belong to any segment up to the one open when the feed is next
    // seen empty: until then, each segment that starts is replayed too.
    let mut unsettled = false;
    while let Some(e) = watch.recv() {
        let dropped = watch.dropped();
        if dropped > seen_dropped {
            seen_dropped = dropped;
            unsettled = true;
            monitor.fall_back(format!(
                "the monitor fell behind: its feed of {capacity} events was full and {dropped} events were rejected"
            ));
        }
        let closes = matches!(e, LiveEvent::SegmentClosed { .. });
        monitor.backlog = watch.backlog();
        monitor.event(e)?;
        if closes && unsettled {
            monitor.fall_back("events of this segment may have been rejected too".into());
        }
        // The backlog first: no event is rejected while the feed has room.
        if unsettled && watch.backlog() == 0 && watch.dropped() == seen_dropped {
            unsettled = false;
        }
    }
    Ok(())
}

/// Every second while events wait: how many, and how many were rejected.
fn report_lag(watch: &Watch, capacity: usize, done: &AtomicBool) {
    let tick = Duration::from_millis(50);
    let mut last = Instant::now();
    while !done.load(Ordering::Acquire) {
        std::thread::sleep(tick);
        if last.elapsed() < Duration::from_secs(1) {
            continue;
        }
        last = Instant::now();
        let waiting = watch.backlog();
        if waiting > 1 {
            eprintln!(
                "monitor: lagging: {waiting} of {capacity} events waiting, {} rejected so far",
                watch.dropped()
            );
        }
    }
}
