//! Pixel drawing on RGB images: lines, dots and rings, clipped to the image. The overlays
//! of `estimate` and the contact sheets of `render` draw with these.

use glam::DVec2;
use image::{Rgb, RgbImage};

fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

/// A line `width` px wide (square brush).
pub fn line(img: &mut RgbImage, a: DVec2, b: DVec2, width: i64, c: Rgb<u8>) {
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
pub fn dot(img: &mut RgbImage, p: DVec2, radius: f64, c: Rgb<u8>) {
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

/// A ring of radius `r` whose stroke is `width` px wide.
pub fn ring(img: &mut RgbImage, p: DVec2, r: f64, width: f64, c: Rgb<u8>) {
    if !p.is_finite() {
        return;
    }
    let ri = (r + width).ceil() as i64 + 1;
    for dy in -ri..=ri {
        for dx in -ri..=ri {
            let d = ((dx * dx + dy * dy) as f64).sqrt();
            if (d - r).abs() < width * 0.5 {
                put(img, p.x.round() as i64 + dx, p.y.round() as i64 + dy, c);
            }
        }
    }
}
