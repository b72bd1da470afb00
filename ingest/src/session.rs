//! Writes one session file from one or more camera sources.

use crate::folder::FolderSource;
use crate::site::{datetime_to_unix_ns, LoadedSite};
use crate::video::VideoSource;
use crate::{framing, BufferPool, Frame, FrameSource, IngestError};
use indicatif::{ProgressBar, ProgressStyle};
use schemas::foxglove_types::{CameraCalibration, CompressedImage, CompressedVideo, Timestamp};
use schemas::layer::{layer_record, Layer, LAYER_RECORD};
use schemas::proto;
use schemas::topics;
use schemas::writer::{LayerOptions, LayerWriter};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver};
use std::sync::Arc;
use std::thread::JoinHandle;

/// Batches of frames a source may read ahead of the writer.
const READ_AHEAD: usize = 4;
/// A batch is handed over once it holds this many bytes or frames (or the source ends).
/// Why batches: with one frame per hand-over, reader and writer woke each other for every
/// 23 KB video unit and mostly took turns; in batches they run side by side
/// (docs/decisions.md, "Ingest: reader and writer side by side").
const BATCH_BYTES: usize = 1 << 20;
const BATCH_FRAMES: usize = 64;

/// One input on the command line: `PATH` (assigned to the site's cameras in order) or
/// `CAMERA=PATH`.
#[derive(Debug, Clone)]
pub struct InputSpec {
    pub camera: Option<String>,
    pub path: PathBuf,
}

impl std::str::FromStr for InputSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.split_once('=') {
            Some((cam, path)) if topics::is_valid_camera_name(cam) && !Path::new(s).exists() => {
                Ok(InputSpec {
                    camera: Some(cam.to_string()),
                    path: PathBuf::from(path),
                })
            }
            _ => Ok(InputSpec {
                camera: None,
                path: PathBuf::from(s),
            }),
        }
    }
}

#[derive(Debug, Clone)]
pub struct IngestOptions {
    pub site: LoadedSite,
    pub out_dir: PathBuf,
    pub inputs: Vec<InputSpec>,
    /// Frame rate for image folders without timestamps (and to override a video's timing).
    pub fps: Option<f64>,
    /// Timestamps file for a single image-folder input.
    pub timestamps: Option<PathBuf>,
    /// Session start, overriding the site file (RFC 3339).
    pub start: Option<String>,
    pub progress: bool,
    pub layer: LayerOptions,
    /// When the identical session is already archived, succeed with its path instead of
    /// failing. Nothing is overwritten either way: the same id means the same bytes.
    pub existing_ok: bool,
    /// What happens to a video's bitstream: kept (H.264/H.265, MJPEG) or re-encoded as JPEG.
    pub video: crate::VideoPolicy,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct IngestResult {
    pub path: PathBuf,
    pub session_id: String,
    pub bytes: u64,
    pub frames: BTreeMap<String, u64>,
    pub start_time_ns: u64,
}

impl IngestResult {
    /// What `sitecap ingest` says on stderr of a session ingested in `secs`.
    pub fn summary(&self, secs: f64) -> String {
        let frames: u64 = self.frames.values().sum();
        let per_cam: Vec<String> = self
            .frames
            .iter()
            .map(|(c, n)| format!("{c}: {n}"))
            .collect();
        format!(
            "ingested {frames} frames ({}) into session {} ({} bytes) in {secs:.1} s",
            per_cam.join(", "),
            self.session_id,
            self.bytes
        )
    }
}

/// Ingests the inputs into `out_dir/<session-id>.mcap`.
pub fn ingest(opts: &IngestOptions) -> Result<IngestResult, IngestError> {
    check_out_dir(&opts.out_dir)?;
    let assignments = assign_cameras(opts)?;
    let sources = open_sources(opts, &assignments)?;
    let (start_ns, start_source) = session_start(opts, &assignments)?;
    let spec = SessionSpec {
        site: &opts.site,
        out_dir: &opts.out_dir,
        start_ns,
        start_source: &start_source,
        progress: opts.progress,
        layer: &opts.layer,
        existing_ok: opts.existing_ok,
    };
    write_session(&spec, sources)
}

/// Everything a session file is written from, besides its frame sources.
pub struct SessionSpec<'a> {
    pub site: &'a LoadedSite,
    pub out_dir: &'a Path,
    pub start_ns: u64,
    /// Where the start time came from, recorded in the session ("site-file", "simulation", ...).
    pub start_source: &'a str,
    pub progress: bool,
    pub layer: &'a LayerOptions,
    pub existing_ok: bool,
}

/// Writes a session file from any frame sources (video, folders, or a simulator's renderer):
/// header and metadata, every frame in time order, the sources' hashes, then the file is
/// named by its sha256. The one place the session format is written.
pub fn write_session(
    spec: &SessionSpec<'_>,
    mut sources: Vec<Box<dyn FrameSource>>,
) -> Result<IngestResult, IngestError> {
    check_out_dir(spec.out_dir)?;
    let start_ns = spec.start_ns;
    let firsts = first_frames(&mut sources)?;
    let sizes: Vec<(String, u32, u32)> = sources
        .iter()
        .zip(&firsts)
        .map(|(s, f)| (s.camera().to_string(), f.width, f.height))
        .collect();
    let info = spec.site.to_proto(start_ns, spec.start_source, &sizes);
    let total: u64 = sources.iter().filter_map(|s| s.len_hint()).sum();
    let bar = progress_bar(spec.progress, total);

    // A camera's own video is entropy-coded already: zstd finds nothing in it, so a session
    // that keeps one stores its chunks as they are (JPEG sessions keep their bytes).
    let plain = LayerOptions {
        compress: false,
        ..spec.layer.clone()
    };
    let kept_video = firsts.iter().any(|f| is_video(f.format));
    let layer = if kept_video { &plain } else { spec.layer };
    let mut w = LayerWriter::create(spec.out_dir, "session", layer)?;
    write_header(&mut w, &info, start_ns)?;
    let mut streams: Vec<Stream> = sources.into_iter().map(Stream::spawn).collect();
    let frames = write_frames(&mut w, &mut streams, firsts, &sizes, start_ns, &bar);
    // Stop and collect every reader thread, also when writing failed.
    let sources: Vec<Box<dyn FrameSource>> = streams.into_iter().map(Stream::join).collect();
    let frames = frames?;
    bar.finish_and_clear();
    for s in &sources {
        if let Some(problem) = s.finished() {
            tracing::warn!("{problem}");
        }
    }
    tracing::info!("all frames written; writing sources, summary and footer, then fsync");
    let last_ns = start_ns + frames.values().map(|(_, t)| *t).max().unwrap_or(0);
    write_sources(&mut w, &sources, last_ns)?;
    let done = w.finish()?;
    tracing::info!("session file complete and synced to disk");
    let session_id = done.sha256.clone();
    let bytes = done.bytes;
    let dest = spec.out_dir.join(format!("{session_id}.mcap"));
    let path = match done.persist(&dest) {
        Ok(p) => p,
        Err(schemas::writer::WriteError::Exists { path }) if spec.existing_ok => {
            tracing::info!("session {session_id} was already archived as {}", path.display());
            path
        }
        Err(schemas::writer::WriteError::Exists { path }) => {
            return Err(IngestError::Usage(format!(
                "session {session_id} is already archived as {}; nothing was written (sessions are never overwritten; pass --skip-existing to accept the existing copy)",
                path.display()
            )))
        }
        Err(other) => return Err(other.into()),
    };
    Ok(IngestResult {
        path,
        session_id,
        bytes,
        frames: frames.into_iter().map(|(k, (n, _))| (k, n)).collect(),
        start_time_ns: start_ns,
    })
}

fn check_out_dir(dir: &Path) -> Result<(), IngestError> {
    if dir.exists() && !dir.is_dir() {
        return Err(IngestError::Usage(format!(
            "--out {} is a file; give a directory (sessions are named by their content hash)",
            dir.display()
        )));
    }
    std::fs::create_dir_all(dir)
        .map_err(|e| IngestError::Usage(format!("cannot create --out {}: {e}", dir.display())))
}

/// Pairs every input with a camera of the site file.
fn assign_cameras(opts: &IngestOptions) -> Result<Vec<(String, PathBuf)>, IngestError> {
    if opts.inputs.is_empty() {
        return Err(IngestError::Usage(
            "no input given: name a video file or a folder of frames".into(),
        ));
    }
    let cameras: Vec<&str> = opts
        .site
        .site
        .cameras
        .iter()
        .map(|c| c.name.as_str())
        .collect();
    let mut free = cameras
        .iter()
        .copied()
        .filter(|c| !opts.inputs.iter().any(|i| i.camera.as_deref() == Some(c)));
    let mut out: Vec<(String, PathBuf)> = Vec::new();
    for input in &opts.inputs {
        let cam = match &input.camera {
            Some(c) if cameras.contains(&c.as_str()) => c.clone(),
            Some(c) => {
                return Err(IngestError::Usage(format!(
                    "input {}: camera {c:?} is not in the site file {} (cameras: {})",
                    input.path.display(),
                    opts.site.path.display(),
                    cameras.join(", ")
                )))
            }
            None => free.next().map(str::to_string).ok_or_else(|| {
                IngestError::Usage(format!(
                    "input {}: the site file {} has no camera left for it; add a [[cameras]] entry or write CAMERA=PATH",
                    input.path.display(),
                    opts.site.path.display()
                ))
            })?,
        };
        if out.iter().any(|(c, _)| *c == cam) {
            return Err(IngestError::Usage(format!(
                "camera {cam:?} is given two inputs"
            )));
        }
        out.push((cam, input.path.clone()));
    }
    Ok(out)
}

fn open_sources(
    opts: &IngestOptions,
    assignments: &[(String, PathBuf)],
) -> Result<Vec<Box<dyn FrameSource>>, IngestError> {
    if opts.timestamps.is_some() && assignments.len() > 1 {
        return Err(IngestError::Usage(
            "--timestamps applies to a single input; with several folders put a timestamps.txt in each".into(),
        ));
    }
    let mut out: Vec<Box<dyn FrameSource>> = Vec::new();
    for (cam, path) in assignments {
        let meta = std::fs::metadata(path).map_err(|e| IngestError::Input {
            path: path.clone(),
            message: format!("cannot read: {e}"),
        })?;
        let quality = opts.site.camera(cam).map(|c| c.jpeg_quality).unwrap_or(90);
        if meta.is_dir() {
            out.push(Box::new(FolderSource::open(
                cam,
                path,
                opts.timestamps.as_deref(),
                opts.fps,
            )?));
        } else {
            out.push(open_video(cam, path, quality, opts)?);
        }
    }
    Ok(out)
}

/// A video file: kept as recorded where its codec allows and `--video` asks, otherwise
/// decoded and re-encoded by OpenCV, and recorded as re-encoded.
fn open_video(
    cam: &str,
    path: &Path,
    quality: u8,
    opts: &IngestOptions,
) -> Result<Box<dyn FrameSource>, IngestError> {
    use crate::passthrough::{describe, open, Opened};
    // A kept stream keeps the camera's timing; --fps re-times frames, which only a
    // re-encode can, so under auto it means re-encode.
    if opts.fps.is_some() && opts.video == crate::VideoPolicy::Passthrough {
        return Err(IngestError::Usage(format!(
            "input {}: --fps re-times frames, but --video passthrough keeps the camera's timing; drop --fps or pass --video reencode",
            path.display()
        )));
    }
    let opened = if opts.fps.is_some() && opts.video == crate::VideoPolicy::Auto {
        Opened::Reencode(None)
    } else {
        open(cam, path, opts.video)?
    };
    match opened {
        Opened::Kept(source) => Ok(source),
        Opened::Reencode(info) => {
            let record = match info {
                Some(info) => describe(&info, "reencoded"),
                None => BTreeMap::from([("stored".to_string(), "reencoded".to_string())]),
            };
            let source = VideoSource::open(cam, path, quality, opts.fps)?;
            Ok(Box::new(source.recorded_as(record)))
        }
    }
}

fn session_start(
    opts: &IngestOptions,
    assignments: &[(String, PathBuf)],
) -> Result<(u64, String), IngestError> {
    if let Some(s) = &opts.start {
        let dt: toml::value::Datetime = s.parse().map_err(|e| {
            IngestError::Usage(format!("--start {s:?} is not an RFC 3339 date-time: {e}"))
        })?;
        let ns =
            datetime_to_unix_ns(&dt).map_err(|m| IngestError::Usage(format!("--start: {m}")))?;
        return Ok((ns, "command-line".into()));
    }
    if let Some(dt) = &opts.site.site.session.start {
        let ns = datetime_to_unix_ns(dt).map_err(|m| {
            IngestError::Site(crate::site::SiteError::Invalid {
                path: opts.site.path.clone(),
                message: format!("[session] start: {m}"),
            })
        })?;
        return Ok((ns, "site-file".into()));
    }
    // Neither given: the earliest source's modification time keeps the result reproducible
    // for the same files, unlike the clock.
    let mut earliest = u64::MAX;
    for (_, p) in assignments {
        let t = std::fs::metadata(p)
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        earliest = earliest.min(t);
    }
    Ok((earliest, "source-mtime".into()))
}

fn first_frames(sources: &mut [Box<dyn FrameSource>]) -> Result<Vec<Frame>, IngestError> {
    sources
        .iter_mut()
        .map(|s| match s.next_frame() {
            Some(f) => f,
            None => Err(IngestError::Input {
                path: PathBuf::from(s.source_file().path),
                message: "holds no frames".into(),
            }),
        })
        .collect()
}

fn progress_bar(show: bool, total: u64) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total);
    if let Ok(style) = ProgressStyle::with_template(
        "{spinner} ingest [{bar:40}] {pos}/{len} frames {per_sec} eta {eta}",
    ) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}

/// The head of a session file: the layer record, the site (`sitecap.session`), the
/// `/session/info` message and each calibrated camera's intrinsics. `sitecap record` opens
/// every segment with it too.
pub fn write_header(
    w: &mut LayerWriter,
    info: &proto::SessionInfo,
    start_ns: u64,
) -> Result<(), IngestError> {
    let cams: Vec<&str> = info.cameras.iter().map(|c| c.name.as_str()).collect();
    w.metadata(
        LAYER_RECORD,
        layer_record(
            Layer::Session,
            &[
                ("site_id", info.site_id.clone()),
                ("start_time_ns", start_ns.to_string()),
                ("cameras", cams.join(",")),
            ],
        ),
    )?;
    let mut session = BTreeMap::new();
    session.insert("site_toml".to_string(), info.site_toml.clone());
    session.insert("start_source".to_string(), info.start_source.clone());
    w.metadata("sitecap.session", session)?;
    let ch = w.sitecap_channel::<proto::SessionInfo>(topics::SESSION_INFO)?;
    w.write_sitecap(ch, start_ns, info)?;
    let mut scratch = Vec::new();
    for cam in &info.cameras {
        if cam.fx > 0.0 {
            let ch =
                w.foxglove_channel::<CameraCalibration>(&topics::camera_calibration(&cam.name))?;
            w.write_foxglove(ch, start_ns, &calibration(cam, start_ns), &mut scratch)?;
        }
    }
    Ok(())
}

/// A Unix-nanosecond time as a Foxglove timestamp.
pub fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

fn calibration(cam: &proto::CameraInfo, ns: u64) -> CameraCalibration {
    CameraCalibration {
        timestamp: Some(timestamp(ns)),
        frame_id: cam.name.clone(),
        width: cam.width,
        height: cam.height,
        distortion_model: if cam.distortion.is_empty() {
            String::new()
        } else {
            "plumb_bob".into()
        },
        d: cam.distortion.clone(),
        k: vec![cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![
            cam.fx, 0.0, cam.cx, 0.0, 0.0, cam.fy, cam.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
    }
}

/// A source running on its own thread, handing frames over in batches through a bounded
/// channel so reading and hashing (or decoding and encoding) overlap with writing.
struct Stream {
    camera: String,
    buffers: Option<Arc<BufferPool>>,
    rx: Option<Receiver<Vec<Result<Frame, IngestError>>>>,
    batch: std::collections::VecDeque<Result<Frame, IngestError>>,
    handle: JoinHandle<Box<dyn FrameSource>>,
}

impl Stream {
    fn spawn(mut source: Box<dyn FrameSource>) -> Stream {
        let camera = source.camera().to_string();
        let buffers = source.buffers();
        let (tx, rx) = sync_channel(READ_AHEAD);
        let handle = std::thread::spawn(move || {
            let mut batch = Vec::new();
            let mut bytes = 0;
            while let Some(frame) = source.next_frame() {
                let failed = frame.is_err();
                bytes += frame.as_ref().map_or(0, |f| f.data.len());
                batch.push(frame);
                if failed || bytes >= BATCH_BYTES || batch.len() >= BATCH_FRAMES {
                    if tx.send(std::mem::take(&mut batch)).is_err() || failed {
                        return source;
                    }
                    bytes = 0;
                }
            }
            if !batch.is_empty() {
                let _ = tx.send(batch);
            }
            source
        });
        Stream {
            camera,
            buffers,
            rx: Some(rx),
            batch: Default::default(),
            handle,
        }
    }

    fn next_frame(&mut self) -> Option<Result<Frame, IngestError>> {
        loop {
            if let Some(frame) = self.batch.pop_front() {
                return Some(frame);
            }
            self.batch = self.rx.as_ref()?.recv().ok()?.into();
        }
    }

    /// Closes the channel (so a reader blocked on a full channel stops) and takes the source back.
    fn join(mut self) -> Box<dyn FrameSource> {
        self.rx = None;
        self.batch.clear();
        match self.handle.join() {
            Ok(source) => source,
            Err(panic) => std::panic::resume_unwind(panic),
        }
    }
}

/// Writes every frame of every source in time order (ties: the site file's camera order).
/// Returns per camera the frame count and the last frame's offset.
fn write_frames(
    w: &mut LayerWriter,
    sources: &mut [Stream],
    firsts: Vec<Frame>,
    sizes: &[(String, u32, u32)],
    start_ns: u64,
    bar: &ProgressBar,
) -> Result<BTreeMap<String, (u64, u64)>, IngestError> {
    let mut channels = Vec::new();
    for (s, first) in sources.iter().zip(&firsts) {
        channels.push(if is_video(first.format) {
            w.foxglove_channel::<CompressedVideo>(&topics::camera_video(&s.camera))?
        } else {
            w.foxglove_channel::<CompressedImage>(&topics::camera_image(&s.camera))?
        });
    }
    let mut heads: Vec<Option<Frame>> = firsts.into_iter().map(Some).collect();
    let mut counts: BTreeMap<String, (u64, u64)> = BTreeMap::new();
    let mut scratch = Vec::new();
    while let Some(i) = next_source(&heads) {
        let frame = heads[i].take().expect("chosen head is present");
        let cam = sources[i].camera.clone();
        let (_, w0, h0) = &sizes[i];
        if (frame.width, frame.height) != (*w0, *h0) {
            return Err(IngestError::Frame {
                path: PathBuf::from(&frame.origin),
                message: format!(
                    "is {}x{} but camera {cam:?} started at {w0}x{h0}; frames of one camera must share a size (split the input, one camera per size)",
                    frame.width, frame.height
                ),
            });
        }
        let t = start_ns + frame.offset_ns;
        // Telemetry first: a reader in file order has the robots' state when the frame comes.
        for state in &frame.telemetry {
            let ch = w.sitecap_channel::<proto::RobotState>(&topics::robot_state(&state.name))?;
            w.write_sitecap(ch, t, state)?;
        }
        let mut data = frame.data;
        if is_video(frame.format) {
            let msg = CompressedVideo {
                timestamp: Some(timestamp(t)),
                frame_id: cam.clone(),
                data: data.into(),
                format: frame.format.to_string(),
            };
            w.write_foxglove(channels[i], t, &msg, &mut scratch)?;
            let e = counts.entry(cam).or_insert((0, 0));
            e.0 += 1;
            e.1 = e.1.max(frame.offset_ns);
            bar.inc(1);
            heads[i] = sources[i].next_frame().transpose()?;
            continue;
        }
        match framing::frame_in_place(&mut data, frame.image_at, t, &cam, frame.format) {
            Some(start) => w.write_raw(channels[i], t, &data[start..])?,
            None => {
                data.drain(..frame.image_at);
                let msg = CompressedImage {
                    timestamp: Some(timestamp(t)),
                    frame_id: cam.clone(),
                    data: data.into(),
                    format: frame.format.to_string(),
                };
                w.write_foxglove(channels[i], t, &msg, &mut scratch)?;
                data = Vec::from(msg.data);
            }
        }
        if let Some(pool) = &sources[i].buffers {
            pool.give(data);
        }
        let e = counts.entry(cam).or_insert((0, 0));
        e.0 += 1;
        e.1 = frame.offset_ns;
        bar.inc(1);
        heads[i] = sources[i].next_frame().transpose()?;
    }
    Ok(counts)
}

/// Formats archived as foxglove.CompressedVideo rather than CompressedImage.
fn is_video(format: &str) -> bool {
    format == "h264" || format == "h265"
}

fn next_source(heads: &[Option<Frame>]) -> Option<usize> {
    heads
        .iter()
        .enumerate()
        .filter_map(|(i, f)| f.as_ref().map(|f| (f.offset_ns, i)))
        .min()
        .map(|(_, i)| i)
}

/// The tail of a session file: `/session/sources`, `sitecap.sources`, image-folder manifests
/// and each camera's `sitecap.video.<camera>` record (also each recorded segment's tail).
pub fn write_sources(
    w: &mut LayerWriter,
    sources: &[Box<dyn FrameSource>],
    last_ns: u64,
) -> Result<(), IngestError> {
    let list = proto::SessionSources {
        sources: sources.iter().map(|s| s.source_file()).collect(),
    };
    let ch = w.sitecap_channel::<proto::SessionSources>(topics::SESSION_SOURCES)?;
    w.write_sitecap(ch, last_ns, &list)?;
    let mut entries = BTreeMap::new();
    for s in &list.sources {
        entries.insert(format!("{}.sha256", s.camera), s.sha256.clone());
        entries.insert(format!("{}.path", s.camera), s.path.clone());
        entries.insert(format!("{}.frames", s.camera), s.frames.to_string());
    }
    w.metadata("sitecap.sources", entries)?;
    for s in sources {
        if let Some(m) = s.manifest() {
            // sha256sum's own format, so `sha256sum -c` in the folder checks the frames.
            w.attach(
                &format!("sources/{}.sha256", s.camera()),
                "text/plain",
                last_ns,
                m.as_bytes(),
            )?;
        }
    }
    for s in sources {
        if let Some(record) = s.video_metadata() {
            w.metadata(&topics::video_metadata(s.camera()), record)?;
        }
    }
    Ok(())
}
