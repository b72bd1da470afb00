//! Decodes a video file's H.264/H.265 stream GOP-parallel, as replay does, and prints the
//! frames, the seconds and the frames per second: the measurement behind `bench/replay
//! --video`. With `yuv`, pictures are left in the decoder's format, not converted to BGR24:
//! the decoding alone, the part `ffmpeg -f null` also does. Usage: decode_gops FILE THREADS [yuv]

use std::time::Instant;
use video::decode::{starts_group, GroupDecoder};
use video::{AccessUnit, Codec, Demuxer, Policy, Stored};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(path), Some(threads)) = (args.get(1), args.get(2)) else {
        return Err("usage: decode_gops FILE THREADS".into());
    };
    let threads: usize = threads.parse()?;
    let yuv = args.get(3).is_some_and(|a| a == "yuv");
    let mut demuxer = Demuxer::open(std::path::Path::new(path), Policy::Passthrough)?;
    let Stored::Video(codec) = demuxer.info().stored else {
        return Err(format!("{path} is not H.264/H.265").into());
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    let started = Instant::now();
    // Groups are read lazily, so at most `in_flight` of them are in memory.
    let mut pending: Option<AccessUnit> = None;
    let groups = std::iter::from_fn(|| {
        let mut group: Vec<AccessUnit> = pending.take().into_iter().collect();
        while let Some(unit) = demuxer.next_unit() {
            let unit = unit.ok()?;
            if starts_group(codec, &unit.data) && !group.is_empty() {
                pending = Some(unit);
                break;
            }
            group.push(unit);
        }
        (!group.is_empty()).then_some(group)
    });
    let (mut frames, mut failed) = (0u64, 0u64);
    if yuv {
        (frames, failed) = count_pictures(codec, groups, &pool, 2 * threads)?;
    } else {
        video::decode_gops(codec, groups, &pool, 2 * threads, |group| {
            frames += group.len() as u64;
            failed += group.iter().filter(|f| f.bgr.is_err()).count() as u64;
            Ok(())
        })?;
    }
    let secs = started.elapsed().as_secs_f64();
    println!("{frames} {failed} {secs:.3} {:.1}", frames as f64 / secs);
    Ok(())
}

/// Decodes `groups` as [`video::decode_gops`] does, `in_flight` at a time on `pool`, keeping
/// each picture in the decoder's format; (pictures, failed ones).
fn count_pictures(
    codec: Codec,
    groups: impl Iterator<Item = Vec<AccessUnit>>,
    pool: &rayon::ThreadPool,
    in_flight: usize,
) -> Result<(u64, u64), video::VideoError> {
    use rayon::prelude::*;
    let decode = |group: &Vec<AccessUnit>| -> Result<(u64, u64), video::VideoError> {
        let mut d = GroupDecoder::new(codec)?;
        let mut pictures = Vec::new();
        for (i, unit) in group.iter().enumerate() {
            pictures.extend(d.push_pictures(i as u64, unit.pts_ns, &unit.data));
        }
        pictures.extend(d.finish_pictures());
        let failed = pictures.iter().filter(|p| p.failure().is_some()).count();
        Ok((pictures.len() as u64, failed as u64))
    };
    let (mut frames, mut failed) = (0, 0);
    let mut groups = groups.peekable();
    while groups.peek().is_some() {
        let batch: Vec<Vec<AccessUnit>> = groups.by_ref().take(in_flight.max(1)).collect();
        let counts: Vec<_> = pool.install(|| batch.par_iter().map(decode).collect());
        for c in counts {
            let (n, f) = c?;
            frames += n;
            failed += f;
        }
    }
    Ok((frames, failed))
}
