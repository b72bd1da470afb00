//! Reads a session's frames exactly as `sitecap replay` feeds them to the engine (the
//! session reader: each camera's video decoded GOP-parallel on the rayon pool, the pictures
//! as BGR matrices in presentation order) and prints the frames, the frames that failed,
//! the seconds and the frames per second: the measurement behind `bench/replay`'s video
//! decode table. RAYON_NUM_THREADS sets the threads. Usage: decode_session SESSION.mcap

use replay::session::{read, Event};
use replay::Image;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let Some(path) = std::env::args().nth(1) else {
        return Err("usage: decode_session SESSION.mcap".into());
    };
    let started = Instant::now();
    let (mut frames, mut failed) = (0u64, 0u64);
    read(std::path::Path::new(&path), None, |event| {
        if let Event::Frames { frames: batch, .. } = event {
            frames += batch.len() as u64;
            failed += batch
                .iter()
                .filter(|f| matches!(f.image, Image::Failed(_)))
                .count() as u64;
        }
        Ok(())
    })?;
    let secs = started.elapsed().as_secs_f64();
    println!("{frames} {failed} {secs:.3} {:.1}", frames as f64 / secs);
    Ok(())
}
