//! Pose fitting and refinement, CPU, f64.
//!
//! [`pose`]: rigid fit of robot-frame points (FK of the predicted joints) onto the lifted
//! camera-frame points, robust to a few bad keypoints ([`fit_pose`], [`DEFAULT_POSE_FIT`]).
//! [`refine`](mod@refine): Levenberg–Marquardt on (base pose, joint angles) against the observed 2D
//! keypoints, Huber loss, optional prior toward the previous frame ([`refine()`]).
//! [`calibrate`]: one base pose for a fixed camera from many frames with known joints.

pub mod calibrate;
pub mod ik;
pub mod multistart;
pub mod pose;
pub mod refine;
pub mod sweep;

pub use ik::SequentialIk;
pub use multistart::multistart;
pub use pose::{fit_irls, fit_pose, fit_triplets, kabsch, PoseFitMethod, DEFAULT_POSE_FIT};
pub use sweep::refine_with_sweeps;
pub use refine::{refine, reprojection_rms, Anchor3d, Observation, Prior, RefineConfig, Refined, RobustLoss};
