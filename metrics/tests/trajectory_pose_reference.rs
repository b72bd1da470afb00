//! ADE/FDE against Social GAN's definitions and the MPJPE family against VideoPose3D's,
//! on fixtures computed by `fixtures/make_fixtures.py` (ports of the reference lines).

mod common;

use common::{close, fixture, json, shared_reference};
use metrics::pose::{self, npy, PoseState};
use metrics::trajectory::{self, csv};

const TOL: f64 = 1e-9;

fn traj(pred: &str) -> trajectory::TrajSummary {
    let (g, p) = (fixture("traj/gt.csv"), fixture(pred));
    let st =
        trajectory::from_rows(&csv::read(&g).unwrap(), &csv::read(&p).unwrap(), &g, &p).unwrap();
    st.summarize().unwrap()
}

#[test]
fn ade_fde_equal_social_gan() {
    let want = json("traj/expected.json");
    let s1 = traj("traj/pred_k1.csv");
    assert_eq!((s1.samples, s1.agents, s1.points), (1, 9, 72));
    close(s1.ade, want["k1"]["ade"].as_f64().unwrap(), TOL, "ADE K=1");
    close(s1.fde, want["k1"]["fde"].as_f64().unwrap(), TOL, "FDE K=1");
    let s5 = traj("traj/pred_k5.csv");
    let w = &want["k5"];
    assert_eq!(s5.samples, 5);
    for (got, key) in [
        (s5.min_ade_scene, "min_ade_scene"),
        (s5.min_fde_scene, "min_fde_scene"),
        (s5.min_ade_agent, "min_ade_agent"),
        (s5.min_fde_agent, "min_fde_agent"),
        (s5.ade, "ade"),
    ] {
        close(got, w[key].as_f64().unwrap(), TOL, key);
    }
    for (i, (got, want)) in s5
        .per_step
        .iter()
        .zip(w["per_step"].as_array().unwrap())
        .enumerate()
    {
        close(
            *got,
            want.as_f64().unwrap(),
            TOL,
            &format!("step {}", i + 1),
        );
    }
    assert!(
        s5.min_ade_agent <= s5.min_ade_scene,
        "per-agent best is never worse"
    );
}

#[test]
fn ape_fpe_of_a_pair() {
    let want = &json("traj/expected.json")["pair_s1_0_s1_1_k1"];
    let (g, p) = (fixture("traj/gt.csv"), fixture("traj/pred_k1.csv"));
    let st =
        trajectory::from_rows(&csv::read(&g).unwrap(), &csv::read(&p).unwrap(), &g, &p).unwrap();
    let r = st.pair("s1", "s1_0", "s1_1").unwrap();
    close(r.ape, want["ape"].as_f64().unwrap(), TOL, "APE");
    close(r.fpe, want["fpe"].as_f64().unwrap(), TOL, "FPE");
    assert_eq!(r.steps, 8);
}

fn pose_summary(gt: &[Vec<pose::Joint>], pred: &[Vec<pose::Joint>]) -> pose::PoseSummary {
    let mut st = PoseState::new(gt[0].len(), 1.0).unwrap();
    st.add_sequence("", "", gt, pred).unwrap();
    st.summarize()
}

#[test]
fn mpjpe_family_equals_videopose3d() {
    let want = json("pose/expected.json");
    let gt = pose::poses_of(&npy::read(&fixture("pose/gt.npy")).unwrap()).unwrap();
    for (file, key) in [("pose/pred.npy", "f64"), ("pose/pred_f32.npy", "f32")] {
        let pred = pose::poses_of(&npy::read(&fixture(file)).unwrap()).unwrap();
        let s = pose_summary(&gt, &pred);
        let w = &want[key];
        close(
            s.mpjpe.mean.unwrap(),
            w["mpjpe"].as_f64().unwrap(),
            TOL,
            "MPJPE",
        );
        close(
            s.p_mpjpe.mean.unwrap(),
            w["p_mpjpe"].as_f64().unwrap(),
            TOL,
            "P-MPJPE",
        );
        close(
            s.n_mpjpe.mean.unwrap(),
            w["n_mpjpe"].as_f64().unwrap(),
            TOL,
            "N-MPJPE",
        );
        close(
            s.mpjve.mean.unwrap(),
            w["mean_velocity_error"].as_f64().unwrap(),
            TOL,
            "MPJVE",
        );
        for j in 0..17 {
            close(
                s.mpjpe.per_joint[j].unwrap(),
                w["mpjpe_per_joint"][j].as_f64().unwrap(),
                TOL,
                "MPJPE joint",
            );
            close(
                s.p_mpjpe.per_joint[j].unwrap(),
                w["p_mpjpe_per_joint"][j].as_f64().unwrap(),
                TOL,
                "P-MPJPE joint",
            );
        }
    }
}

#[test]
#[ignore = "needs ../shared/reference"]
fn mpjpe_family_equals_the_shared_videopose3d_fixture() {
    let p = shared_reference("vp3d_fixture.json");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap();
    let poses = |k: &str| -> Vec<Vec<pose::Joint>> {
        v[k].as_array()
            .unwrap()
            .iter()
            .map(|f| {
                f.as_array()
                    .unwrap()
                    .iter()
                    .map(|j| {
                        let c: Vec<f64> = j
                            .as_array()
                            .unwrap()
                            .iter()
                            .map(|x| x.as_f64().unwrap())
                            .collect();
                        [c[0], c[1], c[2]]
                    })
                    .collect()
            })
            .collect()
    };
    let s = pose_summary(&poses("target"), &poses("pred"));
    close(
        s.mpjpe.mean.unwrap(),
        v["mpjpe"].as_f64().unwrap(),
        TOL,
        "MPJPE",
    );
    close(
        s.p_mpjpe.mean.unwrap(),
        v["p_mpjpe"].as_f64().unwrap(),
        TOL,
        "P-MPJPE",
    );
    close(
        s.n_mpjpe.mean.unwrap(),
        v["n_mpjpe_4d_input"].as_f64().unwrap(),
        TOL,
        "N-MPJPE",
    );
    close(
        s.mpjve.mean.unwrap(),
        v["mean_velocity_error"].as_f64().unwrap(),
        TOL,
        "MPJVE",
    );
}

#[test]
fn per_action_means_and_millimetres() {
    let gt = vec![vec![[0.0, 0.0, 0.0]; 2]; 3];
    let mut pred = gt.clone();
    pred[0][0] = [0.003, 0.004, 0.0]; // 5 mm off
    let mut st = PoseState::new(2, 1000.0).unwrap();
    st.add_sequence("walk", "s1", &gt[..2], &pred[..2]).unwrap();
    st.add_sequence("sit", "s2", &gt[2..], &pred[2..]).unwrap();
    let s = st.summarize();
    close(
        s.per_action["walk"][0].unwrap(),
        5.0 / 4.0,
        1e-12,
        "walk MPJPE",
    );
    close(s.per_action["sit"][0].unwrap(), 0.0, 1e-12, "sit MPJPE");
    close(s.mpjpe.mean.unwrap(), 5.0 / 6.0, 1e-12, "MPJPE");
    close(s.mpjpe.per_joint[0].unwrap(), 5.0 / 3.0, 1e-12, "joint 0");
}
