//! Writes a layer file the safe way: into a hidden temporary file beside its final place,
//! hashing every byte on the way, then moved to its final name only when complete, and never
//! over an existing file. A crash leaves only the temporary file, whose complete chunks
//! `sitecap recover` can save; a failure leaves nothing under the final name.

use crate::descriptor::{self, NamedMessage};
use mcap::write::NoSeek;
use mcap::{Compression, WriteOptions};
use sha2::{Digest, Sha256};
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, SyncSender};
use std::thread::JoinHandle;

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

/// Counts the bytes that pass through to the file and hashes them on a thread of their
/// own: sha256 of the output is the session id, and computing it beside the writer rather
/// than inside it keeps archiving close to the speed of copying.
struct HashingFile {
    inner: BufWriter<File>,
    to_hasher: Option<SyncSender<Vec<u8>>>,
    hasher: Option<JoinHandle<Sha256>>,
    bytes: u64,
}

impl HashingFile {
    fn new(file: File) -> Self {
        // A few blocks in flight keep both threads busy; more would only hold memory.
        let (tx, rx) = sync_channel::<Vec<u8>>(4);
        let hasher = std::thread::spawn(move || {
            let mut h = Sha256::new();
            for block in rx {
                h.update(&block);
            }
            h
        });
        HashingFile {
            inner: BufWriter::with_capacity(1 << 20, file),
            to_hasher: Some(tx),
            hasher: Some(hasher),
            bytes: 0,
        }
    }

    /// sha256 of everything written.
    fn digest(&mut self) -> io::Result<String> {
        self.to_hasher = None;
        let h = self
            .hasher
            .take()
            .ok_or_else(|| io::Error::other("digest taken twice"))?
            .join()
            .map_err(|_| io::Error::other("hasher thread panicked"))?;
        Ok(hex::encode(h.finalize()))
    }
}

impl Write for HashingFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.inner.write(buf)?;
        if let Some(tx) = &self.to_hasher {
            tx.send(buf[..n].to_vec())
                .map_err(|_| io::Error::other("hasher thread stopped"))?;
        }
        self.bytes += n as u64;
        Ok(n)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

/// Writer settings for a layer file.
#[derive(Debug, Clone)]
pub struct LayerOptions {
    pub chunk_size: u64,
    /// zstd level; sitecap always compresses chunks with zstd. Negative levels are zstd's
    /// fast modes, which skip entropy coding of literals: right for JPEG payloads, which do
    /// not compress (measured in docs/decisions.md).
    pub zstd_level: i32,
    pub zstd_threads: u32,
}

impl LayerOptions {
    /// For session files, whose bulk is already-compressed JPEG frames.
    pub fn for_frames() -> Self {
        LayerOptions {
            zstd_level: -1,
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
    mcap: Option<mcap::Writer<NoSeek<HashingFile>>>,
    guard: TempGuard,
    schemas: BTreeMap<String, u16>,
    channels: BTreeMap<String, u16>,
    sequence: BTreeMap<u16, u32>,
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
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(|source| WriteError::Create {
                path: path.clone(),
                source,
            })?;
        let guard = TempGuard { path, armed: true };
        let sink = HashingFile::new(file);
        // No seeking: chunks are assembled in memory and written whole, so the file is a
        // plain append-only stream that we can hash as it goes, and a crash cuts it only
        // between or inside the last chunk.
        let mcap = WriteOptions::new()
            .compression(Some(Compression::Zstd))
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

    fn writer(&mut self) -> &mut mcap::Writer<NoSeek<HashingFile>> {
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
        Ok(id)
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
        sink.flush().map_err(|e| self.err(mcap::McapError::Io(e)))?;
        let sha256 = sink
            .digest()
            .map_err(|e| self.err(mcap::McapError::Io(e)))?;
        sink.inner
            .get_ref()
            .sync_all()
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
