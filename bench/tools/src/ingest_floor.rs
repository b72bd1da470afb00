//! ingest-floor SRC OUT: the least work any passthrough ingest of SRC must do, and nothing
//! else, as a peer for bench/ingest (issue #15).
//!
//! Passthrough ingest reads the source, hashes it (the source's sha256 is in the session's
//! metadata), writes about as many bytes again, hashes those (a session's sha256 is its name
//! in the archive) and makes them durable. This tool does exactly that with SRC's own bytes
//! as the "session", laid out the way sitecap's sink does it: the source read and hashed on
//! one thread, the output hashed on a second and written with direct I/O on a third, then
//! fsync. There is no demuxing, no framing and no copy beyond the kernel's, so its time is a
//! floor under any ingest on the same machine: where this floor is below 70% of
//! `cat && sync`, the goal cannot be reached there by any ingest that keeps both
//! hashes. Prints the two sha256s (which equal `sha256sum SRC`) and each thread's CPU time.

use anyhow::{bail, Context, Result};
use sha2::{Digest, Sha256};
use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::Path;
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};

/// A piece of the file, as large as sitecap's sink blocks.
const PIECE: usize = 2 << 20;
/// Direct I/O alignment of buffers, lengths and offsets.
const ALIGN: usize = 4096;
/// Pieces in existence: as many as the sink keeps.
const PIECES: usize = 8;

/// A buffer with an aligned window of `len` bytes of the file.
struct Piece {
    buf: Vec<u8>,
    len: usize,
}

impl Piece {
    fn window(&mut self) -> &mut [u8] {
        let at = self.buf.as_ptr().align_offset(ALIGN);
        &mut self.buf[at..at + PIECE]
    }
    fn bytes(&mut self) -> &[u8] {
        let len = self.len;
        &self.window()[..len]
    }
}

/// User and system CPU seconds of the calling thread.
fn thread_cpu() -> (f64, f64) {
    // SAFETY: getrusage fills the struct it is given.
    let mut r: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut r) };
    let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 / 1e6;
    (secs(r.ru_utime), secs(r.ru_stime))
}

fn report(thread: &str) {
    let (user, sys) = thread_cpu();
    eprintln!("{thread:<8} user {user:.3} s, system {sys:.3} s");
}

/// The output's thread: hashes each piece and passes it to the disk thread.
fn hash_output(pieces: Receiver<Piece>, disk: SyncSender<Piece>) -> String {
    let mut hasher = Sha256::new();
    for mut p in pieces {
        hasher.update(p.bytes());
        if disk.send(p).is_err() {
            break;
        }
    }
    report("output");
    hex::encode(hasher.finalize())
}

/// The disk thread: writes each piece at its place with direct I/O (the last one padded to
/// the alignment, then cut back), returns the buffer, and fsyncs at the end.
fn write_out(out: &Path, pieces: Receiver<Piece>, home: SyncSender<Piece>) -> Result<()> {
    // Opened as sitecap opens a session: direct I/O where the file system takes it.
    let (file, _direct) =
        schemas::create_file(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut pos = 0u64;
    for mut p in pieces {
        let len = p.len;
        let padded = len.div_ceil(ALIGN) * ALIGN;
        file.write_all_at(&p.window()[..padded], pos)
            .with_context(|| format!("cannot write {}", out.display()))?;
        pos += len as u64;
        let _ = home.send(p);
    }
    file.set_len(pos)?;
    file.sync_all()?;
    report("disk");
    Ok(())
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let [_, src, out] = &args[..] else {
        bail!("usage: ingest-floor SRC OUT (OUT must not exist)");
    };
    let (src, out) = (Path::new(src), Path::new(out).to_path_buf());
    let file = File::open(src).with_context(|| format!("cannot read {}", src.display()))?;
    let size = file.metadata()?.len();
    let (home, free) = sync_channel::<Piece>(PIECES);
    for _ in 0..PIECES {
        home.send(Piece {
            buf: vec![0u8; PIECE + ALIGN],
            len: 0,
        })?;
    }
    let (to_hash, hash_rx) = sync_channel::<Piece>(PIECES);
    let (to_disk, disk_rx) = sync_channel::<Piece>(PIECES);
    let hasher = std::thread::spawn(move || hash_output(hash_rx, to_disk));
    let disk = std::thread::spawn(move || write_out(&out, disk_rx, home));
    let source = read_source(&file, src, size, &free, &to_hash);
    drop(to_hash);
    report("reader");
    let output = hasher
        .join()
        .map_err(|_| anyhow::anyhow!("hash thread panicked"))?;
    // The disk thread's error first: a refused output stops the reader too.
    disk.join()
        .map_err(|_| anyhow::anyhow!("disk thread panicked"))??;
    println!("{} {output}", source?);
    Ok(())
}

/// Reads `src` piece by piece into the free buffers, hashing each, and passes them on.
fn read_source(
    file: &File,
    src: &Path,
    size: u64,
    free: &Receiver<Piece>,
    to_hash: &SyncSender<Piece>,
) -> Result<String> {
    let mut source = Sha256::new();
    let mut pos = 0u64;
    while pos < size {
        let mut p = free.recv().context("the disk thread stopped")?;
        p.len = ((size - pos) as usize).min(PIECE);
        let len = p.len;
        file.read_exact_at(&mut p.window()[..len], pos)
            .with_context(|| format!("cannot read {}", src.display()))?;
        source.update(p.bytes());
        pos += len as u64;
        to_hash.send(p).context("the hash thread stopped")?;
    }
    Ok(hex::encode(source.finalize()))
}
