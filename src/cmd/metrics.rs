//! `sitecap metrics`: standalone evaluation of detection (COCO files), trajectory (CSV) and
//! 3D pose (.npy) predictions against ground truth.

use anyhow::{bail, Context, Result};
use metrics::detection::coco::{self, CocoParams, AREA_NAMES, STAT_NAMES};
use metrics::detection::{dataset, voc};
use metrics::pose::{self, npy, PoseState};
use metrics::report::{self, Provenance};
use metrics::trajectory;
use metrics::AreaConvention;
use serde_json::{json, Value};
use std::path::PathBuf;
use std::process::ExitCode;

/// Accuracy metrics: of run layers against annotation layers (`--run ... --gt ...`), or of
/// files people already have (`coco`, `traj`, `pose`).
///
/// With --run and --gt, each run is joined with the annotation layer of its session on
/// (camera, frame timestamp); frames on one side only are counted and reported, never
/// silently dropped; a run whose session has no annotations is refused, naming both ids.
/// Parquet tables go to DIR/<run-id>/ (docs/reports.md), with DIR/manifest.json listing the
/// sha256 of every table and input, signed with --sign-key (`sitecap verify-report`). DIR
/// must be new (or empty): it is written whole or not at all.
///
/// Bad input (NaN, negative box sizes, unknown ids, malformed files) is an error naming the
/// file and the record, with exit code 1.
#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct Args {
    #[command(subcommand)]
    what: Option<What>,
    /// Run layers (RUN.mcap) to evaluate.
    #[arg(long = "run", value_name = "RUN.mcap", num_args = 1..)]
    runs: Vec<PathBuf>,
    /// Annotation layers (GT.mcap) of the runs' sessions.
    #[arg(long = "gt", value_name = "GT.mcap", num_args = 1..)]
    gts: Vec<PathBuf>,
    /// Directory for the Parquet tables, one folder per run.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Print the results as JSON.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    sign: super::signing::SignArgs,
}

#[derive(clap::Subcommand)]
enum What {
    Coco(CocoArgs),
    Traj(TrajArgs),
    Pose(PoseArgs),
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Interp {
    /// COCO AP@[.5:.95], 101 recall points, with AP50, AP75, APs/m/l, AR1/10/100, ARs/m/l.
    Coco101,
    /// PASCAL VOC 11-point interpolated AP (VOC2007; the seed's eq. 2.1).
    Voc11,
    /// PASCAL VOC all-point AP (VOC2010 onwards).
    VocAll,
}

/// Detection: COCO ground truth (images, annotations, categories) against a results list.
///
/// coco101 reports the twelve numbers pycocotools' `summarize()` prints; `--iou T` there
/// evaluates at that single IoU threshold instead of [.5:.95] (as `params.iouThrs = [T]`).
/// voc11 / voc-all match with the VOC devkit's rule at `--iou` (default 0.5).
#[derive(clap::Args)]
struct CocoArgs {
    /// Ground truth, COCO json.
    #[arg(long)]
    gt: PathBuf,
    /// Detections, a COCO results list: [{image_id, category_id, bbox, score}, ...].
    #[arg(long)]
    dt: PathBuf,
    /// IoU threshold.
    #[arg(long)]
    iou: Option<f64>,
    #[arg(long, value_enum, default_value = "coco101")]
    interp: Interp,
    /// Box areas with the VOC devkit's +1 pixel ((w+1)(h+1)) in IoU.
    #[arg(long)]
    plus_one: bool,
    /// Print one JSON object (pycocotools' stat names) instead of text.
    #[arg(long)]
    json: bool,
    /// Write the Parquet summary (and, for coco101, per-detection) tables into DIR.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

/// Trajectories: CSV `frame,agent,x,y` (metres); predictions may add a `sample` column
/// (K samples) and both a `scene` column. Reports ADE/FDE, best-of-K per agent and per
/// scene (Social GAN), the error per prediction step and per agent.
#[derive(clap::Args)]
struct TrajArgs {
    #[arg(long)]
    gt: PathBuf,
    #[arg(long)]
    pred: PathBuf,
    /// APE/FPE of the distance between two agents: A:B or SCENE:A:B (repeatable).
    #[arg(long, value_name = "A:B")]
    pair: Vec<String>,
    #[arg(long)]
    json: bool,
}

/// 3D poses: .npy float32/float64 arrays frames × joints × 3 (17 joints, Human3.6M order).
/// Reports MPJPE, P-MPJPE, N-MPJPE and the mean per-joint velocity error in mm, per joint.
#[derive(clap::Args)]
struct PoseArgs {
    #[arg(long)]
    gt: PathBuf,
    #[arg(long)]
    pred: PathBuf,
    /// Unit of the arrays.
    #[arg(long, default_value = "m", value_parser = ["m", "mm"])]
    unit: String,
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> Result<ExitCode> {
    match a.what {
        Some(What::Coco(c)) => run_coco(c),
        Some(What::Traj(t)) => run_traj(t),
        Some(What::Pose(p)) => run_pose(p),
        None if !a.runs.is_empty() && !a.gts.is_empty() => super::metrics_layers::run(&a.runs, &a.gts, a.out.as_deref(), a.json, &a.sign),
        None => bail!("give --run RUN.mcap... with --gt GT.mcap..., or one of the coco, traj and pose commands (see --help)"),
    }?;
    Ok(ExitCode::SUCCESS)
}

fn print_json(v: &Value) -> Result<()> {
    println!("{}", serde_json::to_string_pretty(v)?);
    Ok(())
}

fn run_coco(a: CocoArgs) -> Result<()> {
    let conv = if a.plus_one {
        AreaConvention::PlusOne
    } else {
        AreaConvention::Continuous
    };
    if let Some(t) = a.iou {
        if !(0.0..=1.0).contains(&t) {
            bail!("--iou {t} is not in [0, 1]");
        }
    }
    let gt = dataset::load_gt(&a.gt)?;
    let dt = dataset::load_dt(&a.dt, &gt)?;
    match a.interp {
        Interp::Coco101 => coco_101(&a, &gt, &dt, conv),
        Interp::Voc11 => coco_voc(&a, &gt, &dt, conv, voc::Interpolation::ElevenPoint),
        Interp::VocAll => coco_voc(&a, &gt, &dt, conv, voc::Interpolation::AllPoint),
    }
}

fn coco_101(
    a: &CocoArgs,
    gt: &dataset::CocoGt,
    dt: &[dataset::DtAnn],
    conv: AreaConvention,
) -> Result<()> {
    let params = match a.iou {
        Some(t) => CocoParams::at_iou(t, conv)?,
        None => CocoParams {
            convention: conv,
            ..Default::default()
        },
    };
    let st = coco::evaluate(gt, dt, params)?;
    let s = st.summarize();
    if let Some(dir) = &a.out {
        report::write_coco(dir, &Provenance::default(), &st, &s)
            .with_context(|| format!("writing the report into {}", dir.display()))?;
    }
    if a.json {
        let mut o = serde_json::Map::new();
        for (n, v) in STAT_NAMES.iter().zip(s.stats) {
            o.insert(n.to_string(), json!(v));
        }
        o.insert("avg_iou".into(), json!(s.avg_iou));
        o.insert("per_class".into(), json!(s.per_class));
        return print_json(&Value::Object(o));
    }
    print!("{}", coco_text(&st.params, &s));
    Ok(())
}

/// pycocotools' summary lines, then AP per class.
fn coco_text(p: &CocoParams, s: &coco::Summary) -> String {
    let t = &p.iou_thrs;
    let all = if t.len() == 1 {
        format!("{:.2}", t[0])
    } else {
        format!("{:.2}:{:.2}", t[0], t[t.len() - 1])
    };
    let lines: [(bool, String, usize, usize); 12] = [
        (true, all.clone(), 0, 100),
        (true, "0.50".into(), 0, 100),
        (true, "0.75".into(), 0, 100),
        (true, all.clone(), 1, 100),
        (true, all.clone(), 2, 100),
        (true, all.clone(), 3, 100),
        (false, all.clone(), 0, 1),
        (false, all.clone(), 0, 10),
        (false, all.clone(), 0, 100),
        (false, all.clone(), 1, 100),
        (false, all.clone(), 2, 100),
        (false, all, 3, 100),
    ];
    let mut out = String::new();
    for ((ap, iou, area, md), v) in lines.iter().zip(s.stats) {
        let (title, kind) = if *ap {
            ("Average Precision", "(AP)")
        } else {
            ("Average Recall", "(AR)")
        };
        out += &format!(
            " {title:<18} {kind} @[ IoU={iou:<9} | area={:>6} | maxDets={md:>3} ] = {v:0.3}\n",
            AREA_NAMES[*area]
        );
    }
    out += &format!("\n{:>6}  {:<20} {:>8}\n", "id", "category", "AP");
    for c in &s.per_class {
        let ap = c.ap.map_or("-".to_string(), |v| format!("{v:.4}"));
        out += &format!("{:>6}  {:<20} {ap:>8}\n", c.category_id, c.name);
    }
    let iou = s.avg_iou.map_or("-".to_string(), |v| format!("{v:.4}"));
    out += &format!(
        "\naverage IoU of matched detections (IoU >= {:.2}): {iou}\n",
        s.first_iou
    );
    out
}

fn coco_voc(
    a: &CocoArgs,
    gt: &dataset::CocoGt,
    dt: &[dataset::DtAnn],
    conv: AreaConvention,
    interp: voc::Interpolation,
) -> Result<()> {
    let params = voc::VocParams {
        iou: a.iou.unwrap_or(0.5),
        convention: conv,
    };
    let st = voc::evaluate(gt, dt, params)?;
    let s = st.summarize(interp);
    let family = if interp == voc::Interpolation::ElevenPoint {
        "voc11"
    } else {
        "voc-all"
    };
    let name = |c: i64| gt.categories.get(&c).cloned().unwrap_or_default();
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let rows = report::voc_rows(family, &s, &name);
        report::write_summary(
            &dir.join(report::SUMMARY_FILE),
            &Provenance::default(),
            &rows,
        )?;
    }
    if a.json {
        let classes: Vec<Value> = s
            .classes
            .iter()
            .map(|c| {
                json!({"category_id": c.category_id, "name": name(c.category_id), "AP": c.ap,
                       "npos": c.npos, "tp": c.tp, "fp": c.fp, "avg_iou": c.avg_iou})
            })
            .collect();
        return print_json(
            &json!({"interp": family, "iou": st.params.iou, "mAP": s.map,
                                  "avg_iou": s.avg_iou, "per_class": classes}),
        );
    }
    println!(
        "{:>6}  {:<20} {:>8} {:>6} {:>6} {:>6}",
        "id", "category", "AP", "gt", "tp", "fp"
    );
    for c in &s.classes {
        let ap = c.ap.map_or("-".to_string(), |v| format!("{v:.4}"));
        println!(
            "{:>6}  {:<20} {ap:>8} {:>6} {:>6} {:>6}",
            c.category_id,
            name(c.category_id),
            c.npos,
            c.tp,
            c.fp
        );
    }
    let fmt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.4}"));
    println!("\nmAP ({family}, IoU >= {}): {}", st.params.iou, fmt(s.map));
    println!("average IoU of matched detections: {}", fmt(s.avg_iou));
    Ok(())
}

fn run_traj(a: TrajArgs) -> Result<()> {
    let gt = trajectory::csv::read(&a.gt)?;
    let pred = trajectory::csv::read(&a.pred)?;
    let st = trajectory::from_rows(&gt, &pred, &a.gt, &a.pred)?;
    let Some(s) = st.summarize() else {
        bail!("{}: no trajectories", a.gt.display());
    };
    let mut pairs = Vec::new();
    for p in &a.pair {
        let parts: Vec<&str> = p.split(':').collect();
        let (scene, x, y) = match parts[..] {
            [x, y] => ("", x, y),
            [s, x, y] => (s, x, y),
            _ => bail!("--pair {p:?}: expected A:B or SCENE:A:B"),
        };
        pairs.push(
            st.pair(scene, x, y)
                .with_context(|| format!("--pair {p}"))?,
        );
    }
    if a.json {
        let mut v = serde_json::to_value(&s)?;
        v["pairs"] = serde_json::to_value(&pairs)?;
        return print_json(&v);
    }
    println!(
        "agents {}  points {}  samples {}",
        s.agents, s.points, s.samples
    );
    println!("ADE {:.4}  FDE {:.4}", s.ade, s.fde);
    if s.samples > 1 {
        println!(
            "best-of-{} per agent: ADE {:.4}  FDE {:.4}",
            s.samples, s.min_ade_agent, s.min_fde_agent
        );
        println!(
            "best-of-{} per scene (Social GAN): ADE {:.4}  FDE {:.4}",
            s.samples, s.min_ade_scene, s.min_fde_scene
        );
    }
    println!("\nstep  mean displacement");
    for (i, d) in s.per_step.iter().enumerate() {
        println!("{:>4}  {d:.4}", i + 1);
    }
    for p in &pairs {
        println!(
            "\npair {}:{} (scene {:?}, {} steps): APE {:.4}  FPE {:.4}",
            p.a, p.b, p.scene, p.steps, p.ape, p.fpe
        );
    }
    Ok(())
}

fn run_pose(a: PoseArgs) -> Result<()> {
    let read = |p: &PathBuf| -> Result<Vec<Vec<pose::Joint>>> {
        let arr = npy::read(p)?;
        Ok(pose::poses_of(&arr).map_err(|e| e.in_file(p))?)
    };
    let (gt, pred) = (read(&a.gt)?, read(&a.pred)?);
    let joints = gt.first().map_or(0, Vec::len);
    if gt.len() != pred.len() || pred.first().map_or(0, Vec::len) != joints {
        bail!(
            "{} holds {} frames × {joints} joints but {} holds {} × {}",
            a.gt.display(),
            gt.len(),
            a.pred.display(),
            pred.len(),
            pred.first().map_or(0, Vec::len)
        );
    }
    let to_mm = if a.unit == "m" { 1000.0 } else { 1.0 };
    let mut st = PoseState::new(joints, to_mm)?;
    st.add_sequence("", "", &gt, &pred)?;
    let s = st.summarize();
    if a.json {
        return print_json(&serde_json::to_value(&s)?);
    }
    let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3}"));
    println!("frames {}  joints {joints}  (mm)", s.frames);
    println!(
        "MPJPE {}  P-MPJPE {}  N-MPJPE {}  MPJVE {}",
        f(s.mpjpe.mean),
        f(s.p_mpjpe.mean),
        f(s.n_mpjpe.mean),
        f(s.mpjve.mean)
    );
    println!("\njoint    MPJPE  P-MPJPE  N-MPJPE    MPJVE");
    for j in 0..joints {
        println!(
            "{j:>5} {:>8} {:>8} {:>8} {:>8}",
            f(s.mpjpe.per_joint[j]),
            f(s.p_mpjpe.per_joint[j]),
            f(s.n_mpjpe.per_joint[j]),
            f(s.mpjve.per_joint[j])
        );
    }
    Ok(())
}
