//! Writing images: linear EXR, tone-mapped PNG (exposure + sRGB OETF),
//! side-by-side close-ups and the red/green sampling map.

use super::envmap::luminance;
use super::hdrimage::{HdrImage, Rect};
use glam::DVec3;
use image::{ImageBuffer, Rgb, RgbImage};
use std::io;
use std::path::Path;

fn img_err(path: &Path, e: image::ImageError) -> io::Error {
    io::Error::other(format!("cannot write {}: {e}", path.display()))
}

/// Writes linear RGB as a 32-bit float OpenEXR file.
pub fn write_exr(path: impl AsRef<Path>, img: &HdrImage) -> io::Result<()> {
    let path = path.as_ref();
    let buf: ImageBuffer<Rgb<f32>, Vec<f32>> =
        ImageBuffer::from_fn(img.width as u32, img.height as u32, |x, y| {
            let c = img.get(x as usize, y as usize);
            Rgb([c.x as f32, c.y as f32, c.z as f32])
        });
    image::DynamicImage::ImageRgb32F(buf)
        .save_with_format(path, image::ImageFormat::OpenExr)
        .map_err(|e| img_err(path, e))
}

/// sRGB opto-electronic transfer function (linear [0, 1] → encoded [0, 1]).
pub fn srgb_oetf(c: f64) -> f64 {
    if c <= 0.003_130_8 {
        12.92 * c
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

/// Tone maps linear RGB to 8-bit sRGB: multiply by 2^`exposure` (stops),
/// apply the sRGB OETF, clamp to [0, 1]. Non-finite values become magenta.
pub fn tonemap(img: &HdrImage, exposure: f64) -> RgbImage {
    let scale = exposure.exp2();
    ImageBuffer::from_fn(img.width as u32, img.height as u32, |x, y| {
        let c = img.get(x as usize, y as usize);
        if !c.is_finite() {
            return Rgb([255, 0, 255]);
        }
        let q = |v: f64| (srgb_oetf((v * scale).clamp(0.0, 1.0)) * 255.0 + 0.5) as u8;
        Rgb([q(c.x), q(c.y), q(c.z)])
    })
}

/// Writes an 8-bit RGB image as PNG.
pub fn write_rgb8_png(path: impl AsRef<Path>, img: &RgbImage) -> io::Result<()> {
    let path = path.as_ref();
    img.save_with_format(path, image::ImageFormat::Png)
        .map_err(|e| img_err(path, e))
}

/// Writes a tone-mapped PNG (see [`tonemap`]).
pub fn write_png(path: impl AsRef<Path>, img: &HdrImage, exposure: f64) -> io::Result<()> {
    write_rgb8_png(path, &tonemap(img, exposure))
}

/// Exposure (stops) that maps the mean luminance of the counted pixels to
/// `target` (e.g. 0.18); 0 if that mean is not positive.
pub fn exposure_for_mean(img: &HdrImage, mask: Option<&[bool]>, target: f64) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for (k, c) in img.pixels.iter().enumerate() {
        if mask.is_none_or(|m| m[k]) && c.is_finite() {
            sum += luminance(*c);
            n += 1;
        }
    }
    let mean = if n > 0 { sum / n as f64 } else { 0.0 };
    if mean > 0.0 {
        (target / mean).log2()
    } else {
        0.0
    }
}

/// Puts the `crop` region (whole images if `None`) of each image next to each
/// other, enlarged `scale`× (nearest neighbour), separated by `gap` columns of
/// `gap_color`. All images must have the size of the first.
pub fn side_by_side(
    images: &[&HdrImage],
    crop: Option<Rect>,
    scale: usize,
    gap: usize,
    gap_color: DVec3,
) -> HdrImage {
    assert!(!images.is_empty(), "no images");
    let full = Rect {
        x: 0,
        y: 0,
        width: images[0].width,
        height: images[0].height,
    };
    let r = crop.unwrap_or(full);
    let (tw, th) = (r.width * scale, r.height * scale);
    let n = images.len();
    let mut out = HdrImage::filled(n * tw + (n - 1) * gap, th, gap_color);
    for (k, img) in images.iter().enumerate() {
        assert_eq!(
            (img.width, img.height),
            (full.width, full.height),
            "side_by_side: image sizes differ"
        );
        out.blit(&img.crop(r).upscale(scale), k * (tw + gap), 0);
    }
    out
}

/// Colour of oversampled pixels in [`sampling_map`].
pub const OVERSAMPLED_COLOR: [u8; 3] = [220, 40, 40];
/// Colour of pixels that were not oversampled.
pub const NOT_OVERSAMPLED_COLOR: [u8; 3] = [40, 170, 60];
/// Colour of pixels outside `valid` (e.g. background).
pub const INVALID_COLOR: [u8; 3] = [40, 40, 40];

/// The sampling map of Fig. 1(c): red where `oversampled`, green elsewhere;
/// pixels with `valid[k] == false` (if given) are dark grey.
pub fn sampling_map(
    width: usize,
    height: usize,
    oversampled: &[bool],
    valid: Option<&[bool]>,
) -> RgbImage {
    assert_eq!(oversampled.len(), width * height, "mask size mismatch");
    ImageBuffer::from_fn(width as u32, height as u32, |x, y| {
        let k = y as usize * width + x as usize;
        Rgb(if !valid.is_none_or(|v| v[k]) {
            INVALID_COLOR
        } else if oversampled[k] {
            OVERSAMPLED_COLOR
        } else {
            NOT_OVERSAMPLED_COLOR
        })
    })
}

/// Draws a 1-pixel rectangle outline (e.g. to mark a close-up region).
pub fn draw_rect(img: &mut RgbImage, r: Rect, color: [u8; 3]) {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let mut put = |x: usize, y: usize| {
        if x < w && y < h {
            img.put_pixel(x as u32, y as u32, Rgb(color));
        }
    };
    if r.width == 0 || r.height == 0 {
        return;
    }
    for x in r.x..r.x + r.width {
        put(x, r.y);
        put(x, r.y + r.height - 1);
    }
    for y in r.y..r.y + r.height {
        put(r.x, y);
        put(r.x + r.width - 1, y);
    }
}
