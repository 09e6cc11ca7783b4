//! Contact sheets: frames tiled into one image with their keypoints drawn on.

use image::{Rgb, RgbImage};

/// A keypoint marker to draw: pixel position and whether it is visible.
#[derive(Debug, Clone, Copy)]
pub struct Marker {
    pub u: f64,
    pub v: f64,
    pub visible: bool,
}

/// Green for visible, red for occluded.
pub fn marker_color(visible: bool) -> Rgb<u8> {
    if visible { Rgb([40, 255, 40]) } else { Rgb([255, 40, 40]) }
}

/// Draws a ring (radius and line width in pixels) with a centre dot at each marker.
pub fn draw_markers(img: &mut RgbImage, markers: &[Marker], radius: f64, width: f64) {
    let w = width.max(1.0);
    for m in markers {
        let (p, c) = (glam::DVec2::new(m.u, m.v), marker_color(m.visible));
        crate::draw::ring(img, p, radius.max(1.0), w, c);
        crate::draw::dot(img, p, w, c);
    }
}

/// Tiles `images` (each scaled to `tile_w` x `tile_h`, nearest-neighbour-free triangle
/// filter) into a grid of `cols` columns with a 2 px dark border.
pub fn tile(images: &[RgbImage], cols: u32, tile_w: u32, tile_h: u32) -> RgbImage {
    let cols = cols.max(1);
    let rows = (images.len() as u32).div_ceil(cols).max(1);
    let gap = 2;
    let mut out = RgbImage::from_pixel(cols * (tile_w + gap) + gap, rows * (tile_h + gap) + gap, Rgb([20, 20, 20]));
    for (i, img) in images.iter().enumerate() {
        let small = if img.width() == tile_w && img.height() == tile_h { img.clone() } else { image::imageops::resize(img, tile_w, tile_h, image::imageops::FilterType::Triangle) };
        let (c, r) = (i as u32 % cols, i as u32 / cols);
        image::imageops::replace(&mut out, &small, (gap + c * (tile_w + gap)) as i64, (gap + r * (tile_h + gap)) as i64);
    }
    out
}

/// A contact sheet of `n` frames of the DREAM folder `dir` (evenly spread over it), each
/// with its keypoints drawn, `cols` per row, tiles `tile_w` px wide.
pub fn contact_sheet(dir: &std::path::Path, n: usize, cols: u32, tile_w: u32) -> anyhow::Result<RgbImage> {
    use crate::data::dream::{image_path, read_frame, scan_dataset, LengthUnit};
    use anyhow::{bail, Context};
    if n == 0 || cols == 0 || tile_w < 8 {
        bail!("contact sheet: expected n >= 1, cols >= 1 and a tile width >= 8 px");
    }
    let ds = scan_dataset(dir)?;
    let frames: Vec<_> = ds.frames().collect();
    if frames.is_empty() {
        bail!("{}: no frames", dir.display());
    }
    let n = n.min(frames.len());
    let mut tiles = Vec::with_capacity(n);
    let mut tile_h = 0;
    for i in 0..n {
        let (seq, fr) = frames[i * frames.len() / n];
        let img_path = image_path(fr).with_context(|| format!("{}: no image beside the frame", fr.path.display()))?;
        let mut img = crate::util::read_rgb(&img_path)?;
        let frame = read_frame(&fr.path, LengthUnit::M)?;
        let markers: Vec<Marker> = frame
            .keypoints
            .iter()
            .filter_map(|k| k.projected_location.map(|p| Marker { u: p.x, v: p.y, visible: k.visible.unwrap_or(true) }))
            .collect();
        // markers scale with the image so that they stay visible after tiling
        let scale = (img.width() as f64 / tile_w as f64).max(1.0);
        draw_markers(&mut img, &markers, 3.5 * scale, 1.2 * scale);
        if tile_h == 0 {
            tile_h = ((tile_w as f64 * seq.intrinsics.height as f64 / seq.intrinsics.width as f64).round() as u32).max(1);
        }
        tiles.push(img);
    }
    Ok(tile(&tiles, cols, tile_w, tile_h))
}
