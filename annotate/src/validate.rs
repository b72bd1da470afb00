//! `annotate validate`: checks an annotation layer against its session: the session id, every
//! annotation on an existing frame, boxes inside the image, one class per track id, no track
//! id twice in a frame. (Source files are validated by importing them without writing.)

use crate::session_frames::SessionFrames;
use crate::{Annotations, Problem};
use std::collections::BTreeMap;

pub fn check_layer(path: &str, a: &Annotations, s: &SessionFrames) -> Vec<Problem> {
    let mut problems = Vec::new();
    let p = |m: String| Problem {
        file: path.to_string(),
        line: None,
        message: m,
    };
    if a.session_id != s.session_id {
        problems.push(p(format!(
            "refers to session {}, but the session given is {}",
            if a.session_id.is_empty() {
                "(none)"
            } else {
                &a.session_id
            },
            s.session_id
        )));
    }
    let mut classes: BTreeMap<u32, (String, String)> = BTreeMap::new();
    for ((cam, ts), f) in &a.frames {
        let where_ = format!("frame {} of camera {cam} (t = {ts} ns)", f.frame_index);
        let Some(c) = s.cameras.iter().find(|c| &c.name == cam) else {
            problems.push(p(format!("{where_}: the session has no camera {cam}")));
            continue;
        };
        if !c.frames.iter().any(|fr| fr.timestamp_ns == *ts) {
            problems.push(p(format!(
                "{where_}: the session has no frame at this time"
            )));
        }
        let mut seen = BTreeMap::new();
        for o in &f.objects {
            if let Some(b) = &o.r#box {
                let (w, h) = (c.width as f64, c.height as f64);
                if b.x < -0.5
                    || b.y < -0.5
                    || b.x + b.width > w + 0.5
                    || b.y + b.height > h + 0.5
                    || b.width < 0.0
                    || b.height < 0.0
                {
                    problems.push(p(format!(
                        "{where_}: box {:?} of track {} lies outside the {w}x{h} image",
                        [b.x, b.y, b.width, b.height],
                        o.track_id
                    )));
                }
            }
            if o.track_id == 0 {
                continue;
            }
            if seen.insert(o.track_id, ()).is_some() {
                problems.push(p(format!(
                    "{where_}: track id {} appears twice",
                    o.track_id
                )));
            }
            match classes.get(&o.track_id) {
                Some((class, first)) if *class != o.class_name => problems.push(p(format!(
                    "{where_}: track {} is a {} here but a {class} at {first}",
                    o.track_id, o.class_name
                ))),
                Some(_) => {}
                None => {
                    classes.insert(o.track_id, (o.class_name.clone(), where_.clone()));
                }
            }
        }
    }
    problems
}
