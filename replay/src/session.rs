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
//! the file's end) closed it, and the queue is handed on whole. How much is decoded at once
//! (the number of threads, the memory budget) only decides when the queue is emptied, never
//! its order, so a run is the same at any thread count.
//!
//! Memory: at most [`BATCH`] JPEG frames, and groups until either as many groups as the pool
//! has threads or [`MAX_UNITS`] pictures wait (a single group longer than that is decoded
//! alone), decoded at once.

use crate::error::ReplayError;
use crate::frame::{FrameInput, Image, Site};
use archive::remote::{McapIndex, RangeSource, ReadOrder};
use mcap::records::MessageHeader;
use prost::Message;
use rayon::prelude::*;
use schemas::foxglove_types::CompressedVideo;
use schemas::proto;
use schemas::reader::{self, Flow, Item};
use schemas::topics;
use std::collections::{BTreeMap, BTreeSet};
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;
use std::time::Instant;
use video::{AccessUnit, Codec};

/// Frames handed on together; bounds memory (a 1280x720 frame is 2.7 MB decoded).
pub const BATCH: usize = 16;

/// Pictures of complete groups that may wait to be decoded together (a 1080p picture is
/// 6.2 MB decoded): the queue is emptied once this many wait.
pub const MAX_UNITS: usize = 128;

/// What the reader hands its caller, in file order.
pub enum Event {
    /// The session's `/session/info`: the site for the frames from the next batch on.
    Site(Site),
    /// Frames in the order the engine must see them, with the seconds spent reading and
    /// decoding video since the last batch.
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
    let mut r = Reader {
        path,
        queue: Vec::new(),
        jpeg: 0,
        waiting_units: 0,
        groups: 0,
        open: BTreeMap::new(),
        telemetry: BTreeMap::new(),
        read_started: Instant::now(),
        in_flight: rayon::current_num_threads().max(1),
    };
    let mut visit = |at: u64, topic: &str, header: &MessageHeader, data: &[u8]| {
        if topics::camera_of(topic).is_some_and(|c| !from.reads(c)) {
            return Ok(());
        }
        if r.message(topic, header, data, &mut on)? {
            r.flush(&mut on)?;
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
        r.close(group);
    }
    r.flush(&mut on)?;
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
    Group(Group),
}

/// A complete group of pictures of one camera, with each unit's telemetry as of its read.
struct Group {
    camera: String,
    codec: Codec,
    units: Vec<AccessUnit>,
    telemetry: Vec<Vec<proto::RobotState>>,
}

/// A camera's group still being read.
struct Open {
    codec: Codec,
    /// Decode-order index of the camera's next access unit.
    next_index: u64,
    group: Option<Group>,
}

struct Reader<'a> {
    path: &'a Path,
    queue: Vec<Pending>,
    /// JPEG frames in the queue.
    jpeg: usize,
    /// Access units of complete groups in the queue, and the groups.
    waiting_units: usize,
    groups: usize,
    open: BTreeMap<String, Open>,
    /// The latest state of each robot that reports telemetry, by name.
    telemetry: BTreeMap<String, proto::RobotState>,
    read_started: Instant,
    /// Groups decoded at once: one per thread of the pool.
    in_flight: usize,
}

impl Reader<'_> {
    /// Takes one message of the session; true when the queue should be emptied.
    fn message(
        &mut self,
        topic: &str,
        header: &MessageHeader,
        data: &[u8],
        on: &mut impl FnMut(Event) -> Result<(), ReplayError>,
    ) -> Result<bool, ReplayError> {
        let path = self.path;
        if topic == topics::SESSION_INFO {
            let info = proto::SessionInfo::decode(data)
                .map_err(|e| session_err(path, format!("unreadable session info: {e}")))?;
            on(Event::Site(Site::from_info(&info)))?;
            return Ok(false);
        }
        if let Some(robot) = topics::robot_of(topic) {
            let state = proto::RobotState::decode(data).map_err(|e| {
                session_err(
                    path,
                    format!("unreadable {topic} at {} ns: {e}", header.log_time),
                )
            })?;
            self.telemetry.insert(robot.to_string(), state);
            return Ok(false);
        }
        let Some(cam) = topics::camera_of(topic) else {
            return Ok(false);
        };
        if topic.ends_with("/image") {
            let mut frame = FrameInput::new(cam, header.log_time, Image::Encoded(data.to_vec()));
            frame.telemetry = self.telemetry.values().cloned().collect();
            self.queue.push(Pending::Frame(frame));
            self.jpeg += 1;
            Ok(self.jpeg == BATCH)
        } else if topic.ends_with("/video") {
            self.video_unit(cam, topic, header.log_time, data)
        } else {
            Ok(false)
        }
    }

    /// Adds one access unit to its camera's group; true when the queue should be emptied.
    fn video_unit(
        &mut self,
        camera: &str,
        topic: &str,
        log_time: u64,
        data: &[u8],
    ) -> Result<bool, ReplayError> {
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
        let Some(closed) = closed else {
            return Ok(false);
        };
        self.close(closed);
        Ok(self.groups >= self.in_flight || self.waiting_units >= MAX_UNITS)
    }

    fn close(&mut self, group: Group) {
        self.waiting_units += group.units.len();
        self.groups += 1;
        self.queue.push(Pending::Group(group));
    }

    /// Decodes the queue's groups (in parallel) and hands every frame on, in queue order, in
    /// batches of [`BATCH`].
    fn flush(
        &mut self,
        on: &mut impl FnMut(Event) -> Result<(), ReplayError>,
    ) -> Result<(), ReplayError> {
        let queue = std::mem::take(&mut self.queue);
        (self.jpeg, self.waiting_units, self.groups) = (0, 0, 0);
        let read_s = self.read_started.elapsed().as_secs_f64();
        let started = Instant::now();
        let path = self.path;
        let items: Vec<Vec<FrameInput>> = queue
            .into_par_iter()
            .map(|p| match p {
                Pending::Frame(f) => Ok(vec![f]),
                Pending::Group(g) => decode_group(path, g),
            })
            .collect::<Result<_, _>>()?;
        let video_decode_s = started.elapsed().as_secs_f64();
        let mut frames = items.into_iter().flatten().peekable();
        let mut first = true;
        while frames.peek().is_some() {
            let batch: Vec<FrameInput> = frames.by_ref().take(BATCH).collect();
            let (read_s, video_decode_s) = if first {
                (read_s, video_decode_s)
            } else {
                (0.0, 0.0)
            };
            first = false;
            on(Event::Frames {
                frames: batch,
                read_s,
                video_decode_s,
            })?;
        }
        self.read_started = Instant::now();
        Ok(())
    }
}

/// One group's pictures as frames, in presentation order; a picture that did not decode is
/// a failed frame naming the access unit and why.
fn decode_group(path: &Path, g: Group) -> Result<Vec<FrameInput>, ReplayError> {
    let first = g.units.first().map_or(0, |u| u.index);
    let pictures = video::decode_gop(g.codec, &g.units)
        .map_err(|e| session_err(path, format!("{}: {e}", topics::camera_video(&g.camera))))?;
    let mut telemetry = g.telemetry;
    pictures
        .into_iter()
        .map(|p| {
            let slot = usize::try_from(p.index - first).ok();
            let mut frame = video_frame(&g.camera, p);
            if let Some(t) = slot.and_then(|i| telemetry.get_mut(i)) {
                frame.telemetry = std::mem::take(t);
            }
            Ok(frame)
        })
        .collect()
}

/// A decoded picture of `camera`'s video as the engine's frame (without telemetry); a
/// picture that did not decode is a failed frame naming the access unit and why. The file
/// reader and a live caller (the monitor) both make their frames here.
pub fn video_frame(camera: &str, p: video::DecodedFrame) -> FrameInput {
    let image = match p.bgr {
        Ok(bgr) => to_mat(p.width, p.height, &bgr).map_or_else(Image::Failed, Image::Decoded),
        Err(why) => Image::Failed(format!(
            "{} access unit {} (presentation time {} ns): {why}",
            topics::camera_video(camera),
            p.index,
            p.pts_ns
        )),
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
