//! A rendered frame (RGB, alpha, expected depth) and its files: `rgb.png`, `depth.exr`,
//! `alpha.exr`, each written atomically (temporary name, then rename).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

/// One rendered frame. Row 0 is the top of the image; all planes are row-major.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RenderOutput {
    pub width: u32,
    pub height: u32,
    /// Linear RGB `[h][w][3]`, background composited.
    pub rgb: Vec<f32>,
    /// Accumulated opacity `1 - T` `[h][w]`.
    pub alpha: Vec<f32>,
    /// Expected camera-z depth `sum(w z) / sum(w)` `[h][w]`; 0 where nothing was hit.
    pub depth: Vec<f32>,
}

impl RenderOutput {
    pub fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// RGB as 8-bit sRGB-less PNG bytes (values clamped to [0, 1], as 3DGS writes renders).
    pub fn rgb8(&self) -> image::RgbImage {
        let bytes = self.rgb.iter().map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8).collect();
        image::RgbImage::from_raw(self.width, self.height, bytes).expect("rgb plane has h*w*3 values")
    }

    /// Writes `rgb.png`, `depth.exr` and `alpha.exr` into `dir` (created if needed).
    pub fn write_dir(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        write_png(&dir.join("rgb.png"), &self.rgb8())?;
        write_exr_gray(&dir.join("depth.exr"), self.width, self.height, &self.depth)?;
        write_exr_gray(&dir.join("alpha.exr"), self.width, self.height, &self.alpha)?;
        Ok(())
    }
}

/// `path` with `.tmp` appended to its file name: the temporary name of an atomic write.
pub fn tmp_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(".tmp");
    path.with_file_name(name)
}

/// Runs `write` on a temporary path next to `path`, then renames it into place, so that a
/// crash never leaves a half-written `path`.
pub fn write_atomic(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let tmp = tmp_path(path);
    let result = write(&tmp).and_then(|()| {
        let f = std::fs::File::open(&tmp)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)?;
        Ok(())
    });
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.with_context(|| format!("writing {}", path.display()))
}

/// Writes an 8-bit RGB PNG atomically.
pub fn write_png(path: &Path, img: &image::RgbImage) -> Result<()> {
    write_atomic(path, |tmp| {
        img.save_with_format(tmp, image::ImageFormat::Png)?;
        Ok(())
    })
}

/// How every EXR here is encoded: the exr crate's `FAST_LOSSLESS` (RLE, 64x64 tiles) with its
/// blocks in increasing order. Its parallel compressor writes blocks of an unordered file as
/// they finish, so the same image gave other bytes on each write (session 39: 144 of a shard's
/// 256 depth maps, with equal pixels), and a shard's sha256 could not show it was made again.
pub const EXR_ENCODING: exr::prelude::Encoding =
    exr::prelude::Encoding { line_order: exr::prelude::LineOrder::Increasing, ..exr::prelude::Encoding::FAST_LOSSLESS };

/// Writes a one-channel f32 EXR (channel `Y`) atomically.
pub fn write_exr_gray(path: &Path, width: u32, height: u32, values: &[f32]) -> Result<()> {
    assert_eq!(values.len(), width as usize * height as usize);
    write_atomic(path, |tmp| {
        let w = width as usize;
        let channel = exr::prelude::SpecificChannels::build()
            .with_channel("Y")
            .with_pixel_fn(|p: exr::math::Vec2<usize>| (values[p.y() * w + p.x()],));
        let image = exr::prelude::Image::from_encoded_channels((width as usize, height as usize), EXR_ENCODING, channel);
        use exr::prelude::WritableImage;
        image.write().to_file(tmp)?;
        Ok(())
    })
}

/// Reads a one-channel f32 EXR written by [`write_exr_gray`] (the first channel of the file).
pub fn read_exr_gray(path: &Path) -> Result<(u32, u32, Vec<f32>)> {
    use exr::prelude::*;
    let image = read_first_flat_layer_from_file(path).with_context(|| format!("reading {}", path.display()))?;
    let size = image.layer_data.size;
    let channel = image
        .layer_data
        .channel_data
        .list
        .first()
        .with_context(|| format!("{}: no channel", path.display()))?;
    let values: Vec<f32> = channel.sample_data.values_as_f32().collect();
    Ok((size.width() as u32, size.height() as u32, values))
}
