//! Demuxing: a container's video stream into access units in decode order, Annex B for
//! H.264/H.265 (through libavcodec's own mp4toannexb filters) and byte for byte for MJPEG,
//! with the stream's parameters and the checks that make an archive trustworthy
//! (timestamps that only go forward, parameters that do not change, a decoder that can
//! replay the pixel format, a truncated file reported frame by frame).

use crate::hashed_io::HashedFile;
use crate::{ff, init, nal, ticks_to_ns, Codec, VideoError};
use ff::packet::Mut as _;
use std::collections::VecDeque;
use std::path::{Path, PathBuf};

/// What ingest was asked to do with a video's bitstream (`--video`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Policy {
    /// Keep H.264/H.265 and MJPEG as recorded, re-encode anything else.
    Auto,
    /// Keep the bitstream; refuse a codec that cannot be kept.
    Passthrough,
    /// Decode and re-encode every frame as JPEG.
    Reencode,
}

/// How a stream is archived.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stored {
    /// Annex B access units on `/cam/<camera>/video` (foxglove.CompressedVideo).
    Video(Codec),
    /// Each JPEG as recorded on `/cam/<camera>/image` (foxglove.CompressedImage).
    Mjpeg,
    /// Decoded and re-encoded as JPEG (the codec cannot be kept, or `--video reencode`).
    Reencoded,
}

impl Stored {
    pub fn name(self) -> &'static str {
        match self {
            Stored::Video(_) => "passthrough",
            Stored::Mjpeg => "mjpeg-passthrough",
            Stored::Reencoded => "reencoded",
        }
    }
}

/// A video stream's parameters, as recorded in the session.
#[derive(Debug, Clone)]
pub struct StreamInfo {
    /// libavformat's name for the container ("mov,mp4,m4a,3gp,3g2,mj2", "matroska,webm", "mpegts").
    pub container: String,
    pub codec_name: String,
    pub stored: Stored,
    pub profile: String,
    pub pixel_format: String,
    pub bit_depth: u32,
    /// "4:2:0", "4:2:2", "4:4:4" or "4:0:0".
    pub chroma: String,
    pub width: u32,
    pub height: u32,
    pub time_base: (i32, i32),
    pub frame_rate: (i32, i32),
    /// Frames the container's index announces (MP4/MOV, Matroska with an index), if any.
    pub frames: Option<u64>,
    /// The codecs of the audio tracks, which are not archived.
    pub audio: Vec<String>,
}

/// One access unit (one picture) in decode order.
#[derive(Debug, Clone)]
pub struct AccessUnit {
    /// Position in decode order, from 0.
    pub index: u64,
    /// Presentation time since the stream's first presentation time, nanoseconds.
    pub pts_ns: u64,
    pub keyframe: bool,
    /// Annex B for H.264/H.265, the JPEG for MJPEG.
    pub data: Vec<u8>,
}

/// A video file opened for passthrough.
pub struct Demuxer {
    path: PathBuf,
    /// Declared before `file`, so it is closed before the read context it uses is freed.
    input: ff::format::context::Input,
    file: HashedFile,
    stream_index: usize,
    info: StreamInfo,
    start_ticks: i64,
    bsf: Option<Bsf>,
    last_dts: Option<i64>,
    first_parameter_sets: Option<Vec<u8>>,
    seen_keyframe: bool,
    index: u64,
    ready: VecDeque<AccessUnit>,
    done: bool,
    truncation: Option<String>,
    skipped_leading: u64,
}

fn input_err(path: &Path, message: impl Into<String>) -> VideoError {
    VideoError::Input {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

impl Demuxer {
    /// Opens `path`, finds its video stream and decides how it is stored under `policy`.
    /// Errors: a file libavformat cannot open (a truncated MP4 without its `moov` box
    /// included), no video stream, a codec `--video passthrough` cannot keep, a pixel format
    /// the decoder cannot replay deterministically (10-bit, 4:2:2, 4:4:4).
    pub fn open(path: &Path, policy: Policy) -> Result<Demuxer, VideoError> {
        Self::open_with(path, policy, false)
    }

    /// As `open`, and hashes the file from the bytes libavformat reads, so its sha256
    /// (`sha256` once the stream is read) costs no second read of the file.
    pub fn open_hashing(path: &Path, policy: Policy) -> Result<Demuxer, VideoError> {
        Self::open_with(path, policy, true)
    }

    fn open_with(path: &Path, policy: Policy, hash: bool) -> Result<Demuxer, VideoError> {
        init()?;
        let mut file = HashedFile::open(path, hash)?;
        let input = file.input().map_err(|e| open_error(path, e))?;
        let stream = input
            .streams()
            .best(ff::media::Type::Video)
            .ok_or_else(|| VideoError::NotVideo {
                path: path.to_path_buf(),
                message: "has no video stream".into(),
            })?;
        let stream_index = stream.index();
        let info = stream_info(&input, &stream);
        let start_ticks = stream.start_time();
        let start_ticks = if start_ticks == ff::ffi::AV_NOPTS_VALUE {
            0
        } else {
            start_ticks
        };
        let info = decide(path, info, policy)?;
        let bsf = match info.stored {
            Stored::Video(codec) => {
                Some(Bsf::new(codec, &stream.parameters(), stream.time_base())?)
            }
            _ => None,
        };
        Ok(Demuxer {
            path: path.to_path_buf(),
            input,
            file,
            stream_index,
            info,
            start_ticks,
            bsf,
            last_dts: None,
            first_parameter_sets: None,
            seen_keyframe: false,
            index: 0,
            ready: VecDeque::new(),
            done: false,
            truncation: None,
            skipped_leading: 0,
        })
    }

    pub fn info(&self) -> &StreamInfo {
        &self.info
    }

    /// What a truncated file lost, once the last unit has been read: "the data ends after
    /// frame N of M ...". `None` for a complete file.
    pub fn truncation(&self) -> Option<&str> {
        self.truncation.as_deref()
    }

    /// The file's sha256 (hex) when it was opened with `open_hashing`: what libavformat read
    /// of it, and whatever it did not read (read now). Asked once, after the last unit.
    pub fn sha256(&mut self) -> Result<Option<String>, VideoError> {
        self.file.finish()
    }

    /// Bytes of the file read a second time for its hash (regions libavformat jumped over).
    pub fn reread_bytes(&self) -> u64 {
        self.file.reread()
    }

    /// Units before the first keyframe, which cannot be decoded and are dropped (as
    /// `ffmpeg -c copy` drops them).
    pub fn skipped_leading(&self) -> u64 {
        self.skipped_leading
    }

    /// The next access unit in decode order, `None` at the end of the stream.
    pub fn next_unit(&mut self) -> Option<Result<AccessUnit, VideoError>> {
        loop {
            if let Some(unit) = self.ready.pop_front() {
                return Some(self.check(unit));
            }
            if self.done {
                return None;
            }
            if let Err(e) = self.read_packet() {
                self.done = true;
                return Some(Err(e));
            }
        }
    }

    fn read_packet(&mut self) -> Result<(), VideoError> {
        let mut packet = ff::Packet::empty();
        match packet.read(&mut self.input) {
            Ok(()) => {}
            Err(ff::Error::Eof) => return self.finish(),
            Err(e) => {
                self.note_truncation(&format!("{e}"));
                return self.finish();
            }
        }
        if packet.stream() != self.stream_index {
            return Ok(());
        }
        let mp4 = self.info.container.starts_with("mov");
        if packet.size() == 0 || (mp4 && packet.is_corrupt()) {
            // MP4 marks a sample it could read only part of: the data ends mid-frame. (Other
            // containers mark damage such as an MPEG-TS continuity error, which replay's
            // decoder reports frame by frame.)
            self.note_truncation("the last packet is incomplete");
            return self.finish();
        }
        if !self.seen_keyframe && !packet.is_key() {
            self.skipped_leading += 1;
            return Ok(());
        }
        self.seen_keyframe = true;
        self.check_dts(&packet)?;
        match &mut self.bsf {
            Some(bsf) => {
                let out = bsf.filter(Some(packet)).map_err(|m| self.packet_err(&m))?;
                for p in out {
                    let unit = self.unit(&p)?;
                    self.ready.push_back(unit);
                }
            }
            None => {
                let unit = self.unit(&packet)?;
                self.ready.push_back(unit);
            }
        }
        Ok(())
    }

    /// Drains the filter at the end of the stream.
    fn finish(&mut self) -> Result<(), VideoError> {
        self.done = true;
        if let Some(bsf) = &mut self.bsf {
            let out = bsf.filter(None).map_err(|m| self.packet_err(&m))?;
            for p in out {
                let unit = self.unit(&p)?;
                self.ready.push_back(unit);
            }
        }
        Ok(())
    }

    fn note_truncation(&mut self, why: &str) {
        let read = self.index + self.ready.len() as u64 + self.skipped_leading;
        self.truncation = Some(match self.info.frames {
            Some(n) if n > read => format!(
                "the data ends after {read} of the {n} frames its index lists ({why}): the file is truncated; the {read} complete frames are archived, frames {read} to {} are missing",
                n - 1
            ),
            _ => format!("reading stopped after {read} frames: {why}"),
        });
    }

    fn packet_err(&self, message: &str) -> VideoError {
        input_err(
            &self.path,
            format!("video packet {}: {message}", self.index),
        )
    }

    /// Decode times must increase, and so must keyframes' presentation times (Matroska
    /// stores presentation times only, so there only the keyframes can be checked).
    fn check_dts(&mut self, packet: &ff::Packet) -> Result<(), VideoError> {
        let matroska = self.info.container.starts_with("matroska");
        let stamp = if matroska {
            packet.pts().filter(|_| packet.is_key())
        } else {
            packet.dts()
        };
        let Some(dts) = stamp else {
            return Ok(());
        };
        if let Some(last) = self.last_dts {
            if dts <= last {
                let tb = self.info.time_base;
                return Err(self.packet_err(&format!(
                    "its {} time {:.6} s is not after the previous packet's {:.6} s: the timestamps go backwards (two recordings joined, or a camera clock reset); split the file where the time jumps (ffmpeg -ss/-t) and ingest the parts as separate sessions",
                    if matroska { "keyframe presentation" } else { "decode" },
                    ticks_to_ns(dts, tb) as f64 / 1e9,
                    ticks_to_ns(last, tb) as f64 / 1e9
                )));
            }
        }
        self.last_dts = Some(dts);
        Ok(())
    }

    fn unit(&mut self, packet: &ff::Packet) -> Result<AccessUnit, VideoError> {
        let pts = packet.pts().ok_or_else(|| {
            self.packet_err("has no presentation time; remux the file with ffmpeg -fflags +genpts")
        })?;
        let ns = ticks_to_ns(pts - self.start_ticks, self.info.time_base);
        let pts_ns = u64::try_from(ns).map_err(|_| {
            self.packet_err(
                "is presented before the stream's start time; its timestamps are damaged",
            )
        })?;
        let unit = AccessUnit {
            index: self.index,
            pts_ns,
            keyframe: packet.is_key(),
            data: packet.data().unwrap_or_default().to_vec(),
        };
        self.index += 1;
        Ok(unit)
    }

    /// Keyframes must carry the parameter sets (Foxglove needs them to start decoding) and
    /// must carry the same ones as the first: a stream whose resolution or profile changes
    /// mid-file is refused rather than archived under parameters that are wrong for part of it.
    fn check(&mut self, unit: AccessUnit) -> Result<AccessUnit, VideoError> {
        let Stored::Video(codec) = self.info.stored else {
            return Ok(unit);
        };
        if !unit.keyframe {
            return Ok(unit);
        }
        let sets = nal::parameter_sets(codec, &unit.data);
        if sets.is_empty() {
            return Ok(unit);
        }
        match &self.first_parameter_sets {
            None => self.first_parameter_sets = Some(sets),
            Some(first) if *first != sets => {
                self.done = true;
                return Err(input_err(
                    &self.path,
                    format!(
                        "video packet {} (keyframe at {:.6} s): the stream's parameters (SPS/PPS) change mid-file; one camera's archive keeps one set of stream parameters: split the file at that keyframe (ffmpeg -ss) and ingest the parts as separate sessions",
                        unit.index,
                        unit.pts_ns as f64 / 1e9
                    ),
                ));
            }
            Some(_) => {}
        }
        Ok(unit)
    }
}

fn open_error(path: &Path, e: ff::Error) -> VideoError {
    let boxes = top_level_boxes(path);
    if boxes.first() == Some(b"ftyp") && !boxes.contains(b"moov") {
        return input_err(
            path,
            "is an MP4 without its moov box (the index a recorder writes last): the recording was cut off before it finished and no frame can be located in it; nothing was archived (recover it with a tool such as untrunc and a complete file from the same camera)",
        );
    }
    VideoError::NotVideo {
        path: path.to_path_buf(),
        message: format!("libavformat cannot open it as a video: {e}"),
    }
}

/// The types of an ISO BMFF file's top-level boxes, read header by header (never the file).
fn top_level_boxes(path: &Path) -> Vec<[u8; 4]> {
    use std::io::{Read, Seek, SeekFrom};
    let mut out = Vec::new();
    let Ok(mut f) = std::fs::File::open(path) else {
        return out;
    };
    let len = f.metadata().map(|m| m.len()).unwrap_or(0);
    let mut at = 0u64;
    while at + 8 <= len && out.len() < 10_000 {
        let mut head = [0u8; 16];
        if f.seek(SeekFrom::Start(at)).is_err() || f.read_exact(&mut head[..8]).is_err() {
            break;
        }
        let mut size = u64::from(u32::from_be_bytes([head[0], head[1], head[2], head[3]]));
        out.push([head[4], head[5], head[6], head[7]]);
        if size == 1 {
            if f.read_exact(&mut head[8..16]).is_err() {
                break;
            }
            size = u64::from_be_bytes([
                head[8], head[9], head[10], head[11], head[12], head[13], head[14], head[15],
            ]);
        }
        if size < 8 {
            break;
        }
        at += size;
    }
    out
}

fn stream_info(
    input: &ff::format::context::Input,
    stream: &ff::format::stream::Stream,
) -> StreamInfo {
    let params = stream.parameters();
    // SAFETY: the parameters belong to the open input and live as long as `stream`.
    let raw = unsafe { &*params.as_ptr() };
    let (pixel_format, bit_depth, chroma) = pixel_format(raw.format);
    let tb = stream.time_base();
    let rate = stream.avg_frame_rate();
    let frames = u64::try_from(stream.frames()).ok().filter(|&n| n > 0);
    let audio = input
        .streams()
        .filter(|s| s.parameters().medium() == ff::media::Type::Audio)
        .map(|s| s.parameters().id().name().to_string())
        .collect();
    StreamInfo {
        container: input.format().name().to_string(),
        codec_name: params.id().name().to_string(),
        stored: Stored::Reencoded,
        profile: profile_name(raw.codec_id, raw.profile),
        pixel_format,
        bit_depth,
        chroma,
        width: raw.width.max(0) as u32,
        height: raw.height.max(0) as u32,
        time_base: (tb.numerator(), tb.denominator()),
        frame_rate: (rate.numerator(), rate.denominator()),
        frames,
        audio,
    }
}

fn profile_name(id: ff::ffi::AVCodecID, profile: i32) -> String {
    // SAFETY: avcodec_profile_name returns a static string or null.
    let name = unsafe { ff::ffi::avcodec_profile_name(id, profile) };
    if name.is_null() {
        return String::new();
    }
    // SAFETY: non-null, NUL-terminated, static.
    unsafe { std::ffi::CStr::from_ptr(name) }
        .to_string_lossy()
        .into_owned()
}

/// Name, bit depth and chroma subsampling of an AVPixelFormat number.
fn pixel_format(format: i32) -> (String, u32, String) {
    // SAFETY: the descriptor table is static; an unknown format gives null.
    let desc = unsafe {
        ff::ffi::av_pix_fmt_desc_get(std::mem::transmute::<i32, ff::ffi::AVPixelFormat>(format))
    };
    if format < 0 || desc.is_null() {
        return ("unknown".into(), 0, "unknown".into());
    }
    // SAFETY: non-null descriptor from the static table.
    let d = unsafe { &*desc };
    let name = unsafe { std::ffi::CStr::from_ptr(d.name) }
        .to_string_lossy()
        .into_owned();
    let chroma = match (d.nb_components, d.log2_chroma_w, d.log2_chroma_h) {
        (1, _, _) => "4:0:0",
        (_, 1, 1) => "4:2:0",
        (_, 1, 0) => "4:2:2",
        (_, 0, 0) => "4:4:4",
        _ => "other",
    };
    (name, u32::from(d.comp[0].depth as u8), chroma.to_string())
}

/// How the stream is stored under the policy, or why it cannot be.
fn decide(path: &Path, mut info: StreamInfo, policy: Policy) -> Result<StreamInfo, VideoError> {
    let kept = match info.codec_name.as_str() {
        "h264" => Some(Stored::Video(Codec::H264)),
        "hevc" => Some(Stored::Video(Codec::H265)),
        "mjpeg" => Some(Stored::Mjpeg),
        _ => None,
    };
    info.stored = match (policy, kept) {
        (Policy::Reencode, _) | (Policy::Auto, None) => Stored::Reencoded,
        (_, Some(s)) => s,
        (Policy::Passthrough, None) => {
            return Err(input_err(
                path,
                format!(
                    "its video codec is {} and --video passthrough keeps only H.264, H.265 and MJPEG; pass --video auto (or reencode) to archive it re-encoded as JPEG",
                    info.codec_name
                ),
            ))
        }
    };
    if let Stored::Video(_) = info.stored {
        replayable(path, &info)?;
    }
    Ok(info)
}

/// The decoder replays 8-bit 4:2:0 (and monochrome) pictures into BGR24; anything else is
/// refused now rather than found at replay.
fn replayable(path: &Path, info: &StreamInfo) -> Result<(), VideoError> {
    if info.bit_depth == 8 && (info.chroma == "4:2:0" || info.chroma == "4:0:0") {
        return Ok(());
    }
    Err(input_err(
        path,
        format!(
            "its {} stream is {} ({}-bit {}); sitecap replays 8-bit 4:2:0 video only. Convert it (ffmpeg -i IN -pix_fmt yuv420p -c:v libx264 OUT.mp4) or pass --video reencode to archive JPEG frames",
            info.codec_name, info.pixel_format, info.bit_depth, info.chroma
        ),
    ))
}

/// libavcodec's bitstream filter API (libavcodec/bsf.h), which ffmpeg-sys-next does not
/// bind. The context's layout is public and unchanged since FFmpeg 4.0.
mod bsf_ffi {
    use super::ff::ffi::{AVCodecParameters, AVPacket, AVRational};
    use std::os::raw::{c_char, c_int, c_void};

    #[repr(C)]
    pub struct AVBitStreamFilter {
        _opaque: [u8; 0],
    }

    #[repr(C)]
    pub struct AVBSFContext {
        pub av_class: *const c_void,
        pub filter: *const AVBitStreamFilter,
        pub priv_data: *mut c_void,
        pub par_in: *mut AVCodecParameters,
        pub par_out: *mut AVCodecParameters,
        pub time_base_in: AVRational,
        pub time_base_out: AVRational,
    }

    extern "C" {
        pub fn av_bsf_get_by_name(name: *const c_char) -> *const AVBitStreamFilter;
        pub fn av_bsf_alloc(filter: *const AVBitStreamFilter, ctx: *mut *mut AVBSFContext)
            -> c_int;
        pub fn av_bsf_init(ctx: *mut AVBSFContext) -> c_int;
        pub fn av_bsf_send_packet(ctx: *mut AVBSFContext, pkt: *mut AVPacket) -> c_int;
        pub fn av_bsf_receive_packet(ctx: *mut AVBSFContext, pkt: *mut AVPacket) -> c_int;
        pub fn av_bsf_free(ctx: *mut *mut AVBSFContext);
    }
}

/// libavcodec's mp4toannexb bitstream filter, through its C API (ffmpeg-next wraps no
/// bitstream filters).
struct Bsf {
    ctx: *mut bsf_ffi::AVBSFContext,
}

// SAFETY: the context is owned by this value and only used through `&mut self`.
unsafe impl Send for Bsf {}

impl Bsf {
    fn new(
        codec: Codec,
        params: &ff::codec::Parameters,
        time_base: ff::Rational,
    ) -> Result<Bsf, VideoError> {
        let name = std::ffi::CString::new(codec.bitstream_filter())
            .map_err(|e| VideoError::Library(e.to_string()))?;
        // SAFETY: plain libavcodec calls; every failure is checked and the context freed by Drop.
        unsafe {
            let filter = bsf_ffi::av_bsf_get_by_name(name.as_ptr());
            if filter.is_null() {
                return Err(VideoError::Library(format!(
                    "this libavcodec has no {} bitstream filter",
                    codec.bitstream_filter()
                )));
            }
            let mut ctx = std::ptr::null_mut();
            check(bsf_ffi::av_bsf_alloc(filter, &mut ctx), "av_bsf_alloc")?;
            let bsf = Bsf { ctx };
            check(
                ff::ffi::avcodec_parameters_copy((*ctx).par_in, params.as_ptr()),
                "avcodec_parameters_copy",
            )?;
            (*ctx).time_base_in = time_base.into();
            check(bsf_ffi::av_bsf_init(ctx), "av_bsf_init")?;
            Ok(bsf)
        }
    }

    /// Sends one packet (or the end, `None`) and returns every packet that comes out.
    fn filter(&mut self, packet: Option<ff::Packet>) -> Result<Vec<ff::Packet>, String> {
        // SAFETY: the context is initialised; packets are owned by ffmpeg-next values.
        unsafe {
            let sent = match packet {
                Some(mut p) => bsf_ffi::av_bsf_send_packet(self.ctx, p.as_mut_ptr()),
                None => bsf_ffi::av_bsf_send_packet(self.ctx, std::ptr::null_mut()),
            };
            if sent < 0 {
                return Err(format!(
                    "the {} filter refuses it: {}",
                    "mp4toannexb",
                    ff::Error::from(sent)
                ));
            }
            let mut out = Vec::new();
            loop {
                let mut p = ff::Packet::empty();
                let got = bsf_ffi::av_bsf_receive_packet(self.ctx, p.as_mut_ptr());
                if got == ff::ffi::AVERROR(ff::ffi::EAGAIN) || got == ff::ffi::AVERROR_EOF {
                    return Ok(out);
                }
                if got < 0 {
                    return Err(format!(
                        "the mp4toannexb filter fails on it: {}",
                        ff::Error::from(got)
                    ));
                }
                out.push(p);
            }
        }
    }
}

impl Drop for Bsf {
    fn drop(&mut self) {
        // SAFETY: allocated by av_bsf_alloc; av_bsf_free takes null too.
        unsafe { bsf_ffi::av_bsf_free(&mut self.ctx) }
    }
}

fn check(ret: i32, what: &str) -> Result<(), VideoError> {
    if ret < 0 {
        return Err(VideoError::Library(format!(
            "{what} failed: {}",
            ff::Error::from(ret)
        )));
    }
    Ok(())
}
