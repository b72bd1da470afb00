//! H.264 encoding of rendered BGR24 pictures with libx264 through libavcodec, for simulated
//! sessions stored as `foxglove.CompressedVideo` (`simulate --video h264`).
//!
//! Deterministic by construction: one encoder thread (x264's frame and slice threads both
//! off), fixed settings (preset, CRF, GOP, no B-frames, no scene-cut keyframes), timestamps
//! from the frame index. x264 then makes the same bytes from the same pictures on every run;
//! what it writes depends only on its version, which `encoder_version` names. No B-frames,
//! so decode order is presentation order and Foxglove's image panel can play the stream;
//! the parameter sets are repeated in every keyframe, as Foxglove requires.

use crate::{ff, init, VideoError};
use ff::format::Pixel;

/// One encoded access unit, Annex B.
#[derive(Debug, Clone)]
pub struct EncodedUnit {
    /// The picture's position, from 0 (encode order equals presentation order).
    pub index: u64,
    pub keyframe: bool,
    pub data: Vec<u8>,
}

/// The encoder's fixed settings, recorded with the session.
pub const X264_SETTINGS: &str =
    "libx264 preset=veryfast crf=23 bframes=0 keyint=GOP scenecut=0 threads=1 repeat-headers=1";

/// A single-threaded libx264 encoder of BGR24 pictures of one size.
pub struct H264Encoder {
    encoder: ff::encoder::video::Encoder,
    scaler: ff::software::scaling::Context,
    bgr: ff::frame::Video,
    yuv: ff::frame::Video,
    width: u32,
    height: u32,
    sent: i64,
}

// SAFETY: the encoder, the scaler and the frames belong to this value alone; libavcodec and
// libswscale contexts may move between threads as long as one thread uses them at a time,
// which `&mut self` ensures (a simulated camera's source runs on a thread of its own).
unsafe impl Send for H264Encoder {}

fn lib_err(what: &str, e: ff::Error) -> VideoError {
    VideoError::Library(format!("{what}: {e}"))
}

/// "libx264 (libavcodec 59.37.100)": what encoded a simulated video.
pub fn encoder_version() -> String {
    let v = ff::codec::version();
    format!(
        "libx264 (libavcodec {}.{}.{})",
        v >> 16,
        (v >> 8) & 0xff,
        v & 0xff
    )
}

impl H264Encoder {
    /// An encoder of `width`×`height` (both even) pictures, a keyframe every `gop` pictures.
    pub fn new(width: u32, height: u32, gop: u32) -> Result<H264Encoder, VideoError> {
        init()?;
        if !width.is_multiple_of(2) || !height.is_multiple_of(2) || width == 0 || height == 0 {
            return Err(VideoError::Library(format!(
                "H.264 4:2:0 needs an even picture size, not {width}x{height}; choose an even camera resolution"
            )));
        }
        let codec = ff::encoder::find_by_name("libx264").ok_or_else(|| {
            VideoError::Library(
                "this libavcodec has no libx264 encoder (Debian's libavcodec links it)".into(),
            )
        })?;
        let mut enc = ff::codec::context::Context::new_with_codec(codec)
            .encoder()
            .video()
            .map_err(|e| lib_err("cannot make an H.264 encoder", e))?;
        enc.set_width(width);
        enc.set_height(height);
        enc.set_format(Pixel::YUV420P);
        // Timestamps are the frame index: the session's own times are the renderer's.
        enc.set_time_base(ff::Rational(1, 30));
        enc.set_frame_rate(Some(ff::Rational(30, 1)));
        enc.set_gop(gop.max(1));
        enc.set_max_b_frames(0);
        let mut opts = ff::Dictionary::new();
        opts.set("preset", "veryfast");
        opts.set("crf", "23");
        opts.set("threads", "1");
        let params = format!(
            "keyint={g}:min-keyint={g}:scenecut=0:bframes=0:repeat-headers=1:sliced-threads=0:threads=1:lookahead-threads=1",
            g = gop.max(1)
        );
        opts.set("x264-params", &params);
        let encoder = enc
            .open_with(opts)
            .map_err(|e| lib_err("libx264 refuses the settings", e))?;
        let scaler = ff::software::scaling::Context::get(
            Pixel::BGR24,
            width,
            height,
            Pixel::YUV420P,
            width,
            height,
            ff::software::scaling::Flags::BICUBIC,
        )
        .map_err(|e| lib_err("libswscale cannot convert BGR24 to YUV 4:2:0", e))?;
        Ok(H264Encoder {
            encoder,
            scaler,
            bgr: ff::frame::Video::new(Pixel::BGR24, width, height),
            yuv: ff::frame::Video::new(Pixel::YUV420P, width, height),
            width,
            height,
            sent: 0,
        })
    }

    /// Encodes one picture (`width * 3` bytes a row, rows packed) and returns the units
    /// libx264 has finished (with no B-frames and no look-ahead it may still hold a few).
    pub fn encode(&mut self, bgr: &[u8]) -> Result<Vec<EncodedUnit>, VideoError> {
        let row = self.width as usize * 3;
        if bgr.len() != row * self.height as usize {
            return Err(VideoError::Library(format!(
                "a picture of {} bytes is not {}x{} BGR24",
                bgr.len(),
                self.width,
                self.height
            )));
        }
        let stride = self.bgr.stride(0);
        let plane = self.bgr.data_mut(0);
        for (y, src) in bgr.chunks_exact(row).enumerate() {
            plane[y * stride..y * stride + row].copy_from_slice(src);
        }
        self.scaler
            .run(&self.bgr, &mut self.yuv)
            .map_err(|e| lib_err("libswscale fails on the picture", e))?;
        self.yuv.set_pts(Some(self.sent));
        self.sent += 1;
        self.encoder
            .send_frame(&self.yuv)
            .map_err(|e| lib_err("libx264 refuses the picture", e))?;
        self.drain()
    }

    /// The units still held, once every picture has been sent.
    pub fn finish(&mut self) -> Result<Vec<EncodedUnit>, VideoError> {
        self.encoder
            .send_eof()
            .map_err(|e| lib_err("libx264 cannot finish", e))?;
        self.drain()
    }

    fn drain(&mut self) -> Result<Vec<EncodedUnit>, VideoError> {
        let mut out = Vec::new();
        loop {
            let mut packet = ff::Packet::empty();
            match self.encoder.receive_packet(&mut packet) {
                Ok(()) => out.push(EncodedUnit {
                    index: packet.pts().unwrap_or(0).max(0) as u64,
                    keyframe: packet.is_key(),
                    data: packet.data().unwrap_or_default().to_vec(),
                }),
                Err(ff::Error::Other { errno }) if errno == ff::util::error::EAGAIN => break,
                Err(ff::Error::Eof) => break,
                Err(e) => return Err(lib_err("libx264 fails", e)),
            }
        }
        Ok(out)
    }
}
