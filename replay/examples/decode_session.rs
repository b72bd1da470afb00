//! Reads a session's frames exactly as `sitecap replay` feeds them to the engine (the
//! session reader: each camera's video decoded GOP-parallel on its own workers, the pictures
//! in presentation order, still in the decoder's format) and prints the frames, the frames
//! that failed, the seconds and the frames per second: the measurement behind
//! `bench/video`'s decode table. With `bgr`, each batch is also converted to BGR24 as the
//! engine prepares it (in parallel on the rayon pool). RAYON_NUM_THREADS sets the threads.
//! Usage: decode_session SESSION.mcap [bgr]

use rayon::prelude::*;
use replay::session::{read, Event};
use replay::{FramePool, Image};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let Some(path) = args.next() else {
        return Err("usage: decode_session SESSION.mcap [bgr]".into());
    };
    let bgr = args.next().as_deref() == Some("bgr");
    let pool = FramePool::new();
    let started = Instant::now();
    let (mut frames, mut failed) = (0u64, 0u64);
    read(std::path::Path::new(&path), None, |event| {
        if let Event::Frames { frames: batch, .. } = event {
            frames += batch.len() as u64;
            failed += batch
                .par_iter()
                .filter(|f| match &f.image {
                    Image::Failed(_) => true,
                    Image::Picture(p) if bgr => pool.bgr_of(p).is_err(),
                    _ => false,
                })
                .count() as u64;
        }
        Ok(())
    })?;
    let secs = started.elapsed().as_secs_f64();
    println!("{frames} {failed} {secs:.3} {:.1}", frames as f64 / secs);
    Ok(())
}
