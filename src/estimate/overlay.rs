//! Overlays: the estimated robot drawn over its frame. The skeleton joins the link origins
//! of the fitted robot (parent to child), its model points are rings, and the detector's
//! keypoints are dots; ground truth, when known, is drawn as a second skeleton.

use super::Estimate;
use crate::camera::Intrinsics;
use crate::draw;
use crate::robot::RobotModel;
use glam::{DAffine3, DVec2};
use image::{Rgb, RgbImage};

pub const PRED: Rgb<u8> = Rgb([255, 200, 0]);
pub const DETECTED: Rgb<u8> = Rgb([0, 220, 255]);
pub const TRUTH: Rgb<u8> = Rgb([60, 255, 60]);

/// The robot at (pose, joints) as a skeleton with rings at its model points.
pub fn draw_robot(img: &mut RgbImage, robot: &RobotModel, k: &Intrinsics, pose: &DAffine3, q: &[f64], c: Rgb<u8>) {
    let scale = (img.width() as f64 / 640.0).max(0.5);
    let links = robot.chain.fk(q);
    let px = |p: glam::DVec3| if p.z > 1e-3 { k.project(p) } else { DVec2::NAN };
    for j in &robot.chain.joints {
        let (a, b) = (*pose * links[j.parent], *pose * links[j.child]);
        draw::line(img, px(a.translation), px(b.translation), (2.0 * scale).round() as i64, c);
    }
    for p in robot.model_points_cam(pose, q) {
        let uv = px(p);
        draw::ring(img, uv, 4.0 * scale, 1.6, c);
    }
}

/// The frame with the estimate (and, when given, the ground-truth pose and joints).
pub fn overlay(rgb: &RgbImage, robot: &RobotModel, k: &Intrinsics, e: &Estimate, truth: Option<(&DAffine3, &[f64])>) -> RgbImage {
    let mut img = rgb.clone();
    if let Some((pose, q)) = truth {
        draw_robot(&mut img, robot, k, pose, q, TRUTH);
    }
    draw_robot(&mut img, robot, k, &e.pose, &e.joints, PRED);
    let scale = (img.width() as f64 / 640.0).max(0.5);
    for p in &e.keypoints_2d {
        draw::dot(&mut img, *p, 2.0 * scale, DETECTED);
    }
    img
}
