//! Per-pixel relative-error heat maps: |Y(x) − Y(r)| / Y(r) on a logarithmic false-colour scale
//! (a viridis-like ramp), with a labelled colour bar under the image. Every method of a run is
//! drawn with the same [`HeatScale`], so equal colours mean equal errors across the images.

use super::text;
use image::{ImageBuffer, Rgb, RgbImage};
use std::io;
use std::path::Path;

/// The logarithmic colour scale: errors ≤ `lo` get the ramp's first colour, ≥ `hi` its last.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeatScale {
    /// Error at the bottom of the ramp (> 0).
    pub lo: f64,
    /// Error at the top of the ramp (> `lo`).
    pub hi: f64,
}

impl Default for HeatScale {
    /// 0.1 % … 100 % relative error: the range where the studies' methods differ.
    fn default() -> Self {
        Self { lo: 1e-3, hi: 1.0 }
    }
}

/// Colour of pixels without an error (background).
pub const NO_DATA: [u8; 3] = [48, 48, 48];

/// Key colours of the ramp (viridis at 0, 1/8, …, 1).
const RAMP: [[f64; 3]; 9] = [
    [68.0, 1.0, 84.0],
    [71.0, 44.0, 122.0],
    [59.0, 81.0, 139.0],
    [44.0, 113.0, 142.0],
    [33.0, 144.0, 141.0],
    [39.0, 173.0, 129.0],
    [92.0, 200.0, 99.0],
    [170.0, 220.0, 50.0],
    [253.0, 231.0, 37.0],
];

impl HeatScale {
    /// Position in [0, 1] of error `e` on the scale (NaN → 1: an unusable pixel looks worst).
    pub fn position(&self, e: f64) -> f64 {
        if e.is_nan() {
            return 1.0;
        }
        let t = (e.max(self.lo).ln() - self.lo.ln()) / (self.hi.ln() - self.lo.ln());
        t.clamp(0.0, 1.0)
    }

    /// The ramp's colour at error `e`.
    pub fn color(&self, e: f64) -> [u8; 3] {
        ramp(self.position(e))
    }
}

/// The ramp's colour at t ∈ [0, 1].
pub fn ramp(t: f64) -> [u8; 3] {
    let s = t.clamp(0.0, 1.0) * (RAMP.len() - 1) as f64;
    let k = (s.floor() as usize).min(RAMP.len() - 2);
    let f = s - k as f64;
    let c = |i: usize| (RAMP[k][i] + f * (RAMP[k + 1][i] - RAMP[k][i])).round() as u8;
    [c(0), c(1), c(2)]
}

/// Height in pixels of the colour bar and its labels.
const BAR: usize = 24;
/// Em size (pixels) of the labels and the title (a line is 11 px tall, fitting under the bar).
const LABEL_SIZE: f32 = 9.0;

/// The heat map of per-pixel errors (`None` = no data) of a `width × height` image, with a colour
/// bar and decade labels underneath and `title` in its top-left corner.
pub fn heat_map(
    width: usize,
    height: usize,
    errors: &[Option<f64>],
    scale: HeatScale,
    title: &str,
) -> RgbImage {
    assert_eq!(errors.len(), width * height, "error map size mismatch");
    let total_h = height + BAR;
    let mut buf = vec![0u8; width * total_h * 3];
    for (k, e) in errors.iter().enumerate() {
        let c = e.map_or(NO_DATA, |e| scale.color(e));
        buf[3 * k..3 * k + 3].copy_from_slice(&c);
    }
    // Colour bar.
    let (x0, x1) = (4usize, width.saturating_sub(4).max(5));
    for y in height + 2..height + 10 {
        for x in 0..width {
            let c = if (x0..x1).contains(&x) {
                ramp((x - x0) as f64 / (x1 - x0 - 1).max(1) as f64)
            } else {
                [0, 0, 0]
            };
            let o = 3 * (y * width + x);
            buf[o..o + 3].copy_from_slice(&c);
        }
    }
    let decades = (scale.hi / scale.lo).log10().round().max(1.0) as usize;
    for d in 0..=decades {
        let e = scale.lo * 10f64.powi(d as i32);
        let label = format_percent(e);
        let x = x0 as f64 + scale.position(e) * (x1 - x0 - 1) as f64;
        let w = text::text_width(&label, LABEL_SIZE) as f64;
        let lx = (x - w / 2.0).clamp(0.0, (width as f64 - w).max(0.0)) as i64;
        text::draw_text(
            &mut buf,
            width,
            total_h,
            lx,
            (height + 13) as i64,
            &label,
            LABEL_SIZE,
            [230, 230, 230],
            false,
        );
    }
    text::draw_text(
        &mut buf,
        width,
        total_h,
        3,
        3,
        title,
        LABEL_SIZE,
        [255, 255, 255],
        false,
    );
    ImageBuffer::<Rgb<u8>, _>::from_raw(width as u32, total_h as u32, buf)
        .expect("buffer of the image's size")
}

/// `0.1%`, `1%`, `10%`, `100%`, `1000%`.
fn format_percent(e: f64) -> String {
    let p = 100.0 * e;
    if p < 1.0 {
        format!("{p:.1}%")
    } else {
        format!("{p:.0}%")
    }
}

/// Writes [`heat_map`] as PNG.
pub fn write_heat_map(
    path: impl AsRef<Path>,
    width: usize,
    height: usize,
    errors: &[Option<f64>],
    scale: HeatScale,
    title: &str,
) -> io::Result<()> {
    let path = path.as_ref();
    heat_map(width, height, errors, scale, title)
        .save_with_format(path, image::ImageFormat::Png)
        .map_err(|e| io::Error::other(format!("cannot write {}: {e}", path.display())))
}
