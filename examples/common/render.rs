//! Parallel per-pixel rendering (rayon, one task per image row) with an
//! optional progress bar.

use super::envmap::EnvMap;
use super::hdrimage::HdrImage;
use super::scene::{Frame, Pixel, Shading};
use glam::DVec3;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use std::io::IsTerminal;

/// Whether progress bars are drawn: stderr is a terminal and `CI` is unset
/// (or empty / `0` / `false`).
pub fn progress_enabled() -> bool {
    let ci = std::env::var("CI").map(|v| !matches!(v.as_str(), "" | "0" | "false"));
    std::io::stderr().is_terminal() && !ci.unwrap_or(false)
}

/// A progress bar over `len` steps labelled `label`, hidden when
/// [`progress_enabled`] is false.
pub fn progress_bar(len: u64, label: &str) -> ProgressBar {
    if !progress_enabled() {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template(
            "{msg:>14} [{bar:40.cyan/blue}] {pos}/{len} rows  {elapsed_precise} (eta {eta})",
        )
        .expect("valid progress template")
        .progress_chars("=> "),
    );
    pb.set_message(label.to_owned());
    pb
}

/// Evaluates `f(x, y)` for every pixel of a `width × height` image in
/// parallel over rows; returns the values row-major. `label` names the
/// progress bar (`None` = no bar).
pub fn par_pixels<T, F>(width: usize, height: usize, label: Option<&str>, f: F) -> Vec<T>
where
    T: Send,
    F: Fn(usize, usize) -> T + Sync,
{
    let pb = match label {
        Some(l) => progress_bar(height as u64, l),
        None => ProgressBar::hidden(),
    };
    let rows: Vec<Vec<T>> = (0..height)
        .into_par_iter()
        .map(|y| {
            let row = (0..width).map(|x| f(x, y)).collect();
            pb.inc(1);
            row
        })
        .collect();
    pb.finish_and_clear();
    rows.into_iter().flatten().collect()
}

/// [`par_pixels`] with a scratch value per image row: `f(&mut scratch, x, y)`, the scratch made
/// by `init` once per row, so per-pixel buffers are reused instead of allocated per pixel.
pub fn par_pixels_with<T, S, I, F>(width: usize, height: usize, init: I, f: F) -> Vec<T>
where
    T: Send,
    I: Fn() -> S + Sync,
    F: Fn(&mut S, usize, usize) -> T + Sync,
{
    let rows: Vec<Vec<T>> = (0..height)
        .into_par_iter()
        .map(|y| {
            let mut scratch = init();
            (0..width).map(|x| f(&mut scratch, x, y)).collect()
        })
        .collect();
    rows.into_iter().flatten().collect()
}

/// Renders a frame: background pixels get the map's (bilinear) radiance in
/// the ray direction, surface pixels get `shade(pixel_index, shading)`.
/// This is the hook for the library's BMC / QMC estimators.
pub fn render_par<F>(frame: &Frame, map: &EnvMap, label: Option<&str>, shade: F) -> HdrImage
where
    F: Fn(usize, &Shading) -> DVec3 + Sync,
{
    let pixels = par_pixels(frame.width, frame.height, label, |x, y| {
        let k = y * frame.width + x;
        match &frame.pixels[k] {
            Pixel::Background { dir } => map.lookup(*dir),
            Pixel::Surface(s) => shade(k, s),
        }
    });
    HdrImage::from_pixels(frame.width, frame.height, pixels)
}
