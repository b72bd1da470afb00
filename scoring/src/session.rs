//! The per-session state: everything one run scores against the annotation layer of its
//! session, family by family, before any summary is taken. States encode to bytes
//! ([`SessionState::to_bytes`]) and gather in a [`ScoreSet`], whose pooled state
//! ([`ScoreSet::pooled`]) gives, number for number and table byte for table byte, what
//! scoring all the sessions in one pass gives, whatever order the states arrived in.

use crate::error::Result;
use crate::families::{judge, localize, pair_table, proximities, LocalizationFrame, PairCounts};
use crate::join::{categories, class_boxes, in_truth_ids};
use crate::prediction::{self, PredictionState};
use crate::relation::RelationScoring;
use crate::{encoding, keypoints, pose};
use annotate::Annotations;
use metrics::detection::coco::{CocoParams, CocoState};
use metrics::detection::voc::{VocParams, VocState};
use metrics::keypoints::KeypointState;
use metrics::localization::LocalizationState;
use metrics::pose::PoseState;
use metrics::proximity::ProximityState;
use metrics::report::PairRow;
use metrics::verdict::VerdictState;
use metrics::{AreaConvention, Mergeable};
use std::collections::{BTreeMap, BTreeSet};

/// Frames of the run and the truth joined on (camera, frame time), and those on one side.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct FrameCounts {
    pub joined: u64,
    pub only_run: u64,
    pub only_gt: u64,
}

/// One run scored against its session's truth (or several, pooled). Detection image ids
/// are `0..images`, one per frame of either layer in (camera, time) order; category ids
/// are `categories`' (from 1, in class-name order).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SessionState {
    pub run_id: String,
    pub session_id: String,
    pub model_version: String,
    pub categories: BTreeMap<i64, String>,
    pub images: u64,
    pub frames: FrameCounts,
    pub coco: CocoState,
    pub voc: VocState,
    pub localization: LocalizationState,
    pub proximity: ProximityState,
    pub pairs: PairCounts,
    pub pair_rows: Vec<PairRow>,
    pub verdicts: VerdictState,
    pub prediction: Option<PredictionState>,
    pub pose: Option<PoseState>,
    /// Only for runs with a keypoint stage; absent from the encoding otherwise, so states
    /// of other runs keep their bytes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub keypoints: Option<KeypointState>,
    pub relation: Option<RelationScoring>,
}

/// The detection states of a category set: COCO at [.5:.95] and VOC at 0.5, every class
/// declared so that a class without boxes is still reported.
fn detection_states(categories: &BTreeMap<i64, String>) -> Result<(CocoState, VocState)> {
    let coco_params = CocoParams {
        convention: AreaConvention::Continuous,
        ..Default::default()
    };
    let coco = CocoState::new(coco_params, categories.clone())?;
    let mut voc = VocState::new(VocParams {
        iou: 0.5,
        convention: AreaConvention::Continuous,
    })?;
    for id in categories.keys() {
        voc.declare(*id);
    }
    Ok((coco, voc))
}

impl SessionState {
    fn empty(
        run_id: &str,
        session_id: &str,
        model_version: &str,
        cats: BTreeMap<i64, String>,
    ) -> Result<Self> {
        let (coco, voc) = detection_states(&cats)?;
        Ok(SessionState {
            run_id: run_id.into(),
            session_id: session_id.into(),
            model_version: model_version.into(),
            categories: cats,
            images: 0,
            frames: FrameCounts::default(),
            coco,
            voc,
            localization: LocalizationState::default(),
            proximity: ProximityState::default(),
            pairs: PairCounts::default(),
            pair_rows: Vec::new(),
            verdicts: VerdictState::default(),
            prediction: None,
            pose: None,
            keypoints: None,
            relation: None,
        })
    }

    /// Scores a run layer against the annotation layer of its session, joined on (camera,
    /// frame time). Frames on one side only are counted, not scored: a frame the run skipped
    /// is not a frame of misses, nor an unannotated frame one of false alarms. `run_id`
    /// names the run (the layer's own id, or its file's name when it records none).
    ///
    /// ```
    /// let (run, gt) = (annotate::Annotations::default(), annotate::Annotations::default());
    /// let state = scoring::SessionState::score(&run, &gt, "r1").unwrap();
    /// let bytes = state.to_bytes().unwrap();
    /// assert_eq!(scoring::SessionState::from_bytes(&bytes).unwrap(), state);
    /// assert_eq!(state.evaluate().frames_joined, 0);
    /// ```
    pub fn score(run: &Annotations, gt: &Annotations, run_id: &str) -> Result<SessionState> {
        let cat_of = categories([run, gt].into_iter());
        let cats = cat_of.iter().map(|(n, i)| (*i, n.clone())).collect();
        let mut st = Self::empty(run_id, &run.session_id, &run.model_version, cats)?;
        let scope = format!("{}/{run_id}/", run.session_id);
        let keys: BTreeSet<&(String, u64)> = run.frames.keys().chain(gt.frames.keys()).collect();
        st.images = keys.len() as u64;
        let mut relation = run
            .frames
            .values()
            .any(|f| !f.relations.is_empty())
            .then(RelationScoring::new)
            .transpose()?;
        for (image, key) in keys.iter().enumerate() {
            let (r, g) = match (run.frames.get(*key), gt.frames.get(*key)) {
                (Some(r), Some(g)) => (r, g),
                (Some(_), None) => {
                    st.frames.only_run += 1;
                    continue;
                }
                (None, _) => {
                    st.frames.only_gt += 1;
                    continue;
                }
            };
            st.frames.joined += 1;
            if let Some(rel) = relation.as_mut() {
                rel.add_frame(&format!("{scope}{}@{}", key.0, key.1), g, r)?;
            }
            let r = &in_truth_ids(g, r);
            let frame = LocalizationFrame {
                gt: g,
                run: r,
                gt_rectification: gt.rectifications.get(*key),
                run_rectification: run.rectifications.get(*key),
            };
            for (name, &cat) in &cat_of {
                let (gts, dets) = class_boxes(g, r, name);
                st.coco.add_image(image as i64, cat, &gts, dets.clone())?;
                st.voc.add_image(image as i64, cat, &gts, dets)?;
                localize(&mut st.localization, name, &frame)?;
            }
            proximities(&mut st.proximity, &mut st.pairs, g, r)?;
            st.pair_rows.extend(pair_table(key, g, r));
            judge(&mut st.verdicts, &scope, key.1, g, r)?;
        }
        st.prediction = prediction::score(run, gt, &scope)?;
        st.pose = pose::score(run, gt, &scope)?;
        st.keypoints = keypoints::score(run, gt)?;
        st.relation = relation;
        Ok(st)
    }

    /// The state in the stable, versioned encoding of [`crate::encoding`].
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        encoding::encode(self)
    }

    /// A state from [`SessionState::to_bytes`]; another encoding version is an error.
    pub fn from_bytes(bytes: &[u8]) -> Result<SessionState> {
        encoding::decode(bytes)
    }

    /// Folds `other` in after `self`, its images after `self`'s, both in the pooled
    /// category ids `cats` (name -> id) that must name every class of both.
    fn append(&mut self, other: &SessionState, cats: &BTreeMap<String, i64>) -> Result<()> {
        let id = |local: &BTreeMap<i64, String>, c: i64| {
            local
                .get(&c)
                .and_then(|n| cats.get(n))
                .copied()
                .unwrap_or(c)
        };
        let offset = self.images as i64;
        for (&(c, i), e) in &other.coco.evals {
            self.coco
                .evals
                .insert((id(&other.categories, c), i + offset), e.clone());
        }
        let voc = other
            .voc
            .clone()
            .rekey(|c| id(&other.categories, c), |i| i + offset);
        self.voc.merge(voc)?;
        self.images += other.images;
        self.frames.joined += other.frames.joined;
        self.frames.only_run += other.frames.only_run;
        self.frames.only_gt += other.frames.only_gt;
        self.localization.merge(other.localization.clone())?;
        self.proximity.merge(other.proximity.clone())?;
        self.pairs.add(&other.pairs);
        self.pair_rows.extend(other.pair_rows.iter().cloned());
        self.verdicts.merge(other.verdicts.clone())?;
        self.prediction = match (self.prediction.take(), other.prediction.clone()) {
            (Some(mut a), Some(b)) => {
                a.append(b)?;
                Some(a)
            }
            (a, b) => a.or(b),
        };
        self.pose = match (self.pose.take(), other.pose.clone()) {
            (Some(mut a), Some(b)) => {
                a.merge(b)?;
                Some(a)
            }
            (a, b) => a.or(b),
        };
        self.keypoints = match (self.keypoints.take(), other.keypoints.clone()) {
            (Some(mut a), Some(b)) => {
                a.merge(b)?;
                Some(a)
            }
            (a, b) => a.or(b),
        };
        self.relation = match (self.relation.take(), other.relation.clone()) {
            (Some(mut a), Some(b)) => {
                a.append(b)?;
                Some(a)
            }
            (a, b) => a.or(b),
        };
        Ok(())
    }
}

/// Session states keyed by (session id, run id): the unit that merges. Merging two sets is
/// their union, so it is exact and the same in any order; the same run scored twice into
/// equal states counts once.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ScoreSet {
    states: BTreeMap<(String, String), SessionState>,
}

impl ScoreSet {
    /// Adds one state; a different state under a (session, run) already present is an error.
    pub fn insert(&mut self, state: SessionState) -> metrics::Result<()> {
        let key = (state.session_id.clone(), state.run_id.clone());
        match self.states.get(&key) {
            Some(s) if *s != state => Err(metrics::Error::Merge(format!(
                "run {} of session {} scored twice, differently",
                key.1, key.0
            ))),
            Some(_) => Ok(()),
            None => {
                self.states.insert(key, state);
                Ok(())
            }
        }
    }

    /// The state of one run of one session.
    pub fn get(&self, session_id: &str, run_id: &str) -> Option<&SessionState> {
        self.states
            .get(&(session_id.to_string(), run_id.to_string()))
    }

    /// Every state, in (session id, run id) order.
    pub fn states(&self) -> impl Iterator<Item = &SessionState> {
        self.states.values()
    }

    /// Every state pooled into one, in (session id, run id) order: detection images and
    /// pair rows follow that order, categories are renumbered over every class name, and the
    /// ids name every distinct run, session and model version joined by `+`.
    pub fn pooled(&self) -> Result<SessionState> {
        let names: BTreeSet<&String> = self.states().flat_map(|s| s.categories.values()).collect();
        let cats: BTreeMap<String, i64> = names
            .into_iter()
            .enumerate()
            .map(|(i, n)| (n.clone(), i as i64 + 1))
            .collect();
        let joined = |f: fn(&SessionState) -> &String| {
            let mut seen: Vec<&str> = Vec::new();
            for s in self.states() {
                if !seen.contains(&f(s).as_str()) {
                    seen.push(f(s));
                }
            }
            seen.join("+")
        };
        let by_id = cats.iter().map(|(n, i)| (*i, n.clone())).collect();
        let mut out = SessionState::empty(
            &joined(|s| &s.run_id),
            &joined(|s| &s.session_id),
            &joined(|s| &s.model_version),
            by_id,
        )?;
        for s in self.states() {
            out.append(s, &cats)?;
        }
        Ok(out)
    }
}

impl Mergeable for ScoreSet {
    fn merge(&mut self, other: Self) -> metrics::Result<()> {
        other.states.into_values().try_for_each(|s| self.insert(s))
    }
}
