//! The camera's own video, kept as recorded: H.264/H.265 demuxed from MP4/MOV,
//! Matroska/WebM or MPEG-TS into Annex B access units through libavcodec's own
//! `h264_mp4toannexb` / `hevc_mp4toannexb` bitstream filters (so the archived elementary
//! stream is bit for bit what `ffmpeg -c:v copy -bsf:v h264_mp4toannexb` writes), decoded
//! again group of pictures by group of pictures (each keyframe-to-keyframe group on one
//! single-threaded decoder, so the pictures are the same at any thread count), and remuxed
//! into MP4 without re-encoding for export.
//!
//! Everything goes through Debian's FFmpeg libraries (libavformat, libavcodec, libswscale)
//! via `ffmpeg-next`; [`decoder_version`] names the exact library a run decoded with.
//!
//! ```no_run
//! let mut demuxer = video::Demuxer::open(std::path::Path::new("clip.mp4"), video::Policy::Auto)?;
//! println!("{} {}x{}", demuxer.info().codec_name, demuxer.info().width, demuxer.info().height);
//! while let Some(unit) = demuxer.next_unit() {
//!     let unit = unit?;
//!     println!("{} bytes at {} ns, key {}", unit.data.len(), unit.pts_ns, unit.keyframe);
//! }
//! # Ok::<(), video::VideoError>(())
//! ```

mod buffers;
pub mod decode;
pub mod demux;
pub mod encode;
mod hashed_io;
pub mod nal;
pub mod remux;

pub use buffers::buffers_made;
pub use decode::{
    decode_gop, decode_gops, decoder_version, BgrConverter, DecodedFrame, GroupDecoder, Picture,
    StreamDecoder,
};
pub use demux::{AccessUnit, Demuxer, Policy, Stored, StreamInfo};
pub use remux::{write_mp4, ExportStream, ExportUnit};

use ffmpeg_next as ff;
use std::path::PathBuf;

/// A video problem, naming the file, the packet or frame, and what to do.
#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    #[error("{path}: {message}")]
    Input { path: PathBuf, message: String },
    /// libavformat cannot read the file as a video at all (another reader may).
    #[error("{path}: {message}")]
    NotVideo { path: PathBuf, message: String },
    #[error("{0}")]
    Library(String),
}

/// The codecs archived as their own bitstream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Codec {
    H264,
    H265,
}

impl Codec {
    /// The name foxglove.CompressedVideo uses in `format`.
    pub fn format(self) -> &'static str {
        match self {
            Codec::H264 => "h264",
            Codec::H265 => "h265",
        }
    }

    /// The codec a CompressedVideo `format` names, if sitecap archives it.
    pub fn from_format(format: &str) -> Option<Codec> {
        match format {
            "h264" => Some(Codec::H264),
            "h265" => Some(Codec::H265),
            _ => None,
        }
    }

    fn bitstream_filter(self) -> &'static str {
        match self {
            Codec::H264 => "h264_mp4toannexb",
            Codec::H265 => "hevc_mp4toannexb",
        }
    }

    fn id(self) -> ff::codec::Id {
        match self {
            Codec::H264 => ff::codec::Id::H264,
            Codec::H265 => ff::codec::Id::HEVC,
        }
    }
}

/// Initialises the FFmpeg libraries once, with their own log quiet: every problem they
/// find comes back as an error or a failed frame that names the file and the frame.
pub(crate) fn init() -> Result<(), VideoError> {
    static INIT: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    INIT.get_or_init(|| {
        ff::init().map_err(|e| format!("cannot initialise FFmpeg: {e}"))?;
        ff::util::log::set_level(ff::util::log::Level::Quiet);
        Ok(())
    })
    .clone()
    .map_err(VideoError::Library)
}

/// Nanoseconds of `ticks` in `time_base`, rounded to the nearest.
pub(crate) fn ticks_to_ns(ticks: i64, time_base: (i32, i32)) -> i128 {
    let (num, den) = (i128::from(time_base.0), i128::from(time_base.1.max(1)));
    let scaled = i128::from(ticks) * num * 1_000_000_000;
    (scaled + den / 2).div_euclid(den)
}

/// Ticks of `time_base` nearest to `ns`.
pub(crate) fn ns_to_ticks(ns: i128, time_base: (i32, i32)) -> i64 {
    let (num, den) = (i128::from(time_base.0.max(1)), i128::from(time_base.1));
    let d = num * 1_000_000_000;
    ((ns * den + d / 2).div_euclid(d)) as i64
}

#[cfg(test)]
mod tests {
    #[test]
    fn ticks_survive_the_round_trip_through_nanoseconds() {
        let tb = (1, 11800);
        for ticks in [0i64, 239, 478, 211_571, -478] {
            let ns = super::ticks_to_ns(ticks, tb);
            assert_eq!(super::ns_to_ticks(ns, tb), ticks);
        }
    }
}
