//! `sitecap record`: live cameras into a chain of segments.
//!
//! Each camera is an RTSP stream read over TCP with retina (or a video file played at its
//! own pace). Its H.264/H.265 access units are kept as sent, in Annex B with the parameter
//! sets on every keyframe, on `/cam/<camera>/video` exactly as file ingest keeps a video,
//! stamped with the camera's RTP clock mapped to wall time ([`clock`]). The recording is cut
//! into segments ([`recorder`]): each a complete, immutable session file named by its sha256,
//! whose `sitecap.segment` metadata names the recording, its index and the previous
//! segment's id. A camera that drops is reconnected with backoff and the silence recorded
//! as a `/cam/<camera>/gap` record; the others keep recording. Watchers (the live view, the
//! monitor) get every written unit, gap and closed segment through their
//! [`livefeed::Feed`]s. The format is in docs/recording.md.

pub mod clock;
pub mod file;
pub mod recorder;
pub mod rtsp;
pub mod segment;
pub mod source;
pub mod spec;

pub use segment::Closed;
pub use spec::{CameraSpec, Origin, SegmentLimit};

use ingest::site::LoadedSite;
use livefeed::Feed;
use segment::CameraRecord;
use sha2::{Digest, Sha256};
use source::{Input, ToWriter};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use tokio::sync::watch;

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{0}")]
    Usage(String),
    #[error("{0}")]
    Site(#[from] ingest::site::SiteError),
    #[error("camera {camera}: {message}")]
    Camera { camera: String, message: String },
    #[error("{message}; segment {index} was not completed and its partial file removed; {} earlier segment(s) are complete and untouched{}", closed.len(), closed.last().map(|p| format!(" (the last: {})", p.display())).unwrap_or_default())]
    Write {
        index: u64,
        message: String,
        closed: Vec<PathBuf>,
    },
}

/// Record live cameras into a chain of segment sessions (docs/recording.md).
///
/// Each CAMERA=SOURCE is one camera of the site file: an RTSP URL (read over TCP; credentials
/// as rtsp://USER:PASSWORD@HOST/PATH) or a video file played at its own frame rate. H.264
/// and H.265 are kept as sent. Runs until SIGINT or SIGTERM (or until every file source
/// ends), closing the current segment cleanly; each closed segment's path is printed.
#[derive(Debug, Clone, clap::Args)]
pub struct RecordRequest {
    /// Site file (TOML) naming the cameras. See examples/site.toml.
    #[arg(long, value_name = "SITE.toml")]
    pub site: PathBuf,
    /// Directory the segments are written into (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// When a segment closes: a duration (90s, 10m, 1h) or a size of its units (500MB, 2GB);
    /// every camera is cut at its first keyframe at or after the boundary.
    #[arg(long, default_value = "10m", value_name = "10m|2GB")]
    pub segment: SegmentLimit,
    /// Serve the recording live over the Foxglove WebSocket protocol on HOST:PORT (e.g.
    /// 127.0.0.1:8765; Foxglove's "Open connection"). A slow viewer never slows recording:
    /// what it cannot take is dropped and counted (docs/live.md).
    #[arg(long, value_name = "HOST:PORT")]
    pub live: Option<std::net::SocketAddr>,
    /// Cameras: CAMERA=rtsp://HOST/PATH or CAMERA=FILE (a file played in real time).
    #[arg(required = true, value_name = "CAMERA=SOURCE")]
    pub cameras: Vec<CameraSpec>,
}

/// What a finished recording wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Summary {
    pub recording: String,
    pub segments: Vec<Closed>,
    pub stopped: String,
}

impl Summary {
    /// What `sitecap record` prints on stdout: each closed segment's path, a line each.
    pub fn paths(&self) -> String {
        let lines = self
            .segments
            .iter()
            .map(|c| format!("{}\n", c.path.display()));
        lines.collect()
    }

    /// The lines `sitecap record` prints on stderr at the end.
    pub fn render(&self) -> String {
        let units: u64 = self.segments.iter().map(|s| s.units).sum();
        let gaps: u64 = self.segments.iter().map(|s| s.gaps).sum();
        format!(
            "recording {}: {} segment(s), {units} units, {gaps} gap(s); stopped: {}\n",
            self.recording,
            self.segments.len(),
            self.stopped
        )
    }
}

/// Records until SIGINT/SIGTERM, the end of every file source, or `stop` being set.
pub fn record(
    req: &RecordRequest,
    feeds: Vec<Feed>,
    stop: Arc<AtomicBool>,
) -> Result<Summary, RecordError> {
    let site = LoadedSite::load(&req.site)?;
    check_request(req, &site)?;
    std::fs::create_dir_all(&req.out).map_err(|e| {
        RecordError::Usage(format!("cannot create --out {}: {e}", req.out.display()))
    })?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("record-rtsp")
        .enable_all()
        .build()
        .map_err(|e| RecordError::Usage(format!("cannot start the network runtime: {e}")))?;
    let (tx, rx) = std::sync::mpsc::channel();
    let tx = ToWriter(tx);
    let (stop_tx, stop_rx) = watch::channel(false);
    let (cams, start_ns) = start_sources(req, &runtime, &tx, &stop_rx, &stop)?;
    runtime.spawn(on_signals(tx.clone()));
    drop(tx);
    let recording = recording_id(req, start_ns);
    tracing::info!("recording {recording} into {}", req.out.display());
    let mut rec = recorder::Recorder::new(
        &site,
        &req.out,
        recording.clone(),
        req.segment,
        cams,
        feeds,
        start_ns,
    );
    let result = rec.run(&rx, &stop).and_then(|why| {
        rec.finish(&why)?;
        Ok(why)
    });
    // Stop every source before the runtime goes (RTSP sessions tear down in the background).
    stop.store(true, Ordering::Relaxed);
    let _ = stop_tx.send(true);
    runtime.shutdown_timeout(std::time::Duration::from_secs(2));
    let stopped = result?;
    Ok(Summary {
        recording,
        segments: rec.closed,
        stopped,
    })
}

fn check_request(req: &RecordRequest, site: &LoadedSite) -> Result<(), RecordError> {
    let mut seen = std::collections::BTreeSet::new();
    for c in &req.cameras {
        if site.camera(&c.camera).is_none() {
            let names: Vec<&str> = site.site.cameras.iter().map(|c| c.name.as_str()).collect();
            return Err(RecordError::Camera {
                camera: c.camera.clone(),
                message: format!(
                    "not in the site file {} (cameras: {}); add a [[cameras]] entry",
                    site.path.display(),
                    names.join(", ")
                ),
            });
        }
        if !seen.insert(&c.camera) {
            return Err(RecordError::Usage(format!(
                "camera {:?} is given twice",
                c.camera
            )));
        }
    }
    if req.out.exists() && !req.out.is_dir() {
        return Err(RecordError::Usage(format!(
            "--out {} is a file; give a directory",
            req.out.display()
        )));
    }
    Ok(())
}

/// Connects every camera (all at once; any failure is fatal and names its camera), then
/// starts each one's task. Returns the cameras and the recording's start: its earliest
/// first keyframe.
fn start_sources(
    req: &RecordRequest,
    runtime: &tokio::runtime::Runtime,
    tx: &ToWriter,
    stop_rx: &watch::Receiver<bool>,
    stop: &Arc<AtomicBool>,
) -> Result<(Vec<CameraRecord>, u64), RecordError> {
    let fail = |camera: &str, message: String| RecordError::Camera {
        camera: camera.to_string(),
        message,
    };
    let mut pending = Vec::new();
    for c in &req.cameras {
        if let Origin::Rtsp(url) = &c.origin {
            let url = url.clone();
            pending.push(Some(runtime.spawn(async move { rtsp::open(&url).await })));
        } else {
            pending.push(None);
        }
    }
    let mut cams = Vec::new();
    let mut start = u64::MAX;
    for (i, (c, task)) in req.cameras.iter().zip(pending).enumerate() {
        let source = c.public_source();
        match (&c.origin, task) {
            (Origin::Rtsp(url), Some(task)) => {
                let conn = runtime
                    .block_on(task)
                    .map_err(|e| fail(&c.camera, format!("connecting failed: {e}")))?
                    .map_err(|m| fail(&c.camera, m))?;
                start = start.min(conn.first_time());
                cams.push(CameraRecord {
                    name: c.camera.clone(),
                    source,
                    kind: "rtsp",
                    desc: conn.desc.clone(),
                });
                let fut = rtsp::run(
                    i,
                    c.camera.clone(),
                    url.clone(),
                    conn,
                    tx.clone(),
                    stop_rx.clone(),
                );
                runtime.spawn(fut);
            }
            (Origin::File(path), _) => {
                let player = file::open(path).map_err(|m| fail(&c.camera, m))?;
                cams.push(CameraRecord {
                    name: c.camera.clone(),
                    source,
                    kind: "video-file-realtime",
                    desc: player.desc.clone(),
                });
                start = start.min(clock::now_ns());
                player
                    .spawn(i, tx.clone(), stop.clone())
                    .map_err(|e| fail(&c.camera, format!("cannot start its player: {e}")))?;
            }
            (Origin::Rtsp(_), None) => unreachable!("every RTSP camera has a connect task"),
        }
    }
    Ok((cams, start))
}

/// SIGINT and SIGTERM stop the recording; the writer closes the segment.
async fn on_signals(tx: ToWriter) {
    use tokio::signal::unix::{signal, SignalKind};
    let (Ok(mut int), Ok(mut term)) = (
        signal(SignalKind::interrupt()),
        signal(SignalKind::terminate()),
    ) else {
        tracing::warn!("cannot listen for SIGINT/SIGTERM; stop the recording another way");
        return;
    };
    let reason = tokio::select! {
        _ = int.recv() => "SIGINT",
        _ = term.recv() => "SIGTERM",
    };
    tx.send(Input::Stop {
        reason: reason.to_string(),
    });
}

/// The recording's id: the site, its cameras' sources, the start time and the process, hashed.
fn recording_id(req: &RecordRequest, start_ns: u64) -> String {
    let mut h = Sha256::new();
    h.update(req.site.display().to_string());
    for c in &req.cameras {
        h.update(format!("\0{}={}", c.camera, c.public_source()));
    }
    h.update(format!("\0{start_ns}\0{}", std::process::id()));
    hex::encode(&h.finalize()[..16])
}
