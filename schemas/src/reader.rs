//! A streaming reader for any valid MCAP file: it walks the records from start to end,
//! opening chunks (zstd, lz4 or none) one at a time, so memory stays bounded by the largest
//! chunk whatever the file's length. It needs no summary or index, which is what lets it
//! read files cut short by a crash, and it reports every problem with the byte offset and
//! the record where it was found.

use mcap::records::{self, op, Record};
use std::fmt;
use std::io::{self, BufReader, Read};

/// The 8 bytes every MCAP file starts and ends with.
pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
/// Records longer than this are treated as corruption rather than allocated.
const MAX_RECORD_LEN: u64 = 1 << 34;

/// Where a record sits in the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordPos {
    /// Byte offset of the top-level record (of the enclosing chunk, for records inside one).
    pub offset: u64,
    /// True for records found inside a chunk.
    pub in_chunk: bool,
    /// True once the data section has ended (summary section records).
    pub in_summary: bool,
}

/// What went wrong, and where.
#[derive(Debug)]
pub struct ScanError {
    /// Byte offset of the record that is wrong (or of the end of the file).
    pub offset: u64,
    /// Name of the record, e.g. "Chunk" or "opcode 0x7f".
    pub record: String,
    pub kind: ScanErrorKind,
}

#[derive(Debug)]
pub enum ScanErrorKind {
    BadMagic,
    /// The file ends inside a record.
    Truncated {
        needed: u64,
        available: u64,
    },
    /// The file ends without a footer and closing magic.
    MissingFooter,
    BadCrc {
        expected: u32,
        actual: u32,
    },
    Decompress(String),
    Malformed(String),
    Io(io::Error),
}

impl fmt::Display for ScanError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "at byte offset {} ({}): ", self.offset, self.record)?;
        match &self.kind {
            ScanErrorKind::BadMagic => write!(f, "not an MCAP file (bad magic bytes)"),
            ScanErrorKind::Truncated { needed, available } => write!(
                f,
                "file is truncated: the record needs {needed} bytes but only {available} remain"
            ),
            ScanErrorKind::MissingFooter => {
                write!(f, "file ends without a footer (the writer did not finish)")
            }
            ScanErrorKind::BadCrc { expected, actual } => write!(
                f,
                "CRC mismatch: stored {expected:#010x}, computed {actual:#010x} (corrupt data)"
            ),
            ScanErrorKind::Decompress(e) => write!(f, "cannot decompress: {e}"),
            ScanErrorKind::Malformed(e) => write!(f, "malformed record: {e}"),
            ScanErrorKind::Io(e) => write!(f, "read error: {e}"),
        }
    }
}

impl std::error::Error for ScanError {}

impl ScanError {
    /// True when the file simply ends early, as after a crash, rather than holding bad bytes.
    pub fn is_truncation(&self) -> bool {
        matches!(
            self.kind,
            ScanErrorKind::Truncated { .. } | ScanErrorKind::MissingFooter
        )
    }
}

/// Human name of an opcode, for messages.
pub fn opcode_name(opcode: u8) -> String {
    let name = match opcode {
        op::HEADER => "Header",
        op::FOOTER => "Footer",
        op::SCHEMA => "Schema",
        op::CHANNEL => "Channel",
        op::MESSAGE => "Message",
        op::CHUNK => "Chunk",
        op::MESSAGE_INDEX => "MessageIndex",
        op::CHUNK_INDEX => "ChunkIndex",
        op::ATTACHMENT => "Attachment",
        op::ATTACHMENT_INDEX => "AttachmentIndex",
        op::STATISTICS => "Statistics",
        op::METADATA => "Metadata",
        op::METADATA_INDEX => "MetadataIndex",
        op::SUMMARY_OFFSET => "SummaryOffset",
        op::DATA_END => "DataEnd",
        _ => return format!("opcode {opcode:#04x}"),
    };
    name.to_string()
}

/// How a scan ended.
#[derive(Debug, Default, Clone, Copy)]
pub struct ScanEnd {
    /// Bytes consumed from the start of the file.
    pub bytes: u64,
    /// True when the footer and closing magic were read.
    pub complete: bool,
}

/// What the visitor wants after each record.
pub enum Flow {
    Continue,
    Stop,
}

/// Reads records one by one from `source` and hands each to `visit`, opening chunks.
/// Records inside a chunk are handed over only after the whole chunk was read, its size and
/// CRC checked, so a visitor never sees part of a damaged chunk. `visit` also sees the
/// Chunk record itself (with its compressed bytes) before the records inside it.
pub fn scan<R, F, E>(source: R, mut visit: F) -> Result<Result<ScanEnd, ScanError>, E>
where
    R: Read,
    F: FnMut(RecordPos, &Record<'_>) -> Result<Flow, E>,
{
    let mut s = Scanner {
        r: BufReader::with_capacity(1 << 20, source),
        offset: 0,
        body: Vec::new(),
        chunk: Vec::new(),
    };
    if let Err(e) = s.expect_magic("start magic") {
        return Ok(Err(e));
    }
    let mut in_summary = false;
    loop {
        let rec_offset = s.offset;
        let header = match s.read_record_header() {
            Ok(Some(h)) => h,
            Ok(None) => {
                return Ok(Err(ScanError {
                    offset: rec_offset,
                    record: "end of file".into(),
                    kind: ScanErrorKind::MissingFooter,
                }))
            }
            Err(e) => return Ok(Err(e)),
        };
        let (opcode, len) = header;
        if let Err(e) = s.read_body(rec_offset, opcode, len) {
            return Ok(Err(e));
        }
        let record = match mcap::parse_record(opcode, &s.body) {
            Ok(r) => r,
            Err(e) => return Ok(Err(malformed(rec_offset, opcode, e))),
        };
        let pos = RecordPos {
            offset: rec_offset,
            in_chunk: false,
            in_summary,
        };
        if let Flow::Stop = visit(pos, &record)? {
            return Ok(Ok(ScanEnd {
                bytes: s.offset,
                complete: false,
            }));
        }
        match &record {
            Record::Chunk { header, data } => {
                if let Err(e) = open_chunk(rec_offset, header, data, &mut s.chunk) {
                    return Ok(Err(e));
                }
                let inner = std::mem::take(&mut s.chunk);
                let flow = visit_chunk_records(rec_offset, &inner, in_summary, &mut visit);
                s.chunk = inner;
                match flow {
                    Ok(Ok(Flow::Continue)) => {}
                    Ok(Ok(Flow::Stop)) => {
                        return Ok(Ok(ScanEnd {
                            bytes: s.offset,
                            complete: false,
                        }))
                    }
                    Ok(Err(e)) => return Ok(Err(e)),
                    Err(e) => return Err(e),
                }
            }
            Record::DataEnd(_) => in_summary = true,
            Record::Footer(_) => {
                return Ok(s.expect_magic("end magic").map(|_| ScanEnd {
                    bytes: s.offset,
                    complete: true,
                }))
            }
            _ => {}
        }
    }
}

/// A record as [`scan_topics`] hands it over: a message with its topic resolved from the
/// channel records seen before it, or any other record.
pub enum Item<'r, 'a> {
    /// A message on a channel the file declared earlier.
    Message {
        topic: &'r str,
        header: &'r records::MessageHeader,
        data: &'r [u8],
    },
    /// Every other record: channels (after they were noted), metadata, attachments, chunks,
    /// and messages whose channel was never declared.
    Record(&'r Record<'a>),
}

/// [`scan`], with each message's channel id resolved to its topic.
///
/// Every reader of sitecap's layers needs the topic of a message, and MCAP names it only
/// in the channel record; this keeps that bookkeeping in one place.
///
/// ```
/// use schemas::reader::{scan_topics, Flow, Item};
/// let mut buf = std::io::Cursor::new(Vec::new());
/// let mut w = mcap::Writer::new(&mut buf).unwrap();
/// let ch = w.add_channel(0, "/a", "raw", &Default::default()).unwrap();
/// let header = mcap::records::MessageHeader { channel_id: ch, sequence: 0, log_time: 5, publish_time: 5 };
/// w.write_to_known_channel(&header, b"hi").unwrap();
/// w.finish().unwrap();
/// drop(w);
/// let mut seen = Vec::new();
/// let end = scan_topics(std::io::Cursor::new(buf.into_inner()), |_, item| {
///     if let Item::Message { topic, header, data } = item {
///         seen.push((topic.to_string(), header.log_time, data.to_vec()));
///     }
///     Ok::<_, ()>(Flow::Continue)
/// })
/// .unwrap()
/// .unwrap();
/// assert!(end.complete);
/// assert_eq!(seen, vec![("/a".to_string(), 5, b"hi".to_vec())]);
/// ```
pub fn scan_topics<R, F, E>(source: R, mut visit: F) -> Result<Result<ScanEnd, ScanError>, E>
where
    R: Read,
    F: FnMut(RecordPos, Item<'_, '_>) -> Result<Flow, E>,
{
    let mut topics: std::collections::BTreeMap<u16, String> = std::collections::BTreeMap::new();
    scan(source, |pos, rec| {
        if let Record::Channel(c) = rec {
            topics.insert(c.id, c.topic.clone());
        }
        match rec {
            Record::Message { header, data } => match topics.get(&header.channel_id) {
                Some(topic) => visit(
                    pos,
                    Item::Message {
                        topic,
                        header,
                        data,
                    },
                ),
                None => visit(pos, Item::Record(rec)),
            },
            _ => visit(pos, Item::Record(rec)),
        }
    })
}

/// A message of a file's data section, its topic resolved.
pub struct Message<'r> {
    pub topic: &'r str,
    pub header: &'r records::MessageHeader,
    pub data: &'r [u8],
}

/// What [`scan_data`] hands over: a message, or another record of the data section.
pub enum DataItem<'r, 'a> {
    Message(Message<'r>),
    Record(&'r Record<'a>),
}

/// [`scan_topics`] over the data section alone: each record once, the summary section's
/// copies of schemas and channels left out. What a reader that streams a whole file
/// front to back (to count, describe or compare it) wants.
///
/// ```
/// use schemas::reader::{scan_data, DataItem, Flow};
/// let mut buf = std::io::Cursor::new(Vec::new());
/// let mut w = mcap::Writer::new(&mut buf).unwrap();
/// let ch = w.add_channel(0, "/a", "raw", &Default::default()).unwrap();
/// let header = mcap::records::MessageHeader { channel_id: ch, sequence: 0, log_time: 5, publish_time: 5 };
/// w.write_to_known_channel(&header, b"hi").unwrap();
/// w.finish().unwrap();
/// drop(w);
/// let (mut messages, mut channels) = (Vec::new(), 0);
/// scan_data(std::io::Cursor::new(buf.into_inner()), |item| {
///     match item {
///         DataItem::Message(m) => messages.push((m.topic.to_string(), m.data.to_vec())),
///         DataItem::Record(mcap::records::Record::Channel(_)) => channels += 1,
///         DataItem::Record(_) => {}
///     }
///     Ok::<_, ()>(Flow::Continue)
/// })
/// .unwrap()
/// .unwrap();
/// assert_eq!(messages, vec![("/a".to_string(), b"hi".to_vec())]);
/// assert_eq!(channels, 1, "the summary's copy of the channel is not handed over");
/// ```
pub fn scan_data<R, F, E>(source: R, mut visit: F) -> Result<Result<ScanEnd, ScanError>, E>
where
    R: Read,
    F: FnMut(DataItem<'_, '_>) -> Result<Flow, E>,
{
    scan_topics(source, |pos, item| match item {
        _ if pos.in_summary => Ok(Flow::Continue),
        Item::Message {
            topic,
            header,
            data,
        } => visit(DataItem::Message(Message {
            topic,
            header,
            data,
        })),
        Item::Record(r) => visit(DataItem::Record(r)),
    })
}

fn malformed(offset: u64, opcode: u8, e: impl fmt::Display) -> ScanError {
    ScanError {
        offset,
        record: opcode_name(opcode),
        kind: ScanErrorKind::Malformed(e.to_string()),
    }
}

struct Scanner<R: Read> {
    r: BufReader<R>,
    offset: u64,
    body: Vec<u8>,
    chunk: Vec<u8>,
}

impl<R: Read> Scanner<R> {
    /// Reads up to `buf.len()` bytes, returning how many arrived before the end of the file.
    fn fill(&mut self, buf: &mut [u8]) -> Result<usize, ScanError> {
        let mut got = 0;
        while got < buf.len() {
            match self.r.read(&mut buf[got..]) {
                Ok(0) => break,
                Ok(n) => got += n,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => {
                    return Err(ScanError {
                        offset: self.offset + got as u64,
                        record: "read".into(),
                        kind: ScanErrorKind::Io(e),
                    })
                }
            }
        }
        self.offset += got as u64;
        Ok(got)
    }

    fn expect_magic(&mut self, what: &str) -> Result<(), ScanError> {
        let at = self.offset;
        let mut m = [0u8; 8];
        let got = self.fill(&mut m)?;
        if got < 8 {
            return Err(ScanError {
                offset: at,
                record: what.into(),
                kind: ScanErrorKind::Truncated {
                    needed: 8,
                    available: got as u64,
                },
            });
        }
        if &m != MAGIC {
            return Err(ScanError {
                offset: at,
                record: what.into(),
                kind: ScanErrorKind::BadMagic,
            });
        }
        Ok(())
    }

    /// Opcode and body length of the next record; None at a clean end of file.
    fn read_record_header(&mut self) -> Result<Option<(u8, u64)>, ScanError> {
        let at = self.offset;
        let mut h = [0u8; 9];
        let got = self.fill(&mut h)?;
        if got == 0 {
            return Ok(None);
        }
        if got < 9 {
            return Err(ScanError {
                offset: at,
                record: opcode_name(h[0]),
                kind: ScanErrorKind::Truncated {
                    needed: 9,
                    available: got as u64,
                },
            });
        }
        let mut len = [0u8; 8];
        len.copy_from_slice(&h[1..]);
        Ok(Some((h[0], u64::from_le_bytes(len))))
    }

    fn read_body(&mut self, rec_offset: u64, opcode: u8, len: u64) -> Result<(), ScanError> {
        if len > MAX_RECORD_LEN {
            return Err(malformed(
                rec_offset,
                opcode,
                format!("record length {len} is implausible"),
            ));
        }
        // Grow the buffer as bytes arrive, so a corrupt length cannot allocate terabytes.
        self.body.clear();
        let mut remaining = len;
        let mut block = [0u8; 1 << 16];
        while remaining > 0 {
            let want = remaining.min(block.len() as u64) as usize;
            let got = self.fill(&mut block[..want])?;
            self.body.extend_from_slice(&block[..got]);
            if got < want {
                return Err(ScanError {
                    offset: rec_offset,
                    record: opcode_name(opcode),
                    kind: ScanErrorKind::Truncated {
                        needed: 9 + len,
                        available: 9 + self.body.len() as u64,
                    },
                });
            }
            remaining -= got as u64;
        }
        Ok(())
    }
}

/// Decompresses a chunk into `out` and checks its size and CRC.
fn open_chunk(
    offset: u64,
    header: &records::ChunkHeader,
    data: &[u8],
    out: &mut Vec<u8>,
) -> Result<(), ScanError> {
    let err = |kind| ScanError {
        offset,
        record: "Chunk".into(),
        kind,
    };
    let size = header.uncompressed_size;
    if size > MAX_RECORD_LEN {
        return Err(err(ScanErrorKind::Malformed(format!(
            "uncompressed size {size} is implausible"
        ))));
    }
    out.clear();
    match header.compression.as_str() {
        "" => out.extend_from_slice(data),
        "zstd" => {
            let mut d = zstd::stream::read::Decoder::new(data)
                .map_err(|e| err(ScanErrorKind::Decompress(e.to_string())))?;
            read_exact_size(&mut d, size, out).map_err(|e| err(ScanErrorKind::Decompress(e)))?;
        }
        "lz4" => {
            let mut d = lz4::Decoder::new(data)
                .map_err(|e| err(ScanErrorKind::Decompress(e.to_string())))?;
            read_exact_size(&mut d, size, out).map_err(|e| err(ScanErrorKind::Decompress(e)))?;
        }
        other => {
            return Err(err(ScanErrorKind::Decompress(format!(
                "unsupported compression {other:?}"
            ))))
        }
    }
    if out.len() as u64 != size {
        return Err(err(ScanErrorKind::Malformed(format!(
            "chunk holds {} bytes but its header says {size}",
            out.len()
        ))));
    }
    if header.uncompressed_crc != 0 {
        let actual = crc32fast::hash(out);
        if actual != header.uncompressed_crc {
            return Err(err(ScanErrorKind::BadCrc {
                expected: header.uncompressed_crc,
                actual,
            }));
        }
    }
    Ok(())
}

fn read_exact_size(r: &mut impl Read, size: u64, out: &mut Vec<u8>) -> Result<(), String> {
    // Take one byte more than promised so an oversized chunk is noticed.
    r.take(size + 1)
        .read_to_end(out)
        .map(|_| ())
        .map_err(|e| e.to_string())
}

fn visit_chunk_records<F, E>(
    chunk_offset: u64,
    mut buf: &[u8],
    in_summary: bool,
    visit: &mut F,
) -> Result<Result<Flow, ScanError>, E>
where
    F: FnMut(RecordPos, &Record<'_>) -> Result<Flow, E>,
{
    let pos = RecordPos {
        offset: chunk_offset,
        in_chunk: true,
        in_summary,
    };
    while !buf.is_empty() {
        if buf.len() < 9 {
            return Ok(Err(malformed(
                chunk_offset,
                op::CHUNK,
                "chunk ends inside a record header",
            )));
        }
        let opcode = buf[0];
        let mut len = [0u8; 8];
        len.copy_from_slice(&buf[1..9]);
        let len = u64::from_le_bytes(len);
        let rest = &buf[9..];
        if len > rest.len() as u64 {
            return Ok(Err(malformed(
                chunk_offset,
                op::CHUNK,
                format!(
                    "{} record inside the chunk claims {len} bytes, {} remain",
                    opcode_name(opcode),
                    rest.len()
                ),
            )));
        }
        let (body, tail) = rest.split_at(len as usize);
        let record = match mcap::parse_record(opcode, body) {
            Ok(r) => r,
            Err(e) => {
                return Ok(Err(malformed(
                    chunk_offset,
                    op::CHUNK,
                    format!("{} record inside the chunk: {e}", opcode_name(opcode)),
                )))
            }
        };
        if let Flow::Stop = visit(pos, &record)? {
            return Ok(Ok(Flow::Stop));
        }
        buf = tail;
    }
    Ok(Ok(Flow::Continue))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::borrow::Cow;
    use std::collections::BTreeMap;
    use std::io::Cursor;
    use std::sync::Arc;

    fn sample(compression: Option<mcap::Compression>, n: u32) -> Vec<u8> {
        let mut buf = Vec::new();
        {
            let mut w = mcap::WriteOptions::new()
                .compression(compression)
                .chunk_size(Some(256))
                .create(Cursor::new(&mut buf))
                .expect("writer");
            let schema = Arc::new(mcap::Schema {
                id: 1,
                name: "S".into(),
                encoding: "raw".into(),
                data: Cow::Borrowed(b"x"),
            });
            let ch = Arc::new(mcap::Channel {
                id: 0,
                topic: "/t".into(),
                message_encoding: "raw".into(),
                metadata: BTreeMap::new(),
                schema: Some(schema),
            });
            for i in 0..n {
                w.write(&mcap::Message {
                    channel: ch.clone(),
                    sequence: i,
                    log_time: i as u64,
                    publish_time: i as u64,
                    data: Cow::Owned(vec![i as u8; 40]),
                })
                .expect("write");
            }
            w.finish().expect("finish");
        }
        buf
    }

    fn count_messages(bytes: &[u8]) -> (u32, Result<ScanEnd, ScanError>) {
        let mut n = 0;
        let end = scan(bytes, |_, r| {
            if let Record::Message { .. } = r {
                n += 1;
            }
            Ok::<_, ()>(Flow::Continue)
        })
        .expect("visitor never fails");
        (n, end)
    }

    #[test]
    fn reads_every_compression() {
        for c in [
            None,
            Some(mcap::Compression::Zstd),
            Some(mcap::Compression::Lz4),
        ] {
            let (n, end) = count_messages(&sample(c, 50));
            assert_eq!(n, 50);
            assert!(end.expect("complete").complete);
        }
    }

    #[test]
    fn truncation_is_reported_with_offset_and_keeps_complete_chunks() {
        let full = sample(Some(mcap::Compression::Zstd), 50);
        let mut previous = 0;
        for cut in [
            0usize,
            5,
            9,
            20,
            full.len() / 4,
            full.len() / 3,
            full.len() / 2,
            full.len() - 3,
        ] {
            let (n, end) = count_messages(&full[..cut]);
            let err = end.expect_err("truncated");
            assert!(
                err.offset <= cut as u64,
                "offset {} past cut {cut}",
                err.offset
            );
            assert!(err.is_truncation(), "{err}");
            // Longer prefixes never yield fewer messages, and never more than were written.
            assert!(n >= previous && n <= 50);
            previous = n;
        }
        assert_eq!(count_messages(&full[..20]).0, 0);
        assert!(count_messages(&full[..full.len() / 4]).0 < 50);
    }

    #[test]
    fn flipped_byte_in_chunk_is_a_crc_or_decompress_error_not_a_panic() {
        let full = sample(None, 50);
        for i in (8..full.len()).step_by(7) {
            let mut bad = full.clone();
            bad[i] ^= 0x5a;
            let (_, _end) = count_messages(&bad);
        }
        let mut bad = full.clone();
        // Flip a byte in the middle of the first chunk's payload.
        bad[200] ^= 0xff;
        let (_, end) = count_messages(&bad);
        assert!(end.is_err());
    }

    #[test]
    fn bad_magic_is_named() {
        let (_, end) = count_messages(b"not an mcap file at all");
        let err = end.expect_err("bad magic");
        assert!(matches!(err.kind, ScanErrorKind::BadMagic));
        assert_eq!(err.offset, 0);
    }
}
