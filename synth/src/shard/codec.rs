//! Encoding and decoding of a sample's members (PNG, EXR, JSON) in memory. Decoding checks
//! every size against the sample's JSON before it allocates.

use std::io::Cursor;
use std::path::Path;


use super::{Sample, SampleMeta, ShardError, MAX_GRID};

/// PNG compression of `KEY.rgb.png`: fast deflate (writing dominates the non-GPU time; the
/// files are ~10% larger than at the default level).
const PNG_COMPRESSION: image::codecs::png::CompressionType = image::codecs::png::CompressionType::Fast;

/// The members of `sample` in [`super::MEMBER_SUFFIXES`] order.
pub fn encode(sample: &Sample) -> anyhow::Result<Vec<(&'static str, Vec<u8>)>> {
    let m = &sample.meta;
    anyhow::ensure!(super::is_valid_key(&sample.key), "sample key {:?} is not [A-Za-z0-9_-]+", sample.key);
    let (w, h) = (m.pinhole.width, m.pinhole.height);
    anyhow::ensure!(sample.rgb.dimensions() == (w, h), "{}: rgb is not {w}x{h}", sample.key);
    anyhow::ensure!(sample.depth.len() == (w * h) as usize, "{}: depth is not {w}x{h}", sample.key);
    let n = (m.grid * m.grid) as usize;
    anyhow::ensure!(sample.rays.len() == n && sample.points.len() == n, "{}: maps are not {g}x{g}", sample.key, g = m.grid);
    Ok(vec![
        ("json", serde_json::to_vec(m)?),
        ("rgb.png", encode_png(&sample.rgb)?),
        ("depth.exr", encode_exr_gray(w, h, &sample.depth)?),
        ("rays.exr", encode_exr_rgb(m.grid, &sample.rays)?),
        ("points.exr", encode_exr_rgb(m.grid, &sample.points)?),
    ])
}

pub fn encode_png(img: &image::RgbImage) -> anyhow::Result<Vec<u8>> {
    use image::ImageEncoder;
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new_with_quality(&mut out, PNG_COMPRESSION, image::codecs::png::FilterType::Sub)
        .write_image(img.as_raw(), img.width(), img.height(), image::ExtendedColorType::Rgb8)?;
    Ok(out)
}

fn encode_exr_gray(width: u32, height: u32, values: &[f32]) -> anyhow::Result<Vec<u8>> {
    use exr::prelude::*;
    let w = width as usize;
    let channels = SpecificChannels::build().with_channel("Y").with_pixel_fn(|p: Vec2<usize>| (values[p.y() * w + p.x()],));
    let mut out = Vec::new();
    Image::from_encoded_channels((w, height as usize), splat::output::EXR_ENCODING, channels).write().to_buffered(Cursor::new(&mut out))?;
    Ok(out)
}

fn encode_exr_rgb(grid: u32, values: &[[f32; 3]]) -> anyhow::Result<Vec<u8>> {
    use exr::prelude::*;
    let n = grid as usize;
    let channels = SpecificChannels::rgb(|p: Vec2<usize>| {
        let v = values[p.y() * n + p.x()];
        (v[0], v[1], v[2])
    });
    let mut out = Vec::new();
    Image::from_encoded_channels((n, n), splat::output::EXR_ENCODING, channels).write().to_buffered(Cursor::new(&mut out))?;
    Ok(out)
}

/// One sample from its members' bytes (`members[i]` holds [`super::MEMBER_SUFFIXES`]`[i]`).
pub fn decode(shard: &Path, key: &str, members: &[Vec<u8>; 5]) -> Result<Sample, ShardError> {
    let name = |suffix: &str| format!("{key}.{suffix}");
    let bad = |suffix: &str, problem: String| ShardError::member(shard, &name(suffix), problem);
    let meta = decode_meta(shard, key, &members[0])?;
    let (w, h, g) = (meta.pinhole.width as usize, meta.pinhole.height as usize, meta.grid as usize);

    let rgb = decode_png(&members[1], (meta.pinhole.width, meta.pinhole.height)).map_err(|p| bad("rgb.png", p))?;
    let depth = decode_exr(&members[2], &["Y"], (w, h)).map_err(|p| bad("depth.exr", p))?;
    let rays = decode_exr(&members[3], &["R", "G", "B"], (g, g)).map_err(|p| bad("rays.exr", p))?;
    let points = decode_exr(&members[4], &["R", "G", "B"], (g, g)).map_err(|p| bad("points.exr", p))?;
    let triples = |v: Vec<f32>| v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect::<Vec<_>>();
    Ok(Sample { key: key.to_string(), meta, rgb, depth, rays: triples(rays), points: triples(points) })
}

/// A sample's `KEY.json` alone, checked as [`decode`] checks it (for readers that need the
/// cameras, not the pixels).
pub fn decode_meta(shard: &Path, key: &str, json: &[u8]) -> Result<SampleMeta, ShardError> {
    let bad = |problem: String| ShardError::member(shard, &format!("{key}.json"), problem);
    let meta: SampleMeta = serde_json::from_slice(json).map_err(|e| bad(format!("not a sample description: {e}")))?;
    check_meta(&meta).map_err(bad)?;
    Ok(meta)
}

/// An RGB PNG after checking from its header that it is `size` (before decoding the pixels).
fn decode_png(bytes: &[u8], size: (u32, u32)) -> Result<image::RgbImage, String> {
    let reader = || image::ImageReader::with_format(Cursor::new(bytes), image::ImageFormat::Png);
    let got = reader().into_dimensions().map_err(|e| format!("not a readable PNG: {e}"))?;
    if got != size {
        return Err(format!("is {}x{}, the JSON says {}x{}", got.0, got.1, size.0, size.1));
    }
    Ok(reader().decode().map_err(|e| format!("not a readable PNG: {e}"))?.to_rgb8())
}

fn check_meta(m: &SampleMeta) -> Result<(), String> {
    // The camera's own check covers the image size (1..=MAX_IMAGE_SIDE) and the intrinsics.
    m.camera().validate()?;
    let side = m.pinhole.width.min(m.pinhole.height);
    if m.grid == 0 || m.grid > MAX_GRID || m.grid > side {
        return Err(format!("grid {} is outside 1..={}", m.grid, MAX_GRID.min(side)));
    }
    Ok(())
}

/// The named channels of a single-layer EXR, interleaved per pixel, after checking that the
/// file's size is `size` (before decoding the pixels).
fn decode_exr(bytes: &[u8], channels: &[&str], size: (usize, usize)) -> Result<Vec<f32>, String> {
    use exr::prelude::*;
    let meta = exr::meta::MetaData::read_from_buffered(Cursor::new(bytes), false).map_err(|e| format!("not a readable EXR: {e}"))?;
    let header = meta.headers.first().ok_or("an EXR without a layer")?;
    let got = (header.layer_size.width(), header.layer_size.height());
    if got != size {
        return Err(format!("is {}x{}, expected {}x{}", got.0, got.1, size.0, size.1));
    }
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_buffered(Cursor::new(bytes))
        .map_err(|e| format!("not a readable EXR: {e}"))?;
    let list = &image.layer_data.channel_data.list;
    let planes: Vec<Vec<f32>> = channels
        .iter()
        .map(|want| {
            list.iter()
                .find(|c| c.name.eq(want))
                .map(|c| c.sample_data.values_as_f32().collect::<Vec<f32>>())
                .ok_or_else(|| format!("has no channel {want}"))
        })
        .collect::<std::result::Result<_, _>>()?;
    let pixels = size.0 * size.1;
    if planes.iter().any(|p| p.len() != pixels) {
        return Err("a channel has the wrong number of samples".into());
    }
    Ok((0..pixels).flat_map(|i| planes.iter().map(move |p| p[i])).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The same depth map, encoded again, is the same bytes (16 tiles compressed in parallel),
    /// and decodes to its values.
    #[test]
    fn an_exr_encodes_to_the_same_bytes_every_time() {
        let (w, h) = (256u32, 256u32);
        let values: Vec<f32> = (0..w * h).map(|i| ((i * 7919) % 1013) as f32 * 0.01).collect();
        let first = encode_exr_gray(w, h, &values).unwrap();
        for _ in 0..8 {
            assert!(encode_exr_gray(w, h, &values).unwrap() == first, "another encoding of the same image");
        }
        assert_eq!(decode_exr(&first, &["Y"], (w as usize, h as usize)).unwrap(), values);
    }
}
