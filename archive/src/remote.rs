//! MCAP read in place by range requests.
//!
//! [`McapIndex::open`] makes one suffix read of the object (its last [`SUFFIX_BYTES`], or
//! all of a smaller file), which holds the footer and, in all but huge files, the whole
//! summary: schemas, channels, statistics, chunk, attachment and metadata indexes (as the
//! `mcap` CLI does). A summary larger than that costs one more read. [`McapIndex::messages`]
//! then fetches only the chunks that hold the topics asked for, each with one range request
//! that the chunk cache may answer instead. A file without a summary has no index to read
//! from: [`stream_messages`] reads it front to back instead, and says so on stderr.
//!
//! Every source counts what it fetched ([`Fetched`]), so commands can report it.

use crate::layout::{self, Kind};
use crate::store::Store;
use crate::ArchiveError;
pub use mcap::sans_io::indexed_reader::ReadOrder;
use mcap::sans_io::indexed_reader::{IndexedReadEvent, IndexedReader, IndexedReaderOptions};
use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
use sha2::{Digest, Sha256};
use std::cell::Cell;
use std::io::{Read, Seek, SeekFrom};
use std::ops::Range;
use std::path::{Path, PathBuf};

/// How much of the end of a file the first read takes.
pub const SUFFIX_BYTES: u64 = 256 << 10;
/// Size of the sequential reads of a streaming fallback.
const STREAM_BYTES: u64 = 8 << 20;
/// The chunk cache's default size bound.
pub const CACHE_DEFAULT_BYTES: u64 = 2 << 30;

/// What a source fetched from the store (cache hits are not fetched).
#[derive(Debug, Clone, Copy, Default, serde::Serialize, PartialEq, Eq)]
pub struct Fetched {
    pub bytes: u64,
    pub requests: u64,
    pub cache_hits: u64,
    pub object_bytes: u64,
}

/// Bytes of a file, by range: a local file or a store object.
pub trait RangeSource {
    fn size(&self) -> u64;
    fn read(&self, range: Range<u64>) -> Result<Vec<u8>, ArchiveError>;
    /// The last `n` bytes (all of the file when it is shorter).
    fn read_suffix(&self, n: u64) -> Result<Vec<u8>, ArchiveError> {
        let size = self.size();
        self.read(size.saturating_sub(n)..size)
    }
    fn name(&self) -> String;
    fn fetched(&self) -> Fetched;
}

/// A local file read by range.
pub struct LocalFile {
    path: PathBuf,
    file: std::fs::File,
    size: u64,
    read: Cell<Fetched>,
}

impl LocalFile {
    pub fn open(path: &Path) -> Result<LocalFile, ArchiveError> {
        let file = std::fs::File::open(path).map_err(|e| ArchiveError::io(path, e))?;
        let size = file
            .metadata()
            .map_err(|e| ArchiveError::io(path, e))?
            .len();
        Ok(LocalFile {
            path: path.to_path_buf(),
            file,
            size,
            read: Cell::new(Fetched {
                object_bytes: size,
                ..Default::default()
            }),
        })
    }
}

impl RangeSource for LocalFile {
    fn size(&self) -> u64 {
        self.size
    }
    fn read(&self, range: Range<u64>) -> Result<Vec<u8>, ArchiveError> {
        use std::os::unix::fs::FileExt;
        let end = range.end.min(self.size);
        let mut buf = vec![0u8; end.saturating_sub(range.start) as usize];
        self.file
            .read_exact_at(&mut buf, range.start)
            .map_err(|e| ArchiveError::io(&self.path, e))?;
        let mut f = self.read.get();
        f.bytes += buf.len() as u64;
        f.requests += 1;
        self.read.set(f);
        Ok(buf)
    }
    fn name(&self) -> String {
        self.path.display().to_string()
    }
    fn fetched(&self) -> Fetched {
        self.read.get()
    }
}

/// A store object read by range requests, through the chunk cache.
pub struct StoreObject<'s> {
    store: &'s Store,
    key: String,
    sha: String,
    size: u64,
    cache: Option<ChunkCache>,
    fetched: Cell<Fetched>,
}

impl<'s> StoreObject<'s> {
    /// Opens the object of `kind` and hash `sha` (one HEAD request for its size).
    pub fn open(
        store: &'s Store,
        kind: Kind,
        sha: &str,
        cache: Option<ChunkCache>,
    ) -> Result<StoreObject<'s>, ArchiveError> {
        let key = layout::key(kind, sha);
        let size = store.size(&key)?.ok_or_else(|| ArchiveError::Object {
            store: store.uri(),
            key: key.clone(),
            message: "no such object in the store".into(),
        })?;
        Ok(StoreObject {
            store,
            key,
            sha: sha.to_string(),
            size,
            cache,
            fetched: Cell::new(Fetched {
                requests: 1,
                object_bytes: size,
                ..Default::default()
            }),
        })
    }

    fn count(&self, bytes: usize, hit: bool) {
        let mut f = self.fetched.get();
        if hit {
            f.cache_hits += 1;
        } else {
            f.bytes += bytes as u64;
            f.requests += 1;
        }
        self.fetched.set(f);
    }
}

impl RangeSource for StoreObject<'_> {
    fn size(&self) -> u64 {
        self.size
    }
    fn read(&self, range: Range<u64>) -> Result<Vec<u8>, ArchiveError> {
        if let Some(hit) = self.cache.as_ref().and_then(|c| c.get(&self.sha, &range)) {
            self.count(hit.len(), true);
            return Ok(hit);
        }
        let bytes = self.store.get_range(&self.key, range.clone())?;
        self.count(bytes.len(), false);
        if let Some(cache) = &self.cache {
            cache.put(&self.sha, &range, &bytes);
        }
        Ok(bytes)
    }
    fn read_suffix(&self, n: u64) -> Result<Vec<u8>, ArchiveError> {
        // One suffix request, as a reader that does not know the size would make.
        let bytes = self.store.get_suffix(&self.key, n)?;
        self.count(bytes.len(), false);
        Ok(bytes)
    }
    fn name(&self) -> String {
        format!("{} {}", self.store.uri(), self.key)
    }
    fn fetched(&self) -> Fetched {
        self.fetched.get()
    }
}

/// Fetched ranges of immutable objects on local disk, named by the object's sha256 and the
/// range (so content-addressed: an object never changes under its hash), bounded in size by
/// evicting the least recently used.
#[derive(Debug, Clone)]
pub struct ChunkCache {
    dir: PathBuf,
    limit: u64,
}

impl ChunkCache {
    /// The cache in `SITECAP_CACHE_DIR` (else `$XDG_CACHE_HOME/sitecap/chunks`, else
    /// `~/.cache/sitecap/chunks`), bounded by `SITECAP_CACHE_BYTES` (default 2 GiB).
    pub fn from_env() -> Option<ChunkCache> {
        let dir = std::env::var_os("SITECAP_CACHE_DIR")
            .map(PathBuf::from)
            .or_else(|| {
                std::env::var_os("XDG_CACHE_HOME").map(|d| PathBuf::from(d).join("sitecap/chunks"))
            })
            .or_else(|| {
                std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/sitecap/chunks"))
            })?;
        let limit = std::env::var("SITECAP_CACHE_BYTES")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(CACHE_DEFAULT_BYTES);
        Some(ChunkCache::new(dir, limit))
    }

    pub fn new(dir: PathBuf, limit: u64) -> ChunkCache {
        ChunkCache { dir, limit }
    }

    /// The cache's directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The cache's size bound in bytes.
    pub fn limit(&self) -> u64 {
        self.limit
    }

    fn file(&self, sha: &str, range: &Range<u64>) -> PathBuf {
        self.dir
            .join(format!("{sha}-{}-{}", range.start, range.end))
    }

    /// A cached range, checked against the hash written beside it.
    fn get(&self, sha: &str, range: &Range<u64>) -> Option<Vec<u8>> {
        let path = self.file(sha, range);
        let data = std::fs::read(&path).ok()?;
        let (body, digest) = data.split_at(data.len().checked_sub(32)?);
        if Sha256::digest(body).as_slice() != digest {
            let _ = std::fs::remove_file(&path);
            return None;
        }
        // Touch it: eviction goes by modification time.
        let _ = std::fs::File::options()
            .append(true)
            .open(&path)
            .and_then(|f| f.set_modified(std::time::SystemTime::now()));
        Some(body.to_vec())
    }

    /// Stores a range; a cache that cannot be written is only slower, never an error.
    fn put(&self, sha: &str, range: &Range<u64>, bytes: &[u8]) {
        if std::fs::create_dir_all(&self.dir).is_err() || bytes.len() as u64 > self.limit {
            return;
        }
        let path = self.file(sha, range);
        let Ok(mut tmp) = tempfile::NamedTempFile::new_in(&self.dir) else {
            return;
        };
        use std::io::Write;
        let ok = tmp.write_all(bytes).is_ok() && tmp.write_all(&Sha256::digest(bytes)).is_ok();
        if ok && tmp.persist(&path).is_ok() {
            self.evict();
        }
    }

    /// Removes the least recently used entries until the cache fits its bound.
    pub fn evict(&self) {
        let Ok(rd) = std::fs::read_dir(&self.dir) else {
            return;
        };
        let mut entries: Vec<(std::time::SystemTime, u64, PathBuf)> = rd
            .filter_map(|e| {
                let e = e.ok()?;
                let m = e.metadata().ok()?;
                if !m.is_file() {
                    return None;
                }
                Some((m.modified().ok()?, m.len(), e.path()))
            })
            .collect();
        let mut total: u64 = entries.iter().map(|e| e.1).sum();
        entries.sort();
        for (_, len, path) in entries {
            if total <= self.limit {
                break;
            }
            if std::fs::remove_file(&path).is_ok() {
                total -= len;
            }
        }
    }

    /// Bytes the cache holds now.
    pub fn used(&self) -> u64 {
        std::fs::read_dir(&self.dir)
            .map(|rd| {
                rd.filter_map(|e| e.ok()?.metadata().ok())
                    .map(|m| m.len())
                    .sum()
            })
            .unwrap_or(0)
    }
}

/// A file's summary, read in place.
pub struct McapIndex {
    pub summary: mcap::Summary,
    pub size: u64,
}

/// A window of a file's bytes (the suffix read) that a summary reader seeks and reads in.
struct Window {
    start: u64,
    bytes: Vec<u8>,
    size: u64,
    pos: u64,
}

impl Read for Window {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if self.pos < self.start {
            return Err(std::io::Error::other(format!(
                "read at {} before the fetched window at {}",
                self.pos, self.start
            )));
        }
        let at = (self.pos - self.start) as usize;
        let n = buf.len().min(self.bytes.len().saturating_sub(at));
        buf[..n].copy_from_slice(&self.bytes[at..at + n]);
        self.pos += n as u64;
        Ok(n)
    }
}

impl Seek for Window {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        let pos = match to {
            SeekFrom::Start(p) => p as i128,
            SeekFrom::End(d) => self.size as i128 + d as i128,
            SeekFrom::Current(d) => self.pos as i128 + d as i128,
        };
        self.pos =
            u64::try_from(pos).map_err(|_| std::io::Error::other("seek before the start"))?;
        Ok(self.pos)
    }
}

/// Where the summary starts, from the footer at the end of `tail` (the file's last bytes).
fn summary_start(tail: &[u8], source: &str) -> Result<u64, ArchiveError> {
    const FOOTER: usize = 1 + 8 + 8 + 8 + 4 + 8;
    let bad = |m: &str| {
        ArchiveError::Other(format!(
            "{source}: {m}; is it an MCAP file? (`sitecap inspect` says more)"
        ))
    };
    if tail.len() < FOOTER + 8 || &tail[tail.len() - 8..] != mcap::MAGIC {
        return Err(bad("no MCAP end magic at the end of the file"));
    }
    let footer = &tail[tail.len() - FOOTER..];
    if footer[0] != 0x02 {
        return Err(bad("no footer record before the end magic"));
    }
    let mut start = [0u8; 8];
    start.copy_from_slice(&footer[9..17]);
    Ok(u64::from_le_bytes(start))
}

impl McapIndex {
    /// Reads the footer and summary of `source` in one suffix read (two for a summary
    /// over [`SUFFIX_BYTES`]); None when the file has no summary.
    pub fn open(source: &dyn RangeSource) -> Result<Option<McapIndex>, ArchiveError> {
        let size = source.size();
        let tail = source.read_suffix(SUFFIX_BYTES)?;
        let start = summary_start(&tail, &source.name())?;
        if start == 0 {
            return Ok(None);
        }
        let mut window = Window {
            start: size - tail.len() as u64,
            bytes: tail,
            size,
            pos: 0,
        };
        if start < window.start {
            let mut head = source.read(start..window.start)?;
            head.extend_from_slice(&window.bytes);
            window.bytes = head;
            window.start = start;
        }
        let mut reader =
            SummaryReader::new_with_options(SummaryReaderOptions::default().with_file_size(size));
        let mcap_err =
            |e: mcap::McapError| ArchiveError::Other(format!("{}: summary: {e}", source.name()));
        let io_err =
            |e: std::io::Error| ArchiveError::Other(format!("{}: summary: {e}", source.name()));
        while let Some(event) = reader.next_event() {
            match event.map_err(mcap_err)? {
                SummaryReadEvent::ReadRequest(n) => {
                    let got = window.read(reader.insert(n)).map_err(io_err)?;
                    reader.notify_read(got);
                }
                SummaryReadEvent::SeekRequest(to) => {
                    let pos = window.seek(to).map_err(io_err)?;
                    reader.notify_seeked(pos);
                }
            }
        }
        Ok(reader.finish().map(|summary| McapIndex { summary, size }))
    }

    /// Topic of each channel.
    pub fn topic(&self, channel: u16) -> Option<&str> {
        self.summary
            .channels
            .get(&channel)
            .map(|c| c.topic.as_str())
    }

    /// Every message on `topics` (all topics when empty), in log-time order, fetching only
    /// the chunks that hold them. `visit` returns false to stop.
    pub fn messages(
        &self,
        source: &dyn RangeSource,
        topics: &[&str],
        visit: impl FnMut(&str, &mcap::records::MessageHeader, &[u8]) -> Result<bool, ArchiveError>,
    ) -> Result<(), ArchiveError> {
        self.messages_in(source, topics, ReadOrder::LogTime, visit)
    }

    /// [`McapIndex::messages`] in `order`: [`ReadOrder::File`] gives them as a front to
    /// back read of the file would (a camera's video in decode order, say), only without
    /// the chunks that hold none of `topics`.
    pub fn messages_in(
        &self,
        source: &dyn RangeSource,
        topics: &[&str],
        order: ReadOrder,
        mut visit: impl FnMut(&str, &mcap::records::MessageHeader, &[u8]) -> Result<bool, ArchiveError>,
    ) -> Result<(), ArchiveError> {
        let mut options = IndexedReaderOptions::new().with_order(order);
        if !topics.is_empty() {
            options = options.include_topics(topics.iter().map(|t| t.to_string()));
        }
        let mcap_err = |e: mcap::McapError| ArchiveError::Other(format!("{}: {e}", source.name()));
        let mut reader =
            IndexedReader::new_with_options(&self.summary, options).map_err(mcap_err)?;
        while let Some(event) = reader.next_event() {
            match event.map_err(mcap_err)? {
                IndexedReadEvent::ReadChunkRequest { offset, length } => {
                    let data = source.read(offset..offset + length as u64)?;
                    reader
                        .insert_chunk_record_data(offset, &data)
                        .map_err(mcap_err)?;
                }
                IndexedReadEvent::Message { header, data } => {
                    let topic = self.topic(header.channel_id).unwrap_or("");
                    if !visit(topic, &header, data)? {
                        return Ok(());
                    }
                }
            }
        }
        Ok(())
    }

    /// The metadata records named `name`, each read by its own range from the index.
    pub fn metadata(
        &self,
        source: &dyn RangeSource,
        name: &str,
    ) -> Result<Vec<std::collections::BTreeMap<String, String>>, ArchiveError> {
        let mut out = Vec::new();
        for index in self
            .summary
            .metadata_indexes
            .iter()
            .filter(|m| m.name == name)
        {
            let bytes = source.read(index.offset..index.offset + index.length)?;
            if bytes.len() < 9 {
                return Err(ArchiveError::Other(format!(
                    "{}: metadata record at {} is cut short",
                    source.name(),
                    index.offset
                )));
            }
            match mcap::parse_record(bytes[0], &bytes[9..]) {
                Ok(mcap::records::Record::Metadata(m)) => out.push(m.metadata),
                _ => {
                    return Err(ArchiveError::Other(format!(
                        "{}: the metadata index points at {}, where there is no metadata record",
                        source.name(),
                        index.offset
                    )))
                }
            }
        }
        Ok(out)
    }
}

/// Reads `source` front to back in large sequential ranges: the fallback for files
/// without a summary.
pub struct SequentialRead<'a> {
    source: &'a dyn RangeSource,
    pos: u64,
    buf: Vec<u8>,
    at: usize,
}

impl<'a> SequentialRead<'a> {
    pub fn new(source: &'a dyn RangeSource) -> Self {
        SequentialRead {
            source,
            pos: 0,
            buf: Vec::new(),
            at: 0,
        }
    }
}

impl Read for SequentialRead<'_> {
    fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
        if self.at == self.buf.len() {
            if self.pos >= self.source.size() {
                return Ok(0);
            }
            let end = (self.pos + STREAM_BYTES).min(self.source.size());
            self.buf = self
                .source
                .read(self.pos..end)
                .map_err(|e| std::io::Error::other(e.to_string()))?;
            self.pos = end;
            self.at = 0;
        }
        let n = out.len().min(self.buf.len() - self.at);
        out[..n].copy_from_slice(&self.buf[self.at..self.at + n]);
        self.at += n;
        Ok(n)
    }
}

/// Every message on `topics` (all when empty), read front to back: for files without a
/// summary. Says so on stderr.
pub fn stream_messages(
    source: &dyn RangeSource,
    topics: &[&str],
    mut visit: impl FnMut(&str, &mcap::records::MessageHeader, &[u8]) -> Result<bool, ArchiveError>,
) -> Result<(), ArchiveError> {
    eprintln!(
        "{}: no summary; reading the whole file front to back (streaming)",
        source.name()
    );
    let mut failure = None;
    let end = schemas::reader::scan_topics(SequentialRead::new(source), |_, item| {
        if let schemas::reader::Item::Message {
            topic,
            header,
            data,
        } = item
        {
            if topics.is_empty() || topics.contains(&topic) {
                match visit(topic, header, data) {
                    Ok(true) => {}
                    Ok(false) => return Ok::<_, ()>(schemas::reader::Flow::Stop),
                    Err(e) => {
                        failure = Some(e);
                        return Ok(schemas::reader::Flow::Stop);
                    }
                }
            }
        }
        Ok(schemas::reader::Flow::Continue)
    });
    if let Some(e) = failure {
        return Err(e);
    }
    match end {
        Ok(Ok(_)) => Ok(()),
        Ok(Err(e)) => Err(ArchiveError::Other(format!("{}: {e}", source.name()))),
        Err(()) => Ok(()),
    }
}
