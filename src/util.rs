//! Small shared helpers: atomic file writes, the folder the shipped robot and weights are read from.

use anyhow::{Context, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Writes `bytes` to `path` atomically: a temp file beside it, then rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create folder", dir.display()))?;
    let name = path.file_name().with_context(|| format!("{}: not a file path", path.display()))?;
    let tmp = dir.join(format!(".{}.{}.tmp", name.to_string_lossy(), std::process::id()));
    let mut f = std::fs::File::create(&tmp).with_context(|| format!("{}: cannot create", tmp.display()))?;
    f.write_all(bytes).and_then(|_| f.sync_all()).with_context(|| format!("{}: cannot write", tmp.display()))?;
    drop(f);
    std::fs::rename(&tmp, path).with_context(|| format!("{}: cannot rename into place", path.display()))?;
    Ok(())
}

/// Removes the temp files of [`write_atomic`] that a killed process left in `dir` (ours,
/// of this process, are left alone). Returns how many were removed.
pub fn remove_stale_temps(dir: &Path) -> usize {
    let ours = format!(".{}.tmp", std::process::id());
    let Ok(entries) = std::fs::read_dir(dir) else { return 0 };
    entries
        .flatten()
        .filter(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            n.starts_with('.') && n.ends_with(".tmp") && !n.ends_with(&ours)
        })
        .filter(|e| std::fs::remove_file(e.path()).is_ok())
        .count()
}

/// `path` with `.gz` appended: where a file may be stored compressed.
fn gz_twin(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_os_string();
    name.push(".gz");
    PathBuf::from(name)
}

/// Whether `path` is a file, or `path.gz` is (a file stored gzip-compressed, as the built-in
/// Panda's meshes are: [`read_maybe_gz`] reads either).
pub fn is_file_or_gz(path: &Path) -> bool {
    path.is_file() || gz_twin(path).is_file()
}

/// The bytes of `path`; where it is missing and `path.gz` exists, that file's, decompressed.
pub fn read_maybe_gz(path: &Path) -> Result<Vec<u8>> {
    use std::io::Read;
    let gz = gz_twin(path);
    if path.is_file() || !gz.is_file() {
        return std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()));
    }
    let file = std::fs::File::open(&gz).with_context(|| format!("{}: cannot read", gz.display()))?;
    let mut bytes = Vec::new();
    flate2::read::GzDecoder::new(file).read_to_end(&mut bytes).with_context(|| format!("{}: cannot decompress (expected gzip)", gz.display()))?;
    Ok(bytes)
}

/// An RGB image as PNG, written atomically (folders created).
pub fn write_png(path: &Path, img: &image::RgbImage) -> Result<()> {
    let mut bytes = std::io::Cursor::new(Vec::new());
    img.write_to(&mut bytes, image::ImageFormat::Png).with_context(|| format!("{}: cannot encode the PNG", path.display()))?;
    write_atomic(path, &bytes.into_inner())
}

/// The same, compressed as far as the encoder goes: for pictures that are kept in the
/// repository (plots, contact sheets), whose tracked tree has a size limit
/// (tests/tree_size.rs); slower than [`write_png`], so not for per-frame output.
pub fn write_png_small(path: &Path, img: &image::RgbImage) -> Result<()> {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    use image::ImageEncoder;
    let mut bytes = Vec::new();
    PngEncoder::new_with_quality(&mut bytes, CompressionType::Best, FilterType::Adaptive)
        .write_image(img.as_raw(), img.width(), img.height(), image::ExtendedColorType::Rgb8)
        .with_context(|| format!("{}: cannot encode the PNG", path.display()))?;
    write_atomic(path, &bytes)
}

/// Largest image side accepted when decoding, pixels.
pub const MAX_IMAGE_SIDE: u32 = 16384;
/// Largest buffer one image decode may allocate, bytes (a corrupt header cannot ask for more).
pub const MAX_IMAGE_ALLOC: u64 = 1 << 30;

/// Decodes an image (format guessed from the bytes) to RGB, within [`MAX_IMAGE_SIDE`] and
/// [`MAX_IMAGE_ALLOC`]; `path` names the file in errors.
pub fn decode_rgb(bytes: &[u8], path: &Path) -> Result<image::RgbImage> {
    let f = path.display();
    if bytes.is_empty() {
        anyhow::bail!("{f}: the file is empty (0 bytes); expected a PNG or JPEG image");
    }
    let mut reader = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .with_context(|| format!("{f}: cannot read the image"))?;
    if reader.format().is_none() {
        anyhow::bail!("{f}: not an image in a known format (expected PNG or JPEG)");
    }
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_IMAGE_SIDE);
    limits.max_image_height = Some(MAX_IMAGE_SIDE);
    limits.max_alloc = Some(MAX_IMAGE_ALLOC);
    reader.limits(limits);
    // the JPEG decoder panics on some corrupt streams (found by fuzzing, zune-jpeg 0.5):
    // a bad file must be an error, not a crash
    let img = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| reader.decode()))
        .map_err(|_| anyhow::anyhow!("{f}: the image decoder crashed on this file (a corrupt image)"))?
        .with_context(|| format!("{f}: cannot decode the image"))?;
    // into_rgb8: no second buffer when the file is RGB8 already (the decode limit does not
    // count the conversion, which adds at most width x height x 3 bytes).
    Ok(img.into_rgb8())
}

/// Reads and decodes an image file to RGB as [`decode_rgb`] does.
pub fn read_rgb(path: &Path) -> Result<image::RgbImage> {
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read the image", path.display()))?;
    decode_rgb(&bytes, path)
}

/// The repository folder that holds `assets/` and `weights/`: `ROBOKEYGEN_ROOT` when set
/// (a binary carried to another machine, where the folder it was built in does not exist),
/// else the folder the crate was built in.
pub fn data_root() -> PathBuf {
    match std::env::var_os("ROBOKEYGEN_ROOT") {
        Some(r) if !r.is_empty() => PathBuf::from(r),
        _ => PathBuf::from(env!("CARGO_MANIFEST_DIR")),
    }
}

/// Median of values sorted ascending (the mean of the middle two for an even count); NaN
/// for none.
pub fn median_sorted(v: &[f64]) -> f64 {
    let n = v.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}
