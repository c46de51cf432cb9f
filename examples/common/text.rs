//! Anti-aliased text for plots and heat maps: the bundled DejaVu Sans subset
//! (`assets/fonts/`, printable ASCII and Latin-1; licence beside it) rasterised
//! with `ab_glyph` straight into packed RGB8 buffers.
//!
//! Sizes are the font's em size in pixels. A line of text occupies a box
//! [`text_width`] wide and [`text_height`] tall (ascender to descender), whose
//! top-left corner is the position given to [`draw_text`]. Characters outside
//! the subset are drawn as the font's missing-glyph box.

use ab_glyph::{point, Font, FontRef, GlyphId, PxScale, ScaleFont};
use std::sync::OnceLock;

/// The bundled font file.
const FONT_BYTES: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans-subset.ttf");

/// The parsed bundled font (parsed once per process).
pub fn font() -> &'static FontRef<'static> {
    static FONT: OnceLock<FontRef<'static>> = OnceLock::new();
    FONT.get_or_init(|| FontRef::try_from_slice(FONT_BYTES).expect("the bundled font parses"))
}

/// Pen positions (x, from the start of the line) of the glyphs of `text`, with kerning, and
/// the advance of the whole line.
fn layout(text: &str, size: f32) -> (Vec<(GlyphId, f32)>, f32) {
    let sf = font().as_scaled(PxScale::from(size));
    let mut caret = 0.0f32;
    let mut prev: Option<GlyphId> = None;
    let mut glyphs = Vec::with_capacity(text.len());
    for c in text.chars() {
        let id = sf.glyph_id(c);
        if let Some(p) = prev {
            caret += sf.kern(p, id);
        }
        glyphs.push((id, caret));
        caret += sf.h_advance(id);
        prev = Some(id);
    }
    (glyphs, caret)
}

/// Width in pixels of `text` at em size `size` (its advance, rounded up).
pub fn text_width(text: &str, size: f32) -> usize {
    layout(text, size).1.ceil() as usize
}

/// Height in pixels of a line at em size `size` (ascender to descender, rounded up); use it
/// to centre labels.
pub fn text_height(size: f32) -> usize {
    let sf = font().as_scaled(PxScale::from(size));
    (sf.ascent() - sf.descent()).ceil() as usize
}

/// Draws `text` into a packed RGB8 buffer of size `width × height`, blending `color` over the
/// buffer by each pixel's glyph coverage, with the top-left corner of the text box at (x, y);
/// `vertical` rotates it 90° counter-clockwise (reading bottom to top, (x, y) is then the
/// top-left of the rotated box, [`text_height`] wide and [`text_width`] tall). Clipped.
#[allow(clippy::too_many_arguments)]
pub fn draw_text(
    buf: &mut [u8],
    width: usize,
    height: usize,
    x: i64,
    y: i64,
    text: &str,
    size: f32,
    color: [u8; 3],
    vertical: bool,
) {
    let scale = PxScale::from(size);
    // baseline and pen positions on whole pixels keep horizontal stems crisp
    let baseline = font().as_scaled(scale).ascent().round();
    let (glyphs, advance) = layout(text, size);
    let len = advance.ceil() as i64;
    for (id, pen) in glyphs {
        let glyph = id.with_scale_and_position(scale, point(pen.round(), baseline));
        let Some(outline) = font().outline_glyph(glyph) else {
            continue;
        };
        let bounds = outline.px_bounds();
        let (bx, by) = (bounds.min.x as i64, bounds.min.y as i64);
        outline.draw(|gx, gy, coverage| {
            // position in the unrotated text box
            let (ux, uy) = (bx + i64::from(gx), by + i64::from(gy));
            let (px, py) = if vertical {
                (x + uy, y + len - 1 - ux)
            } else {
                (x + ux, y + uy)
            };
            if px < 0 || py < 0 || px as usize >= width || py as usize >= height {
                return;
            }
            let a = coverage.clamp(0.0, 1.0);
            let o = 3 * (py as usize * width + px as usize);
            for (dst, &src) in buf[o..o + 3].iter_mut().zip(&color) {
                *dst = (f32::from(*dst) * (1.0 - a) + f32::from(src) * a).round() as u8;
            }
        });
    }
}
