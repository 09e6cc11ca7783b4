//! Overlays: the estimated robot drawn over its frame. The skeleton joins the link origins
//! of the fitted robot (parent to child), its model points are rings, and the detector's
//! keypoints are dots; ground truth, when known, is drawn as a second skeleton.

use super::Estimate;
use crate::camera::Intrinsics;
use crate::robot::RobotModel;
use glam::{DAffine3, DVec2};
use image::{Rgb, RgbImage};

pub const PRED: Rgb<u8> = Rgb([255, 200, 0]);
pub const DETECTED: Rgb<u8> = Rgb([0, 220, 255]);
pub const TRUTH: Rgb<u8> = Rgb([60, 255, 60]);

fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

/// A line `width` px wide (square brush), clipped to the image.
pub fn draw_line(img: &mut RgbImage, a: DVec2, b: DVec2, width: i64, c: Rgb<u8>) {
    if !(a.is_finite() && b.is_finite()) || (a - b).length() > 1e5 {
        return;
    }
    let n = (a - b).length().ceil().max(1.0) as usize;
    let r = width / 2;
    for i in 0..=n {
        let p = a + (b - a) * (i as f64 / n as f64);
        for dy in -r..=r {
            for dx in -r..=r {
                put(img, p.x.round() as i64 + dx, p.y.round() as i64 + dy, c);
            }
        }
    }
}

/// A filled disc.
pub fn draw_dot(img: &mut RgbImage, p: DVec2, radius: f64, c: Rgb<u8>) {
    if !p.is_finite() {
        return;
    }
    let r = radius.ceil() as i64;
    for dy in -r..=r {
        for dx in -r..=r {
            if ((dx * dx + dy * dy) as f64) <= radius * radius {
                put(img, p.x.round() as i64 + dx, p.y.round() as i64 + dy, c);
            }
        }
    }
}

/// The robot at (pose, joints) as a skeleton with rings at its model points.
pub fn draw_robot(img: &mut RgbImage, robot: &RobotModel, k: &Intrinsics, pose: &DAffine3, q: &[f64], c: Rgb<u8>) {
    let scale = (img.width() as f64 / 640.0).max(0.5);
    let links = robot.chain.fk(q);
    let px = |p: glam::DVec3| if p.z > 1e-3 { k.project(p) } else { DVec2::NAN };
    for j in &robot.chain.joints {
        let (a, b) = (*pose * links[j.parent], *pose * links[j.child]);
        draw_line(img, px(a.translation), px(b.translation), (2.0 * scale).round() as i64, c);
    }
    for p in robot.model_points_cam(pose, q) {
        let uv = px(p);
        draw_ring(img, uv, 4.0 * scale, c);
    }
}

fn draw_ring(img: &mut RgbImage, p: DVec2, r: f64, c: Rgb<u8>) {
    if !p.is_finite() {
        return;
    }
    let ri = r.ceil() as i64 + 1;
    for dy in -ri..=ri {
        for dx in -ri..=ri {
            let d = ((dx * dx + dy * dy) as f64).sqrt();
            if (d - r).abs() < 0.8 {
                put(img, p.x.round() as i64 + dx, p.y.round() as i64 + dy, c);
            }
        }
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
        draw_dot(&mut img, *p, 2.0 * scale, DETECTED);
    }
    img
}
