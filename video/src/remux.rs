//! Export: archived access units back into an MP4 file, stream copy, no re-encoding.
//!
//! The session keeps presentation times and decode order, not decode times; MP4 needs
//! both. Decode times are rebuilt the way a raw-stream muxer does: the i-th unit in decode
//! order gets the i-th smallest presentation time, moved earlier by the least shift that
//! puts no picture's decode time after its presentation time. For a stream from a camera
//! (constant frame rate, B-frames or not) that is the source's own decode times, and the
//! MP4's edit list makes the presentation times what they were.

use crate::{ff, init, nal, ns_to_ticks, Codec, VideoError};
use std::path::Path;

/// The stream's description for the MP4 track.
#[derive(Debug, Clone)]
pub struct ExportStream {
    pub codec: Codec,
    pub width: u32,
    pub height: u32,
    /// The source's time base, so presentation times come back in the source's ticks.
    pub time_base: (i32, i32),
}

/// One archived access unit.
#[derive(Debug, Clone)]
pub struct ExportUnit {
    pub pts_ns: u64,
    pub keyframe: bool,
    pub data: Vec<u8>,
}

/// Writes `units` (decode order) to `out` as MP4, through a hidden partial file renamed
/// into place only when complete; an existing `out` is never replaced. `pts_ns` lists every
/// unit's presentation time in decode order (a first pass over the session), `units`
/// streams the data in the same order.
pub fn write_mp4<I>(
    out: &Path,
    stream: &ExportStream,
    pts_ns: &[u64],
    units: I,
) -> Result<u64, VideoError>
where
    I: IntoIterator<Item = Result<ExportUnit, VideoError>>,
{
    init()?;
    if out.exists() {
        return Err(out_err(
            out,
            "already exists; export-video never overwrites a file",
        ));
    }
    let partial = partial_path(out);
    let result = write_partial(&partial, stream, pts_ns, units);
    let written = match result {
        Ok(n) => n,
        Err(e) => {
            let _ = std::fs::remove_file(&partial);
            return Err(e);
        }
    };
    // A hard link fails if `out` appeared meanwhile, unlike a rename.
    let linked = std::fs::hard_link(&partial, out);
    let _ = std::fs::remove_file(&partial);
    linked.map_err(|e| out_err(out, &format!("cannot create it: {e}")))?;
    Ok(written)
}

fn out_err(path: &Path, message: &str) -> VideoError {
    VideoError::Input {
        path: path.to_path_buf(),
        message: message.to_string(),
    }
}

fn partial_path(out: &Path) -> std::path::PathBuf {
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "export.mp4".into());
    out.with_file_name(format!(".{name}.{}.partial", std::process::id()))
}

/// Decode times in `time_base` ticks for presentation times in decode order.
pub fn decode_times(pts_ticks: &[i64]) -> Vec<i64> {
    let mut sorted = pts_ticks.to_vec();
    sorted.sort_unstable();
    let shift = sorted
        .iter()
        .zip(pts_ticks)
        .map(|(d, p)| d - p)
        .max()
        .unwrap_or(0)
        .max(0);
    sorted.iter().map(|d| d - shift).collect()
}

fn write_partial<I>(
    partial: &Path,
    stream: &ExportStream,
    pts_ns: &[u64],
    units: I,
) -> Result<u64, VideoError>
where
    I: IntoIterator<Item = Result<ExportUnit, VideoError>>,
{
    let lib = |what: &str, e: ff::Error| out_err(partial, &format!("{what}: {e}"));
    let tb = stream.time_base;
    let pts: Vec<i64> = pts_ns
        .iter()
        .map(|&n| ns_to_ticks(i128::from(n), tb))
        .collect();
    let dts = decode_times(&pts);
    let mut octx =
        ff::format::output_as(&partial, "mp4").map_err(|e| lib("cannot create the MP4", e))?;
    let mut units = units.into_iter().peekable();
    let first = match units.peek() {
        Some(Ok(u)) => u.data.clone(),
        Some(Err(_)) => Vec::new(),
        None => return Err(out_err(partial, "the camera has no video frames to export")),
    };
    let extradata = leading_parameter_sets(stream.codec, &first);
    add_track(&mut octx, stream, &extradata)?;
    octx.write_header()
        .map_err(|e| lib("cannot write the MP4 header", e))?;
    let out_tb = octx
        .stream(0)
        .map(|s| s.time_base())
        .unwrap_or(ff::Rational::new(tb.0, tb.1));
    let in_tb = ff::Rational::new(tb.0, tb.1);
    let duration = frame_duration(&pts);
    let mut count = 0u64;
    for (i, unit) in units.enumerate() {
        let unit = unit?;
        let (Some(&p), Some(&d)) = (pts.get(i), dts.get(i)) else {
            return Err(out_err(partial, "more units than presentation times"));
        };
        let data = strip_inserted(stream.codec, &unit.data, unit.keyframe, &extradata);
        let mut packet = ff::Packet::copy(&data);
        packet.set_pts(Some(p));
        packet.set_dts(Some(d));
        packet.set_duration(duration);
        if unit.keyframe {
            packet.set_flags(ff::packet::Flags::KEY);
        }
        packet.set_stream(0);
        packet.rescale_ts(in_tb, out_tb);
        packet
            .write_interleaved(&mut octx)
            .map_err(|e| lib(&format!("cannot write frame {i}"), e))?;
        count += 1;
    }
    octx.write_trailer()
        .map_err(|e| lib("cannot finish the MP4", e))?;
    Ok(count)
}

/// The most common gap between presentation times: the last frame's duration.
fn frame_duration(pts: &[i64]) -> i64 {
    let mut sorted = pts.to_vec();
    sorted.sort_unstable();
    let mut gaps: Vec<i64> = sorted
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|&g| g > 0)
        .collect();
    gaps.sort_unstable();
    gaps.get(gaps.len() / 2).copied().unwrap_or(1)
}

/// The track's decoder configuration, from the first keyframe as the mp4toannexb filter
/// left it: for H.264 the parameter sets it starts with; for H.265 the units
/// hevc_mp4toannexb put before the picture (the hvcC's VPS, SPS, PPS and SEI, see
/// [`hevc_config`]).
fn leading_parameter_sets(codec: Codec, data: &[u8]) -> Vec<u8> {
    if codec == Codec::H265 {
        if let Some(range) = hevc_config(data) {
            return data[range].to_vec();
        }
    }
    let mut out = Vec::new();
    let mut rest = data;
    while rest.starts_with(&[0, 0, 0, 1]) {
        let body = &rest[4..];
        let Some(unit) = nal::units(rest).into_iter().next() else {
            break;
        };
        if !nal::is_parameter_set(codec, unit) {
            break;
        }
        out.extend_from_slice(&rest[..4 + unit.len()]);
        rest = &body[unit.len()..];
    }
    if out.is_empty() {
        out = nal::parameter_sets(codec, data);
    }
    out
}

/// Where hevc_mp4toannexb put the track's hvcC in an H.265 keyframe: it writes the hvcC's
/// arrays (VPS, SPS, PPS, then SEI) straight before the first picture slice, after any
/// units of the picture's own (an SEI the sample carried itself). So the configuration is
/// the run of VPS/SPS/PPS/SEI units from the last VPS before the first slice up to that
/// slice, start codes included.
fn hevc_config(data: &[u8]) -> Option<std::ops::Range<usize>> {
    let units = nal::units(data);
    let kind = |u: &[u8]| nal::unit_type(Codec::H265, u);
    let slice = units.iter().position(|u| kind(u).is_some_and(|t| t < 32))?;
    let vps = units[..slice].iter().rposition(|u| kind(u) == Some(32))?;
    let config = units[vps..slice]
        .iter()
        .all(|u| matches!(kind(u), Some(32..=34 | 39 | 40)));
    config.then(|| start_code_of(data, units[vps])..start_code_of(data, units[slice]))
}

/// The offset of the start code (three or four bytes) before `unit`, a slice of `data`.
fn start_code_of(data: &[u8], unit: &[u8]) -> usize {
    let at = (unit.as_ptr() as usize - data.as_ptr() as usize).saturating_sub(3);
    if at > 0 && data[at - 1] == 0 {
        at - 1
    } else {
        at
    }
}

/// hevc_mp4toannexb puts the track's configuration before every IRAP picture even when the
/// picture has its own; an MP4 reader applying it again would double it, so it comes off
/// here, from where the filter put it. (h264_mp4toannexb inserts parameter sets only where
/// they are missing, so H.264 keeps them.)
fn strip_inserted<'a>(
    codec: Codec,
    data: &'a [u8],
    keyframe: bool,
    extradata: &[u8],
) -> std::borrow::Cow<'a, [u8]> {
    use std::borrow::Cow;
    if codec != Codec::H265 || !keyframe || extradata.is_empty() {
        return Cow::Borrowed(data);
    }
    match hevc_config(data) {
        Some(r) if &data[r.clone()] == extradata => {
            Cow::Owned([&data[..r.start], &data[r.end..]].concat())
        }
        _ => Cow::Borrowed(data),
    }
}

fn add_track(
    octx: &mut ff::format::context::Output,
    stream: &ExportStream,
    extradata: &[u8],
) -> Result<(), VideoError> {
    let mut ost = octx
        .add_stream(ff::encoder::find(ff::codec::Id::None))
        .map_err(|e| VideoError::Library(format!("cannot add the video track: {e}")))?;
    ost.set_time_base(ff::Rational::new(stream.time_base.0, stream.time_base.1));
    // SAFETY: the stream's codec parameters are owned by the output context; extradata is
    // allocated with libavutil's allocator and the padding libavcodec requires.
    unsafe {
        let par = (*ost.as_mut_ptr()).codecpar;
        (*par).codec_type = ff::ffi::AVMediaType::AVMEDIA_TYPE_VIDEO;
        (*par).codec_id = stream.codec.id().into();
        (*par).codec_tag = 0;
        (*par).width = stream.width as i32;
        (*par).height = stream.height as i32;
        let pad = ff::ffi::AV_INPUT_BUFFER_PADDING_SIZE as usize;
        let buf = ff::ffi::av_mallocz(extradata.len() + pad) as *mut u8;
        if buf.is_null() {
            return Err(VideoError::Library(
                "out of memory for the decoder configuration".into(),
            ));
        }
        std::ptr::copy_nonoverlapping(extradata.as_ptr(), buf, extradata.len());
        (*par).extradata = buf;
        (*par).extradata_size = extradata.len() as i32;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An H.265 unit with a four-byte start code: type `t`, then `body`.
    fn unit(t: u8, body: &[u8]) -> Vec<u8> {
        [&[0, 0, 0, 1, t << 1, 1][..], body].concat()
    }

    #[test]
    fn the_hevc_configuration_is_the_run_before_the_first_slice() {
        let own_sei = unit(39, b"own");
        let config = [
            unit(32, b"v"),
            unit(33, b"s"),
            unit(34, b"p"),
            unit(39, b"x265"),
        ]
        .concat();
        let idr = unit(20, b"picture");
        let key = [own_sei.clone(), config.clone(), idr.clone()].concat();
        assert_eq!(leading_parameter_sets(Codec::H265, &key), config);
        let stripped = strip_inserted(Codec::H265, &key, true, &config);
        assert_eq!(stripped.as_ref(), [own_sei, idr.clone()].concat());
        // A keyframe with other parameter sets keeps them; so does a non-keyframe.
        let other = [unit(32, b"V"), unit(33, b"s"), unit(34, b"p"), idr.clone()].concat();
        assert_eq!(
            strip_inserted(Codec::H265, &other, true, &config).as_ref(),
            other
        );
        assert_eq!(
            strip_inserted(Codec::H265, &key, false, &config).as_ref(),
            key
        );
    }

    #[test]
    fn decode_times_of_a_b_frame_stream_precede_presentation() {
        // I P B B in decode order, presented I B B P.
        let pts = [0, 3, 1, 2];
        let dts = decode_times(&pts);
        assert_eq!(dts, vec![-1, 0, 1, 2]);
        assert!(dts.iter().zip(&pts).all(|(d, p)| d <= p));
        assert_eq!(super::decode_times(&[0, 1, 2]), vec![0, 1, 2]);
    }
}
