//! The keypoint orders sitecap's records use: Human3.6M's 17 joints (true poses, the lifters'
//! output) and COCO's 17 keypoints (YOLO-pose and most 2D detectors), and which COCO keypoint
//! is which Human3.6M joint.

/// Human3.6M's 17 joints, in order.
pub const H36M_JOINTS: [&str; 17] = [
    "pelvis",
    "right_hip",
    "right_knee",
    "right_ankle",
    "left_hip",
    "left_knee",
    "left_ankle",
    "spine",
    "thorax",
    "neck",
    "head",
    "left_shoulder",
    "left_elbow",
    "left_wrist",
    "right_shoulder",
    "right_elbow",
    "right_wrist",
];

/// COCO's twelve limb keypoints as (COCO index, Human3.6M index) of the same joint; COCO's
/// five face points (0-4) have no Human3.6M joint.
///
/// ```
/// use schemas::skeleton::{COCO_LIMBS, H36M_JOINTS};
/// assert_eq!(H36M_JOINTS[COCO_LIMBS[0].1], "left_shoulder");
/// ```
pub const COCO_LIMBS: [(usize, usize); 12] = [
    (5, 11),
    (6, 14),
    (7, 12),
    (8, 15),
    (9, 13),
    (10, 16),
    (11, 4),
    (12, 1),
    (13, 5),
    (14, 2),
    (15, 6),
    (16, 3),
];
