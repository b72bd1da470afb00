//! Writes a layer file the safe way: into a hidden temporary file beside its final place,
//! hashing every byte on the way, then moved to its final name only when complete, and never
//! over an existing file. A crash leaves only the temporary file, whose complete chunks
//! `sitecap recover` can save; a failure leaves nothing under the final name.

use crate::descriptor::{self, NamedMessage};
use crate::sink::{create_file, HashingSink};
use mcap::write::NoSeek;
use mcap::{Compression, WriteOptions};
use sha2::{Digest, Sha256};
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error("cannot create {path}: {source}")]
    Create { path: PathBuf, source: io::Error },
    #[error("MCAP write to {path} failed: {source}")]
    Mcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("{0}")]
    Schema(#[from] descriptor::DescriptorError),
    #[error("{path} already exists; sitecap never overwrites a file (remove it or choose another --out)")]
    Exists { path: PathBuf },
    #[error("cannot move {from} to {to}: {source}")]
    Persist {
        from: PathBuf,
        to: PathBuf,
        source: io::Error,
    },
}

/// Writer settings for a layer file.
#[derive(Debug, Clone)]
pub struct LayerOptions {
    pub chunk_size: u64,
    /// zstd level of compressed chunks. Negative levels are zstd's
    /// fast modes, which skip entropy coding of literals: right for JPEG payloads, which do
    /// not compress (measured in docs/decisions.md).
    pub zstd_level: i32,
    pub zstd_threads: u32,
    /// Close the chunk whenever the next message is of another camera than the chunk's
    /// (the non-camera topics, /session/info and telemetry, count as one group of their
    /// own), so every chunk holds one camera: a reader of one camera by range requests then
    /// fetches only that camera's chunks. Off by default: a file's bytes do not change.
    pub chunk_per_camera: bool,
    /// Whether chunks are compressed at all: false for sessions that keep a camera's own
    /// H.264/H.265, which zstd cannot shrink (docs/decisions.md, ingest throughput).
    pub compress: bool,
}

/// zstd level of session files: a fast mode so quick that zstd hardly looks for matches.
/// JPEG frames do not compress; on 1080p folders it ingests about 7% faster than level -1
/// for files 0.0003% larger, and re-encoded video 0.9% larger (docs/decisions.md).
pub const FRAMES_ZSTD_LEVEL: i32 = -50;

impl LayerOptions {
    /// For session files, whose bulk is already-compressed JPEG frames.
    pub fn for_frames() -> Self {
        LayerOptions {
            zstd_level: FRAMES_ZSTD_LEVEL,
            ..Self::default()
        }
    }
}

impl Default for LayerOptions {
    fn default() -> Self {
        LayerOptions {
            chunk_size: 4 << 20,
            zstd_level: 3,
            zstd_threads: 0,
            chunk_per_camera: false,
            compress: true,
        }
    }
}

/// A finished layer file still under its temporary name.
#[derive(Debug)]
pub struct Finished {
    pub temp_path: PathBuf,
    pub sha256: String,
    pub bytes: u64,
}

impl Finished {
    /// Moves the file to `dest` unless something is already there. A hard link is atomic
    /// and fails if `dest` exists, so two writers can never clobber each other.
    pub fn persist(self, dest: &Path) -> Result<PathBuf, WriteError> {
        let res = fs::hard_link(&self.temp_path, dest);
        let _ = fs::remove_file(&self.temp_path);
        match res {
            Ok(()) => Ok(dest.to_path_buf()),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => Err(WriteError::Exists {
                path: dest.to_path_buf(),
            }),
            Err(source) => Err(WriteError::Persist {
                from: self.temp_path.clone(),
                to: dest.to_path_buf(),
                source,
            }),
        }
    }

    /// Deletes the temporary file.
    pub fn discard(self) {
        let _ = fs::remove_file(&self.temp_path);
    }
}

/// Removes the temporary file unless the write finished.
struct TempGuard {
    path: PathBuf,
    armed: bool,
}

impl Drop for TempGuard {
    fn drop(&mut self) {
        if self.armed {
            let _ = fs::remove_file(&self.path);
        }
    }
}

/// An MCAP file being written under a temporary name.
pub struct LayerWriter {
    // Field order matters: the MCAP writer (which finishes itself on drop) must drop
    // before the guard deletes its file.
    mcap: Option<mcap::Writer<NoSeek<HashingSink>>>,
    guard: TempGuard,
    schemas: BTreeMap<String, u16>,
    channels: BTreeMap<String, u16>,
    sequence: BTreeMap<u16, u32>,
    /// With [`LayerOptions::chunk_per_camera`]: each channel's camera ("" for none), and
    /// the camera of the chunk being written (None before the first message).
    groups: Option<(BTreeMap<u16, String>, Option<String>)>,
}

/// Name of the temporary file a writer uses in `dir` for `stem`: the process id, and a
/// counter for the writers one process has open at once (replay writes several runs in
/// parallel).
pub fn temp_path(dir: &Path, stem: &str) -> PathBuf {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let pid = std::process::id();
    if n == 0 {
        return dir.join(format!(".{stem}.{pid}.mcap.partial"));
    }
    dir.join(format!(".{stem}.{pid}-{n}.mcap.partial"))
}

impl LayerWriter {
    /// Starts a layer file in `dir` (the temporary file is `temp_path(dir, stem)`).
    pub fn create(dir: &Path, stem: &str, opts: &LayerOptions) -> Result<Self, WriteError> {
        let path = temp_path(dir, stem);
        let (file, direct) = create_file(&path).map_err(|source| WriteError::Create {
            path: path.clone(),
            source,
        })?;
        let sink = HashingSink::new(file, direct, path.clone());
        let guard = TempGuard { path, armed: true };
        // No seeking: chunks are assembled in memory and written whole, so the file is a
        // plain append-only stream that we can hash as it goes, and a crash cuts it only
        // between or inside the last chunk.
        let mcap = WriteOptions::new()
            .compression(opts.compress.then_some(Compression::Zstd))
            // mcap takes the level as u32 and hands it to zstd as i32: the same bits carry
            // a negative (fast) level through.
            .compression_level(opts.zstd_level as u32)
            .compression_threads(opts.zstd_threads)
            .chunk_size(Some(opts.chunk_size))
            .profile("")
            .library(format!("sitecap {}", crate::SITECAP_VERSION))
            .disable_seeking(true)
            .create(NoSeek::new(sink))
            .map_err(|source| WriteError::Mcap {
                path: guard.path.clone(),
                source,
            })?;
        Ok(LayerWriter {
            mcap: Some(mcap),
            guard,
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            sequence: BTreeMap::new(),
            groups: opts.chunk_per_camera.then(|| (BTreeMap::new(), None)),
        })
    }

    pub fn temp_path(&self) -> &Path {
        &self.guard.path
    }

    fn err(&self, source: mcap::McapError) -> WriteError {
        WriteError::Mcap {
            path: self.guard.path.clone(),
            source,
        }
    }

    fn writer(&mut self) -> &mut mcap::Writer<NoSeek<HashingSink>> {
        self.mcap.as_mut().expect("writer used after finish")
    }

    fn schema_id(&mut self, name: &str, encoding: &str, data: &[u8]) -> Result<u16, WriteError> {
        if let Some(id) = self.schemas.get(name) {
            return Ok(*id);
        }
        let id = self
            .writer()
            .add_schema(name, encoding, data)
            .map_err(|e| self.err(e))?;
        self.schemas.insert(name.to_string(), id);
        Ok(id)
    }

    fn channel(&mut self, topic: &str, schema_id: u16) -> Result<u16, WriteError> {
        if let Some(id) = self.channels.get(topic) {
            return Ok(*id);
        }
        let id = self
            .writer()
            .add_channel(schema_id, topic, "protobuf", &BTreeMap::new())
            .map_err(|e| self.err(e))?;
        self.channels.insert(topic.to_string(), id);
        if let Some((groups, _)) = self.groups.as_mut() {
            let camera = crate::topics::camera_of(topic).unwrap_or("");
            groups.insert(id, camera.to_string());
        }
        Ok(id)
    }

    /// Closes the open chunk when `channel` belongs to another camera than its messages.
    fn group_chunk(&mut self, channel: u16) -> Result<(), WriteError> {
        let Some((groups, current)) = self.groups.as_mut() else {
            return Ok(());
        };
        let group = groups.get(&channel).map_or("", String::as_str);
        let changed = current.as_deref().is_some_and(|c| c != group);
        if current.as_deref() != Some(group) {
            *current = Some(group.to_string());
        }
        if changed {
            // Finishes the chunk (the sink's flush itself does nothing).
            self.writer().flush().map_err(|e| self.err(e))?;
        }
        Ok(())
    }

    /// Registers (once) a channel on `topic` carrying sitecap message `T`.
    pub fn sitecap_channel<T: NamedMessage>(&mut self, topic: &str) -> Result<u16, WriteError> {
        if let Some(id) = self.channels.get(topic) {
            return Ok(*id);
        }
        let data = descriptor::schema_for(T::FULL_NAME)?;
        let schema = self.schema_id(T::FULL_NAME, "protobuf", &data)?;
        self.channel(topic, schema)
    }

    /// Registers (once) a channel on `topic` carrying Foxglove well-known type `T`.
    pub fn foxglove_channel<T: foxglove::Encode>(
        &mut self,
        topic: &str,
    ) -> Result<u16, WriteError> {
        if let Some(id) = self.channels.get(topic) {
            return Ok(*id);
        }
        let schema = T::get_schema()
            .ok_or_else(|| descriptor::DescriptorError::UnknownMessage(topic.to_string()))?;
        let schema = self.schema_id(&schema.name, &schema.encoding, &schema.data)?;
        self.channel(topic, schema)
    }

    /// Writes one already-encoded message; publish time equals log time.
    pub fn write_raw(
        &mut self,
        channel: u16,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(), WriteError> {
        let seq = self.sequence.entry(channel).or_insert(0);
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: *seq,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        *seq = seq.wrapping_add(1);
        self.group_chunk(channel)?;
        self.writer()
            .write_to_known_channel(&header, data)
            .map_err(|e| self.err(e))
    }

    /// Encodes and writes a sitecap message.
    pub fn write_sitecap<T: NamedMessage>(
        &mut self,
        channel: u16,
        log_time_ns: u64,
        msg: &T,
    ) -> Result<(), WriteError> {
        self.write_raw(channel, log_time_ns, &msg.encode_to_vec())
    }

    /// Encodes and writes a Foxglove message.
    pub fn write_foxglove<T: foxglove::Encode>(
        &mut self,
        channel: u16,
        log_time_ns: u64,
        msg: &T,
        scratch: &mut Vec<u8>,
    ) -> Result<(), WriteError> {
        scratch.clear();
        if let Some(n) = msg.encoded_len() {
            scratch.reserve(n);
        }
        msg.encode(scratch).map_err(|e| WriteError::Mcap {
            path: self.guard.path.clone(),
            source: mcap::McapError::Io(io::Error::other(e.to_string())),
        })?;
        let data = std::mem::take(scratch);
        let res = self.write_raw(channel, log_time_ns, &data);
        *scratch = data;
        res
    }

    /// Writes a metadata record (a string map, readable without decoding any schema).
    pub fn metadata(
        &mut self,
        name: &str,
        entries: BTreeMap<String, String>,
    ) -> Result<(), WriteError> {
        let m = mcap::records::Metadata {
            name: name.to_string(),
            metadata: entries,
        };
        self.writer().write_metadata(&m).map_err(|e| self.err(e))
    }

    /// Writes an attachment (a named file carried inside the MCAP).
    pub fn attach(
        &mut self,
        name: &str,
        media_type: &str,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(), WriteError> {
        let a = mcap::Attachment {
            log_time: log_time_ns,
            create_time: log_time_ns,
            name: name.to_string(),
            media_type: media_type.to_string(),
            data: Cow::Borrowed(data),
        };
        self.writer().attach(&a).map_err(|e| self.err(e))
    }

    /// Writes the summary and footer and flushes; the file keeps its temporary name.
    pub fn finish(mut self) -> Result<Finished, WriteError> {
        let mut w = self.mcap.take().expect("finish called once");
        w.finish().map_err(|e| self.err(e))?;
        let mut sink = w.into_inner().into_inner();
        // Writes the last block and fsyncs the file before it can be named.
        let sha256 = sink
            .finish()
            .map_err(|e| self.err(mcap::McapError::Io(e)))?;
        self.guard.armed = false;
        Ok(Finished {
            temp_path: self.guard.path.clone(),
            sha256,
            bytes: sink.bytes,
        })
    }
}

/// sha256 of a file, streamed.
pub fn sha256_file(path: &Path) -> io::Result<String> {
    let mut f = File::open(path)?;
    let mut h = Sha256::new();
    io::copy(&mut f, &mut h)?;
    Ok(hex::encode(h.finalize()))
}
