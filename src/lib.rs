//! robokeygen: robot arm pose and joint angles from RGB, after RoboKeyGen (ICRA 2024).
//!
//! Data flows one way: frame -> 2D keypoints -> NCCS -> diffusion lift -> joint angles ->
//! pose fit -> refinement. Each stage is a module taking and returning plain structs.

pub mod camera;
pub mod camera_file;
pub mod cpu;
pub mod data;
pub mod eval;
pub mod fit;
pub mod robot;
pub mod util;
pub mod draw;
pub mod diffusion;
pub mod nn;
pub mod weights;
pub mod infer;
pub mod import;
pub mod train;
pub mod lift;
pub mod gpu;
pub mod render;
pub mod plot;
pub mod segment;
pub mod detect;
pub mod estimate;
