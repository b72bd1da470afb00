//! Reading a session's frames for the engine, in one streamed pass: JPEG frames
//! (`/cam/<c>/image`) as they come, and each camera's own video (`/cam/<c>/video`,
//! `foxglove.CompressedVideo` access units in decode order stamped with their presentation
//! time) collected group of pictures by group of pictures (keyframe to keyframe), the groups
//! decoded in parallel, one single-threaded libavcodec decoder each, and their pictures handed
//! on in presentation order with the presentation time as the frame's time. Every stage
//! downstream sees a decoded frame and cannot tell where it came from.
//!
//! The order frames reach the caller is a function of the file alone: items (a JPEG frame, a
//! complete group) queue in file order, a group at the place its camera's next keyframe (or
//! the file's end) closed it, and frames are handed on in that order in batches of exactly
//! [`BATCH`] (the last one shorter). How many groups are decoded at once and when a worker
//! finishes only decide when a batch is handed on, never what is in it, so a run is the same
//! at any thread count.
//!
//! Decoding runs on worker threads of its own (as many as the rayon pool has threads), each
//! a group at a time, picture by picture: each picture is sent on as the decoder gave it
//! ([`Image::Picture`], in libavcodec's own reused buffers), and the engine converts it to
//! BGR24 when it prepares the frame, on its parallel workers, as it decodes a JPEG image.
//! Why there: a decoder thread that also converted spent a fifth of its time in libswscale
//! (docs/decisions.md, "Replay: pictures leave the decoder as they are").
//!
//! A group may have [`PICTURES`] pictures waiting for the reader, and more while the
//! reader's [`Gate`] has [`DECODE_AHEAD_BYTES`] left; beyond that its worker waits rather
//! than piling up pictures. Memory is bounded whatever the GOP length: the packets of at
//! most `threads + 1` groups, per group in flight [`PICTURES`] + 1 pictures (plus the
//! decoder's few reordering pictures), [`DECODE_AHEAD_BYTES`] in all beyond those, and the
//! engine's batch. (Own threads rather than the rayon pool: a pool thread blocked on a full
//! channel while the engine waits for the pool would deadlock a one-thread pool.)

use crate::error::ReplayError;
use crate::frame::{FrameInput, Image, Site};
use archive::remote::{McapIndex, RangeSource, ReadOrder};
use mcap::records::MessageHeader;
use prost::Message;
use schemas::foxglove_types::CompressedVideo;
use schemas::proto;
use schemas::reader::{self, Flow, Item};
use schemas::topics;
use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::{self, Receiver, Sender, TryRecvError};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Instant;
use video::{AccessUnit, Codec, GroupDecoder, Picture};

/// Frames handed on together; bounds memory (a 1280x720 frame is 2.7 MB decoded).
pub const BATCH: usize = 16;

/// Decoded pictures a group's worker may have waiting for the engine (a 1080p picture is
/// 3.1 MB in the decoder's 4:2:0 format, 6.2 MB once converted).
pub const PICTURES: usize = 4;

/// Bytes of decoded pictures that groups may have waiting beyond their [`PICTURES`], shared
/// by all of a reader's workers (with more than one). Why: a group's pictures go to the
/// engine only after the group before it, so with [`PICTURES`] alone a worker on the next
/// group decoded four pictures and waited, and two workers on 1080p groups of 60 pictures
/// decoded at one worker's speed (docs/decisions.md, "Replay: GOP-parallel decode that runs
/// in parallel").
pub const DECODE_AHEAD_BYTES: usize = 512 << 20;

/// JPEG frames that may queue behind a group still decoding before the reader waits for it.
const QUEUED_JPEG: usize = 4 * BATCH;

/// What the reader hands its caller, in file order.
pub enum Event {
    /// The session's `/session/info`: the site for the frames from the next batch on.
    Site(Site),
    /// Frames in the order the engine must see them, with the seconds spent reading and
    /// decoding video (the workers' busy time for these frames) since the last batch.
    Frames {
        frames: Vec<FrameInput>,
        read_s: f64,
        video_decode_s: f64,
    },
}

/// Which of a session's cameras a replay reads, and where the session's bytes come from.
#[derive(Default, Clone, Copy)]
pub struct ReadFrom<'a> {
    /// Only these cameras' frames (all when empty); the topics of no camera
    /// (`/session/info`, telemetry) are read either way.
    pub cameras: &'a [String],
    /// A stored session read in place (None: the local file, streamed front to back).
    pub stored: Option<&'a Stored<'a>>,
}

impl ReadFrom<'_> {
    /// Whether `camera`'s frames are read.
    pub fn reads(&self, camera: &str) -> bool {
        self.cameras.is_empty() || self.cameras.iter().any(|c| c == camera)
    }
}

/// A session in a store, read in place by range requests: its summary (None when the
/// file has none: it is then read front to back) and its id, the object's name.
pub struct Stored<'a> {
    pub source: &'a dyn RangeSource,
    pub index: Option<McapIndex>,
    pub sha256: String,
}

impl<'a> Stored<'a> {
    /// Opens the object `source` reads: one suffix read for its footer and summary.
    pub fn open(source: &'a dyn RangeSource, sha256: String) -> Result<Self, ReplayError> {
        let index = McapIndex::open(source).map_err(|e| ReplayError::Session {
            path: source.name(),
            message: e.to_string(),
        })?;
        Ok(Stored {
            source,
            index,
            sha256,
        })
    }
}

/// Streams the frames of the session at `path` to `on`. `progress` hears the bytes read.
/// Returns the cameras whose video it decoded.
pub fn read(
    path: &Path,
    progress: Option<&(dyn Fn(u64) + Sync)>,
    on: impl FnMut(Event) -> Result<(), ReplayError>,
) -> Result<BTreeSet<String>, ReplayError> {
    read_from(path, ReadFrom::default(), progress, on)
}

/// [`read`] of the cameras `from` names, from the local file or the stored object. Both
/// hand on the same messages in the same (file) order, so a run is the same either way.
pub fn read_from(
    path: &Path,
    from: ReadFrom<'_>,
    progress: Option<&(dyn Fn(u64) + Sync)>,
    mut on: impl FnMut(Event) -> Result<(), ReplayError>,
) -> Result<BTreeSet<String>, ReplayError> {
    let threads = rayon::current_num_threads().max(1);
    let (jobs, job_rx) = mpsc::channel::<Job>();
    let job_rx = Mutex::new(job_rx);
    // One worker gains nothing by decoding further ahead: it has no group beside its own.
    let gate = Gate::new(if threads > 1 { DECODE_AHEAD_BYTES } else { 0 });
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| worker(path, &job_rx, &gate));
        }
        let _closing = Closing(&gate);
        let mut r = Reader {
            path,
            gate: &gate,
            jobs,
            queue: VecDeque::new(),
            queued_jpeg: 0,
            groups: 0,
            in_flight: threads + 1,
            batch: Vec::with_capacity(BATCH),
            decode_s: 0.0,
            waited_s: 0.0,
            open: BTreeMap::new(),
            telemetry: BTreeMap::new(),
            read_started: Instant::now(),
        };
        // On an error the reader (and with it the job sender and every group's receiver)
        // is dropped here, so the workers stop and the scope can end.
        scan(&mut r, from, progress, &mut on)
    })
}

fn scan(
    r: &mut Reader<'_>,
    from: ReadFrom<'_>,
    progress: Option<&(dyn Fn(u64) + Sync)>,
    on: &mut impl FnMut(Event) -> Result<(), ReplayError>,
) -> Result<BTreeSet<String>, ReplayError> {
    let path = r.path;
    let mut visit = |at: u64, topic: &str, header: &MessageHeader, data: &[u8]| {
        if topics::camera_of(topic).is_some_and(|c| !from.reads(c)) {
            return Ok(());
        }
        r.message(topic, header, data, on)?;
        if r.drain(false, on)? {
            if let Some(report) = progress {
                report(at);
            }
        }
        Ok(())
    };
    match from.stored {
        None => scan_file(path, &mut visit)?,
        Some(stored) => scan_stored(stored, from, &mut visit)?,
    }
    // Each camera's last group ends with the file; cameras in name order.
    let open = std::mem::take(&mut r.open);
    let cameras = open.keys().cloned().collect();
    for group in open.into_values().filter_map(|o| o.group) {
        r.dispatch(group, on)?;
    }
    r.drain(true, on)?;
    if !r.batch.is_empty() {
        r.emit(on)?;
    }
    Ok(cameras)
}

/// What a scan hands each message to: its position (bytes read so far), topic, header, data.
type Visit<'v> = dyn FnMut(u64, &str, &MessageHeader, &[u8]) -> Result<(), ReplayError> + 'v;

/// The local file, front to back.
fn scan_file(path: &Path, visit: &mut Visit<'_>) -> Result<(), ReplayError> {
    let file =
        std::fs::File::open(path).map_err(|e| session_err(path, format!("cannot read: {e}")))?;
    let end = reader::scan_topics(file, |pos, item| {
        if let Item::Message {
            topic,
            header,
            data,
        } = item
        {
            visit(pos.offset, topic, header, data)?;
        }
        Ok::<_, ReplayError>(Flow::Continue)
    })?;
    end.map_err(|e| session_err(path, e.to_string()))?;
    Ok(())
}

/// A stored session: with a summary, only the chunks that hold the topics read (in file
/// order, through the chunk cache); without one, front to back (said on stderr).
fn scan_stored(
    stored: &Stored<'_>,
    from: ReadFrom<'_>,
    visit: &mut Visit<'_>,
) -> Result<(), ReplayError> {
    let source = stored.source;
    let mut failure = None;
    let mut each = |topic: &str, header: &MessageHeader, data: &[u8]| match visit(
        source.fetched().bytes,
        topic,
        header,
        data,
    ) {
        Ok(()) => Ok(true),
        Err(e) => {
            failure = Some(e);
            Ok(false)
        }
    };
    let read = match &stored.index {
        Some(index) => {
            let wanted: Vec<&str> = index
                .summary
                .channels
                .values()
                .map(|c| c.topic.as_str())
                .filter(|t| topics::camera_of(t).is_none_or(|c| from.reads(c)))
                .collect();
            index.messages_in(source, &wanted, ReadOrder::File, &mut each)
        }
        None => archive::remote::stream_messages(source, &[], &mut each),
    };
    if let Some(e) = failure {
        return Err(e);
    }
    read.map_err(|e| ReplayError::Session {
        path: source.name(),
        message: e.to_string(),
    })
}

/// The video decoder a replay of the session at `path` uses, for the run's provenance: the
/// cameras whose video the session keeps as recorded (its `sitecap.video.<camera>` records,
/// read from the file's summary without scanning it), each with [`video::decoder_version`].
/// Empty for a session of JPEG frames (or one without a summary).
pub fn video_decoders(path: &Path) -> Result<BTreeMap<String, String>, ReplayError> {
    let err = |m: String| session_err(path, m);
    let mut file = std::fs::File::open(path).map_err(|e| err(format!("cannot read: {e}")))?;
    let Some(summary) = read_summary(&mut file).map_err(|e| err(format!("summary: {e}")))? else {
        return Ok(BTreeMap::new());
    };
    decoders_of(&summary, path, |index| {
        read_metadata(&mut file, index.offset, index.length)
    })
}

/// The cameras a run of some cameras read, from its `sitecap.run` record (empty for a run
/// of all cameras).
pub fn run_cameras(run: &Path) -> Result<Vec<String>, ReplayError> {
    let err = |m: String| session_err(run, m);
    let mut file = std::fs::File::open(run).map_err(|e| err(format!("cannot read: {e}")))?;
    let Some(summary) = read_summary(&mut file).map_err(|e| err(format!("summary: {e}")))? else {
        return Ok(Vec::new());
    };
    for index in summary
        .metadata_indexes
        .iter()
        .filter(|m| m.name == "sitecap.run")
    {
        let m = read_metadata(&mut file, index.offset, index.length)
            .map_err(|e| err(format!("metadata sitecap.run: {e}")))?;
        if let Some(cameras) = m.get("cameras") {
            return Ok(cameras.split(',').map(str::to_string).collect());
        }
    }
    Ok(Vec::new())
}

/// [`video_decoders`] of a stored session, from the summary already read.
pub fn stored_video_decoders(
    stored: &Stored<'_>,
    path: &Path,
) -> Result<BTreeMap<String, String>, ReplayError> {
    let Some(index) = &stored.index else {
        return Ok(BTreeMap::new());
    };
    decoders_of(&index.summary, path, |m| {
        let mut records = index
            .metadata(stored.source, &m.name)
            .map_err(|e| e.to_string())?;
        // The summary's metadata index names each record once per camera.
        records.pop().ok_or_else(|| "not found".to_string())
    })
}

/// Each camera's decoder, from the summary's `sitecap.video.<camera>` records.
fn decoders_of(
    summary: &mcap::Summary,
    path: &Path,
    mut read: impl FnMut(&mcap::records::MetadataIndex) -> Result<BTreeMap<String, String>, String>,
) -> Result<BTreeMap<String, String>, ReplayError> {
    let err = |m: String| session_err(path, m);
    let video_topics: BTreeSet<&str> = summary
        .channels
        .values()
        .map(|c| c.topic.as_str())
        .filter(|t| t.ends_with("/video"))
        .collect();
    let mut out = BTreeMap::new();
    for index in &summary.metadata_indexes {
        let Some(camera) = index.name.strip_prefix("sitecap.video.") else {
            continue;
        };
        if !video_topics.contains(topics::camera_video(camera).as_str()) {
            continue;
        }
        let m = read(index).map_err(|e| err(format!("metadata {}: {e}", index.name)))?;
        let codec = match m.get("codec").map(String::as_str) {
            Some("h264") => Codec::H264,
            Some("hevc") | Some("h265") => Codec::H265,
            other => {
                return Err(err(format!(
                    "camera {camera}: its video record names codec {other:?}, which replay does not decode (h264, hevc)"
                )))
            }
        };
        out.insert(camera.to_string(), video::decoder_version(codec));
    }
    Ok(out)
}

fn session_err(path: &Path, message: String) -> ReplayError {
    ReplayError::Session {
        path: path.display().to_string(),
        message,
    }
}

/// One item of the queue, in file order.
enum Pending {
    Frame(FrameInput),
    /// A group given to the workers: its pictures as they are decoded, each with the
    /// worker's busy seconds for it, and how many it sent that are not yet received.
    Group(Receiver<Delivered>, Arc<AtomicUsize>),
}

/// A complete group of pictures of one camera, with each unit's telemetry as of its read.
struct Group {
    camera: String,
    codec: Codec,
    units: Vec<AccessUnit>,
    telemetry: Vec<Vec<proto::RobotState>>,
}

/// A group for a worker, and where its pictures go.
struct Job {
    group: Group,
    out: Sender<Delivered>,
    /// The group's pictures sent and not yet received.
    waiting: Arc<AtomicUsize>,
}

/// A decoded picture (or why the group stopped), the worker's busy seconds for it, and the
/// bytes of the [`Gate`]'s allowance it holds.
type Delivered = (Result<(FrameInput, f64), ReplayError>, usize);

/// A camera's group still being read.
struct Open {
    codec: Codec,
    /// Decode-order index of the camera's next access unit.
    next_index: u64,
    group: Option<Group>,
}

struct Reader<'a> {
    path: &'a Path,
    gate: &'a Gate,
    jobs: Sender<Job>,
    queue: VecDeque<Pending>,
    /// JPEG frames in the queue, and groups.
    queued_jpeg: usize,
    groups: usize,
    /// Groups given to the workers at most at once (their packets are in memory).
    in_flight: usize,
    /// The frames of the next batch, and the workers' seconds for them.
    batch: Vec<FrameInput>,
    decode_s: f64,
    /// Seconds spent waiting for a worker since the last batch (not reading).
    waited_s: f64,
    open: BTreeMap<String, Open>,
    /// The latest state of each robot that reports telemetry, by name.
    telemetry: BTreeMap<String, proto::RobotState>,
    read_started: Instant,
}

impl Reader<'_> {
    /// Takes one message of the session: the site, telemetry, a JPEG frame or a video unit.
    fn message(
        &mut self,
        topic: &str,
        header: &MessageHeader,
        data: &[u8],
        on: &mut impl FnMut(Event) -> Result<(), ReplayError>,
    ) -> Result<(), ReplayError> {
        let path = self.path;
        if topic == topics::SESSION_INFO {
            let info = proto::SessionInfo::decode(data)
                .map_err(|e| session_err(path, format!("unreadable session info: {e}")))?;
            on(Event::Site(Site::from_info(&info)))?;
        } else if let Some(robot) = topics::robot_of(topic) {
            let state = proto::RobotState::decode(data).map_err(|e| {
                session_err(
                    path,
                    format!("unreadable {topic} at {} ns: {e}", header.log_time),
                )
            })?;
            self.telemetry.insert(robot.to_string(), state);
        } else if let Some(cam) = topics::camera_of(topic) {
            if topic.ends_with("/image") {
                let mut frame =
                    FrameInput::new(cam, header.log_time, Image::Encoded(data.to_vec()));
                frame.telemetry = self.telemetry.values().cloned().collect();
                self.queue.push_back(Pending::Frame(frame));
                self.queued_jpeg += 1;
            } else if topic.ends_with("/video") {
                self.video_unit(cam, topic, header.log_time, data, on)?;
            }
        }
        Ok(())
    }

    /// Adds one access unit to its camera's group, giving the group it closes to the workers.
    fn video_unit(
        &mut self,
        camera: &str,
        topic: &str,
        log_time: u64,
        data: &[u8],
        on: &mut impl FnMut(Event) -> Result<(), ReplayError>,
    ) -> Result<(), ReplayError> {
        let msg = CompressedVideo::decode(data).map_err(|e| {
            session_err(
                self.path,
                format!("{topic} at {log_time} ns: not a foxglove.CompressedVideo: {e}"),
            )
        })?;
        let codec = Codec::from_format(&msg.format).ok_or_else(|| {
            session_err(
                self.path,
                format!(
                    "{topic} at {log_time} ns: format {:?} is not one replay decodes (h264, h265)",
                    msg.format
                ),
            )
        })?;
        let open = self.open.entry(camera.to_string()).or_insert(Open {
            codec,
            next_index: 0,
            group: None,
        });
        if open.codec != codec {
            return Err(session_err(
                self.path,
                format!(
                    "{topic} at {log_time} ns: the camera's video changes from {} to {} mid-session",
                    open.codec.format(),
                    codec.format()
                ),
            ));
        }
        let unit = AccessUnit {
            index: open.next_index,
            pts_ns: log_time,
            keyframe: video::decode::starts_group(codec, &msg.data),
            data: msg.data.into(),
        };
        open.next_index += 1;
        let closed = match open.group.take() {
            Some(g) if unit.keyframe => Some(g),
            other => {
                open.group = other;
                None
            }
        };
        let group = open.group.get_or_insert_with(|| Group {
            camera: camera.to_string(),
            codec,
            units: Vec::new(),
            telemetry: Vec::new(),
        });
        group.units.push(unit);
        group
            .telemetry
            .push(self.telemetry.values().cloned().collect());
        match closed {
            Some(closed) => self.dispatch(closed, on),
            None => Ok(()),
        }
    }

    /// Gives a complete group to the workers, once fewer than `in_flight` are out.
    fn dispatch(
        &mut self,
        group: Group,
        on: &mut impl FnMut(Event) -> Result<(), ReplayError>,
    ) -> Result<(), ReplayError> {
        while self.groups >= self.in_flight {
            self.drain_head(on)?;
        }
        let (out, pictures) = mpsc::channel();
        let waiting = Arc::new(AtomicUsize::new(0));
        self.jobs
            .send(Job {
                group,
                out,
                waiting: waiting.clone(),
            })
            .map_err(|_| session_err(self.path, "the video decoders stopped".into()))?;
        self.queue.push_back(Pending::Group(pictures, waiting));
        self.groups += 1;
        Ok(())
    }

    /// Moves frames from the queue's front into batches, handing on each full one: every
    /// picture already decoded, and (`all`, or with too many JPEG frames waiting behind a
    /// group) waiting for the workers. Whether a batch was handed on.
    fn drain(
        &mut self,
        all: bool,
        on: &mut impl FnMut(Event) -> Result<(), ReplayError>,
    ) -> Result<bool, ReplayError> {
        let mut emitted = false;
        loop {
            let wait = all || self.queued_jpeg > QUEUED_JPEG;
            match self.queue.front() {
                None => return Ok(emitted),
                Some(Pending::Frame(_)) => {
                    if let Some(Pending::Frame(f)) = self.queue.pop_front() {
                        self.queued_jpeg -= 1;
                        emitted |= self.add(f, 0.0, on)?;
                    }
                }
                Some(Pending::Group(..)) if wait => emitted |= self.drain_head(on)?,
                Some(Pending::Group(rx, waiting)) => match rx.try_recv() {
                    Ok((frame, held)) => {
                        self.gate.received(waiting, held);
                        let (f, secs) = frame?;
                        emitted |= self.add(f, secs, on)?;
                    }
                    Err(TryRecvError::Empty) => return Ok(emitted),
                    Err(TryRecvError::Disconnected) => {
                        self.queue.pop_front();
                        self.groups -= 1;
                    }
                },
            }
        }
    }

    /// Waits for the group at the queue's front to be decoded whole, handing its pictures
    /// on; the JPEG frames before it first. Whether a batch was handed on.
    fn drain_head(
        &mut self,
        on: &mut impl FnMut(Event) -> Result<(), ReplayError>,
    ) -> Result<bool, ReplayError> {
        let mut emitted = false;
        while let Some(item) = self.queue.pop_front() {
            match item {
                Pending::Frame(f) => {
                    self.queued_jpeg -= 1;
                    emitted |= self.add(f, 0.0, on)?;
                }
                Pending::Group(rx, waiting) => {
                    self.groups -= 1;
                    loop {
                        let started = Instant::now();
                        let next = rx.recv();
                        self.waited_s += started.elapsed().as_secs_f64();
                        let Ok((frame, held)) = next else { break };
                        self.gate.received(&waiting, held);
                        let (f, secs) = frame?;
                        emitted |= self.add(f, secs, on)?;
                    }
                    return Ok(emitted);
                }
            }
        }
        Ok(emitted)
    }

    /// Adds a frame to the batch, handing it on when full. Whether it was handed on.
    fn add(
        &mut self,
        frame: FrameInput,
        decode_s: f64,
        on: &mut impl FnMut(Event) -> Result<(), ReplayError>,
    ) -> Result<bool, ReplayError> {
        self.batch.push(frame);
        self.decode_s += decode_s;
        if self.batch.len() < BATCH {
            return Ok(false);
        }
        self.emit(on)?;
        Ok(true)
    }

    fn emit(
        &mut self,
        on: &mut impl FnMut(Event) -> Result<(), ReplayError>,
    ) -> Result<(), ReplayError> {
        let frames = std::mem::replace(&mut self.batch, Vec::with_capacity(BATCH));
        let read_s = (self.read_started.elapsed().as_secs_f64() - self.waited_s).max(0.0);
        let video_decode_s = std::mem::take(&mut self.decode_s);
        self.waited_s = 0.0;
        on(Event::Frames {
            frames,
            read_s,
            video_decode_s,
        })?;
        self.read_started = Instant::now();
        Ok(())
    }
}

/// A decoding thread: groups from `jobs` one at a time, until the reader is gone.
fn worker(path: &Path, jobs: &Mutex<Receiver<Job>>, gate: &Gate) {
    loop {
        let job = match jobs.lock() {
            Ok(rx) => rx.recv(),
            Err(_) => return,
        };
        let Ok(job) = job else { return };
        decode_group(path, job, gate);
    }
}

/// How far the workers may decode ahead of the reader: each group [`PICTURES`] pictures
/// waiting, and beyond that the bytes left of a shared allowance. A worker over both waits
/// until the reader takes a picture (or is gone).
struct Gate {
    state: Mutex<GateState>,
    changed: Condvar,
}

struct GateState {
    bytes_left: usize,
    closed: bool,
}

impl Gate {
    fn new(bytes: usize) -> Gate {
        Gate {
            state: Mutex::new(GateState {
                bytes_left: bytes,
                closed: false,
            }),
            changed: Condvar::new(),
        }
    }

    /// Waits until a picture of `bytes` may be sent for a group with `waiting` pictures
    /// unreceived; the allowance it takes (0 within the group's own places), or None once
    /// the reader is gone.
    fn admit(&self, waiting: &AtomicUsize, bytes: usize) -> Option<usize> {
        let mut state = self.state.lock().ok()?;
        loop {
            if state.closed {
                return None;
            }
            if waiting.load(Ordering::Acquire) < PICTURES {
                return Some(0);
            }
            if state.bytes_left >= bytes {
                state.bytes_left -= bytes;
                return Some(bytes);
            }
            state = self.changed.wait(state).ok()?;
        }
    }

    /// The reader took a picture that held `held` bytes of the allowance.
    fn received(&self, waiting: &AtomicUsize, held: usize) {
        // Under the lock, so a worker between its check and its wait cannot miss it.
        if let Ok(mut state) = self.state.lock() {
            waiting.fetch_sub(1, Ordering::AcqRel);
            state.bytes_left += held;
        }
        self.changed.notify_all();
    }

    fn close(&self) {
        if let Ok(mut state) = self.state.lock() {
            state.closed = true;
        }
        self.changed.notify_all();
    }
}

/// Closes the gate when the reader is done (or failed), so no worker waits on it forever.
struct Closing<'a>(&'a Gate);

impl Drop for Closing<'_> {
    fn drop(&mut self) {
        self.0.close();
    }
}

/// One group's pictures as frames, in presentation order, sent as they are ready; a picture
/// that did not decode is a failed frame naming the access unit and why. Stops early when
/// the reader no longer listens.
fn decode_group(path: &Path, job: Job, gate: &Gate) {
    let Job {
        group: g,
        out,
        waiting,
    } = job;
    let mut busy = Instant::now();
    let mut decoder = match GroupDecoder::new(g.codec) {
        Ok(d) => d,
        Err(e) => {
            let why = format!("{}: {e}", topics::camera_video(&g.camera));
            waiting.fetch_add(1, Ordering::AcqRel);
            let _ = out.send((Err(session_err(path, why)), 0));
            return;
        }
    };
    let first = g.units.first().map_or(0, |u| u.index);
    let mut telemetry = g.telemetry;
    let mut send = |pictures: Vec<Picture>, busy: &mut Instant| -> bool {
        for p in pictures {
            let Some(held) = gate.admit(&waiting, p.held_bytes()) else {
                return false;
            };
            let slot = usize::try_from(p.index - first).ok();
            let mut frame = picture_frame(&g.camera, p);
            if let Some(t) = slot.and_then(|i| telemetry.get_mut(i)) {
                frame.telemetry = std::mem::take(t);
            }
            let secs = busy.elapsed().as_secs_f64();
            waiting.fetch_add(1, Ordering::AcqRel);
            if out.send((Ok((frame, secs)), held)).is_err() {
                return false;
            }
            *busy = Instant::now();
        }
        true
    };
    for unit in &g.units {
        let ready = decoder.push_pictures(unit.index, unit.pts_ns, &unit.data);
        if !send(ready, &mut busy) {
            return;
        }
    }
    send(decoder.finish_pictures(), &mut busy);
}

/// A picture as the engine's frame (without telemetry); one that did not decode is a failed
/// frame naming the access unit and why.
fn picture_frame(camera: &str, p: Picture) -> FrameInput {
    let pts_ns = p.pts_ns;
    let image = match p.failure() {
        Some(why) => Image::Failed(failure(camera, p.index, pts_ns, why)),
        None => Image::Picture(p),
    };
    FrameInput::new(camera, pts_ns, image)
}

/// A picture's failure, naming the camera's topic, the access unit and its time.
pub(crate) fn failure(camera: &str, index: u64, pts_ns: u64, why: &str) -> String {
    format!(
        "{} access unit {index} (presentation time {pts_ns} ns): {why}",
        topics::camera_video(camera)
    )
}

/// A decoded picture of `camera`'s video as the engine's frame (without telemetry); a
/// picture that did not decode is a failed frame naming the access unit and why. The file
/// reader and a live caller (the monitor) both make their frames here.
pub fn video_frame(camera: &str, p: video::DecodedFrame) -> FrameInput {
    let image = match p.bgr {
        Ok(bgr) => to_mat(p.width, p.height, &bgr).map_or_else(Image::Failed, Image::Decoded),
        Err(why) => Image::Failed(failure(camera, p.index, p.pts_ns, &why)),
    };
    FrameInput::new(camera, p.pts_ns, image)
}

/// A BGR24 picture as an OpenCV matrix.
fn to_mat(width: u32, height: u32, bgr: &[u8]) -> Result<opencv::core::Mat, String> {
    use opencv::core::{Mat, CV_8UC3};
    use opencv::prelude::MatTraitManual;
    let fail = |e: opencv::Error| format!("cannot hold the decoded picture: {e}");
    let expected = width as usize * height as usize * 3;
    if bgr.len() != expected {
        return Err(format!(
            "the decoded picture has {} bytes, not {width}x{height}x3",
            bgr.len()
        ));
    }
    // SAFETY: a fresh continuous matrix of exactly `expected` bytes, every one of them
    // overwritten below before anything reads it (zeroing 6 MB a 1080p frame first cost a
    // tenth of the conversion).
    let mut mat =
        unsafe { Mat::new_rows_cols(height as i32, width as i32, CV_8UC3) }.map_err(fail)?;
    let dst = mat.data_bytes_mut().map_err(fail)?;
    if dst.len() != expected {
        return Err(format!(
            "OpenCV made a {}-byte matrix for {width}x{height}x3",
            dst.len()
        ));
    }
    dst.copy_from_slice(bgr);
    Ok(mat)
}

/// The file's summary (channels, metadata index), read from its end; None without one.
fn read_summary(file: &mut std::fs::File) -> Result<Option<mcap::Summary>, String> {
    use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
    let size = file.metadata().map_err(|e| e.to_string())?.len();
    let mut reader =
        SummaryReader::new_with_options(SummaryReaderOptions::default().with_file_size(size));
    while let Some(event) = reader.next_event() {
        match event.map_err(|e| e.to_string())? {
            SummaryReadEvent::ReadRequest(n) => {
                let got = file.read(reader.insert(n)).map_err(|e| e.to_string())?;
                reader.notify_read(got);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let pos = file.seek(to).map_err(|e| e.to_string())?;
                reader.notify_seeked(pos);
            }
        }
    }
    Ok(reader.finish())
}

/// The metadata record at `offset` (`length` bytes with its opcode and length).
fn read_metadata(
    file: &mut std::fs::File,
    offset: u64,
    length: u64,
) -> Result<BTreeMap<String, String>, String> {
    const HEAD: usize = 9;
    let length = usize::try_from(length).map_err(|e| e.to_string())?;
    if !(HEAD..=64 << 20).contains(&length) {
        return Err(format!("a record of {length} bytes"));
    }
    let mut buf = vec![0u8; length];
    file.seek(SeekFrom::Start(offset))
        .map_err(|e| e.to_string())?;
    file.read_exact(&mut buf).map_err(|e| e.to_string())?;
    match mcap::parse_record(buf[0], &buf[HEAD..]).map_err(|e| e.to_string())? {
        mcap::records::Record::Metadata(m) => Ok(m.metadata),
        _ => Err("not a metadata record".into()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_gate_admits_a_groups_own_places_then_the_allowance_then_waits() {
        let gate = Gate::new(10);
        let waiting = AtomicUsize::new(0);
        for _ in 0..PICTURES {
            assert_eq!(
                gate.admit(&waiting, 6),
                Some(0),
                "within the group's places"
            );
            waiting.fetch_add(1, Ordering::AcqRel);
        }
        assert_eq!(gate.admit(&waiting, 6), Some(6), "from the allowance");
        waiting.fetch_add(1, Ordering::AcqRel);
        std::thread::scope(|scope| {
            // 4 bytes left: the next picture waits until the reader takes one that held 6.
            let waiter = scope.spawn(|| gate.admit(&waiting, 6));
            std::thread::sleep(std::time::Duration::from_millis(50));
            assert!(!waiter.is_finished(), "over the allowance it waits");
            gate.received(&waiting, 6);
            assert_eq!(waiter.join().unwrap(), Some(6));
        });
    }

    #[test]
    fn a_closed_gate_releases_its_waiters() {
        let gate = Gate::new(0);
        let waiting = AtomicUsize::new(PICTURES);
        std::thread::scope(|scope| {
            let waiter = scope.spawn(|| gate.admit(&waiting, 1));
            std::thread::sleep(std::time::Duration::from_millis(50));
            gate.close();
            assert_eq!(waiter.join().unwrap(), None);
        });
    }
}
