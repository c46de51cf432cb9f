//! A linear RGB floating-point image.

use glam::DVec3;

/// Linear RGB image, row-major, y = 0 at the top.
#[derive(Clone, Debug, PartialEq)]
pub struct HdrImage {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `width * height` pixels.
    pub pixels: Vec<DVec3>,
}

/// A pixel rectangle (for crops / close-ups).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rect {
    /// Left column.
    pub x: usize,
    /// Top row.
    pub y: usize,
    /// Width.
    pub width: usize,
    /// Height.
    pub height: usize,
}

impl HdrImage {
    /// A black image.
    pub fn new(width: usize, height: usize) -> Self {
        Self::filled(width, height, DVec3::ZERO)
    }

    /// An image of constant colour.
    pub fn filled(width: usize, height: usize, c: DVec3) -> Self {
        Self {
            width,
            height,
            pixels: vec![c; width * height],
        }
    }

    /// Wraps row-major pixels (panics if the length is wrong).
    pub fn from_pixels(width: usize, height: usize, pixels: Vec<DVec3>) -> Self {
        assert_eq!(pixels.len(), width * height, "pixel count mismatch");
        Self {
            width,
            height,
            pixels,
        }
    }

    /// Pixel (x, y).
    pub fn get(&self, x: usize, y: usize) -> DVec3 {
        self.pixels[y * self.width + x]
    }

    /// Sets pixel (x, y).
    pub fn set(&mut self, x: usize, y: usize, c: DVec3) {
        self.pixels[y * self.width + x] = c;
    }

    /// Copy of the rectangle `r` (must lie inside the image).
    pub fn crop(&self, r: Rect) -> Self {
        assert!(
            r.x + r.width <= self.width && r.y + r.height <= self.height,
            "crop {r:?} outside {}×{} image",
            self.width,
            self.height
        );
        let mut out = Self::new(r.width, r.height);
        for y in 0..r.height {
            for x in 0..r.width {
                out.set(x, y, self.get(r.x + x, r.y + y));
            }
        }
        out
    }

    /// Nearest-neighbour enlargement by an integer factor.
    pub fn upscale(&self, factor: usize) -> Self {
        assert!(factor >= 1);
        let mut out = Self::new(self.width * factor, self.height * factor);
        for y in 0..out.height {
            for x in 0..out.width {
                out.set(x, y, self.get(x / factor, y / factor));
            }
        }
        out
    }

    /// Copies `src` with its top-left corner at (x0, y0), clipped.
    pub fn blit(&mut self, src: &HdrImage, x0: usize, y0: usize) {
        for y in 0..src.height.min(self.height.saturating_sub(y0)) {
            for x in 0..src.width.min(self.width.saturating_sub(x0)) {
                self.set(x0 + x, y0 + y, src.get(x, y));
            }
        }
    }

    /// `|self − other|` per channel (same size).
    pub fn abs_diff(&self, other: &HdrImage) -> Self {
        assert_eq!((self.width, self.height), (other.width, other.height));
        let pixels = self
            .pixels
            .iter()
            .zip(&other.pixels)
            .map(|(a, b)| (*a - *b).abs())
            .collect();
        Self::from_pixels(self.width, self.height, pixels)
    }
}
