//! Verifying a run from its provenance: the run's `sitecap.RunInfo` names its session (by
//! sha256), its pipeline (verbatim), every model (with sha256) and the annotation layers it
//! read (by file name and sha256). [`verify`] finds the session and the layers near the run,
//! checks every hash and that the registry still holds every model unchanged, replays the
//! session again and compares the two run files: byte for byte first, then, when they
//! differ, message by message to name the first difference.
//!
//! Both comparisons stream: the bytes are compared block by block, and the messages are
//! walked in lockstep by one reader thread per file feeding a bounded channel, so memory
//! is bounded by a chunk of each file, never by a file.

use crate::engine::{ReplayError, ReplayOptions};
use crate::pipeline::{LoadedPipeline, PipelineError};
use crate::registry::{ModelRef, Registry, RegistryError};
use prost::Message;
use schemas::proto::{FrameRef, RunInfo};
use schemas::reader::{self, DataItem, Flow, Item, ScanError};
use std::collections::BTreeMap;
use std::fmt;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};

/// Messages a reader thread may run ahead of the comparison.
const AHEAD: usize = 64;

#[derive(Debug, thiserror::Error)]
pub enum VerifyError {
    #[error("reading {}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("writing {}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: unreadable /run/info: {error}", path.display())]
    BadRunInfo {
        path: PathBuf,
        error: prost::DecodeError,
    },
    #[error("{}: {error}", path.display())]
    Corrupt { path: PathBuf, error: ScanError },
    #[error("{} has no /run/info record: it is not a sitecap run file", path.display())]
    NotARun { path: PathBuf },
    /// (The hints name the command line's options, which are the request's fields.)
    #[error("session {session_id} of run {} is not beside the run or in its parent directories; give it with --session", run.display())]
    SessionNotFound { session_id: String, run: PathBuf },
    #[error("{} is session {actual}, but the run is of session {expected}", path.display())]
    WrongSession {
        path: PathBuf,
        actual: String,
        expected: String,
    },
    #[error("--{role}-from is given, but the run read no {role} from an annotation layer")]
    UnusedLayer { role: String },
    #[error("the run took its {role} from annotation layer {name} (sha256 {sha256}), which is not near the run or the session; give it with --{role}-from")]
    LayerNotFound {
        role: String,
        name: String,
        sha256: String,
    },
    #[error("{} has sha256 {actual}, but the run read its {role} from a layer with sha256 {expected}", path.display())]
    WrongLayer {
        path: PathBuf,
        role: String,
        actual: String,
        expected: String,
    },
    #[error(transparent)]
    Registry(#[from] RegistryError),
    #[error("the run's provenance names model {model} (stage {stage}, sha256 {sha256}), which the registry {} cannot provide; cannot reproduce the run, stopping", registry.display())]
    ModelMissing {
        model: String,
        stage: String,
        sha256: String,
        registry: PathBuf,
        source: Box<RegistryError>,
    },
    #[error("model {model} in the registry has sha256 {actual}, but the run used {expected}: a different model under the same version; cannot reproduce the run, stopping")]
    ModelChanged {
        model: String,
        actual: String,
        expected: String,
    },
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    #[error(transparent)]
    Replay(#[from] ReplayError),
    #[error("reading {}: its reader thread stopped unexpectedly", path.display())]
    ReaderPanicked { path: PathBuf },
}

/// What [`verify`] needs: the run, where to find its inputs, and where to re-run it.
pub struct VerifyRequest<'a> {
    /// The run file to verify.
    pub run: &'a Path,
    /// Its session; found by its id near the run when not given.
    pub session: Option<PathBuf>,
    /// The registry the models must still be in.
    pub registry: &'a Registry,
    /// The annotation layer the run took its tracks from; found by its recorded file name
    /// near the run or the session when not given.
    pub tracks_from: Option<PathBuf>,
    /// The annotation layer the run took its 2D keypoints from; found likewise.
    pub keypoints_from: Option<PathBuf>,
    /// The commit of the binary that re-runs (recorded in the re-run's provenance).
    pub git_commit: String,
    /// An empty directory the re-run is written into; the caller removes it afterwards.
    pub scratch: &'a Path,
}

/// The outcome of a verification that could re-run.
#[derive(Debug, Clone, PartialEq)]
pub struct Verification {
    pub run_id: String,
    pub session_id: String,
    /// Frames of the re-run.
    pub frames: u64,
    /// None when the re-run is the run, bit for bit.
    pub difference: Option<Difference>,
}

/// A message as the difference names it.
#[derive(Debug, Clone, PartialEq)]
pub struct MessageAt {
    pub topic: String,
    pub log_time: u64,
    /// The frame of a sitecap per-frame record.
    pub frame: Option<FrameRef>,
}

/// The first place where a run and its re-run differ.
#[derive(Debug, Clone, PartialEq)]
pub enum Difference {
    /// Message `index` differs in topic, time or contents.
    Message {
        index: u64,
        run: MessageAt,
        rerun: MessageAt,
        contents_differ: bool,
    },
    /// The re-run has no message `index`; the run's is named.
    RerunEndsEarly { index: u64, run: MessageAt },
    /// The run has no message `index`; the re-run's is named.
    RerunHasMore { index: u64, rerun: MessageAt },
    /// Every message is identical; a metadata entry of the run differs in the re-run
    /// (`rerun` is empty where the re-run lacks it).
    Metadata {
        name: String,
        key: String,
        run: String,
        rerun: String,
    },
    /// Every message and metadata record is identical; only the bytes differ.
    Layout,
}

impl fmt::Display for Difference {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Difference::Message {
                index,
                run,
                rerun,
                contents_differ,
            } => write!(
                f,
                "message {index}: {} at {} ns{} in the run, {} at {} ns in the re-run{}",
                run.topic,
                run.log_time,
                FrameNote(&run.frame),
                rerun.topic,
                rerun.log_time,
                if *contents_differ {
                    " (contents differ)"
                } else {
                    ""
                }
            ),
            Difference::RerunEndsEarly { index, run } => write!(
                f,
                "the re-run ends before message {index} ({} at {} ns)",
                run.topic, run.log_time
            ),
            Difference::RerunHasMore { index, rerun } => write!(
                f,
                "the re-run has more messages from message {index} ({} at {} ns)",
                rerun.topic, rerun.log_time
            ),
            Difference::Metadata {
                name,
                key,
                run,
                rerun,
            } => write!(
                f,
                "every message is identical; metadata {name}.{key} is {run:?} in the run, {rerun:?} in the re-run"
            ),
            Difference::Layout => write!(
                f,
                "every message and metadata record is identical, but the files' bytes differ (layout or compression)"
            ),
        }
    }
}

/// " (frame N of camera C)" for a per-frame record, nothing otherwise.
struct FrameNote<'a>(&'a Option<FrameRef>);

impl fmt::Display for FrameNote<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Some(fr) => write!(f, " (frame {} of camera {})", fr.frame_index, fr.camera),
            None => Ok(()),
        }
    }
}

/// Re-runs a run from its provenance (the same session, pipeline, models and annotation
/// layers, every one checked against its recorded sha256) and compares the re-run with it.
///
/// A file that is not a run is refused before anything else is read:
///
/// ```
/// use replay::verify::{verify, VerifyError, VerifyRequest};
/// let tmp = tempfile::tempdir().unwrap();
/// let path = tmp.path().join("not-a-run.mcap");
/// let mut w = mcap::Writer::new(std::fs::File::create(&path).unwrap()).unwrap();
/// let ch = w.add_channel(0, "/other", "raw", &Default::default()).unwrap();
/// let header = mcap::records::MessageHeader { channel_id: ch, sequence: 0, log_time: 1, publish_time: 1 };
/// w.write_to_known_channel(&header, b"x").unwrap();
/// w.finish().unwrap();
/// drop(w);
/// let registry = replay::registry::Registry::new(tmp.path().join("models"));
/// let request = VerifyRequest {
///     run: &path,
///     session: None,
///     registry: &registry,
///     tracks_from: None,
///     keypoints_from: None,
///     git_commit: String::new(),
///     scratch: tmp.path(),
/// };
/// assert!(matches!(verify(&request), Err(VerifyError::NotARun { .. })));
/// ```
pub fn verify(req: &VerifyRequest<'_>) -> Result<Verification, VerifyError> {
    let info = run_info(req.run)?;
    let session = session_of(req, &info)?;
    check_models(&info, req.registry)?;
    let pipeline = pipeline_of(&info, req.run)?;
    let opts = ReplayOptions {
        git_commit: req.git_commit.clone(),
        progress: None,
        tracks_from: input_layer(&info, "tracks", req.tracks_from.clone(), req.run, &session)?,
        keypoints_from: input_layer(
            &info,
            "keypoints",
            req.keypoints_from.clone(),
            req.run,
            &session,
        )?,
        // A run of some cameras is re-run on the same cameras.
        cameras: crate::session::run_cameras(req.run)?,
        stored: None,
    };
    let again = crate::engine::replay(
        &session,
        &pipeline,
        req.registry,
        &req.scratch.join("run"),
        &opts,
    )?;
    Ok(Verification {
        run_id: info.run_id,
        session_id: info.session_id,
        frames: again.frames,
        difference: compare_runs(req.run, &again.path)?,
    })
}

/// The run's `sitecap.RunInfo` (its provenance), read up to that record only.
pub fn run_info(path: &Path) -> Result<RunInfo, VerifyError> {
    let file = std::fs::File::open(path).map_err(|source| VerifyError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let mut found: Option<Result<RunInfo, prost::DecodeError>> = None;
    let end = reader::scan_topics(file, |_, item| match item {
        Item::Message { topic, data, .. } if topic == schemas::topics::RUN_INFO => {
            found = Some(RunInfo::decode(data));
            Ok::<_, std::convert::Infallible>(Flow::Stop)
        }
        _ => Ok(Flow::Continue),
    });
    let end = match end {
        Ok(end) => end,
        Err(never) => match never {},
    };
    let info = found.transpose().map_err(|error| VerifyError::BadRunInfo {
        path: path.to_path_buf(),
        error,
    })?;
    if let Some(info) = info {
        return Ok(info);
    }
    end.map_err(|error| VerifyError::Corrupt {
        path: path.to_path_buf(),
        error,
    })?;
    Err(VerifyError::NotARun {
        path: path.to_path_buf(),
    })
}

/// The session the run names: the one given or found by its id, with that sha256.
fn session_of(req: &VerifyRequest<'_>, info: &RunInfo) -> Result<PathBuf, VerifyError> {
    let session = match &req.session {
        Some(s) => s.clone(),
        None => find_near(req.run, &format!("{}.mcap", info.session_id)).ok_or_else(|| {
            VerifyError::SessionNotFound {
                session_id: info.session_id.clone(),
                run: req.run.to_path_buf(),
            }
        })?,
    };
    let actual = sha256_of(&session)?;
    if actual != info.session_id {
        return Err(VerifyError::WrongSession {
            path: session,
            actual,
            expected: info.session_id.clone(),
        });
    }
    Ok(session)
}

fn sha256_of(path: &Path) -> Result<String, VerifyError> {
    schemas::writer::sha256_file(path).map_err(|source| VerifyError::Read {
        path: path.to_path_buf(),
        source,
    })
}

/// A file called `name` beside `near`, in its parent, or in the parent's subdirectories
/// (in name order).
fn find_near(near: &Path, name: &str) -> Option<PathBuf> {
    let near = std::fs::canonicalize(near).ok()?;
    let here = near.parent().unwrap_or(Path::new("."));
    let parent = here.parent().unwrap_or(Path::new(".."));
    let mut dirs = vec![here.to_path_buf(), parent.to_path_buf()];
    if let Ok(rd) = std::fs::read_dir(parent) {
        let mut subs: Vec<PathBuf> = rd
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .filter(|p| p.is_dir())
            .collect();
        subs.sort();
        dirs.extend(subs);
    }
    dirs.into_iter().map(|d| d.join(name)).find(|p| p.is_file())
}

/// The annotation layer the run read in `role`: the one given, or the recorded file name
/// near the run or the session; its sha256 must be the recorded one.
fn input_layer(
    info: &RunInfo,
    role: &str,
    given: Option<PathBuf>,
    run: &Path,
    session: &Path,
) -> Result<Option<PathBuf>, VerifyError> {
    let Some(rec) = info.inputs.iter().find(|i| i.role == role) else {
        return match given {
            Some(_) => Err(VerifyError::UnusedLayer { role: role.into() }),
            None => Ok(None),
        };
    };
    let path = given
        .or_else(|| find_near(run, &rec.path))
        .or_else(|| find_near(session, &rec.path))
        .ok_or_else(|| VerifyError::LayerNotFound {
            role: role.into(),
            name: rec.path.clone(),
            sha256: rec.sha256.clone(),
        })?;
    let actual = sha256_of(&path)?;
    if actual != rec.sha256 {
        return Err(VerifyError::WrongLayer {
            path,
            role: role.into(),
            actual,
            expected: rec.sha256.clone(),
        });
    }
    Ok(Some(path))
}

/// Every model the provenance names must be in the registry, with the recorded sha256.
fn check_models(info: &RunInfo, registry: &Registry) -> Result<(), VerifyError> {
    for m in &info.models {
        let model: ModelRef = format!("{}@{}", m.name, m.version).parse()?;
        let located = match registry.locate(&model) {
            Ok(l) => l,
            Err(source) => {
                return Err(VerifyError::ModelMissing {
                    model: model.to_string(),
                    stage: m.stage.clone(),
                    sha256: m.sha256.clone(),
                    registry: registry.root.clone(),
                    source: Box::new(source),
                })
            }
        };
        if located.card.sha256 != m.sha256 {
            return Err(VerifyError::ModelChanged {
                model: model.to_string(),
                actual: located.card.sha256,
                expected: m.sha256.clone(),
            });
        }
    }
    Ok(())
}

/// The run's pipeline, from its verbatim text in the provenance; errors name the run.
fn pipeline_of(info: &RunInfo, run: &Path) -> Result<LoadedPipeline, VerifyError> {
    let origin = format!("{} (the pipeline in its provenance)", run.display());
    Ok(LoadedPipeline::parse(&info.pipeline_toml, origin)?)
}

/// None when the two run files are the same bytes, else where they first differ.
///
/// ```
/// use replay::verify::{compare_runs, Difference};
/// let tmp = tempfile::tempdir().unwrap();
/// let write = |name: &str, payload: &[u8]| {
///     let path = tmp.path().join(name);
///     let mut w = mcap::Writer::new(std::fs::File::create(&path).unwrap()).unwrap();
///     let ch = w.add_channel(0, "/run/cam0/objects", "raw", &Default::default()).unwrap();
///     let header = mcap::records::MessageHeader { channel_id: ch, sequence: 0, log_time: 7, publish_time: 7 };
///     w.write_to_known_channel(&header, payload).unwrap();
///     w.finish().unwrap();
///     path
/// };
/// let (a, b, c) = (write("a.mcap", b"x"), write("b.mcap", b"x"), write("c.mcap", b"y"));
/// assert_eq!(compare_runs(&a, &b).unwrap(), None);
/// let d = compare_runs(&a, &c).unwrap().unwrap();
/// assert!(matches!(d, Difference::Message { index: 0, contents_differ: true, .. }));
/// assert_eq!(d.to_string(), "message 0: /run/cam0/objects at 7 ns in the run, /run/cam0/objects at 7 ns in the re-run (contents differ)");
/// ```
pub fn compare_runs(run: &Path, rerun: &Path) -> Result<Option<Difference>, VerifyError> {
    if same_bytes(run, rerun)? {
        return Ok(None);
    }
    first_difference(run, rerun).map(Some)
}

/// Whether two files hold the same bytes, read block by block.
fn same_bytes(a: &Path, b: &Path) -> Result<bool, VerifyError> {
    let open = |path: &Path| {
        std::fs::File::open(path)
            .map(|f| BufReader::with_capacity(1 << 16, f))
            .map_err(|source| VerifyError::Read {
                path: path.to_path_buf(),
                source,
            })
    };
    let (mut ra, mut rb) = (open(a)?, open(b)?);
    let read_err = |path: &Path| {
        let path = path.to_path_buf();
        move |source: std::io::Error| VerifyError::Read { path, source }
    };
    loop {
        let ba = ra.fill_buf().map_err(read_err(a))?;
        let bb = rb.fill_buf().map_err(read_err(b))?;
        let n = ba.len().min(bb.len());
        if n == 0 {
            return Ok(ba.is_empty() && bb.is_empty());
        }
        if ba[..n] != bb[..n] {
            return Ok(false);
        }
        ra.consume(n);
        rb.consume(n);
    }
}

/// A message as a reader thread hands it over.
struct Streamed {
    topic: String,
    log_time: u64,
    data: Vec<u8>,
    /// Its channel's schema is a sitecap one (so it may lead with a `FrameRef`).
    sitecap: bool,
}

impl Streamed {
    fn at(&self) -> MessageAt {
        MessageAt {
            topic: self.topic.clone(),
            log_time: self.log_time,
            frame: self.frame(),
        }
    }

    fn frame(&self) -> Option<FrameRef> {
        if !self.sitecap {
            return None;
        }
        FrameOnly::decode(&self.data[..]).ok().and_then(|f| f.frame)
    }
}

/// The leading `FrameRef frame = 1` every per-frame sitecap message has (other fields skipped).
#[derive(Clone, PartialEq, prost::Message)]
struct FrameOnly {
    #[prost(message, optional, tag = "1")]
    frame: Option<FrameRef>,
}

/// Metadata records by name, each with its entries.
type Metadata = BTreeMap<String, BTreeMap<String, String>>;

/// The first difference of two files whose bytes differ: in their messages, in file
/// order, then in the run's metadata.
fn first_difference(run: &Path, rerun: &Path) -> Result<Difference, VerifyError> {
    std::thread::scope(|s| {
        let a = RunStream::spawn(s, run);
        let b = RunStream::spawn(s, rerun);
        let found = first_message_difference(&a, &b);
        // Finishing drops each receiver first, so a reader still sending stops.
        let (ma, mb) = (a.finish(), b.finish());
        match found? {
            Some(d) => Ok(d),
            None => Ok(metadata_difference(&ma?, &mb?)),
        }
    })
}

/// Walks two message streams in lockstep.
fn first_message_difference(
    a: &RunStream<'_>,
    b: &RunStream<'_>,
) -> Result<Option<Difference>, VerifyError> {
    let mut index = 0u64;
    loop {
        let d = match (a.next()?, b.next()?) {
            (None, None) => return Ok(None),
            (Some(x), None) => Difference::RerunEndsEarly { index, run: x.at() },
            (None, Some(y)) => Difference::RerunHasMore {
                index,
                rerun: y.at(),
            },
            (Some(x), Some(y)) => {
                if x.topic == y.topic && x.log_time == y.log_time && x.data == y.data {
                    index += 1;
                    continue;
                }
                Difference::Message {
                    index,
                    run: x.at(),
                    rerun: y.at(),
                    contents_differ: x.data != y.data,
                }
            }
        };
        return Ok(Some(d));
    }
}

/// The first metadata entry of the run that the re-run lacks or holds otherwise.
fn metadata_difference(run: &Metadata, rerun: &Metadata) -> Difference {
    for (name, entries) in run {
        let other = rerun.get(name);
        for (key, value) in entries {
            let theirs = other.and_then(|o| o.get(key));
            if theirs != Some(value) {
                return Difference::Metadata {
                    name: name.clone(),
                    key: key.clone(),
                    run: value.clone(),
                    rerun: theirs.cloned().unwrap_or_default(),
                };
            }
        }
    }
    Difference::Layout
}

/// One file's messages, read on a thread of their own and handed over through a bounded
/// channel; the thread returns the file's metadata once it has read the whole file.
struct RunStream<'scope> {
    path: PathBuf,
    rx: Receiver<Result<Streamed, VerifyError>>,
    reader: std::thread::ScopedJoinHandle<'scope, Metadata>,
}

impl<'scope> RunStream<'scope> {
    fn spawn<'env>(s: &'scope std::thread::Scope<'scope, 'env>, path: &Path) -> Self {
        let (tx, rx) = sync_channel(AHEAD);
        let owned = path.to_path_buf();
        let reader = s.spawn(move || stream_messages(&owned, &tx));
        RunStream {
            path: path.to_path_buf(),
            rx,
            reader,
        }
    }

    /// The next message; None once the file's messages are all read.
    fn next(&self) -> Result<Option<Streamed>, VerifyError> {
        self.rx.recv().ok().transpose()
    }

    /// Stops the reader (if it is still reading) and returns the file's metadata.
    fn finish(self) -> Result<Metadata, VerifyError> {
        drop(self.rx);
        self.reader
            .join()
            .map_err(|_| VerifyError::ReaderPanicked { path: self.path })
    }
}

/// Sends every message of `path` in file order, then (on a damaged file) the error; stops
/// early when the receiver is gone. Returns the metadata records seen.
fn stream_messages(path: &Path, tx: &SyncSender<Result<Streamed, VerifyError>>) -> Metadata {
    let mut metadata = Metadata::new();
    let file = match std::fs::File::open(path) {
        Ok(f) => f,
        Err(source) => {
            let _ = tx.send(Err(VerifyError::Read {
                path: path.to_path_buf(),
                source,
            }));
            return metadata;
        }
    };
    // The topic comes resolved; whether a channel's schema is a sitecap one is noted here.
    let mut schema_names: BTreeMap<u16, String> = BTreeMap::new();
    let mut sitecap_channels: BTreeMap<u16, bool> = BTreeMap::new();
    let end = reader::scan_data(file, |item| {
        match item {
            DataItem::Message(m) => {
                let sitecap = sitecap_channels.get(&m.header.channel_id).copied();
                let m = Streamed {
                    topic: m.topic.to_string(),
                    log_time: m.header.log_time,
                    data: m.data.to_vec(),
                    sitecap: sitecap.unwrap_or(false),
                };
                if tx.send(Ok(m)).is_err() {
                    return Ok(Flow::Stop);
                }
            }
            DataItem::Record(mcap::records::Record::Schema { header, .. }) => {
                schema_names.insert(header.id, header.name.clone());
            }
            DataItem::Record(mcap::records::Record::Channel(c)) => {
                let sitecap = schema_names
                    .get(&c.schema_id)
                    .is_some_and(|n| n.starts_with("sitecap."));
                sitecap_channels.insert(c.id, sitecap);
            }
            DataItem::Record(mcap::records::Record::Metadata(m)) => {
                metadata.insert(m.name.clone(), m.metadata.clone());
            }
            DataItem::Record(_) => {}
        }
        Ok::<_, std::convert::Infallible>(Flow::Continue)
    });
    let end = match end {
        Ok(end) => end,
        Err(never) => match never {},
    };
    if let Err(error) = end {
        let _ = tx.send(Err(VerifyError::Corrupt {
            path: path.to_path_buf(),
            error,
        }));
    }
    metadata
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::borrow::Cow;
    use std::sync::Arc;

    /// One message of a test run: topic, log time, frame index (the payload is a
    /// `FrameOnly` of camera "cam0"), and an extra byte that changes its contents.
    type Spec = (&'static str, u64, u32, u8);

    fn payload(frame_index: u32, extra: u8) -> Vec<u8> {
        let mut data = FrameOnly {
            frame: Some(FrameRef {
                camera: "cam0".into(),
                timestamp_ns: 0,
                frame_index,
            }),
        }
        .encode_to_vec();
        // Field 15 (varint): skipped by FrameOnly, but part of the bytes compared.
        data.extend_from_slice(&[15 << 3, extra]);
        data
    }

    /// Writes a run-like MCAP file, in chunks of a few messages, with `metadata`.
    fn write_run(
        path: &Path,
        msgs: &[Spec],
        metadata: &[(&str, &str, &str)],
        compression: Option<mcap::Compression>,
    ) {
        let file = std::fs::File::create(path).unwrap();
        let mut w = mcap::WriteOptions::new()
            .compression(compression)
            .chunk_size(Some(64))
            .create(std::io::BufWriter::new(file))
            .unwrap();
        let schema = Arc::new(mcap::Schema {
            id: 1,
            name: "sitecap.FrameObjects".into(),
            encoding: "protobuf".into(),
            data: Cow::Borrowed(b"x"),
        });
        let mut channels: BTreeMap<&str, Arc<mcap::Channel>> = BTreeMap::new();
        for (i, (topic, t, frame, extra)) in msgs.iter().enumerate() {
            let n = channels.len() as u16;
            let ch = channels.entry(*topic).or_insert_with(|| {
                Arc::new(mcap::Channel {
                    id: n,
                    topic: topic.to_string(),
                    message_encoding: "protobuf".into(),
                    metadata: BTreeMap::new(),
                    schema: Some(schema.clone()),
                })
            });
            w.write(&mcap::Message {
                channel: ch.clone(),
                sequence: i as u32,
                log_time: *t,
                publish_time: *t,
                data: Cow::Owned(payload(*frame, *extra)),
            })
            .unwrap();
        }
        for (name, k, v) in metadata {
            w.write_metadata(&mcap::records::Metadata {
                name: name.to_string(),
                metadata: BTreeMap::from([(k.to_string(), v.to_string())]),
            })
            .unwrap();
        }
        w.finish().unwrap();
    }

    fn messages(n: u32) -> Vec<Spec> {
        (0..n)
            .map(|i| {
                let topic = if i % 2 == 0 { "/run/a" } else { "/run/b" };
                (topic, 1000 + u64::from(i), i, 0)
            })
            .collect()
    }

    /// The difference between a run of `a` and a re-run of `b`.
    fn diff(a: &[Spec], b: &[Spec]) -> Option<Difference> {
        diff_with(a, &[], b, &[], None)
    }

    fn diff_with(
        a: &[Spec],
        meta_a: &[(&str, &str, &str)],
        b: &[Spec],
        meta_b: &[(&str, &str, &str)],
        compression_b: Option<mcap::Compression>,
    ) -> Option<Difference> {
        let tmp = tempfile::tempdir().unwrap();
        let (pa, pb) = (tmp.path().join("a.mcap"), tmp.path().join("b.mcap"));
        write_run(&pa, a, meta_a, None);
        write_run(&pb, b, meta_b, compression_b);
        compare_runs(&pa, &pb).unwrap()
    }

    #[test]
    fn identical_files_reproduce() {
        assert_eq!(diff(&messages(300), &messages(300)), None);
    }

    #[test]
    fn a_changed_message_deep_in_the_file_is_named_with_its_frame() {
        let a = messages(300);
        let mut b = a.clone();
        b[201].3 = 9;
        let d = diff(&a, &b).unwrap();
        assert_eq!(
            d.to_string(),
            "message 201: /run/b at 1201 ns (frame 201 of camera cam0) in the run, /run/b at 1201 ns in the re-run (contents differ)"
        );
    }

    #[test]
    fn a_changed_time_is_named_without_contents_differing() {
        let a = messages(10);
        let mut b = a.clone();
        b[4].1 += 1;
        let d = diff(&a, &b).unwrap();
        assert!(
            matches!(
                &d,
                Difference::Message {
                    index: 4,
                    contents_differ: false,
                    ..
                }
            ),
            "{d:?}"
        );
        assert!(!d.to_string().contains("contents differ"));
    }

    #[test]
    fn a_shorter_or_longer_rerun_is_named() {
        let (long, short) = (messages(40), messages(25));
        assert_eq!(
            diff(&long, &short).unwrap().to_string(),
            "the re-run ends before message 25 (/run/b at 1025 ns)"
        );
        assert_eq!(
            diff(&short, &long).unwrap().to_string(),
            "the re-run has more messages from message 25 (/run/b at 1025 ns)"
        );
    }

    #[test]
    fn metadata_is_compared_after_the_messages() {
        let m = messages(20);
        let d = diff_with(
            &m,
            &[("run", "git_commit", "abc")],
            &m,
            &[("run", "git_commit", "def")],
            None,
        );
        assert_eq!(
            d.unwrap().to_string(),
            "every message is identical; metadata run.git_commit is \"abc\" in the run, \"def\" in the re-run"
        );
        let d = diff_with(&m, &[("run", "k", "v")], &m, &[], None);
        assert_eq!(
            d,
            Some(Difference::Metadata {
                name: "run".into(),
                key: "k".into(),
                run: "v".into(),
                rerun: String::new()
            })
        );
    }

    #[test]
    fn equal_contents_in_other_bytes_is_a_layout_difference() {
        let m = messages(50);
        let d = diff_with(&m, &[], &m, &[], Some(mcap::Compression::Zstd));
        assert_eq!(d, Some(Difference::Layout));
    }

    #[test]
    fn a_damaged_rerun_is_an_error_not_a_difference() {
        let tmp = tempfile::tempdir().unwrap();
        let (pa, pb) = (tmp.path().join("a.mcap"), tmp.path().join("b.mcap"));
        write_run(&pa, &messages(300), &[], None);
        let bytes = std::fs::read(&pa).unwrap();
        std::fs::write(&pb, &bytes[..bytes.len() / 2]).unwrap();
        let e = compare_runs(&pa, &pb).unwrap_err();
        assert!(matches!(e, VerifyError::Corrupt { .. }), "{e}");
    }

    #[test]
    fn run_info_is_read_or_its_absence_named() {
        let tmp = tempfile::tempdir().unwrap();
        let p = tmp.path().join("plain.mcap");
        write_run(&p, &messages(3), &[], None);
        let e = run_info(&p).unwrap_err();
        assert!(e.to_string().contains("is not a sitecap run file"), "{e}");
        let e = run_info(&tmp.path().join("absent.mcap")).unwrap_err();
        assert!(matches!(e, VerifyError::Read { .. }), "{e}");
    }
}
