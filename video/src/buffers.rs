//! Picture buffers shared by every decoder of the process, in place of each decoder's own.
//!
//! Why: a group of pictures gets a fresh decoder (see [`crate::decode`]), and libavcodec's
//! default allocator keeps a buffer pool per decoder. Pictures that outlive their group (the
//! session reader hands them on unconverted, and decodes ahead) then cost fresh memory for
//! every group: a page fault and a zeroed page per 4 KiB, which was an eighth of a two-thread
//! replay's decode (docs/decisions.md, "Replay: pictures leave the decoder as they are").
//! Here a buffer, once freed, goes back to a pool that lives as long as the process and
//! serves the next decoder. The pools keep as many buffers as were ever in use at once,
//! which the session reader bounds.
//!
//! The layout (line sizes, plane sizes, padding, zeroed fresh buffers) is computed exactly
//! as libavcodec's default `get_buffer2` computes it, so what a decoder writes is the same.

use crate::ff::ffi;
use std::collections::BTreeMap;
use std::ffi::c_int;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// The padding libavcodec adds to each plane's buffer (`16 + STRIDE_ALIGN - 1`, with the
/// largest STRIDE_ALIGN any build uses).
const PADDING: usize = 16 + 64 - 1;

/// A pool of libavutil's own (thread-safe; never freed, so the pointer stays valid).
struct SharedPool(*mut ffi::AVBufferPool);

// SAFETY: av_buffer_pool_get and the buffers' release are thread-safe in libavutil; the
// pointer itself is never freed or written.
unsafe impl Send for SharedPool {}

/// The process's pools, by buffer size.
static POOLS: Mutex<BTreeMap<usize, SharedPool>> = Mutex::new(BTreeMap::new());

/// Buffers the pools have allocated (each kept and reused since).
static MADE: AtomicUsize = AtomicUsize::new(0);

/// How many picture buffers the process has allocated so far: each plane of a picture is
/// one, and a buffer freed goes back to its pool, so this grows only with the number of
/// planes in use at once.
pub fn buffers_made() -> usize {
    MADE.load(Ordering::Relaxed)
}

/// A fresh zeroed buffer for a pool, counted.
unsafe extern "C" fn fresh_buffer(size: usize) -> *mut ffi::AVBufferRef {
    MADE.fetch_add(1, Ordering::Relaxed);
    ffi::av_buffer_allocz(size)
}

/// The pool of buffers of `size` bytes, made at its first use.
fn pool_of(size: usize) -> Option<*mut ffi::AVBufferPool> {
    let mut pools = POOLS.lock().ok()?;
    if let Some(p) = pools.get(&size) {
        return Some(p.0);
    }
    // SAFETY: a new pool whose fresh buffers are zeroed, as libavcodec's own are.
    let pool = unsafe { ffi::av_buffer_pool_init(size, Some(fresh_buffer)) };
    if pool.is_null() {
        return None;
    }
    pools.insert(size, SharedPool(pool));
    Some(pool)
}

/// Line sizes and plane sizes of a picture of the decoder's format and the frame's size, as
/// libavcodec's default allocator lays them out (`update_frame_pool` in decode.c).
///
/// # Safety
/// `ctx` and `frame` are the valid pointers libavcodec passes to `get_buffer2`.
unsafe fn layout(
    ctx: *mut ffi::AVCodecContext,
    frame: *const ffi::AVFrame,
) -> Option<([c_int; 4], [usize; 4])> {
    let (mut w, mut h) = ((*frame).width, (*frame).height);
    let mut align = [0 as c_int; ffi::AV_NUM_DATA_POINTERS as usize];
    ffi::avcodec_align_dimensions2(ctx, &mut w, &mut h, align.as_mut_ptr());
    let mut linesize = [0 as c_int; 4];
    loop {
        if w <= 0 || ffi::av_image_fill_linesizes(linesize.as_mut_ptr(), (*ctx).pix_fmt, w) < 0 {
            return None;
        }
        // The next try doubles w's lowest set bit, as libavcodec does.
        w += w & !(w - 1);
        let unaligned = (0..4).any(|i| align[i] > 0 && linesize[i] % align[i] != 0);
        if !unaligned {
            break;
        }
    }
    let lines = linesize.map(|l| l as isize);
    let mut sizes = [0usize; 4];
    if ffi::av_image_fill_plane_sizes(sizes.as_mut_ptr(), (*ctx).pix_fmt, h, lines.as_ptr()) < 0 {
        return None;
    }
    Some((linesize, sizes))
}

/// libavcodec's `get_buffer2` for video decoders: the frame's planes from the shared pools
/// (anything else, or a layout this cannot make, goes to libavcodec's default).
///
/// # Safety
/// Called by libavcodec only, with its own valid pointers.
pub(crate) unsafe extern "C" fn shared_buffer(
    ctx: *mut ffi::AVCodecContext,
    frame: *mut ffi::AVFrame,
    flags: c_int,
) -> c_int {
    let video = (*ctx).codec_type == ffi::AVMediaType::AVMEDIA_TYPE_VIDEO;
    let laid = if video { layout(ctx, frame) } else { None };
    let Some((linesize, sizes)) = laid else {
        return ffi::avcodec_default_get_buffer2(ctx, frame, flags);
    };
    let f = &mut *frame;
    for i in 0..4 {
        if sizes[i] == 0 {
            break;
        }
        let buf = match pool_of(sizes[i] + PADDING) {
            Some(pool) => ffi::av_buffer_pool_get(pool),
            None => std::ptr::null_mut(),
        };
        if buf.is_null() {
            for b in f.buf.iter_mut() {
                ffi::av_buffer_unref(b);
            }
            f.data = [std::ptr::null_mut(); ffi::AV_NUM_DATA_POINTERS as usize];
            return ffi::AVERROR(crate::ff::util::error::ENOMEM);
        }
        f.buf[i] = buf;
        f.data[i] = (*buf).data;
        f.linesize[i] = linesize[i];
    }
    f.extended_data = f.data.as_mut_ptr();
    0
}
