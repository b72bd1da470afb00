//! Scores one session through the scoring library: a run file against the annotation layer
//! of its session, then prints the headline numbers.
//!
//! `cargo run --release --example score_session -- RUN.mcap GT.mcap`

use annotate::Annotations;
use scoring::SessionState;
use std::process::ExitCode;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [run, gt] = &args[..] else {
        eprintln!("usage: score_session RUN.mcap GT.mcap");
        return ExitCode::from(2);
    };
    match score(run, gt) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("score_session: {e}");
            ExitCode::FAILURE
        }
    }
}

fn score(run_path: &str, gt_path: &str) -> Result<(), Box<dyn std::error::Error>> {
    let run = Annotations::read(run_path.as_ref())?;
    let truths = vec![(gt_path.to_string(), Annotations::read(gt_path.as_ref())?)];
    let (_, gt) = scoring::truth_of(run_path, &run, &truths)?;
    let state = SessionState::score(&run, gt, &run.run_id)?;
    let scores = state.evaluate();
    print!("{}", scores.headline());
    if let Some(p) = scores.proximity.get("overall") {
        println!(
            "  proximity MADE {:.3} m  MAPE {:.2} %  ({} pairs)",
            p.made, p.mape, p.n
        );
    }
    if let Some(v) = &scores.verdicts {
        let rate = |r: Option<f64>| r.map_or("-".to_string(), |r| format!("{r:.3}"));
        println!(
            "  verdicts: missed-hazard rate {}  false-alarm rate {}",
            rate(v.missed_hazard_rate),
            rate(v.false_alarm_rate)
        );
    }
    if let Some(r) = &scores.relation {
        println!(
            "  relations: Recall@5 {:?} over {} frames",
            r.recall_at_5, r.images
        );
    }
    println!("  state: {} bytes encoded", state.to_bytes()?.len());
    Ok(())
}
