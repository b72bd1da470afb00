//! A video file read by libavformat through an `AVIOContext` of our own, which can hash
//! the bytes as libavformat reads them: the file's sha256 costs no second read of it.
//!
//! libavformat does not read a file in one forward sweep: an MP4 whose `moov` box is at the
//! end (what a recorder writes) is read head, `moov`, then the media data; Matroska may
//! jump to its cues. The hash therefore covers a prefix of the file, `[0, hashed)`, and
//! grows whenever a read reaches it: a read that starts within the prefix extends it, a
//! read a short way past it first fills the gap itself (`GAP_FILL`), a read far past it
//! is left unhashed (libavformat comes back to that region, or `finish` reads what it
//! never reached). The digest is always that of the file's bytes in order, so it equals
//! `sha256sum` however libavformat moved about.

use crate::{ff, VideoError};
use ff::util::error as errno;
use sha2::{Digest, Sha256};
use std::ffi::{c_int, c_void, CString};
use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::ptr;

/// libavformat's read buffer. Reads larger than it (most 1080p packets) go straight into
/// the packet's own buffer, so its size only sets the cost of the small reads.
const BUFFER: usize = 256 * 1024;

/// A forward jump past the hashed prefix up to this many bytes is read and hashed at once
/// (a skipped `free` box, a discarded track's samples); a longer one is a jump to an index
/// at the end of the file, whose gap libavformat reads itself later.
const GAP_FILL: u64 = 4 << 20;

/// What the read and seek callbacks work on (boxed: libavformat holds its address).
struct State {
    file: File,
    size: u64,
    /// Where the next read starts.
    pos: u64,
    hasher: Option<Sha256>,
    /// The bytes `[0, hashed)` are in the hasher.
    hashed: u64,
    /// Bytes read a second time to hash them (gaps filled, the unread tail): what hashing
    /// cost beyond libavformat's own reads.
    reread: u64,
    scratch: Vec<u8>,
    error: Option<std::io::Error>,
}

impl State {
    /// Feeds the hasher with `data`, read at `at`, as far as it continues the prefix.
    fn absorb(&mut self, at: u64, data: &[u8]) -> std::io::Result<()> {
        if self.hasher.is_none() {
            return Ok(());
        }
        let end = at + data.len() as u64;
        if at > self.hashed && at - self.hashed <= GAP_FILL {
            self.fill(at)?;
        }
        if let Some(h) = self.hasher.as_mut() {
            if at <= self.hashed && self.hashed < end {
                h.update(&data[(self.hashed - at) as usize..]);
                self.hashed = end;
            }
        }
        Ok(())
    }

    /// Hashes the file's bytes from the prefix's end up to `until` by reading them.
    fn fill(&mut self, until: u64) -> std::io::Result<()> {
        let Some(h) = self.hasher.as_mut() else {
            return Ok(());
        };
        self.scratch.resize(BUFFER, 0);
        while self.hashed < until {
            let want = (until - self.hashed).min(BUFFER as u64) as usize;
            let n = self.file.read_at(&mut self.scratch[..want], self.hashed)?;
            if n == 0 {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::UnexpectedEof,
                    "the file became shorter while it was read",
                ));
            }
            h.update(&self.scratch[..n]);
            self.hashed += n as u64;
            self.reread += n as u64;
        }
        Ok(())
    }
}

unsafe extern "C" fn read_packet(opaque: *mut c_void, buf: *mut u8, size: c_int) -> c_int {
    // SAFETY: `opaque` is the `State` boxed by `HashedFile`, which outlives the context, and
    // libavformat calls back from one thread at a time; `buf` holds `size` bytes.
    let state = unsafe { &mut *(opaque as *mut State) };
    let Ok(len) = usize::try_from(size) else {
        return ff::ffi::AVERROR(errno::EINVAL);
    };
    let out = unsafe { std::slice::from_raw_parts_mut(buf, len) };
    let n = loop {
        match state.file.read_at(out, state.pos) {
            Ok(n) => break n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => {
                let code = e.raw_os_error().unwrap_or(errno::EIO);
                state.error = Some(e);
                return ff::ffi::AVERROR(code);
            }
        }
    };
    if n == 0 {
        return ff::ffi::AVERROR_EOF;
    }
    let at = state.pos;
    state.pos += n as u64;
    if let Err(e) = state.absorb(at, &out[..n]) {
        let code = e.raw_os_error().unwrap_or(errno::EIO);
        state.error = Some(e);
        return ff::ffi::AVERROR(code);
    }
    n as c_int
}

unsafe extern "C" fn seek(opaque: *mut c_void, offset: i64, whence: c_int) -> i64 {
    // SAFETY: as in `read_packet`.
    let state = unsafe { &mut *(opaque as *mut State) };
    let whence = whence & !ff::ffi::AVSEEK_FORCE;
    if whence == ff::ffi::AVSEEK_SIZE {
        return state.size as i64;
    }
    let base = match whence {
        libc_seek::SET => 0,
        libc_seek::CUR => state.pos as i64,
        libc_seek::END => state.size as i64,
        _ => return i64::from(ff::ffi::AVERROR(errno::EINVAL)),
    };
    match base.checked_add(offset) {
        Some(p) if p >= 0 => {
            state.pos = p as u64;
            p
        }
        _ => i64::from(ff::ffi::AVERROR(errno::EINVAL)),
    }
}

/// `whence` values of lseek(2), as libavformat passes them.
mod libc_seek {
    pub const SET: i32 = 0;
    pub const CUR: i32 = 1;
    pub const END: i32 = 2;
}

/// An open file and the `AVIOContext` libavformat reads it through.
pub(crate) struct HashedFile {
    path: PathBuf,
    avio: *mut ff::ffi::AVIOContext,
    state: Box<State>,
}

// SAFETY: the context and its state belong to this value alone and are used only by the
// thread that owns the demuxer holding it.
unsafe impl Send for HashedFile {}

fn input_err(path: &Path, message: impl Into<String>) -> VideoError {
    VideoError::Input {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

impl HashedFile {
    /// Opens `path` for libavformat, hashing what it reads when `hash` is set.
    pub(crate) fn open(path: &Path, hash: bool) -> Result<HashedFile, VideoError> {
        let file = File::open(path).map_err(|e| input_err(path, format!("cannot read: {e}")))?;
        let size = file
            .metadata()
            .map_err(|e| input_err(path, format!("cannot read: {e}")))?
            .len();
        let mut state = Box::new(State {
            file,
            size,
            pos: 0,
            hasher: hash.then(Sha256::new),
            hashed: 0,
            reread: 0,
            scratch: Vec::new(),
            error: None,
        });
        // SAFETY: a buffer from av_malloc, owned by the context from here on (libavformat
        // may replace it; `Drop` frees whichever it holds).
        let avio = unsafe {
            let buffer = ff::ffi::av_malloc(BUFFER) as *mut u8;
            if buffer.is_null() {
                return Err(VideoError::Library(
                    "out of memory for a read buffer".into(),
                ));
            }
            let opaque = &mut *state as *mut State as *mut c_void;
            let avio = ff::ffi::avio_alloc_context(
                buffer,
                BUFFER as c_int,
                0,
                opaque,
                Some(read_packet),
                None,
                Some(seek),
            );
            if avio.is_null() {
                ff::ffi::av_free(buffer as *mut c_void);
                return Err(VideoError::Library(
                    "out of memory for a read context".into(),
                ));
            }
            avio
        };
        Ok(HashedFile {
            path: path.to_path_buf(),
            avio,
            state,
        })
    }

    /// Opens the container through this file (`avformat_open_input` with our context) and
    /// reads its stream information. The returned input must be dropped before `self`.
    pub(crate) fn input(&mut self) -> Result<ff::format::context::Input, ff::Error> {
        let url = CString::new(self.path.to_string_lossy().as_bytes())
            .unwrap_or_else(|_| CString::from(c"video"));
        // SAFETY: a fresh context whose `pb` is our context, flagged as the caller's own so
        // libavformat never closes it; on failure `avformat_open_input` frees the format
        // context (not `pb`), and the stream-info failure path closes it here.
        unsafe {
            let mut ctx = ff::ffi::avformat_alloc_context();
            if ctx.is_null() {
                return Err(ff::Error::Other {
                    errno: errno::ENOMEM,
                });
            }
            (*ctx).pb = self.avio;
            (*ctx).flags |= ff::ffi::AVFMT_FLAG_CUSTOM_IO;
            let ret =
                ff::ffi::avformat_open_input(&mut ctx, url.as_ptr(), ptr::null(), ptr::null_mut());
            if ret < 0 {
                return Err(ff::Error::from(ret));
            }
            let ret = ff::ffi::avformat_find_stream_info(ctx, ptr::null_mut());
            if ret < 0 {
                ff::ffi::avformat_close_input(&mut ctx);
                return Err(ff::Error::from(ret));
            }
            Ok(ff::format::context::Input::wrap(ctx))
        }
    }

    /// The file's sha256 (hex): hashes what libavformat never read, then the digest. `None`
    /// when the file was opened without hashing.
    pub(crate) fn finish(&mut self) -> Result<Option<String>, VideoError> {
        if let Some(e) = self.state.error.take() {
            return Err(input_err(&self.path, format!("cannot read: {e}")));
        }
        let size = self.state.size;
        self.state
            .fill(size)
            .map_err(|e| input_err(&self.path, format!("cannot read: {e}")))?;
        Ok(self.state.hasher.take().map(|h| hex::encode(h.finalize())))
    }

    /// Bytes read a second time for the hash (gaps libavformat jumped, the unread tail).
    pub(crate) fn reread(&self) -> u64 {
        self.state.reread
    }
}

impl Drop for HashedFile {
    fn drop(&mut self) {
        // SAFETY: the input that used the context was dropped first (field order in
        // `Demuxer`); the buffer is whichever libavformat holds now.
        unsafe {
            ff::ffi::av_freep(&mut (*self.avio).buffer as *mut *mut u8 as *mut c_void);
            ff::ffi::avio_context_free(&mut self.avio);
        }
    }
}
