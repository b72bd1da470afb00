//! The live view: `sitecap record --live 127.0.0.1:8765` serves the recording while it
//! records, over the Foxglove WebSocket protocol (the `foxglove` crate's server), so
//! Foxglove's "Open connection" shows the cameras.
//!
//! One job: a [`livefeed`] watcher. Each camera's units go out on `/cam/<camera>/video` as
//! `foxglove.CompressedVideo` (Annex B, the parameter sets on every keyframe, exactly the
//! segment's messages), and its gaps on `/cam/<camera>/gap` as `sitecap.RecordingGap`, the
//! topics and schemas of the segment files.
//!
//! A slow client never slows the recording (docs/live.md): the recorder hands this watcher
//! its events through a feed of [`BACKLOG`] events that drops the oldest when full (counted,
//! reported at the end), and this watcher only hands each message to the server, which never
//! blocks either: each client has its own queue of [`CLIENT_BACKLOG`] messages that drops its
//! oldest when full.

use foxglove::schemas::CompressedVideo;
use foxglove::{Channel, Context, RawChannel, Schema, WebSocketServer, WebSocketServerHandle};
use livefeed::{feed, Feed, LiveEvent, LiveUnit, Watch, WhenFull};
use prost::Message;
use schemas::descriptor::NamedMessage;
use schemas::proto::RecordingGap;
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::Arc;
use std::thread::JoinHandle;

/// Events the recorder may queue for the live view before the oldest is dropped: about two
/// seconds of four 25 fps cameras.
pub const BACKLOG: usize = 256;
/// Messages the server queues per client before it drops that client's oldest.
pub const CLIENT_BACKLOG: usize = 256;

#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error("--live {addr}: cannot serve the Foxglove WebSocket there: {message}")]
    Serve { addr: SocketAddr, message: String },
}

/// The running live view: its server and the thread that watches the recording.
pub struct LiveView {
    addr: SocketAddr,
    feed: Feed,
    server: WebSocketServerHandle,
    watcher: JoinHandle<u64>,
}

/// What the live view did, for the recorder's summary.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LiveStats {
    pub addr: SocketAddr,
    /// Messages handed to the server (units and gaps).
    pub sent: u64,
    /// Events the recorder dropped from the live view's feed because it was behind.
    pub dropped: u64,
}

impl LiveStats {
    /// The line `sitecap record` prints on stderr at the end.
    pub fn render(&self) -> String {
        format!(
            "live view ws://{}: {} messages served, {} dropped while it was behind (the segments have every unit)\n",
            self.addr, self.sent, self.dropped
        )
    }
}

impl LiveView {
    /// Serves the Foxglove WebSocket protocol on `addr` (port 0: any free port).
    pub fn start(addr: SocketAddr) -> Result<LiveView, LiveError> {
        let ctx = Context::new();
        let server = WebSocketServer::new()
            .name("sitecap record")
            .bind(addr.ip().to_string(), addr.port())
            .message_backlog_size(CLIENT_BACKLOG)
            .context(&ctx)
            .start_blocking()
            .map_err(|e| LiveError::Serve {
                addr,
                message: e.to_string(),
            })?;
        let (tx, rx) = feed(BACKLOG, WhenFull::DropOldest);
        let watcher = std::thread::Builder::new()
            .name("liveview".into())
            .spawn(move || serve(&ctx, &rx))
            .map_err(|e| LiveError::Serve {
                addr,
                message: format!("cannot start its thread: {e}"),
            })?;
        eprintln!(
            "live view: ws://{}:{} (Foxglove: Open connection)",
            addr.ip(),
            server.port()
        );
        Ok(LiveView {
            addr: SocketAddr::new(addr.ip(), server.port()),
            feed: tx,
            server,
            watcher,
        })
    }

    /// The feed the recorder writes into.
    pub fn feed(&self) -> Feed {
        self.feed.clone()
    }

    /// The port it listens on.
    pub fn port(&self) -> u16 {
        self.server.port()
    }

    /// After the recording: waits for the watcher to drain, stops the server, and says what
    /// was served and dropped.
    pub fn finish(self) -> LiveStats {
        // The recorder closes its feeds when it stops; closing again covers a recorder that
        // failed before it started.
        self.feed.close();
        let sent = self.watcher.join().unwrap_or(0);
        let dropped = self.feed.dropped();
        // Dropping the shutdown handle aborts the client tasks: a stuck client cannot hold
        // the exit up.
        drop(self.server.stop());
        LiveStats {
            addr: self.addr,
            sent,
            dropped,
        }
    }
}

/// Each camera's channels, made when the recording names its cameras (or at its first unit).
#[derive(Default)]
struct Channels {
    video: BTreeMap<String, Channel<CompressedVideo>>,
    gap: BTreeMap<String, Arc<RawChannel>>,
}

impl Channels {
    fn video(&mut self, ctx: &Arc<Context>, camera: &str) -> &Channel<CompressedVideo> {
        self.video.entry(camera.to_string()).or_insert_with(|| {
            ctx.channel_builder(schemas::topics::camera_video(camera))
                .build::<CompressedVideo>()
        })
    }

    fn gap(&mut self, ctx: &Arc<Context>, camera: &str) -> Option<&Arc<RawChannel>> {
        if !self.gap.contains_key(camera) {
            let schema = schemas::descriptor::schema_for(RecordingGap::FULL_NAME).ok()?;
            let ch = ctx
                .channel_builder(schemas::topics::camera_gap(camera))
                .message_encoding("protobuf")
                .schema(Schema::new(RecordingGap::FULL_NAME, "protobuf", schema))
                .build_raw()
                .ok()?;
            self.gap.insert(camera.to_string(), ch);
        }
        self.gap.get(camera)
    }
}

/// The watcher: every event of the recording to the server, until the feed ends. Returns
/// the messages handed on.
fn serve(ctx: &Arc<Context>, rx: &Watch) -> u64 {
    let mut channels = Channels::default();
    let mut sent = 0u64;
    while let Some(event) = rx.recv() {
        match event {
            LiveEvent::Started { cameras, .. } => {
                for c in &cameras {
                    channels.video(ctx, c);
                    channels.gap(ctx, c);
                }
            }
            LiveEvent::Unit(u) => {
                channels
                    .video(ctx, &u.camera)
                    .log_with_time(&video(&u), u.log_time);
                sent += 1;
            }
            LiveEvent::Gap {
                camera,
                start,
                end,
                reason,
            } => {
                let gap = RecordingGap {
                    camera: camera.clone(),
                    start_ns: start,
                    end_ns: end,
                    reason,
                    ..Default::default()
                };
                if let Some(ch) = channels.gap(ctx, &camera) {
                    let at = foxglove::PartialMetadata {
                        log_time: Some(end),
                    };
                    ch.log_with_meta(&gap.encode_to_vec(), at);
                    sent += 1;
                }
            }
            LiveEvent::SegmentClosed { .. } | LiveEvent::Stopped { .. } => {}
        }
    }
    sent
}

/// The unit as the segment's `/cam/<camera>/video` message.
fn video(u: &LiveUnit) -> CompressedVideo {
    CompressedVideo {
        timestamp: Some(foxglove::schemas::Timestamp::new(
            (u.log_time / 1_000_000_000) as u32,
            (u.log_time % 1_000_000_000) as u32,
        )),
        frame_id: u.camera.clone(),
        data: u.data.to_vec().into(),
        format: u.format.to_string(),
    }
}

/// Runs `work` (a recording) with the live view on `addr` when one is given: `work` gets
/// the feeds to hand the recorder (the live view's, or none). Returns its result and, with a
/// live view, what it served and dropped.
pub fn with_live<T>(
    addr: Option<SocketAddr>,
    work: impl FnOnce(Vec<Feed>) -> T,
) -> Result<(T, Option<LiveStats>), LiveError> {
    let Some(addr) = addr else {
        return Ok((work(Vec::new()), None));
    };
    let view = LiveView::start(addr)?;
    let out = work(vec![view.feed()]);
    Ok((out, Some(view.finish())))
}
