//! The standalone evaluators of files people already have: COCO-format detections (COCO
//! 101-point, VOC 11-point or all-point), trajectory CSVs and 3D-pose `.npy` arrays, each
//! into a typed report that renders the terminal text and serializes to the `--json` form.

use crate::error::{Error, Result};
use metrics::detection::coco::{
    self, ClassAp, CocoParams, CocoState, Summary, AREA_NAMES, STAT_NAMES,
};
use metrics::detection::dataset;
use metrics::detection::voc::{self, VocSummary};
use metrics::pose::{self, npy, PoseState, PoseSummary};
use metrics::report::{self, Provenance};
use metrics::trajectory::{self, PairRow, TrajSummary};
use metrics::AreaConvention;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::{Path, PathBuf};

/// How detections are matched and averaged (`--interp` of `sitecap metrics coco`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Interp {
    /// COCO AP@[.5:.95], 101 recall points, with AP50, AP75, APs/m/l, AR1/10/100, ARs/m/l.
    Coco101,
    /// PASCAL VOC 11-point interpolated AP (VOC2007; the seed's eq. 2.1).
    Voc11,
    /// PASCAL VOC all-point AP (VOC2010 onwards).
    VocAll,
}

/// The options of a detection evaluation (options of `sitecap metrics coco`, whose help
/// their comments are).
#[derive(Clone, Copy, Debug, clap::Args)]
pub struct DetectionOptions {
    /// IoU threshold.
    #[arg(long)]
    pub iou: Option<f64>,
    #[arg(long, value_enum, default_value = "coco101")]
    pub interp: Interp,
    /// Box areas with the VOC devkit's +1 pixel ((w+1)(h+1)) in IoU.
    #[arg(long)]
    pub plus_one: bool,
}

/// Detection: COCO ground truth (images, annotations, categories) against a results list.
///
/// coco101 reports the twelve numbers pycocotools' `summarize()` prints; `--iou T` there
/// evaluates at that single IoU threshold instead of [.5:.95] (as `params.iouThrs = [T]`).
/// voc11 / voc-all match with the VOC devkit's rule at `--iou` (default 0.5).
#[derive(clap::Args)]
pub struct CocoFiles {
    /// Ground truth, COCO json.
    #[arg(long)]
    pub gt: PathBuf,
    /// Detections, a COCO results list: [{image_id, category_id, bbox, score}, ...].
    #[arg(long)]
    pub dt: PathBuf,
    #[command(flatten)]
    pub options: DetectionOptions,
    /// Print one JSON object (pycocotools' stat names) instead of text.
    #[arg(long)]
    pub json: bool,
    /// Write the Parquet summary (and, for coco101, per-detection) tables into DIR.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// Trajectories: CSV `frame,agent,x,y` (metres); predictions may add a `sample` column
/// (K samples) and both a `scene` column. Reports ADE/FDE, best-of-K per agent and per
/// scene (Social GAN), the error per prediction step and per agent.
#[derive(clap::Args)]
pub struct TrajFiles {
    #[arg(long)]
    pub gt: PathBuf,
    #[arg(long)]
    pub pred: PathBuf,
    /// APE/FPE of the distance between two agents: A:B or SCENE:A:B (repeatable).
    #[arg(long, value_name = "A:B")]
    pub pair: Vec<String>,
    #[arg(long)]
    pub json: bool,
}

/// 3D poses: .npy float32/float64 arrays frames × joints × 3 (17 joints, Human3.6M order).
/// Reports MPJPE, P-MPJPE, N-MPJPE and the mean per-joint velocity error in mm, per joint.
#[derive(clap::Args)]
pub struct PoseFiles {
    #[arg(long)]
    pub gt: PathBuf,
    #[arg(long)]
    pub pred: PathBuf,
    /// Unit of the arrays.
    #[arg(long, default_value = "m", value_parser = ["m", "mm"])]
    pub unit: String,
    #[arg(long)]
    pub json: bool,
}

impl CocoFiles {
    /// Evaluates the files, writing the tables with `--out`.
    pub fn evaluate(&self) -> Result<DetectionReport> {
        let r = detection(&self.gt, &self.dt, self.options)?;
        if let Some(dir) = &self.out {
            r.write(dir).map_err(|e| {
                Error::Input(format!("writing the report into {}: {e}", dir.display()))
            })?;
        }
        Ok(r)
    }
}

impl TrajFiles {
    pub fn evaluate(&self) -> Result<TrajReport> {
        trajectories(&self.gt, &self.pred, &self.pair)
    }
}

impl PoseFiles {
    pub fn evaluate(&self) -> Result<PoseReport> {
        poses(
            &self.gt,
            &self.pred,
            if self.unit == "m" { 1000.0 } else { 1.0 },
        )
    }
}

/// A detection evaluation of a COCO ground truth against a results list.
pub enum DetectionReport {
    Coco {
        state: CocoState,
        summary: Summary,
    },
    Voc {
        family: &'static str,
        iou: f64,
        summary: VocSummary,
        names: BTreeMap<i64, String>,
    },
}

/// The `--json` form of a COCO evaluation: pycocotools' stat names, then the rest.
#[derive(Serialize)]
pub struct CocoJson<'a> {
    #[serde(flatten)]
    pub stats: BTreeMap<&'static str, f64>,
    pub avg_iou: Option<f64>,
    pub per_class: &'a [ClassAp],
}

/// One class of a VOC evaluation in `--json`.
#[derive(Serialize)]
pub struct VocClassJson {
    pub category_id: i64,
    pub name: String,
    #[serde(rename = "AP")]
    pub ap: Option<f64>,
    pub npos: u64,
    pub tp: u64,
    pub fp: u64,
    pub avg_iou: Option<f64>,
}

/// The `--json` form of a VOC evaluation.
#[derive(Serialize)]
pub struct VocJson {
    pub interp: &'static str,
    pub iou: f64,
    #[serde(rename = "mAP")]
    pub map: Option<f64>,
    pub avg_iou: Option<f64>,
    pub per_class: Vec<VocClassJson>,
}

/// Either form, as the report's kind decides.
#[derive(Serialize)]
#[serde(untagged)]
pub enum DetectionJson<'a> {
    Coco(CocoJson<'a>),
    Voc(VocJson),
}

/// Evaluates a COCO results file against a COCO ground-truth file.
pub fn detection(gt: &Path, dt: &Path, o: DetectionOptions) -> Result<DetectionReport> {
    let conv = if o.plus_one {
        AreaConvention::PlusOne
    } else {
        AreaConvention::Continuous
    };
    if let Some(t) = o.iou.filter(|t| !(0.0..=1.0).contains(t)) {
        return Err(Error::Input(format!("--iou {t} is not in [0, 1]")));
    }
    let gt = dataset::load_gt(gt)?;
    let dt = dataset::load_dt(dt, &gt)?;
    let (family, interp) = match o.interp {
        Interp::Coco101 => {
            let params = match o.iou {
                Some(t) => CocoParams::at_iou(t, conv)?,
                None => CocoParams {
                    convention: conv,
                    ..Default::default()
                },
            };
            let state = coco::evaluate(&gt, &dt, params)?;
            let summary = state.summarize();
            return Ok(DetectionReport::Coco { state, summary });
        }
        Interp::Voc11 => ("voc11", voc::Interpolation::ElevenPoint),
        Interp::VocAll => ("voc-all", voc::Interpolation::AllPoint),
    };
    let params = voc::VocParams {
        iou: o.iou.unwrap_or(0.5),
        convention: conv,
    };
    let st = voc::evaluate(&gt, &dt, params)?;
    Ok(DetectionReport::Voc {
        family,
        iou: st.params.iou,
        summary: st.summarize(interp),
        names: gt.categories,
    })
}

fn fmt4(v: Option<f64>) -> String {
    v.map_or("-".to_string(), |v| format!("{v:.4}"))
}

impl DetectionReport {
    fn name(names: &BTreeMap<i64, String>, c: i64) -> String {
        names.get(&c).cloned().unwrap_or_default()
    }

    /// Writes the Parquet summary (and, for COCO, the per-detection table) into `dir`.
    pub fn write(&self, dir: &Path) -> Result<()> {
        match self {
            DetectionReport::Coco { state, summary } => {
                report::write_coco(dir, &Provenance::default(), state, summary)?;
            }
            DetectionReport::Voc {
                family,
                summary,
                names,
                ..
            } => {
                std::fs::create_dir_all(dir).map_err(|source| Error::Io {
                    dir: dir.display().to_string(),
                    source,
                })?;
                let rows = report::voc_rows(family, summary, &|c| Self::name(names, c));
                report::write_summary(
                    &dir.join(report::SUMMARY_FILE),
                    &Provenance::default(),
                    &rows,
                )?;
            }
        }
        Ok(())
    }

    pub fn json(&self) -> DetectionJson<'_> {
        match self {
            DetectionReport::Coco { summary: s, .. } => DetectionJson::Coco(CocoJson {
                stats: STAT_NAMES.iter().copied().zip(s.stats).collect(),
                avg_iou: s.avg_iou,
                per_class: &s.per_class,
            }),
            DetectionReport::Voc {
                family,
                iou,
                summary: s,
                names,
            } => DetectionJson::Voc(VocJson {
                interp: family,
                iou: *iou,
                map: s.map,
                avg_iou: s.avg_iou,
                per_class: s
                    .classes
                    .iter()
                    .map(|c| VocClassJson {
                        category_id: c.category_id,
                        name: Self::name(names, c.category_id),
                        ap: c.ap,
                        npos: c.npos,
                        tp: c.tp,
                        fp: c.fp,
                        avg_iou: c.avg_iou,
                    })
                    .collect(),
            }),
        }
    }

    /// The terminal text: pycocotools' summary lines and AP per class, or the VOC table.
    pub fn text(&self) -> String {
        match self {
            DetectionReport::Coco { state, summary } => coco_text(&state.params, summary),
            DetectionReport::Voc {
                family,
                iou,
                summary: s,
                names,
            } => {
                let mut out = format!(
                    "{:>6}  {:<20} {:>8} {:>6} {:>6} {:>6}\n",
                    "id", "category", "AP", "gt", "tp", "fp"
                );
                for c in &s.classes {
                    let name = Self::name(names, c.category_id);
                    let ap = fmt4(c.ap);
                    let _ = writeln!(
                        out,
                        "{:>6}  {name:<20} {ap:>8} {:>6} {:>6} {:>6}",
                        c.category_id, c.npos, c.tp, c.fp
                    );
                }
                let _ = writeln!(out, "\nmAP ({family}, IoU >= {iou}): {}", fmt4(s.map));
                let _ = writeln!(
                    out,
                    "average IoU of matched detections: {}",
                    fmt4(s.avg_iou)
                );
                out
            }
        }
    }
}

/// pycocotools' summary lines, then AP per class.
fn coco_text(p: &CocoParams, s: &Summary) -> String {
    let t = &p.iou_thrs;
    let all = if t.len() == 1 {
        format!("{:.2}", t[0])
    } else {
        format!("{:.2}:{:.2}", t[0], t[t.len() - 1])
    };
    // (AP or AR, IoU, area range, max detections) of each of the twelve stats.
    let lines: [(bool, &str, usize, usize); 12] = [
        (true, &all, 0, 100),
        (true, "0.50", 0, 100),
        (true, "0.75", 0, 100),
        (true, &all, 1, 100),
        (true, &all, 2, 100),
        (true, &all, 3, 100),
        (false, &all, 0, 1),
        (false, &all, 0, 10),
        (false, &all, 0, 100),
        (false, &all, 1, 100),
        (false, &all, 2, 100),
        (false, &all, 3, 100),
    ];
    let mut out = String::new();
    for ((ap, iou, area, md), v) in lines.iter().zip(s.stats) {
        let (title, kind) = if *ap {
            ("Average Precision", "(AP)")
        } else {
            ("Average Recall", "(AR)")
        };
        let _ = writeln!(
            out,
            " {title:<18} {kind} @[ IoU={iou:<9} | area={:>6} | maxDets={md:>3} ] = {v:0.3}",
            AREA_NAMES[*area]
        );
    }
    let _ = writeln!(out, "\n{:>6}  {:<20} {:>8}", "id", "category", "AP");
    for c in &s.per_class {
        let _ = writeln!(
            out,
            "{:>6}  {:<20} {:>8}",
            c.category_id,
            c.name,
            fmt4(c.ap)
        );
    }
    let _ = writeln!(
        out,
        "\naverage IoU of matched detections (IoU >= {:.2}): {}",
        s.first_iou,
        fmt4(s.avg_iou)
    );
    out
}

/// Trajectory errors of predicted CSV tracks against true ones, with the pairs asked for.
#[derive(Serialize)]
pub struct TrajReport {
    #[serde(flatten)]
    pub summary: TrajSummary,
    pub pairs: Vec<PairRow>,
}

/// Evaluates trajectory CSVs; `pairs` are `A:B` or `SCENE:A:B`.
pub fn trajectories(gt: &Path, pred: &Path, pairs: &[String]) -> Result<TrajReport> {
    let st = trajectory::from_rows(
        &trajectory::csv::read(gt)?,
        &trajectory::csv::read(pred)?,
        gt,
        pred,
    )?;
    let Some(summary) = st.summarize() else {
        return Err(Error::Input(format!("{}: no trajectories", gt.display())));
    };
    let mut rows = Vec::new();
    for p in pairs {
        let parts: Vec<&str> = p.split(':').collect();
        let (scene, x, y) = match parts[..] {
            [x, y] => ("", x, y),
            [s, x, y] => (s, x, y),
            _ => {
                return Err(Error::Input(format!(
                    "--pair {p:?}: expected A:B or SCENE:A:B"
                )))
            }
        };
        rows.push(
            st.pair(scene, x, y)
                .map_err(|e| Error::Input(format!("--pair {p}: {e}")))?,
        );
    }
    Ok(TrajReport {
        summary,
        pairs: rows,
    })
}

impl TrajReport {
    pub fn text(&self) -> String {
        let s = &self.summary;
        let mut out = format!(
            "agents {}  points {}  samples {}\n",
            s.agents, s.points, s.samples
        );
        let _ = writeln!(out, "ADE {:.4}  FDE {:.4}", s.ade, s.fde);
        if s.samples > 1 {
            let _ = writeln!(
                out,
                "best-of-{} per agent: ADE {:.4}  FDE {:.4}",
                s.samples, s.min_ade_agent, s.min_fde_agent
            );
            let _ = writeln!(
                out,
                "best-of-{} per scene (Social GAN): ADE {:.4}  FDE {:.4}",
                s.samples, s.min_ade_scene, s.min_fde_scene
            );
        }
        out += "\nstep  mean displacement\n";
        for (i, d) in s.per_step.iter().enumerate() {
            let _ = writeln!(out, "{:>4}  {d:.4}", i + 1);
        }
        for p in &self.pairs {
            let _ = writeln!(
                out,
                "\npair {}:{} (scene {:?}, {} steps): APE {:.4}  FPE {:.4}",
                p.a, p.b, p.scene, p.steps, p.ape, p.fpe
            );
        }
        out
    }
}

/// 3D pose errors of predicted `.npy` poses against true ones.
pub struct PoseReport {
    pub joints: usize,
    pub summary: PoseSummary,
}

/// Evaluates two `.npy` pose arrays (frames × joints × 3); `to_mm` converts their unit.
pub fn poses(gt: &Path, pred: &Path, to_mm: f64) -> Result<PoseReport> {
    let read = |p: &Path| -> Result<Vec<Vec<pose::Joint>>> {
        Ok(pose::poses_of(&npy::read(p)?).map_err(|e| e.in_file(p))?)
    };
    let (g, q) = (read(gt)?, read(pred)?);
    let joints = g.first().map_or(0, Vec::len);
    if g.len() != q.len() || q.first().map_or(0, Vec::len) != joints {
        return Err(Error::Input(format!(
            "{} holds {} frames × {joints} joints but {} holds {} × {}",
            gt.display(),
            g.len(),
            pred.display(),
            q.len(),
            q.first().map_or(0, Vec::len)
        )));
    }
    let mut st = PoseState::new(joints, to_mm)?;
    st.add_sequence("", "", &g, &q)?;
    Ok(PoseReport {
        joints,
        summary: st.summarize(),
    })
}

impl PoseReport {
    pub fn text(&self) -> String {
        let (s, joints) = (&self.summary, self.joints);
        let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3}"));
        let mut out = format!("frames {}  joints {joints}  (mm)\n", s.frames);
        let _ = writeln!(
            out,
            "MPJPE {}  P-MPJPE {}  N-MPJPE {}  MPJVE {}",
            f(s.mpjpe.mean),
            f(s.p_mpjpe.mean),
            f(s.n_mpjpe.mean),
            f(s.mpjve.mean)
        );
        out += "\njoint    MPJPE  P-MPJPE  N-MPJPE    MPJVE\n";
        for j in 0..joints {
            let _ = writeln!(
                out,
                "{j:>5} {:>8} {:>8} {:>8} {:>8}",
                f(s.mpjpe.per_joint[j]),
                f(s.p_mpjpe.per_joint[j]),
                f(s.n_mpjpe.per_joint[j]),
                f(s.mpjve.per_joint[j])
            );
        }
        out
    }
}
