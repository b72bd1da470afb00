//! convert-bvh IN.bvh NAME OUT.json: converts a CMU BVH clip (metre-scaled) to the
//! 17-joint Human3.6M clip format the simulator ships in simulate/assets/mocap/.

use anyhow::{bail, Context, Result};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 4 {
        bail!("usage: convert-bvh IN.bvh NAME OUT.json");
    }
    let text = std::fs::read_to_string(&args[1]).with_context(|| format!("reading {}", args[1]))?;
    let source = "CMU Graphics Lab Motion Capture Database (http://mocap.cs.cmu.edu/), subject 131, via yuki-koyama/bvh11 @ c9072174 resources/ (metre-scaled); free for all uses";
    let clip = simulate::skeleton::bvh_to_clip(&args[2], source, &text, 30.0)?;
    std::fs::write(&args[3], serde_json::to_string(&clip)?)?;
    eprintln!(
        "{}: {} frames at {} fps",
        args[3],
        clip.frames.len(),
        clip.fps
    );
    Ok(())
}
