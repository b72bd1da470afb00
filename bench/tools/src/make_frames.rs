//! make-frames DIR N WIDTH HEIGHT: writes N JPEG frames (quality 90) of a textured site-like
//! scene with moving shapes, so frame sizes and entropy resemble real camera frames rather
//! than flat images that compress to nothing.

use anyhow::{bail, Context, Result};
use opencv::core::{self, Mat, Point, Rect, Scalar, Vector, CV_8UC3};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 5 {
        bail!("usage: make-frames DIR N WIDTH HEIGHT");
    }
    let dir = std::path::Path::new(&args[1]);
    let n: usize = args[2].parse().context("N")?;
    let w: i32 = args[3].parse().context("WIDTH")?;
    let h: i32 = args[4].parse().context("HEIGHT")?;
    std::fs::create_dir_all(dir)?;
    // A fixed noise texture (gravel), shifted a little every frame like a drifting camera.
    let mut texture = Mat::new_rows_cols_with_default(h + 64, w + 64, CV_8UC3, Scalar::all(0.0))?;
    core::set_rng_seed(7)?;
    core::randn(&mut texture, &Scalar::all(110.0), &Scalar::all(28.0))?;
    let mut blurred = Mat::default();
    imgproc::gaussian_blur_def(&texture, &mut blurred, core::Size::new(3, 3), 0.8)?;
    let params = Vector::<i32>::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, 90]);
    for i in 0..n {
        let dx = (i % 64) as i32;
        let roi = Mat::roi(&blurred, Rect::new(dx, (i / 3 % 64) as i32, w, h))?;
        let mut frame = roi.try_clone()?;
        let x = (i as i32 * 9) % w;
        imgproc::rectangle(
            &mut frame,
            Rect::new(x, h / 3, w / 8, h / 6),
            Scalar::new(0.0, 190.0, 250.0, 0.0),
            -1,
            imgproc::LINE_8,
            0,
        )?;
        imgproc::circle(
            &mut frame,
            Point::new(w - x, h / 2),
            h / 20,
            Scalar::new(20.0, 255.0, 120.0, 0.0),
            -1,
            imgproc::LINE_AA,
            0,
        )?;
        let mut buf = Vector::<u8>::new();
        imgcodecs::imencode(".jpg", &frame, &mut buf, &params)?;
        std::fs::write(dir.join(format!("frame{:05}.jpg", i + 1)), buf.as_slice())?;
    }
    Ok(())
}
