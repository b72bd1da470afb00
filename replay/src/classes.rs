//! The detector's classes against the site's. A user's model (80 COCO classes, say) names
//! its classes its own way; the pipeline's `[detect.classes]` maps them onto the site's
//! (`person = "worker"`), and the classes it leaves out are dropped and counted. Without a
//! mapping an imported model must use the site's names: a detector whose outputs nothing
//! downstream understands is refused, never run silently.

use crate::detect::Detection;
use std::collections::BTreeMap;

/// Model class -> site class, from `[detect.classes]`.
#[derive(Debug, Clone)]
pub struct ClassMap {
    /// By model class id: the index into `site`, None when the class is dropped.
    to: Vec<Option<usize>>,
    /// The model's classes, by id.
    pub model: Vec<String>,
    /// The classes detections carry after mapping, in the order first mapped onto.
    pub site: Vec<String>,
    /// The mapping as the pipeline gives it.
    pub pairs: BTreeMap<String, String>,
}

impl ClassMap {
    /// The mapping of `model`'s classes (detector `name`); a key the model lacks is refused.
    pub fn new(
        name: &str,
        model: &[String],
        pairs: &BTreeMap<String, String>,
    ) -> Result<Self, String> {
        if let Some(from) = pairs.keys().find(|k| !model.contains(k)) {
            return Err(format!(
                "[detect.classes] maps {from:?}, which detector {name} does not have (its classes: {})",
                model.join(", ")
            ));
        }
        let mut site: Vec<String> = Vec::new();
        let to = model
            .iter()
            .map(|c| {
                let target = pairs.get(c)?;
                let at = site.iter().position(|s| s == target).unwrap_or_else(|| {
                    site.push(target.clone());
                    site.len() - 1
                });
                Some(at)
            })
            .collect();
        Ok(ClassMap {
            to,
            model: model.to_vec(),
            site,
            pairs: pairs.clone(),
        })
    }

    /// The detections of mapped classes, renumbered onto [`site`](Self::site), in order; and
    /// the model class ids of those dropped.
    pub fn apply(&self, dets: Vec<Detection>) -> (Vec<Detection>, Vec<usize>) {
        let mut dropped = Vec::new();
        let kept = dets
            .into_iter()
            .filter_map(|mut d| match self.to.get(d.class_id).copied().flatten() {
                Some(site) => {
                    d.class_id = site;
                    Some(d)
                }
                None => {
                    dropped.push(d.class_id);
                    None
                }
            })
            .collect();
        (kept, dropped)
    }
}

/// What a session's site is checked against before its first frame.
#[derive(Debug, Clone)]
pub struct ClassCheck {
    /// `name@version` of the detector.
    pub detector: String,
    pub model: Vec<String>,
    pub map: Option<ClassMap>,
    /// Imported models (cards with a `[source]`) must name only site classes when unmapped;
    /// the project's own detectors were trained on the simulator's classes and need only
    /// share some with the site (a lab site has no excavator).
    pub imported: bool,
}

impl ClassCheck {
    /// Refuses a mapping onto a class `site` lacks, naming both, and an unmapped model whose
    /// names are not the site's, listing the differences.
    pub fn check(&self, site: &BTreeMap<String, (String, f64)>) -> Result<(), String> {
        let site_list = || site.keys().cloned().collect::<Vec<_>>().join(", ");
        if let Some(map) = &self.map {
            for (from, to) in &map.pairs {
                if !site.contains_key(to) {
                    return Err(format!(
                        "[detect.classes] maps {from:?} onto {to:?}, which the session's site file lacks (its classes: {})",
                        site_list()
                    ));
                }
            }
            return Ok(());
        }
        let unknown: Vec<&str> = self
            .model
            .iter()
            .filter(|c| !site.contains_key(*c))
            .map(String::as_str)
            .collect();
        let none_shared = unknown.len() == self.model.len() && !self.model.is_empty();
        if (self.imported && !unknown.is_empty()) || none_shared {
            let shown: Vec<&str> = unknown.iter().take(12).copied().collect();
            let more = unknown.len().saturating_sub(shown.len());
            return Err(format!(
                "detector {}'s classes are not the site's: {} of its {} classes are not site classes ({}{}); the site's are {}. Map them in the pipeline's [detect.classes], e.g. person = \"worker\"",
                self.detector,
                unknown.len(),
                self.model.len(),
                shown.join(", "),
                if more > 0 { format!(", and {more} more") } else { String::new() },
                site_list()
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    fn site(v: &[&str]) -> BTreeMap<String, (String, f64)> {
        v.iter()
            .map(|s| (s.to_string(), ("worker".to_string(), 1.0)))
            .collect()
    }

    #[test]
    fn mapped_classes_are_renumbered_and_the_rest_dropped() {
        let pairs: BTreeMap<String, String> = [("person", "worker"), ("truck", "truck")]
            .iter()
            .map(|(a, b)| (a.to_string(), b.to_string()))
            .collect();
        let m = ClassMap::new("m@v1", &names(&["person", "car", "truck"]), &pairs).expect("ok");
        assert_eq!(m.site, names(&["worker", "truck"]));
        let d = |c| Detection {
            bbox: [0.0; 4],
            class_id: c,
            score: 1.0,
        };
        let (kept, dropped) = m.apply(vec![d(2), d(1), d(0), d(1)]);
        let ids: Vec<usize> = kept.iter().map(|k| k.class_id).collect();
        assert_eq!((ids, dropped), (vec![1, 0], vec![1, 1]));
        let e = ClassMap::new("m@v1", &names(&["car"]), &pairs).expect_err("person");
        assert!(e.contains("\"person\"") && e.contains("m@v1"), "{e}");
    }

    #[test]
    fn the_site_is_checked() {
        let pairs: BTreeMap<String, String> = [("person".to_string(), "workr".to_string())].into();
        let model = names(&["person", "car"]);
        let check = ClassCheck {
            detector: "m@v1".into(),
            model: model.clone(),
            map: Some(ClassMap::new("m@v1", &model, &pairs).expect("ok")),
            imported: true,
        };
        let e = check.check(&site(&["worker", "truck"])).expect_err("typo");
        assert!(
            e.contains("\"person\" onto \"workr\"") && e.contains("truck, worker"),
            "{e}"
        );
        let unmapped = ClassCheck { map: None, ..check };
        let e = unmapped
            .check(&site(&["worker", "car"]))
            .expect_err("person");
        assert!(
            e.contains("1 of its 2 classes") && e.contains("(person)"),
            "{e}"
        );
        let project = ClassCheck {
            imported: false,
            ..unmapped.clone()
        };
        assert!(project.check(&site(&["car"])).is_ok(), "some shared");
        assert!(project.check(&site(&["worker"])).is_err(), "none shared");
    }
}
