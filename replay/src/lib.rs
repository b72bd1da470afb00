//! The replay engine: deterministic pipelines over archived sessions, one session into one
//! run file, the same file byte for byte at any thread count.
//!
//! # Codemap
//!
//! | module | what it does |
//! |---|---|
//! | [`engine`] | the file driver: [`engine::replay`] reads a session, pushes its frames into an [`Engine`] in batches of 16, writes each frame's records and the run's provenance, and names the run (`ReplayOptions`, `RunResult`, `ReplayError`) |
//! | [`error`] | `ReplayError`, what stops a replay of a session file (shared by `engine` and `session`) |
//! | [`runner`] | the I/O-free [`Engine`]: [`Engine::push_frame`] / [`Engine::push_batch`] decode and detect (in parallel for a batch), then run the stages in order, timing each |
//! | [`frame`] | the data of a frame: [`FrameInput`] in, [`FrameContext`] through the stages, [`FrameOutput`] out; the session's [`Site`] |
//! | [`stage`] | the [`Stage`] trait, [`StageError`], [`StageTimes`] |
//! | [`stages`] | the stages, built in order from the pipeline by [`stages::build`]: `locate` (track, rectify, localize; or true tracks), `predict`, `relate`, `pose`, `verdict` |
//! | [`record`] | a frame's records (topic, time, typed message) in run-file order, and their writer |
//! | `overlay` | the Foxglove image overlay and ground-plane scene of a frame |
//! | [`models`] | finding a pipeline's models in the registry and loading them: the detector pool, the later stages' models |
//! | [`pipeline`] | the pipeline TOML: [`pipeline::LoadedPipeline::load`] / [`parse`](pipeline::LoadedPipeline::parse) |
//! | [`registry`] | model cards and files by `name@version` |
//! | [`onnx_runtime`], [`onnx_model`] | the ONNX Runtime library, and [`onnx_model::OnnxModel`], through which every model loads with its own intra-op thread count |
//! | [`detect`], [`track`], [`rectify`], [`localize`], [`predict`], [`trajectory_model`], [`relate`], [`pose`] | each stage's algorithm, free of the engine |
//! | [`warm`] | models kept loaded from one run to the next (the fleet's long-lived worker) |
//! | [`annotations`] | ground truth fed into a run from an annotation layer (`--tracks-from`, `--keypoints-from`) |
//!
//! Geometry shared with other crates (the 3×3 homography algebra, IoU) is
//! `schemas::geometry`; the hazard roadmap's rules are `schemas::hazard`.
//!
//! ## The data flow of a frame
//!
//! 1. The driver reads a `/cam/<c>/image` message and makes a [`FrameInput`] (camera,
//!    time, encoded bytes, the robots' telemetry so far, the annotation layers' truth).
//! 2. [`Engine::push_batch`] numbers it among its camera's frames, then decodes and
//!    detects it on a pool thread with that thread's own detector session (stateless, in
//!    parallel with the rest of the batch). A frame that does not decode becomes a failed
//!    [`FrameOutput`]: every record saying why.
//! 3. In push order, a [`FrameContext`] carries the frame through the stages: track →
//!    rectify → localize (objects, ground positions, proximities) → predict → relate →
//!    pose → verdict. Each reads what earlier stages wrote and keeps its per-camera state.
//! 4. [`FrameContext::into_output`] gives the [`FrameOutput`]; [`record::records`] turns it
//!    into the run file's records (objects, rectification, proximities, verdicts,
//!    relations, trajectories, poses, failure, overlay, scene), which the driver writes.
//!
//! # Adding a stage
//!
//! 1. **Implement [`Stage`]** in a new file under `replay/src/stages/`: a struct owning
//!    its model (if any) and its per-camera state (a `BTreeMap<String, _>` keyed by
//!    `ctx.frame.camera`); `name()` and `run(&mut self, ctx)`, reading the
//!    [`FrameContext`] fields earlier stages wrote and writing its own (add a field to
//!    [`FrameContext`], and to [`FrameOutput`] if it is recorded). Put the algorithm in a
//!    module of its own, free of the engine, with its unit tests.
//! 2. **Register it in the pipeline**: its TOML table in [`pipeline`] (with
//!    `deny_unknown_fields`, and `examples/pipeline-v1.toml` documenting every key), its
//!    model (if any) in [`models`] and [`stages::StageModels`], and its place in
//!    [`stages::build`]. Name its seconds in [`StageTimes::add`].
//! 3. **Its records**: a topic in `schemas::topics`, a [`record::Message`] variant and its
//!    place in [`record::records`] (order is part of the run file's bytes); a new proto
//!    message in `schemas/proto`.
//! 4. **Tests**: unit tests of the algorithm; a test in `stages/mod.rs` running the built
//!    stages on a synthetic frame; an end-to-end replay in `tests/replay.rs`; and
//!    `tests/golden.rs` must still pass for every pipeline without the stage.
//!
//! The example below follows the checklist's first step with a stage of its own, inserted
//! after the verdict with [`Engine::insert_stage`], on a synthetic frame with true tracks:
//!
//! ```
//! use opencv::core::{Mat, Scalar, CV_8UC3};
//! use replay::annotations::{TrueFrame, TrueObject};
//! use replay::models::Models;
//! use replay::pipeline::LoadedPipeline;
//! use replay::{Engine, EngineOptions, FrameContext, FrameInput, Image, Site, Stage, StageError};
//! use schemas::proto::HazardLevel;
//!
//! /// Any pair closer than 2 m is hazardous, whatever the roadmap said.
//! struct TooClose;
//!
//! impl Stage for TooClose {
//!     fn name(&self) -> &'static str {
//!         "too-close"
//!     }
//!     fn run(&mut self, ctx: &mut FrameContext<'_>) -> Result<(), StageError> {
//!         for v in ctx.verdicts.iter_mut().filter(|v| v.distance_m < 2.0) {
//!             v.level = HazardLevel::Hazardous as i32;
//!             v.reason = format!("{:.2} m: too close", v.distance_m);
//!         }
//!         Ok(())
//!     }
//! }
//!
//! let text = "[pipeline]\nname = \"t\"\n[detect]\nmodel = \"det@1\"\n";
//! let p = LoadedPipeline::parse(text, "t.toml")?;
//! let mut engine = Engine::new(&p, Models::default(), EngineOptions { true_tracks: true });
//! engine.insert_stage(engine.stage_names().len(), Box::new(TooClose));
//! assert_eq!(engine.stage_names(), ["localize", "verdict", "too-close"]);
//!
//! let mut site = Site::default();
//! site.classes.insert("worker".into(), ("worker".into(), 0.5));
//! site.classes.insert("excavator".into(), ("machine".into(), 5.0));
//! engine.set_site(site);
//! let object = |track_id, class: &str, x| TrueObject {
//!     track_id,
//!     class_name: class.into(),
//!     bbox: [0.0, 0.0, 10.0, 20.0],
//!     world: Some((x, 0.0)),
//! };
//! let mat = Mat::new_rows_cols_with_default(48, 64, CV_8UC3, Scalar::all(0.0))?;
//! let mut frame = FrameInput::new("cam", 1_000, Image::Decoded(mat));
//! frame.tracks = Some(TrueFrame {
//!     objects: vec![object(1, "worker", 0.0), object(2, "excavator", 1.5)],
//!     keypoints: Default::default(),
//! });
//! let out = engine.push_frame(frame)?;
//! let v = &out.verdicts.verdicts[0];
//! assert_eq!((v.level, v.reason.as_str()), (HazardLevel::Hazardous as i32, "1.50 m: too close"));
//! assert!(engine.stage_times().other_s.contains_key("too-close"));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod annotations;
pub mod batch;
pub mod classes;
pub mod detect;
pub mod engine;
pub mod error;
pub mod footprint;
pub mod frame;
pub mod import;
pub mod keypoints;
pub mod localize;
pub mod models;
pub mod onnx_graph;
pub mod onnx_model;
pub mod onnx_runtime;
mod overlay;
pub mod pipeline;
pub mod pose;
pub mod predict;
pub mod record;
pub mod rectify;
pub mod registry;
pub mod relate;
pub mod runner;
pub mod session;
pub mod stage;
pub mod stages;
pub mod track;
pub mod trajectory_model;
pub mod verify;
pub mod warm;

pub use frame::{FrameContext, FrameInput, FrameOutput, FramePool, Image, Site};
pub use runner::{Engine, EngineError, EngineOptions};
pub use stage::{Stage, StageError, StageTimes};
