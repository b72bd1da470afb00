//! The relate stage: p(co-working) of every worker–machine pair, from the relation
//! classifier over each camera's recent tracked boxes.

use crate::frame::FrameContext;
use crate::relate::{Boxes, Relater};
use crate::stage::{Stage, StageError};
use opencv::prelude::MatTraitConst;
use schemas::proto;
use std::collections::BTreeMap;

pub struct Relate {
    relater: Relater,
    /// Box histories, by camera.
    boxes: BTreeMap<String, Boxes>,
}

impl Relate {
    pub fn new(relater: Relater) -> Relate {
        Relate {
            relater,
            boxes: BTreeMap::new(),
        }
    }
}

impl Stage for Relate {
    fn name(&self) -> &'static str {
        "relate"
    }

    fn run(&mut self, ctx: &mut FrameContext<'_>) -> Result<(), StageError> {
        let boxes = self.boxes.entry(ctx.frame.camera.clone()).or_default();
        boxes.step(ctx.decoded_index, &ctx.tracked_boxes());
        let size = (f64::from(ctx.image.cols()), f64::from(ctx.image.rows()));
        let fr = &ctx.frame;
        let relations =
            self.relater
                .relate(u64::from(fr.frame_index), &ctx.proximities, boxes, size)?;
        ctx.relations = Some(proto::FrameRelations {
            frame: Some(fr.clone()),
            relations,
        });
        Ok(())
    }
}
