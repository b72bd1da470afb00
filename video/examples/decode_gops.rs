//! Decodes a video file's H.264/H.265 stream GOP-parallel, as replay does, and prints the
//! frames, the seconds and the frames per second: the measurement behind `bench/replay
//! --video`. Usage: decode_gops FILE THREADS

use std::time::Instant;
use video::{decode::starts_group, AccessUnit, Demuxer, Policy, Stored};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(path), Some(threads)) = (args.get(1), args.get(2)) else {
        return Err("usage: decode_gops FILE THREADS".into());
    };
    let threads: usize = threads.parse()?;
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
    video::decode_gops(codec, groups, &pool, 2 * threads, |group| {
        frames += group.len() as u64;
        failed += group.iter().filter(|f| f.bgr.is_err()).count() as u64;
        Ok(())
    })?;
    let secs = started.elapsed().as_secs_f64();
    println!("{frames} {failed} {secs:.3} {:.1}", frames as f64 / secs);
    Ok(())
}
