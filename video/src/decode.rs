//! Deterministic decoding, group of pictures by group of pictures.
//!
//! Why per GOP on one thread each: libavcodec's frame threads already give identical
//! pictures for H.264, but a single-threaded decoder per group makes that a property of the
//! design rather than of one decoder's implementation, and it parallelises over groups with
//! no shared state. A group starts at an IDR picture (H.264) or an IDR/BLA picture (H.265):
//! those reset every reference, so a fresh decoder there yields exactly what a decoder
//! running from the start of the file yields. (A CRA picture does not: its RASL pictures
//! reference the group before, so CRA starts no group.)
//!
//! Pictures are converted to BGR24 with libswscale's bicubic flags, which is what
//! `ffmpeg -i SRC -f rawvideo -pix_fmt bgr24` does; the tests compare the two frame by
//! frame by hash.

use crate::{ff, init, nal, AccessUnit, Codec, VideoError};
use std::collections::{BTreeMap, BTreeSet};

/// One picture of a group, in presentation order, or why it did not decode.
#[derive(Debug, Clone)]
pub struct DecodedFrame {
    pub pts_ns: u64,
    /// Decode-order index of the access unit (as in [`AccessUnit::index`]).
    pub index: u64,
    pub width: u32,
    pub height: u32,
    /// Tightly packed BGR24 rows, or the reason the picture is missing or damaged.
    pub bgr: Result<Vec<u8>, String>,
}

/// The decoder's name and version, for a run's provenance: "libavcodec 59.37.100 (h264)".
pub fn decoder_version(codec: Codec) -> String {
    let v = ff::codec::version();
    format!(
        "libavcodec {}.{}.{} ({})",
        v >> 16,
        (v >> 8) & 0xff,
        v & 0xff,
        match codec {
            Codec::H264 => "h264",
            Codec::H265 => "hevc",
        }
    )
}

/// Whether a group of pictures starts at this access unit (see the module docs).
pub fn starts_group(codec: Codec, data: &[u8]) -> bool {
    nal::units(data)
        .into_iter()
        .filter_map(|u| nal::unit_type(codec, u))
        .any(|t| match codec {
            Codec::H264 => t == 5,
            Codec::H265 => (16..=20).contains(&t),
        })
}

/// Decodes one group with a fresh single-threaded decoder. Every unit gets exactly one
/// entry: its picture, or the reason it has none (a corrupt NAL unit, a missing reference).
/// The same as pushing the units through a [`GroupDecoder`] and finishing it.
pub fn decode_gop(codec: Codec, units: &[AccessUnit]) -> Result<Vec<DecodedFrame>, VideoError> {
    let mut group = GroupDecoder::new(codec)?;
    let mut out = Vec::with_capacity(units.len());
    for unit in units {
        out.extend(group.push(unit.index, unit.pts_ns, &unit.data));
    }
    out.extend(group.finish());
    Ok(out)
}

/// One picture of a group, ready in presentation order and still in the decoder's own
/// format (a frame of libavcodec's buffer pool, so holding it costs no fresh memory), or why
/// it has none. [`BgrConverter::write`] puts it, as BGR24, into a buffer of the caller's.
pub struct Picture {
    pub pts_ns: u64,
    /// Decode-order index of the access unit (as in [`AccessUnit::index`]).
    pub index: u64,
    yuv: Result<ff::frame::Video, String>,
}

impl Picture {
    /// The picture's (width, height), or None when it did not decode.
    pub fn size(&self) -> Option<(u32, u32)> {
        self.yuv.as_ref().ok().map(|p| (p.width(), p.height()))
    }

    /// Why the picture is missing or damaged, if it is.
    pub fn failure(&self) -> Option<&str> {
        self.yuv.as_ref().err().map(String::as_str)
    }

    /// The bytes of memory the picture's planes hold (0 when it did not decode).
    pub fn held_bytes(&self) -> usize {
        let Ok(p) = self.yuv.as_ref() else { return 0 };
        (0..p.planes())
            .map(|i| p.stride(i) * p.plane_height(i) as usize)
            .sum()
    }
}

/// BGR24 conversion into the caller's buffers, with libswscale's bicubic flags and the
/// picture's own colour matrix (what `ffmpeg -pix_fmt bgr24` does). One per worker: its
/// libswscale context is kept while pictures keep their format and size.
#[derive(Default)]
pub struct BgrConverter {
    scaler: Option<Scaler>,
}

impl BgrConverter {
    pub fn new() -> BgrConverter {
        BgrConverter::default()
    }

    /// Writes `picture` as tightly packed BGR24 rows into `dst`, which must hold exactly
    /// width × height × 3 bytes; the error says why not (or why the picture has none).
    /// Writing into a reused buffer is what keeps a replay off fresh 6 MB allocations (a
    /// page fault per 4 KiB) at every 1080p picture.
    pub fn write(&mut self, picture: &Picture, dst: &mut [u8]) -> Result<(), String> {
        let yuv = picture.yuv.as_ref().map_err(Clone::clone)?;
        write_bgr(&mut self.scaler, yuv, dst)
    }

    /// The (width, height) of the last picture converted ((0, 0) before any).
    fn size(&self) -> (u32, u32) {
        self.scaler.as_ref().map_or((0, 0), |s| (s.width, s.height))
    }

    /// The picture as a fresh BGR24 buffer.
    fn fresh_bgr(&mut self, picture: &Picture) -> Result<Vec<u8>, String> {
        let (w, h) = picture.size().unwrap_or((0, 0));
        let mut out = vec![0u8; w as usize * h as usize * 3];
        self.write(picture, &mut out)?;
        Ok(out)
    }

    /// The picture as a [`DecodedFrame`] (a fresh buffer; the live monitor's path).
    pub fn decoded(&mut self, picture: Picture) -> DecodedFrame {
        let bgr = self.fresh_bgr(&picture);
        let (width, height) = self.size();
        DecodedFrame {
            pts_ns: picture.pts_ns,
            index: picture.index,
            width,
            height,
            bgr,
        }
    }
}

/// One group of pictures decoded as its access units come (a live camera): each push gives
/// back the pictures that are ready, in presentation order, and [`finish`](Self::finish)
/// the rest. A picture is ready once every unit before it in presentation order has been
/// given out, so the pictures, their order and their failures are exactly those of
/// [`decode_gop`] over the same units, whatever the pushes are.
pub struct GroupDecoder {
    decoder: ff::decoder::Video,
    failures: BTreeMap<u64, String>,
    pictures: BTreeMap<i64, ff::frame::Video>,
    /// Units pushed and not yet given out, by (presentation time, decode index).
    waiting: BTreeSet<(u64, u64)>,
    converter: BgrConverter,
}

impl GroupDecoder {
    /// A fresh single-threaded decoder for a group starting now.
    pub fn new(codec: Codec) -> Result<GroupDecoder, VideoError> {
        init()?;
        Ok(GroupDecoder {
            decoder: open_decoder(codec)?,
            failures: BTreeMap::new(),
            pictures: BTreeMap::new(),
            waiting: BTreeSet::new(),
            converter: BgrConverter::new(),
        })
    }

    /// Decodes the unit with decode index `index` and presentation time `pts_ns`; the
    /// pictures now ready, converted to fresh BGR24 buffers.
    pub fn push(&mut self, index: u64, pts_ns: u64, data: &[u8]) -> Vec<DecodedFrame> {
        let ready = self.push_pictures(index, pts_ns, data);
        ready
            .into_iter()
            .map(|p| self.converter.decoded(p))
            .collect()
    }

    /// Ends the group: the decoder gives back the pictures it held for reordering, and
    /// every unit still waiting gets its picture or the reason it has none.
    pub fn finish(mut self) -> Vec<DecodedFrame> {
        let mut converter = std::mem::take(&mut self.converter);
        let ready = self.finish_pictures();
        ready.into_iter().map(|p| converter.decoded(p)).collect()
    }

    /// As [`push`](Self::push), the pictures left in the decoder's format for the caller to
    /// convert into its own buffers ([`BgrConverter::write`]).
    pub fn push_pictures(&mut self, index: u64, pts_ns: u64, data: &[u8]) -> Vec<Picture> {
        let mut packet = ff::Packet::copy(data);
        packet.set_pts(Some(pts_ns as i64));
        packet.set_dts(None);
        if let Err(e) = self.decoder.send_packet(&packet) {
            self.failures
                .insert(index, format!("the decoder rejects it: {e}"));
        }
        receive(&mut self.decoder, &mut self.pictures);
        self.waiting.insert((pts_ns, index));
        self.ready(false)
    }

    /// As [`finish`](Self::finish), the pictures left in the decoder's format.
    pub fn finish_pictures(mut self) -> Vec<Picture> {
        let _ = self.decoder.send_eof();
        receive(&mut self.decoder, &mut self.pictures);
        self.ready(true)
    }

    /// The waiting units from the first in presentation order on, while each has its
    /// picture or failure (at the end, all of them).
    fn ready(&mut self, end: bool) -> Vec<Picture> {
        let mut out = Vec::new();
        while let Some(&(pts_ns, index)) = self.waiting.first() {
            let known =
                self.failures.contains_key(&index) || self.pictures.contains_key(&(pts_ns as i64));
            if !known && !end {
                break;
            }
            self.waiting.pop_first();
            let yuv = match (
                self.failures.remove(&index),
                self.pictures.remove(&(pts_ns as i64)),
            ) {
                (Some(why), _) => Err(why),
                (None, None) => Err(
                    "the decoder returned no picture for it (a damaged or missing reference)"
                        .into(),
                ),
                (None, Some(p)) => damaged(&p).map_or(Ok(p), Err),
            };
            out.push(Picture { pts_ns, index, yuv });
        }
        out
    }
}

/// A camera's stream decoded as it comes: a new [`GroupDecoder`] at each unit that starts a
/// group ([`starts_group`]), decode indices counted from 0, so the pictures are exactly
/// those the offline reader gets from [`decode_gop`] over the same units.
pub struct StreamDecoder {
    codec: Codec,
    group: Option<GroupDecoder>,
    next_index: u64,
}

impl StreamDecoder {
    pub fn new(codec: Codec) -> StreamDecoder {
        StreamDecoder {
            codec,
            group: None,
            next_index: 0,
        }
    }

    /// Pushes one Annex B access unit: the pictures now ready, in presentation order (a
    /// unit that starts a group first finishes the group before it).
    pub fn push(&mut self, pts_ns: u64, data: &[u8]) -> Result<Vec<DecodedFrame>, VideoError> {
        let mut out = Vec::new();
        if starts_group(self.codec, data) {
            out.extend(self.finish());
        }
        let group = match self.group.take() {
            Some(g) => g,
            None => GroupDecoder::new(self.codec)?,
        };
        let group = self.group.insert(group);
        out.extend(group.push(self.next_index, pts_ns, data));
        self.next_index += 1;
        Ok(out)
    }

    /// Ends the open group (the end of the stream or of a segment): its last pictures.
    pub fn finish(&mut self) -> Vec<DecodedFrame> {
        self.group
            .take()
            .map(GroupDecoder::finish)
            .unwrap_or_default()
    }

    /// Whether a group is open (units pushed since the last finish).
    pub fn is_open(&self) -> bool {
        self.group.is_some()
    }
}

/// Decodes groups on `pool`, `in_flight` at a time, and hands each group's pictures to
/// `sink` in stream order. Memory: at most `in_flight` groups of pictures at once.
pub fn decode_gops<I, F>(
    codec: Codec,
    groups: I,
    pool: &rayon::ThreadPool,
    in_flight: usize,
    mut sink: F,
) -> Result<(), VideoError>
where
    I: IntoIterator<Item = Vec<AccessUnit>>,
    F: FnMut(Vec<DecodedFrame>) -> Result<(), VideoError>,
{
    use rayon::prelude::*;
    let mut groups = groups.into_iter();
    loop {
        let batch: Vec<Vec<AccessUnit>> = groups.by_ref().take(in_flight.max(1)).collect();
        if batch.is_empty() {
            return Ok(());
        }
        let decoded: Vec<Result<Vec<DecodedFrame>, VideoError>> =
            pool.install(|| batch.par_iter().map(|g| decode_gop(codec, g)).collect());
        for group in decoded {
            sink(group?)?;
        }
    }
}

fn open_decoder(codec: Codec) -> Result<ff::decoder::Video, VideoError> {
    let found = ff::decoder::find(codec.id()).ok_or_else(|| {
        VideoError::Library(format!("this libavcodec has no {} decoder", codec.format()))
    })?;
    let mut ctx = ff::codec::context::Context::new_with_codec(found);
    // SAFETY: the context is not open yet; libavcodec calls the allocator with its own
    // valid pointers from then on.
    unsafe {
        (*ctx.as_mut_ptr()).get_buffer2 = Some(crate::buffers::shared_buffer);
    }
    ctx.set_threading(ff::threading::Config {
        kind: ff::threading::Type::None,
        count: 1,
        ..Default::default()
    });
    ctx.decoder().video().map_err(|e| {
        VideoError::Library(format!("cannot open the {} decoder: {e}", codec.format()))
    })
}

fn receive(decoder: &mut ff::decoder::Video, pictures: &mut BTreeMap<i64, ff::frame::Video>) {
    loop {
        let mut frame = ff::frame::Video::empty();
        if decoder.receive_frame(&mut frame).is_err() {
            return;
        }
        if let Some(pts) = frame.pts().or(frame.timestamp()) {
            pictures.insert(pts, frame);
        }
    }
}

/// Why a picture the decoder returned cannot be trusted, if it cannot: libavcodec marks
/// pictures it concealed errors in, or that follow a damaged reference.
fn damaged(picture: &ff::frame::Video) -> Option<String> {
    // SAFETY: reading two plain fields of a frame the decoder filled.
    let (flags, errors) = unsafe {
        let raw = &*picture.as_ptr();
        (raw.flags, raw.decode_error_flags)
    };
    if errors != 0 || flags & ff::ffi::AV_FRAME_FLAG_CORRUPT != 0 {
        return Some(format!(
            "it decodes with errors (corrupt NAL units; libavcodec error flags {errors:#x}); the picture is concealed, not the camera's"
        ));
    }
    None
}

struct Scaler {
    ctx: ff::software::scaling::Context,
    format: ff::format::Pixel,
    width: u32,
    height: u32,
    /// The picture's colour matrix and range the conversion was set up for.
    colour: (i32, i32),
    out: ff::frame::Video,
}

/// The picture's colour matrix (AVColorSpace) and range (AVColorRange), as numbers.
fn colour_of(picture: &ff::frame::Video) -> (i32, i32) {
    // SAFETY: reading two plain fields of a frame the decoder filled.
    unsafe {
        let raw = &*picture.as_ptr();
        (raw.colorspace as i32, raw.color_range as i32)
    }
}

/// Sets the conversion's YCbCr matrix and input range from the picture, as the ffmpeg CLI's
/// scale filter does (`in_color_matrix=auto`): a BT.709 camera converts with BT.709
/// coefficients, and a full-range picture as full range.
fn follow_colour(
    ctx: &mut ff::software::scaling::Context,
    (space, range): (i32, i32),
) -> Result<(), String> {
    // SAFETY: the context is valid; the tables are libswscale's own static ones.
    unsafe {
        let c = ctx.as_mut_ptr();
        let (mut inv, mut table) = (std::ptr::null_mut(), std::ptr::null_mut());
        let (mut src_full, mut dst_full, mut bright, mut contrast, mut sat) = (0, 0, 0, 0, 0);
        if ff::ffi::sws_getColorspaceDetails(
            c,
            &mut inv,
            &mut src_full,
            &mut table,
            &mut dst_full,
            &mut bright,
            &mut contrast,
            &mut sat,
        ) < 0
        {
            return Ok(());
        }
        let inv = ff::ffi::sws_getCoefficients(space);
        // AVCOL_RANGE_UNSPECIFIED = 0 keeps the format's own range; 2 is AVCOL_RANGE_JPEG.
        if range != 0 {
            src_full = i32::from(range == 2);
        }
        if ff::ffi::sws_setColorspaceDetails(
            c, inv, src_full, table, dst_full, bright, contrast, sat,
        ) < 0
        {
            return Err("libswscale refuses the picture's colour matrix".into());
        }
    }
    Ok(())
}

fn write_bgr(
    scaler: &mut Option<Scaler>,
    picture: &ff::frame::Video,
    dst: &mut [u8],
) -> Result<(), String> {
    let (format, width, height) = (picture.format(), picture.width(), picture.height());
    let colour = colour_of(picture);
    let fits = scaler.as_ref().is_some_and(|s| {
        (s.format, s.width, s.height, s.colour) == (format, width, height, colour)
    });
    if !fits {
        let ctx = ff::software::scaling::Context::get(
            format,
            width,
            height,
            ff::format::Pixel::BGR24,
            width,
            height,
            ff::software::scaling::Flags::BICUBIC,
        )
        .map_err(|e| format!("libswscale cannot convert {format:?} to BGR24: {e}"))?;
        let mut ctx = ctx;
        follow_colour(&mut ctx, colour)?;
        *scaler = Some(Scaler {
            ctx,
            format,
            width,
            height,
            colour,
            out: ff::frame::Video::empty(),
        });
    }
    let s = scaler.as_mut().ok_or("no scaler")?;
    let row = width as usize * 3;
    if dst.len() != row * height as usize {
        return Err(format!(
            "a buffer of {} bytes for a {width}x{height} BGR24 picture",
            dst.len()
        ));
    }
    // Straight into the caller's buffer where that is exactly the output frame libswscale
    // would have written (av_frame_get_buffer(…, 32) gives a row of 32-byte multiples its own
    // length, 32-aligned or better), so the bytes cannot differ; else through that frame.
    if row.is_multiple_of(32) && (dst.as_ptr() as usize).is_multiple_of(64) {
        let planes = [
            dst.as_mut_ptr(),
            std::ptr::null_mut(),
            std::ptr::null_mut(),
            std::ptr::null_mut(),
        ];
        let strides = [row as i32, 0, 0, 0];
        // SAFETY: the context converts `width`x`height` pictures of this format (checked
        // above); the input planes are the decoder's; the output is `height` rows of `row`
        // bytes, exactly `dst`, and a width of a multiple of 32 pixels leaves libswscale's
        // vector loops no tail to overrun.
        let done = unsafe {
            let raw = &*picture.as_ptr();
            ff::ffi::sws_scale(
                s.ctx.as_mut_ptr(),
                raw.data.as_ptr() as *const *const u8,
                raw.linesize.as_ptr(),
                0,
                height as i32,
                planes.as_ptr(),
                strides.as_ptr(),
            )
        };
        if done != height as i32 {
            return Err(format!("libswscale fails on it ({done} of {height} rows)"));
        }
        return Ok(());
    }
    s.ctx
        .run(picture, &mut s.out)
        .map_err(|e| format!("libswscale fails on it: {e}"))?;
    let stride = s.out.stride(0);
    let plane = s.out.data(0);
    for (y, out) in dst.chunks_exact_mut(row).enumerate() {
        out.copy_from_slice(&plane[y * stride..y * stride + row]);
    }
    Ok(())
}
