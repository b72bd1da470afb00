//! `sitecap simulate`: synthetic site sessions with exact ground truth. A scenario (TOML)
//! describes a ground plane in metres, a camera and its motion, and entities on scripted
//! paths; the simulator renders every frame with OpenCV into a session file (written by
//! `ingest`'s session writer, so it is a session like any other) and writes the matching
//! annotation layer, whose every number is known exactly.

pub mod camera;
pub mod coverage;
pub mod export;
pub mod geometry;
pub mod render;
pub mod scenario;
pub mod skeleton;
pub mod truth;
pub mod world;

use camera::CameraModel;
use ingest::site::LoadedSite;
use ingest::{Frame, FrameSource, IngestError, IngestResult, SessionSpec};
use scenario::LoadedScenario;
use schemas::layer::LAYER_RECORD;
use schemas::proto;
use schemas::topics;
use schemas::writer::{LayerOptions, LayerWriter};
use std::path::{Path, PathBuf};
use world::World;

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("{0}")]
    Scenario(#[from] scenario::ScenarioError),
    #[error("{0}")]
    Ingest(#[from] IngestError),
    #[error("{0}")]
    Write(#[from] schemas::writer::WriteError),
    #[error("rendering failed: {0}")]
    Render(#[from] opencv::Error),
    #[error("{0}")]
    Export(String),
    #[error("{0}")]
    Video(#[from] video::VideoError),
}

pub struct SimulateOptions {
    pub scenario: LoadedScenario,
    /// How the camera's frames are stored: JPEG images (the default) or H.264 video.
    pub video: SimVideo,
    pub seed: u64,
    pub out_dir: PathBuf,
    pub export_yolo: Option<PathBuf>,
    pub progress: bool,
    pub existing_ok: bool,
}

#[derive(Debug, serde::Serialize)]
pub struct SimResult {
    pub session: PathBuf,
    pub session_id: String,
    pub annotations: PathBuf,
    pub frames: u64,
    pub export: Option<export::ExportSummary>,
}

impl SimResult {
    /// What `sitecap simulate` says on stderr of `name` simulated with `seed` in `secs`.
    pub fn summary(&self, name: &str, seed: u64, secs: f64) -> String {
        let mut out = format!(
            "simulated {} frames of {name} (seed {seed}) in {secs:.1} s\n",
            self.frames
        );
        if let Some(x) = &self.export {
            out.push_str(&format!(
                "YOLO export: {} train + {} val images in {}\n",
                x.train_images,
                x.val_images,
                x.dir.display()
            ));
        }
        out
    }
}

/// How a simulated camera's frames are stored (`simulate --video`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SimVideo {
    /// Each frame a JPEG on `/cam/<camera>/image` (foxglove.CompressedImage).
    #[default]
    Jpeg,
    /// The frames encoded by libx264, deterministically, on `/cam/<camera>/video`
    /// (foxglove.CompressedVideo), as a kept camera stream is stored.
    H264,
}

impl std::str::FromStr for SimVideo {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "jpeg" => Ok(SimVideo::Jpeg),
            "h264" => Ok(SimVideo::H264),
            _ => Err(format!(
                "{s:?} is not a simulated video format: jpeg or h264"
            )),
        }
    }
}

/// Default session start of simulated sessions: fixed, so that files are reproducible.
const DEFAULT_START: &str = "2026-01-01T00:00:00Z";

/// Everything the renderer and the ground truth share.
pub struct Scene {
    pub scenario: LoadedScenario,
    pub classes: Vec<scenario::ClassSpec>,
    pub world: World,
    pub camera: CameraModel,
    pub seed: u64,
    pub frames: u64,
    /// Ground bounds covering the scenario's extent and everything the camera sees.
    pub ground_bounds: [f64; 4],
}

impl Scene {
    pub fn new(scenario: LoadedScenario, seed: u64) -> Result<Self, SimError> {
        let m = &scenario.scenario.scenario;
        let frames = (m.duration_s * m.fps).floor().max(1.0) as u64;
        let camera = CameraModel::new(scenario.scenario.camera.get_ref(), m.width, m.height, seed);
        let mut scene = Scene {
            classes: scenario.classes(),
            world: World::new(&scenario),
            camera,
            seed,
            frames,
            ground_bounds: scenario.scenario.ground.extent_m,
            scenario,
        };
        scene.ground_bounds = scene.check_camera_sees_ground()?;
        Ok(scene)
    }

    pub fn time(&self, frame: u64) -> f64 {
        frame as f64 / self.scenario.scenario.scenario.fps
    }

    /// Every corner of every frame must look at the ground, not above the horizon. Returns
    /// the ground bounds that cover all that is seen.
    fn check_camera_sees_ground(&self) -> Result<[f64; 4], SimError> {
        let (w, h) = (self.camera.width as f64, self.camera.height as f64);
        let [x0, y0, x1, y1] = self.scenario.scenario.ground.extent_m;
        let reach = 10.0 * ((x1 - x0).max(y1 - y0));
        let mut bounds = [x0, y0, x1, y1];
        for f in 0..self.frames {
            let t = self.time(f);
            let pose = self.camera.pose(t);
            for (u, v) in [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h), (w / 2.0, 0.0)] {
                let hit = pose.ray_to_ground(u, v);
                if let Some((x, y)) = hit {
                    bounds = [
                        bounds[0].min(x - 1.0),
                        bounds[1].min(y - 1.0),
                        bounds[2].max(x + 1.0),
                        bounds[3].max(y + 1.0),
                    ];
                }
                let far = hit.is_none_or(|(x, y)| {
                    ((x - (x0 + x1) / 2.0).powi(2) + (y - (y0 + y1) / 2.0).powi(2)).sqrt() > reach
                });
                if far {
                    let cam = &self.scenario.scenario.camera;
                    return Err(scenario::ScenarioError {
                        file: self.scenario.origin.clone(),
                        line: Some(scenario::line_of(&self.scenario.text, cam.span().start)),
                        message: format!(
                            "camera {:?} does not see the ground at t = {t:.2} s: the image corner ({u}, {v}) looks at or above the horizon; lower tilt_deg, raise the camera, or narrow hfov_deg",
                            cam.get_ref().name
                        ),
                    }
                    .into());
                }
            }
        }
        Ok(bounds)
    }

    /// The site file a simulated session carries: its camera, reference and classes.
    pub fn site(&self) -> Result<LoadedSite, SimError> {
        let s = &self.scenario.scenario;
        let cam = s.camera.get_ref();
        let k = self.camera.intrinsics();
        let mut text = format!(
            "# Site of the simulated scenario {:?} (generated by sitecap simulate).\n[site]\nid = \"sim-{}\"\nname = {:?}\nhazard_buffer_m = {}\n\n[[cameras]]\nname = {:?}\nkind = {:?}\nintrinsics = {{ fx = {}, fy = {}, cx = {}, cy = {} }}\n",
            s.scenario.name, s.scenario.name, s.scenario.description, s.scenario.hazard_buffer_m, cam.name, cam.kind, k[0][0], k[1][1], k[0][2], k[1][2]
        );
        // A fixed camera's calibration: its image-to-ground homography (UAVs move; they
        // rectify from the reference object instead).
        if cam.kind != "uav" {
            if let Some(h) = self.camera.pose(0.0).image_to_ground() {
                let flat: Vec<String> = h.iter().flatten().map(|v| format!("{v:e}")).collect();
                text.push_str(&format!("homography = [{}]\n", flat.join(", ")));
            }
        }
        if let Some(r) = &s.reference {
            text.push_str(&format!("\n[[reference_objects]]\nname = \"footing\"\nshape = \"square\"\nwidth_m = {}\nclass = \"footing\"\n", r.get_ref().width_m));
        }
        for c in &self.classes {
            text.push_str(&format!(
                "\n[[classes]]\nname = {:?}\nkind = {:?}\naction_radius_m = {}\n",
                c.name, c.kind, c.action_radius_m
            ));
            if let Some(arm) = self.arm_of(&c.name) {
                text.push_str(&robot_line(arm));
            }
        }
        Ok(LoadedSite::parse(
            Path::new(&format!("{} (generated site)", self.scenario.origin)),
            text,
        )
        .map_err(IngestError::from)?)
    }
}

impl Scene {
    /// The arm of the first entity of a class that has one.
    fn arm_of(&self, class: &str) -> Option<&scenario::ArmSpec> {
        self.scenario
            .scenario
            .entities
            .iter()
            .map(|e| e.get_ref())
            .filter(|e| e.class == class)
            .find_map(|e| e.arm.as_ref())
    }
}

/// A robot class's parameters in the generated site file, from its arm: the sweep's
/// highest tool speed (angular speed times reach), the tool's height and reach.
fn robot_line(a: &scenario::ArmSpec) -> String {
    let reach = a.links_m[0] * 0.8 + a.links_m[1];
    format!(
        "robot = {{ moving_mass_kg = {}, payload_kg = {}, max_speed_m_s = {}, tool_height_m = {}, reach_m = {} }}\n",
        a.moving_mass_kg,
        a.payload_kg,
        a.sweep_deg_s.to_radians() * reach,
        world::tool_height(a),
        reach
    )
}

/// Renders the scene's frames on demand, as a camera source for the session writer.
struct Renderer {
    scene: std::sync::Arc<Scene>,
    ground: render::GroundImage,
    next: u64,
    export: Option<export::YoloExport>,
    video: Option<VideoOut>,
}

/// The camera's frames as H.264 (`--video h264`): libx264's units as they come out, with
/// the time and telemetry of each rendered picture they belong to.
struct VideoOut {
    encoder: video::encode::H264Encoder,
    ready: std::collections::VecDeque<video::encode::EncodedUnit>,
    rendered: std::collections::VecDeque<(u64, Vec<proto::RobotState>)>,
    finished: bool,
    gop: u32,
    /// (unit index, presentation ns) of every keyframe, units handed over, their bytes.
    keyframes: Vec<(u64, u64)>,
    units: u64,
    bytes: u64,
    last_ns: u64,
}

/// Keyframes of simulated H.264: every two seconds of frames, at least one a second.
fn sim_gop(fps: f64) -> u32 {
    (2.0 * fps).round().clamp(1.0, 600.0) as u32
}

impl FrameSource for Renderer {
    fn camera(&self) -> &str {
        &self.scene.scenario.scenario.camera.get_ref().name
    }

    fn len_hint(&self) -> Option<u64> {
        Some(self.scene.frames)
    }

    fn next_frame(&mut self) -> Option<Result<Frame, IngestError>> {
        if self.video.is_some() {
            return self.next_unit().transpose();
        }
        if self.next >= self.scene.frames {
            return None;
        }
        let i = self.next;
        self.next += 1;
        Some(self.render(i).map_err(|e| self.frame_err(i, e)))
    }

    fn video_metadata(&self) -> Option<std::collections::BTreeMap<String, String>> {
        let v = self.video.as_ref()?;
        let sc = &self.scene;
        let fps = sc.scenario.scenario.scenario.fps;
        let index: Vec<String> = v
            .keyframes
            .iter()
            .map(|(i, t)| format!("{i}:{t}"))
            .collect();
        let gop = v
            .keyframes
            .windows(2)
            .map(|w| w[1].0 - w[0].0)
            .chain(v.keyframes.last().map(|(i, _)| v.units - i))
            .max()
            .unwrap_or(0);
        let mut m = std::collections::BTreeMap::new();
        let mut put = |k: &str, val: String| m.insert(k.to_string(), val);
        put("stored", "encoded".into());
        put("container", "simulation".into());
        put("codec", "h264".into());
        put("encoder", video::encode::encoder_version());
        put(
            "encoder_settings",
            video::encode::X264_SETTINGS.replace("GOP", &v.gop.to_string()),
        );
        put("pixel_format", "yuv420p".into());
        put("bit_depth", "8".into());
        put("chroma", "4:2:0".into());
        put("width", sc.camera.width.to_string());
        put("height", sc.camera.height.to_string());
        put("frame_rate", format!("{fps}"));
        put("frames", v.units.to_string());
        put("keyframe_count", v.keyframes.len().to_string());
        put("keyframes", index.join(","));
        put("gop_max", gop.to_string());
        put("data_bytes", v.bytes.to_string());
        if v.units > 1 && v.last_ns > 0 {
            let span = v.last_ns as f64 / 1e9 * v.units as f64 / (v.units - 1) as f64;
            put("bitrate_bps", format!("{:.0}", v.bytes as f64 * 8.0 / span));
        }
        put("audio", String::new());
        Some(m)
    }

    fn source_file(&self) -> proto::SourceFile {
        use sha2::Digest;
        proto::SourceFile {
            camera: self.camera().to_string(),
            path: format!("{} seed {}", self.scene.scenario.origin, self.scene.seed),
            kind: "simulation".into(),
            sha256: hex::encode(sha2::Sha256::digest(self.scene.scenario.text.as_bytes())),
            bytes: self.scene.scenario.text.len() as u64,
            frames: self.next as u32,
        }
    }
}

impl Renderer {
    fn frame_err(&self, i: u64, e: SimError) -> IngestError {
        IngestError::Frame {
            path: PathBuf::from(&self.scene.scenario.origin),
            message: format!("frame {i}: {e}"),
        }
    }

    /// The next H.264 unit as a frame: rendering and encoding pictures until libx264 gives
    /// one out, then draining it at the end.
    fn next_unit(&mut self) -> Result<Option<Frame>, IngestError> {
        loop {
            let Some(v) = self.video.as_mut() else {
                return Ok(None);
            };
            if let Some(unit) = v.ready.pop_front() {
                return self.unit_frame(unit).map(Some);
            }
            if self.next < self.scene.frames {
                let i = self.next;
                self.next += 1;
                self.encode(i).map_err(|e| self.frame_err(i, e))?;
            } else if !v.finished {
                v.finished = true;
                let units = v
                    .encoder
                    .finish()
                    .map_err(|e| self.frame_err(self.next, e.into()))?;
                if let Some(v) = self.video.as_mut() {
                    v.ready.extend(units);
                }
            } else {
                return Ok(None);
            }
        }
    }

    /// Renders picture `i` and gives it to the encoder.
    fn encode(&mut self, i: u64) -> Result<(), SimError> {
        use opencv::prelude::{MatTraitConst, MatTraitConstManual};
        let (img, t) = self.picture(i)?;
        if self.export.is_some() {
            let q = self.scene.scenario.scenario.effects.jpeg_quality;
            self.export_frame(i, t, &render::encode_jpeg(&img, q)?)?;
        }
        let bgr = if img.is_continuous() {
            img
        } else {
            img.try_clone()?
        };
        let states = self.scene.world.at(t);
        let Some(v) = self.video.as_mut() else {
            return Ok(());
        };
        let units = v.encoder.encode(bgr.data_bytes()?)?;
        v.rendered
            .push_back(((t * 1e9).round() as u64, telemetry(&states)));
        v.ready.extend(units);
        Ok(())
    }

    fn unit_frame(&mut self, unit: video::encode::EncodedUnit) -> Result<Frame, IngestError> {
        let (width, height) = (self.scene.camera.width, self.scene.camera.height);
        let origin = format!("{} frame {}", self.scene.scenario.origin, unit.index);
        let Some(v) = self.video.as_mut() else {
            return Err(IngestError::Usage("not a video camera".into()));
        };
        // No B-frames: units come out in the order the pictures went in.
        let (offset_ns, telemetry) = v.rendered.pop_front().ok_or_else(|| IngestError::Frame {
            path: PathBuf::from(&origin),
            message: "libx264 gave out more units than pictures went in".into(),
        })?;
        if unit.keyframe {
            v.keyframes.push((v.units, offset_ns));
        }
        v.units += 1;
        v.bytes += unit.data.len() as u64;
        v.last_ns = offset_ns;
        Ok(Frame {
            offset_ns,
            data: unit.data,
            image_at: 0,
            format: "h264",
            width,
            height,
            origin,
            telemetry,
        })
    }

    /// Picture `i` rendered (BGR), and its time in seconds.
    fn picture(&mut self, i: u64) -> Result<(opencv::core::Mat, f64), SimError> {
        let sc = &self.scene;
        let s = &sc.scenario.scenario;
        let t = sc.time(i);
        let pose = sc.camera.pose(t);
        let states = sc.world.at(t);
        let img = render::render(&render::FrameInputs {
            ground: &self.ground,
            ground_spec: &s.ground,
            pose: &pose,
            states: &states,
            reference: s.reference.as_ref().map(|r| r.get_ref()),
            effects: &s.effects,
            width: sc.camera.width,
            height: sc.camera.height,
            t,
            frame_index: i,
            seed: sc.seed,
        })?;
        Ok((img, t))
    }

    /// Writes picture `i` (its JPEG `data`) to the YOLO export, if there is one.
    fn export_frame(&mut self, i: u64, t: f64, data: &[u8]) -> Result<(), SimError> {
        let Some(x) = &mut self.export else {
            return Ok(());
        };
        let sc = &self.scene;
        let s = &sc.scenario.scenario;
        let (pose, states) = (sc.camera.pose(t), sc.world.at(t));
        let truth =
            truth_context(sc).frame(&s.camera.get_ref().name, 0, i as u32, t, &pose, &states);
        x.write(i, data, &truth.objects).map_err(SimError::Export)
    }

    fn render(&mut self, i: u64) -> Result<Frame, SimError> {
        let (img, t) = self.picture(i)?;
        let sc = self.scene.clone();
        let data = render::encode_jpeg(&img, sc.scenario.scenario.effects.jpeg_quality)?;
        self.export_frame(i, t, &data)?;
        Ok(Frame {
            offset_ns: (t * 1e9).round() as u64,
            data: ingest::framing::with_head_room(&data),
            image_at: ingest::framing::HEAD_ROOM,
            format: "jpeg",
            width: sc.camera.width,
            height: sc.camera.height,
            origin: format!("{} frame {i}", sc.scenario.origin),
            telemetry: telemetry(&sc.world.at(t)),
        })
    }
}

/// What each robot arm's controller would report at this moment.
fn telemetry(states: &[world::State]) -> Vec<proto::RobotState> {
    let p3 = |p: [f64; 3]| proto::Point3 {
        x: p[0],
        y: p[1],
        z: p[2],
    };
    states
        .iter()
        .filter_map(|s| {
            let arm = s.arm.as_ref()?;
            Some(proto::RobotState {
                name: format!("{}-{}", s.class.replace(' ', "-"), s.id),
                base: Some(p3([s.position[0], s.position[1], 0.0])),
                tool: Some(p3(arm.points[2])),
                tool_speed_m_s: arm.tool_speed,
                moving_mass_kg: arm.moving_mass_kg,
                payload_kg: arm.payload_kg,
            })
        })
        .collect()
}

fn truth_context(sc: &Scene) -> truth::TruthContext<'_> {
    truth::TruthContext {
        scenario: &sc.scenario,
        classes: &sc.classes,
        world: &sc.world,
        width: sc.camera.width,
        height: sc.camera.height,
        seed: sc.seed,
    }
}

/// Simulates the scenario: the session file, then its annotation layer.
pub fn simulate(opts: SimulateOptions) -> Result<SimResult, SimError> {
    let scene = std::sync::Arc::new(Scene::new(opts.scenario, opts.seed)?);
    let site = scene.site()?;
    let start: toml::value::Datetime = match &scene.scenario.scenario.scenario.start {
        Some(d) => *d,
        None => DEFAULT_START
            .parse()
            .map_err(|e| SimError::Export(format!("{e}")))?,
    };
    let start_ns = ingest::site::datetime_to_unix_ns(&start).map_err(SimError::Export)?;
    let s = &scene.scenario.scenario;
    let export = match &opts.export_yolo {
        Some(dir) => Some(
            export::YoloExport::create(dir, &s.scenario.name, opts.seed, &scene.classes)
                .map_err(SimError::Export)?,
        ),
        None => None,
    };
    let ground = render::build_ground(&s.ground, scene.ground_bounds, opts.seed)?;
    let video = match opts.video {
        SimVideo::Jpeg => None,
        SimVideo::H264 => {
            let gop = sim_gop(s.scenario.fps);
            Some(VideoOut {
                encoder: video::encode::H264Encoder::new(
                    scene.camera.width,
                    scene.camera.height,
                    gop,
                )?,
                ready: Default::default(),
                rendered: Default::default(),
                finished: false,
                gop,
                keyframes: Vec::new(),
                units: 0,
                bytes: 0,
                last_ns: 0,
            })
        }
    };
    let renderer = Renderer {
        scene: scene.clone(),
        ground,
        next: 0,
        export,
        video,
    };
    let layer = LayerOptions::for_frames();
    let spec = SessionSpec {
        site: &site,
        out_dir: &opts.out_dir,
        start_ns,
        start_source: "simulation",
        progress: opts.progress,
        layer: &layer,
        existing_ok: opts.existing_ok,
    };
    let session: IngestResult = ingest::write_session(&spec, vec![Box::new(renderer)])?;
    let export_summary = match &opts.export_yolo {
        Some(dir) => Some(export::finish(dir, &scene.classes).map_err(SimError::Export)?),
        None => None,
    };
    let annotations = write_truth(&scene, &session, start_ns, &opts.out_dir, opts.existing_ok)?;
    Ok(SimResult {
        session: session.path,
        session_id: session.session_id,
        annotations,
        frames: scene.frames,
        export: export_summary,
    })
}

fn write_truth(
    scene: &Scene,
    session: &IngestResult,
    start_ns: u64,
    out_dir: &Path,
    existing_ok: bool,
) -> Result<PathBuf, SimError> {
    let s = &scene.scenario.scenario;
    let cam = &s.camera.get_ref().name;
    let name = format!("{}-seed{}", s.scenario.name, scene.seed);
    let mut w = LayerWriter::create(out_dir, "annotations", &LayerOptions::default())?;
    w.metadata(
        LAYER_RECORD,
        annotate::layer_entries(&session.session_id, &name),
    )?;
    let info = proto::AnnotationInfo {
        session_id: session.session_id.clone(),
        name: name.clone(),
        source_format: "simulate".into(),
        source_files: vec![scene.scenario.origin.clone()],
        source_sha256: vec![{
            use sha2::Digest;
            hex::encode(sha2::Sha256::digest(scene.scenario.text.as_bytes()))
        }],
        sitecap_version: schemas::SITECAP_VERSION.into(),
    };
    let ch_info = w.sitecap_channel::<proto::AnnotationInfo>(topics::GT_INFO)?;
    w.write_sitecap(ch_info, start_ns, &info)?;
    let ch_obj = w.sitecap_channel::<proto::FrameObjects>(&topics::gt_objects(cam))?;
    let ch_rect = w.sitecap_channel::<proto::Rectification>(&topics::gt_rectification(cam))?;
    let ch_prox = w.sitecap_channel::<proto::FrameProximities>(&topics::gt_proximities(cam))?;
    let ch_rel = w.sitecap_channel::<proto::FrameRelations>(&topics::gt_relations(cam))?;
    let ch_pose = w.sitecap_channel::<proto::FramePoses>(&topics::gt_poses(cam))?;
    let ch_verd = w.sitecap_channel::<proto::FrameVerdicts>(&topics::gt_verdicts(cam))?;
    let ctx = truth_context(scene);
    for i in 0..scene.frames {
        let t = scene.time(i);
        let ts = start_ns + (t * 1e9).round() as u64;
        let pose = scene.camera.pose(t);
        let states = scene.world.at(t);
        let f = ctx.frame(cam, ts, i as u32, t, &pose, &states);
        w.write_sitecap(ch_obj, ts, &f.objects)?;
        if let Some(r) = &f.rectification {
            w.write_sitecap(ch_rect, ts, r)?;
        }
        w.write_sitecap(ch_prox, ts, &f.proximities)?;
        w.write_sitecap(ch_rel, ts, &f.relations)?;
        if !f.poses.poses.is_empty() {
            w.write_sitecap(ch_pose, ts, &f.poses)?;
        }
        w.write_sitecap(ch_verd, ts, &f.verdicts)?;
    }
    let done = w.finish()?;
    let dest = out_dir.join(format!("{}.gt.mcap", session.session_id));
    match done.persist(&dest) {
        Ok(p) => Ok(p),
        Err(schemas::writer::WriteError::Exists { path }) if existing_ok => Ok(path),
        Err(e) => Err(e.into()),
    }
}
