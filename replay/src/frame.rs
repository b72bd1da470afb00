//! The data of one frame as it moves through the engine: what a caller pushes
//! ([`FrameInput`]), what every stage reads and writes ([`FrameContext`]), and what comes
//! out ([`FrameOutput`]: every stage's record of the frame). Also the session's [`Site`],
//! the part of its `/session/info` that the stages need.

use crate::annotations::TrueFrame;
use crate::detect::Detection;
use crate::keypoints::Person;
use crate::localize::Placed;
use crate::pose::Joints;
use crate::track::Tracked;
use schemas::geometry::H3;
use schemas::proto::{self, FrameRef};
use std::collections::BTreeMap;

/// What the stages need of the session's site.
#[derive(Debug, Clone, Default)]
pub struct Site {
    /// Class name -> (kind, action radius in metres).
    pub classes: BTreeMap<String, (String, f64)>,
    pub buffer_m: f64,
    pub reference_width_m: f64,
    /// Calibrated image-to-ground homographies of fixed cameras, by camera name.
    pub calibrated: BTreeMap<String, H3>,
    /// Pinhole intrinsics (fx, fy, cx, cy) of the cameras that have them.
    pub intrinsics: BTreeMap<String, [f64; 4]>,
    /// The moving part of each robot class that the site file describes.
    pub robots: BTreeMap<String, proto::RobotParameters>,
}

impl Site {
    /// The site as a session's `/session/info` describes it.
    pub fn from_info(info: &proto::SessionInfo) -> Site {
        Site {
            classes: info
                .classes
                .iter()
                .map(|c| (c.name.clone(), (c.kind.clone(), c.action_radius_m)))
                .collect(),
            buffer_m: info.hazard_buffer_m,
            reference_width_m: info
                .reference_objects
                .first()
                .map(|r| r.width_m)
                .unwrap_or(0.0),
            calibrated: info
                .cameras
                .iter()
                .filter_map(|c| {
                    let h = c.homography.as_ref()?;
                    Some((c.name.clone(), <[f64; 9]>::try_from(h.h.clone()).ok()?))
                })
                .collect(),
            intrinsics: info
                .cameras
                .iter()
                .filter(|c| c.fx > 0.0 && c.fy > 0.0)
                .map(|c| (c.name.clone(), [c.fx, c.fy, c.cx, c.cy]))
                .collect(),
            robots: info
                .classes
                .iter()
                .filter_map(|c| Some((c.name.clone(), c.robot?)))
                .collect(),
        }
    }
}

/// A frame's pixels as the caller has them.
pub enum Image {
    /// A serialized `foxglove.CompressedImage` message, as a session's `/cam/<c>/image`
    /// topic holds it; the engine decodes it (a frame that does not decode is recorded as
    /// failed, not an error).
    Encoded(Vec<u8>),
    /// Pixels already decoded (BGR, 8 bits per channel).
    Decoded(opencv::core::Mat),
    /// Pixels decoded into a reused buffer of a [`FramePool`], which goes back to its pool
    /// once the engine is done with the frame.
    Pooled(PooledMat),
    /// A video picture still in the decoder's own format (the session reader's video): the
    /// engine converts it to BGR24 when it prepares the frame, as it decodes a JPEG image,
    /// on its own parallel workers ([`FramePool::bgr_of`]).
    Picture(video::Picture),
    /// A frame the caller could not decode (a video picture with corrupt NAL units, say),
    /// with why: recorded as failed, like an image that does not decode.
    Failed(String),
}

impl Image {
    /// The decoded pixels, if the image holds them.
    pub fn pixels(&self) -> Option<&opencv::core::Mat> {
        match self {
            Image::Decoded(m) => Some(m),
            Image::Pooled(m) => Some(m),
            Image::Encoded(_) | Image::Picture(_) | Image::Failed(_) => None,
        }
    }
}

/// Reused BGR24 picture buffers. Why: a fresh 6 MB buffer per 1080p picture costs a page
/// fault and a zeroed page per 4 KiB, which was a third of the time a replay spent decoding.
/// The pool keeps every buffer handed back (as many as were ever out at once, which the
/// session reader bounds), and drops those of another size.
#[derive(Default)]
pub struct FramePool {
    free: std::sync::Mutex<Vec<Vec<u8>>>,
}

thread_local! {
    /// Each thread's libswscale context, kept while pictures keep their format and size.
    static CONVERTER: std::cell::RefCell<video::BgrConverter> =
        std::cell::RefCell::new(video::BgrConverter::new());
}

/// OpenCV's own alignment of matrix data, which libswscale's vector code is fastest with.
const ALIGN: usize = 64;

impl FramePool {
    pub fn new() -> std::sync::Arc<FramePool> {
        std::sync::Arc::new(FramePool::default())
    }

    /// A `width`×`height` BGR24 matrix over a pooled buffer, its pixels not yet written.
    pub fn take(self: &std::sync::Arc<Self>, width: u32, height: u32) -> Result<PooledMat, String> {
        let len = width as usize * height as usize * 3;
        let capacity = len + ALIGN;
        let reused = self.free.lock().ok().and_then(|mut free| {
            let at = free.iter().position(|b| b.len() == capacity)?;
            Some(free.swap_remove(at))
        });
        let mut buf = reused.unwrap_or_else(|| vec![0u8; capacity]);
        let offset = buf.as_ptr().align_offset(ALIGN);
        let data = buf[offset..offset + len].as_mut_ptr();
        // SAFETY: a header over `len` bytes of `buf`, which the PooledMat owns and keeps in
        // place (a Vec's heap block does not move with it) for as long as the header lives.
        let mat = unsafe {
            opencv::core::Mat::new_rows_cols_with_data_unsafe(
                height as i32,
                width as i32,
                opencv::core::CV_8UC3,
                data.cast(),
                width as usize * 3,
            )
        }
        .map_err(|e| format!("cannot hold the decoded picture: {e}"))?;
        Ok(PooledMat {
            mat,
            buf: Some(buf),
            offset,
            len,
            home: Some(self.clone()),
        })
    }

    /// A decoded video picture as a BGR24 matrix over a pooled buffer, converted on the
    /// calling thread with libswscale's bicubic flags and the picture's own colour matrix
    /// (what `ffmpeg -pix_fmt bgr24` does), or why it cannot be.
    pub fn bgr_of(
        self: &std::sync::Arc<Self>,
        picture: &video::Picture,
    ) -> Result<PooledMat, String> {
        let Some((width, height)) = picture.size() else {
            return Err(picture.failure().unwrap_or("no picture").to_string());
        };
        let mut mat = self.take(width, height)?;
        CONVERTER.with_borrow_mut(|c| c.write(picture, mat.bytes_mut()))?;
        Ok(mat)
    }

    fn put(&self, buf: Vec<u8>) {
        if let Ok(mut free) = self.free.lock() {
            free.push(buf);
        }
    }
}

/// A BGR matrix whose buffer goes back to its [`FramePool`] when dropped (or an ordinary
/// matrix, which does not). Derefs to the matrix.
pub struct PooledMat {
    mat: opencv::core::Mat,
    buf: Option<Vec<u8>>,
    offset: usize,
    len: usize,
    home: Option<std::sync::Arc<FramePool>>,
}

impl PooledMat {
    /// The pixels to write (tightly packed BGR24 rows).
    pub fn bytes_mut(&mut self) -> &mut [u8] {
        match self.buf.as_mut() {
            Some(b) => &mut b[self.offset..self.offset + self.len],
            None => &mut [],
        }
    }
}

impl From<opencv::core::Mat> for PooledMat {
    fn from(mat: opencv::core::Mat) -> Self {
        PooledMat {
            mat,
            buf: None,
            offset: 0,
            len: 0,
            home: None,
        }
    }
}

impl std::ops::Deref for PooledMat {
    type Target = opencv::core::Mat;
    fn deref(&self) -> &opencv::core::Mat {
        &self.mat
    }
}

impl Drop for PooledMat {
    fn drop(&mut self) {
        // The header goes first, so nothing can read the buffer once it is back.
        self.mat = opencv::core::Mat::default();
        if let (Some(home), Some(buf)) = (self.home.take(), self.buf.take()) {
            home.put(buf);
        }
    }
}

/// One frame pushed into the engine.
pub struct FrameInput {
    pub camera: String,
    /// The frame's time, ns; every record of the frame is stamped with it.
    pub log_time: u64,
    pub image: Image,
    /// Every robot's latest telemetry as of this frame (sessions that have it).
    pub telemetry: Vec<proto::RobotState>,
    /// True tracks of this frame (`replay --tracks-from`); used when the engine was made
    /// with `EngineOptions::true_tracks`.
    pub tracks: Option<TrueFrame>,
    /// True 2D keypoints of this frame, for the pose stage (`replay --keypoints-from`).
    pub keypoints: Option<TrueFrame>,
}

impl FrameInput {
    /// A frame with its pixels and nothing else: no telemetry, no ground truth.
    pub fn new(camera: &str, log_time: u64, image: Image) -> FrameInput {
        FrameInput {
            camera: camera.to_string(),
            log_time,
            image,
            telemetry: Vec::new(),
            tracks: None,
            keypoints: None,
        }
    }
}

/// Each worker's body on the ground (17 joints, metres), or why there is none.
pub type Bodies = BTreeMap<u32, Result<Joints, String>>;

/// What the stages of one frame read and write, in stage order. The engine fills the
/// inputs; each stage reads what earlier stages wrote and writes its own fields.
pub struct FrameContext<'a> {
    pub site: &'a Site,
    /// The detector's class names, by class id.
    pub classes: &'a [String],
    pub frame: FrameRef,
    /// How many frames of this camera decoded before this one (the stages' history clock).
    pub decoded_index: u64,
    pub image: &'a opencv::core::Mat,
    /// The detector's output (empty with true tracks).
    pub detections: Vec<Detection>,
    pub true_tracks: Option<&'a TrueFrame>,
    pub true_keypoints: Option<&'a TrueFrame>,
    /// The keypoint model's people in this frame (None without a keypoint stage).
    pub people: Option<Vec<Person>>,
    pub telemetry: &'a [proto::RobotState],
    /// Track: the detections with their track ids (0: untracked).
    pub tracked: Vec<Tracked>,
    /// Rectify: the frame's rectification record and its image-to-ground homography.
    pub rectification: proto::Rectification,
    pub homography: Option<H3>,
    /// Localize: every object's record, and those on the ground that proximity can use.
    pub objects: Vec<proto::DetectedObject>,
    pub placed: Vec<Placed>,
    /// Localize: every object's (track id, box).
    pub boxes: Vec<(u32, [f64; 4])>,
    /// Localize: every worker–machine pair.
    pub proximities: Vec<proto::Proximity>,
    /// The optional stages' outputs (None where the pipeline lacks the stage).
    pub trajectories: Option<proto::FrameTrajectories>,
    pub relations: Option<proto::FrameRelations>,
    pub poses: Option<proto::FramePoses>,
    /// Keypoints: each tracked worker's 2D keypoints, or why there are none.
    pub keypoints: Option<proto::FrameKeypoints>,
    pub bodies: Option<Bodies>,
    /// Verdict: one per pair.
    pub verdicts: Vec<proto::Verdict>,
}

impl<'a> FrameContext<'a> {
    /// The context of a decoded frame before any stage ran.
    pub fn new(
        site: &'a Site,
        classes: &'a [String],
        frame: FrameRef,
        image: &'a opencv::core::Mat,
    ) -> Self {
        FrameContext {
            site,
            classes,
            frame,
            decoded_index: 0,
            image,
            detections: Vec::new(),
            true_tracks: None,
            true_keypoints: None,
            people: None,
            telemetry: &[],
            tracked: Vec::new(),
            rectification: proto::Rectification::default(),
            homography: None,
            objects: Vec::new(),
            placed: Vec::new(),
            boxes: Vec::new(),
            proximities: Vec::new(),
            trajectories: None,
            relations: None,
            poses: None,
            keypoints: None,
            bodies: None,
            verdicts: Vec::new(),
        }
    }

    /// The (track id, box) of every tracked object (track id not 0).
    pub fn tracked_boxes(&self) -> Vec<(u32, [f64; 4])> {
        self.boxes
            .iter()
            .copied()
            .filter(|(id, _)| *id != 0)
            .collect()
    }

    /// The frame's records once every stage has run.
    pub fn into_output(self) -> FrameOutput {
        let fr = self.frame;
        FrameOutput {
            objects: proto::FrameObjects {
                frame: Some(fr.clone()),
                objects: self.objects,
            },
            rectification: self.rectification,
            proximities: proto::FrameProximities {
                frame: Some(fr.clone()),
                pairs: self.proximities,
            },
            verdicts: proto::FrameVerdicts {
                frame: Some(fr.clone()),
                verdicts: self.verdicts,
            },
            trajectories: self.trajectories,
            relations: self.relations,
            poses: self.poses,
            keypoints: self.keypoints,
            failure: String::new(),
            homography: self.homography,
            frame: fr,
        }
    }
}

/// Every record of one frame.
#[derive(Debug, Clone)]
pub struct FrameOutput {
    /// Camera, time and per-camera index of the frame.
    pub frame: FrameRef,
    pub objects: proto::FrameObjects,
    pub rectification: proto::Rectification,
    pub proximities: proto::FrameProximities,
    pub verdicts: proto::FrameVerdicts,
    /// The predict stage's output, when the pipeline has it.
    pub trajectories: Option<proto::FrameTrajectories>,
    /// The relate stage's output, when the pipeline has it.
    pub relations: Option<proto::FrameRelations>,
    /// The pose stage's output, when the pipeline has it.
    pub poses: Option<proto::FramePoses>,
    /// The keypoint stage's output, when the pipeline has it.
    pub keypoints: Option<proto::FrameKeypoints>,
    /// Why the frame has no detections at all (it did not decode), else empty.
    pub failure: String,
    pub homography: Option<H3>,
}

impl FrameOutput {
    /// The records of a frame that did not decode: empty, each stage saying why.
    pub fn failed(fr: FrameRef, why: String) -> FrameOutput {
        use proto::rectification::Status;
        FrameOutput {
            objects: proto::FrameObjects {
                frame: Some(fr.clone()),
                objects: Vec::new(),
            },
            rectification: proto::Rectification {
                frame: Some(fr.clone()),
                status: Status::Failed as i32,
                reason: format!("frame failed: {why}"),
                ..Default::default()
            },
            proximities: proto::FrameProximities {
                frame: Some(fr.clone()),
                pairs: Vec::new(),
            },
            verdicts: proto::FrameVerdicts {
                frame: Some(fr.clone()),
                verdicts: Vec::new(),
            },
            trajectories: None,
            relations: None,
            poses: None,
            keypoints: None,
            failure: why,
            homography: None,
            frame: fr,
        }
    }
}
