//! The byte sink under every layer file: bytes are hashed as they arrive and gathered into
//! large aligned blocks, and each full block is written on a thread of its own, with direct
//! I/O where the file system allows it.
//!
//! Why: archiving is bound by copying and hashing. Through the page cache every byte is
//! copied once more by the kernel and written back later by `fsync`, and on this project's
//! machines that copy was the largest cost of `ingest`; direct I/O hands the block to the
//! disk as it is. Hashing the bytes while they are still in the writing core's cache costs a
//! fifth less than hashing the blocks on another thread (docs/decisions.md has both
//! profiles). Where the file system refuses direct I/O (tmpfs, some overlays) the sink falls
//! back to ordinary writes, silently and losslessly.

use sha2::{Digest, Sha256};
use std::fs::File;
use std::io::{self, Seek, SeekFrom, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::thread::JoinHandle;

/// Alignment of direct I/O: buffers, lengths and file offsets. 4 KiB satisfies every common
/// logical block size.
const ALIGN: usize = 4096;
/// Bytes gathered before a block is handed on: large enough that each write keeps the disk
/// busy, small enough that a crash loses little (the last chunk is incomplete anyway).
const BLOCK: usize = 2 << 20;
/// Blocks in existence: one being filled, the rest queued for the disk.
const BLOCKS: usize = 8;

/// A full block on its way to the disk; once written, its buffer goes back to the pool.
struct Block {
    buf: Vec<u8>,
    start: usize,
    len: usize,
    home: SyncSender<Vec<u8>>,
}

impl Block {
    fn bytes(&self) -> &[u8] {
        &self.buf[self.start..self.start + self.len]
    }
}

impl Drop for Block {
    fn drop(&mut self) {
        // The pool holds every buffer there is, so this never blocks; after the sink is
        // gone the buffer is simply freed.
        let _ = self.home.try_send(std::mem::take(&mut self.buf));
    }
}

/// The block being filled.
struct Filling {
    buf: Vec<u8>,
    start: usize,
    len: usize,
}

/// Opens `path` (which must not exist) for the sink, with direct I/O if the file system
/// takes it (the flag says which). Public for bench/tools' ingest floor, which must open its
/// output exactly as a session is opened.
pub fn create_file(path: &Path) -> io::Result<(File, bool)> {
    let direct = File::options()
        .write(true)
        .create_new(true)
        .custom_flags(libc::O_DIRECT)
        .open(path);
    match direct {
        Ok(f) => Ok((f, true)),
        Err(e) if e.raw_os_error() == Some(libc::EINVAL) => {
            let f = File::options().write(true).create_new(true).open(path)?;
            Ok((f, false))
        }
        Err(e) => Err(e),
    }
}

pub(crate) struct HashingSink {
    filling: Option<Filling>,
    pool: Receiver<Vec<u8>>,
    home: SyncSender<Vec<u8>>,
    allocated: usize,
    hasher: Sha256,
    to_writer: Option<SyncSender<Block>>,
    writer: Option<JoinHandle<io::Result<()>>>,
    pub(crate) bytes: u64,
}

impl HashingSink {
    /// Takes over `file` (opened by `create_file`, `direct` as it returned) at `path`.
    pub(crate) fn new(file: File, direct: bool, path: PathBuf) -> Self {
        let (home, pool) = sync_channel(BLOCKS);
        let (to_writer, write_rx) = sync_channel::<Block>(BLOCKS);
        let writer = std::thread::spawn(move || {
            let mut out = Output {
                file,
                direct,
                path,
                pos: 0,
            };
            for block in write_rx {
                out.put(block.bytes())?;
            }
            out.file.sync_all()
        });
        HashingSink {
            filling: None,
            pool,
            home,
            allocated: 0,
            hasher: Sha256::new(),
            to_writer: Some(to_writer),
            writer: Some(writer),
            bytes: 0,
        }
    }

    fn fresh_block(&mut self) -> Filling {
        let buf = if self.allocated < BLOCKS {
            self.allocated += 1;
            vec![0u8; BLOCK + ALIGN]
        } else {
            // Every block is out; wait for the writer to return one.
            // A closed pool cannot happen while this sink holds `home`.
            self.pool
                .recv()
                .unwrap_or_else(|_| vec![0u8; BLOCK + ALIGN])
        };
        let start = buf.as_ptr().align_offset(ALIGN);
        Filling { buf, start, len: 0 }
    }

    /// Hands the block being filled to the writer.
    fn dispatch(&mut self) -> io::Result<()> {
        let Some(f) = self.filling.take() else {
            return Ok(());
        };
        let block = Block {
            buf: f.buf,
            start: f.start,
            len: f.len,
            home: self.home.clone(),
        };
        let sent = match &self.to_writer {
            Some(w) => w.send(block).is_ok(),
            None => false,
        };
        if sent {
            Ok(())
        } else {
            Err(self.failure())
        }
    }

    /// Why the writer stopped early: its I/O error, as a rule.
    fn failure(&mut self) -> io::Error {
        self.to_writer = None;
        match self.writer.take().map(JoinHandle::join) {
            Some(Ok(Err(e))) => e,
            Some(Err(_)) => io::Error::other("writer thread panicked"),
            _ => io::Error::other("writer thread stopped"),
        }
    }

    /// Writes out the last block, waits for the disk (`fsync`), and returns the sha256 of
    /// everything written.
    pub(crate) fn finish(&mut self) -> io::Result<String> {
        self.dispatch()?;
        self.to_writer = None;
        self.writer
            .take()
            .ok_or_else(|| io::Error::other("sink finished twice"))?
            .join()
            .map_err(|_| io::Error::other("writer thread panicked"))??;
        Ok(hex::encode(std::mem::take(&mut self.hasher).finalize()))
    }
}

impl Write for HashingSink {
    fn write(&mut self, mut buf: &[u8]) -> io::Result<usize> {
        let n = buf.len();
        self.hasher.update(buf);
        while !buf.is_empty() {
            let mut f = match self.filling.take() {
                Some(f) => f,
                None => self.fresh_block(),
            };
            let take = (BLOCK - f.len).min(buf.len());
            let at = f.start + f.len;
            f.buf[at..at + take].copy_from_slice(&buf[..take]);
            f.len += take;
            buf = &buf[take..];
            let full = f.len == BLOCK;
            self.filling = Some(f);
            if full {
                self.dispatch()?;
            }
        }
        self.bytes += n as u64;
        Ok(n)
    }

    /// Nothing to do: a layer file is only complete at `finish`, and a crash keeps every
    /// block written before it, which is what `sitecap recover` works from.
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

/// The writer thread's end of the file.
struct Output {
    file: File,
    direct: bool,
    path: PathBuf,
    pos: u64,
}

impl Output {
    fn put(&mut self, mut data: &[u8]) -> io::Result<()> {
        if self.direct {
            let aligned = data.len() - data.len() % ALIGN;
            let res = self.file.write_all(&data[..aligned]);
            // Where the file really ends, also after a partial failure.
            let pos = self.file.stream_position()?;
            data = &data[(pos - self.pos) as usize..];
            self.pos = pos;
            match res {
                Ok(()) if data.is_empty() => return Ok(()),
                // Only the file's last block has an unaligned tail.
                Ok(()) => {}
                Err(e) if e.raw_os_error() == Some(libc::EINVAL) => {
                    tracing::debug!("direct I/O refused on {}: {e}", self.path.display());
                }
                Err(e) => return Err(e),
            }
            self.buffered()?;
        }
        self.file.write_all(data)?;
        self.pos += data.len() as u64;
        Ok(())
    }

    /// Goes on through the page cache, from where direct I/O stopped.
    fn buffered(&mut self) -> io::Result<()> {
        let mut f = File::options().write(true).open(&self.path)?;
        f.seek(SeekFrom::Start(self.pos))?;
        self.file = f;
        self.direct = false;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_all_in_pieces(path: &Path, data: &[u8], piece: usize) -> String {
        let (file, direct) = create_file(path).expect("create");
        let mut sink = HashingSink::new(file, direct, path.to_path_buf());
        for p in data.chunks(piece) {
            sink.write_all(p).expect("write");
        }
        assert_eq!(sink.bytes, data.len() as u64);
        sink.finish().expect("finish")
    }

    #[test]
    fn writes_and_hashes_every_byte_whatever_the_sizes() {
        let dir = tempfile::tempdir().expect("tmp");
        // Several full blocks, a tail that is not aligned, writes that straddle blocks.
        let len = 3 * BLOCK + 12_345;
        let data: Vec<u8> = (0..len)
            .map(|i| ((i * 2_654_435_761) >> 13) as u8)
            .collect();
        for (i, piece) in [1 << 20, 999_983, BLOCK].into_iter().enumerate() {
            let path = dir.path().join(format!("f{i}"));
            let sha = write_all_in_pieces(&path, &data, piece);
            assert_eq!(sha, hex::encode(Sha256::digest(&data)));
            assert!(std::fs::read(&path).expect("read") == data, "piece {piece}");
        }
        let small = dir.path().join("small");
        assert_eq!(
            write_all_in_pieces(&small, b"abc", 2),
            hex::encode(Sha256::digest(b"abc"))
        );
        assert_eq!(std::fs::read(&small).expect("read"), b"abc");
    }

    #[test]
    fn refuses_an_existing_file() {
        let dir = tempfile::tempdir().expect("tmp");
        let p = dir.path().join("x");
        std::fs::write(&p, b"keep").expect("write");
        assert!(create_file(&p).is_err());
        assert_eq!(std::fs::read(&p).expect("read"), b"keep");
    }
}
