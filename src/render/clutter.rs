//! Lab-like backgrounds (`synth --clutter P`): a pale wall, lit ceiling panels, a dark desk
//! or floor, shelves crowded with boxes, screens and bins (some textured with crops of a
//! photograph), poles and cables. Real arms stand in front of such rooms: a white arm before
//! white walls and lit ceilings, among many small objects with hard edges, is what the
//! landscapes and textures of `--backgrounds` never show (the segmenter's runs s1-s3 lost
//! the white upper arm there, docs/design-segment.md).

use super::randomise::{random_color, to_rgb as rgb};
use image::{Rgb, RgbImage};
use rand::Rng;

/// Grey levels of lab surfaces: white plastic and paint, light and dark greys, black.
const LAB_GREYS: [(f64, f64); 4] = [(0.78, 1.0), (0.5, 0.75), (0.18, 0.45), (0.02, 0.15)];

/// A `w` x `h` lab-like background; `photo`, when given, textures about a third of the
/// objects (crops of it at random scales).
pub fn lab_clutter<R: Rng>(w: u32, h: u32, photo: Option<&RgbImage>, rng: &mut R) -> RgbImage {
    let (wf, hf) = (w as f64, h as f64);
    let wall = rng.random_range(0.55..=0.95);
    let warm = rng.random_range(-0.04..=0.04);
    let fade = rng.random_range(0.0..=0.3);
    let mut img = RgbImage::from_fn(w, h, |_, y| {
        let k = wall * (1.0 - fade * y as f64 / hf);
        rgb([k * (1.0 + warm), k, k * (1.0 - warm)])
    });
    // the ceiling: a band at the top with bright panels
    if rng.random_bool(0.6) {
        let band = rng.random_range(0.08..=0.3) * hf;
        let shade = rng.random_range(0.5..=0.9);
        fill_rect(&mut img, 0.0, 0.0, wf, band, |_, _| grey(shade));
        for _ in 0..rng.random_range(1..=8) {
            let (pw, ph) = (rng.random_range(0.04..=0.2) * wf, rng.random_range(0.01..=0.05) * hf);
            let (x, y) = (rng.random_range(-0.1..=1.0) * wf, rng.random_range(0.0..=1.0) * (band - ph).max(1.0));
            fill_rect(&mut img, x, y, pw, ph, |_, _| grey(1.0));
        }
    }
    // a desk or floor below a horizon
    if rng.random_bool(0.7) {
        let top = rng.random_range(0.45..=0.9) * hf;
        let g = if rng.random_bool(0.3) { [0.5, 0.36, 0.22] } else { [rng.random_range(0.03..=0.35); 3] };
        fill_rect(&mut img, 0.0, top, wf, hf - top, |_, v| rgb(g.map(|c| c * (0.8 + 0.4 * v))));
    }
    // shelves: horizontal boards with objects standing on them, and loose objects
    let boards: Vec<f64> = (0..rng.random_range(0..=4)).map(|_| rng.random_range(0.15..=0.95) * hf).collect();
    for &y in &boards {
        let g = grey_level(rng);
        fill_rect(&mut img, 0.0, y, wf, rng.random_range(0.005..=0.02) * hf, |_, _| grey(g));
    }
    let diag = (wf * wf + hf * hf).sqrt();
    for _ in 0..rng.random_range(15..=70) {
        let (ow, oh) = (rng.random_range(0.015..=0.22) * diag, rng.random_range(0.015..=0.22) * diag);
        let x = rng.random_range(-0.1..=1.0) * wf;
        let y = match boards.is_empty() || rng.random_bool(0.4) {
            true => rng.random_range(-0.1..=1.0) * hf,
            false => boards[rng.random_range(0..boards.len())] - oh,
        };
        match (photo, rng.random_range(0..10)) {
            (Some(p), 0..=3) => {
                // a crop of the photograph, `s` photo pixels per image pixel
                let s = rng.random_range(0.3..=3.0);
                let (px, py) = (rng.random_range(0.0..=1.0) * p.width() as f64, rng.random_range(0.0..=1.0) * p.height() as f64);
                fill_rect(&mut img, x, y, ow, oh, |u, v| {
                    let sx = ((px + u * ow * s) as i64).rem_euclid(p.width() as i64) as u32;
                    let sy = ((py + v * oh * s) as i64).rem_euclid(p.height() as i64) as u32;
                    *p.get_pixel(sx, sy)
                });
            }
            (_, n) => {
                let c = if n == 9 { random_color(rng) } else { [grey_level(rng); 3] };
                // lit from above: a little brighter at the top
                let lit = rng.random_range(0.0..=0.3);
                fill_rect(&mut img, x, y, ow, oh, |_, v| rgb(c.map(|a| a * (1.0 + lit * (0.5 - v)))));
                if rng.random_bool(0.3) {
                    // a screen or a label: a darker or lighter inset
                    let m = rng.random_range(0.05..=0.25);
                    let g = grey_level(rng);
                    fill_rect(&mut img, x + m * ow, y + m * oh, ow * (1.0 - 2.0 * m), oh * (1.0 - 2.0 * m), |_, _| grey(g));
                }
            }
        }
    }
    // poles and cables
    for _ in 0..rng.random_range(0..=5) {
        let g = grey_level(rng);
        let x = rng.random_range(0.0..=1.0) * wf;
        fill_rect(&mut img, x, 0.0, rng.random_range(0.003..=0.02) * wf, hf, |_, u| grey(g * (0.7 + 0.6 * u)));
    }
    for _ in 0..rng.random_range(0..=4) {
        let c = if rng.random_bool(0.6) { [rng.random_range(0.0..=0.2); 3] } else { random_color(rng) };
        let p: [(f64, f64); 3] = [0; 3].map(|_: i32| (rng.random_range(-0.1..=1.1) * wf, rng.random_range(-0.1..=1.1) * hf));
        let r = rng.random_range(0.7..=2.5);
        cable(&mut img, p, r, rgb(c));
    }
    img
}

fn grey_level<R: Rng>(rng: &mut R) -> f64 {
    let (lo, hi) = LAB_GREYS[rng.random_range(0..LAB_GREYS.len())];
    rng.random_range(lo..=hi)
}

fn grey(v: f64) -> Rgb<u8> {
    rgb([v; 3])
}

/// Fills the rectangle at (x, y) of size rw x rh (clipped to the image) with `f(u, v)`,
/// u and v in [0, 1] across it.
fn fill_rect(img: &mut RgbImage, x: f64, y: f64, rw: f64, rh: f64, mut f: impl FnMut(f64, f64) -> Rgb<u8>) {
    let (w, h) = img.dimensions();
    let (x0, y0) = (x.max(0.0).round() as u32, y.max(0.0).round() as u32);
    let (x1, y1) = (((x + rw).round().max(0.0) as u32).min(w), ((y + rh).round().max(0.0) as u32).min(h));
    for py in y0..y1 {
        for px in x0..x1 {
            let (u, v) = ((px as f64 + 0.5 - x) / rw.max(1e-9), (py as f64 + 0.5 - y) / rh.max(1e-9));
            img.put_pixel(px, py, f(u.clamp(0.0, 1.0), v.clamp(0.0, 1.0)));
        }
    }
}

/// A quadratic Bezier through control points `p`, `r` pixels thick.
fn cable(img: &mut RgbImage, p: [(f64, f64); 3], r: f64, c: Rgb<u8>) {
    let (w, h) = img.dimensions();
    let len = (p[1].0 - p[0].0).hypot(p[1].1 - p[0].1) + (p[2].0 - p[1].0).hypot(p[2].1 - p[1].1);
    let steps = (len / (r * 0.5).max(0.5)).ceil().min(20_000.0) as usize;
    let ri = r.ceil() as i64;
    for i in 0..=steps {
        let t = i as f64 / steps.max(1) as f64;
        let (a, b, d) = ((1.0 - t) * (1.0 - t), 2.0 * t * (1.0 - t), t * t);
        let (cx, cy) = (a * p[0].0 + b * p[1].0 + d * p[2].0, a * p[0].1 + b * p[1].1 + d * p[2].1);
        for dy in -ri..=ri {
            for dx in -ri..=ri {
                let (x, y) = (cx.round() as i64 + dx, cy.round() as i64 + dy);
                if (dx * dx + dy * dy) as f64 <= r * r && x >= 0 && y >= 0 && (x as u32) < w && (y as u32) < h {
                    img.put_pixel(x as u32, y as u32, c);
                }
            }
        }
    }
}
