//! Line plots (e.g. RMSE vs total samples, Fig. 1(d)) as PNG.
//!
//! plotters draws the grid, axes, lines and markers into an RGB buffer
//! (`BitMapBackend::with_buffer`); all text — title, axis labels, tick labels
//! and the legend — is then drawn into the same buffer with the bundled font
//! ([`text`](super::text), `ab_glyph`). The PNG is encoded with `image`. A companion CSV (`<name>.csv`: series,x,y) holds the
//! exact plotted data.

use super::text;
use plotters::prelude::*;
use std::io;
use std::path::Path;

/// Line pattern of a series.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LineStyle {
    /// Continuous line.
    Solid,
    /// Dashed line.
    Dashed,
}

/// Marker drawn at each data point.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Marker {
    /// Filled circle.
    Circle,
    /// Filled square.
    Square,
    /// Filled triangle.
    Triangle,
    /// A cross.
    Cross,
}

/// One named curve.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// Legend text.
    pub name: String,
    /// (x, y) points, drawn in the given order.
    pub points: Vec<(f64, f64)>,
    /// RGB colour; `None` = next palette colour.
    pub color: Option<[u8; 3]>,
    /// Line pattern.
    pub line: LineStyle,
    /// Point marker.
    pub marker: Marker,
}

impl Series {
    /// A solid series with circle markers and a palette colour.
    pub fn new(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            points,
            color: None,
            line: LineStyle::Solid,
            marker: Marker::Circle,
        }
    }

    /// Builder: set the colour.
    pub fn color(mut self, c: [u8; 3]) -> Self {
        self.color = Some(c);
        self
    }

    /// Builder: set the line pattern.
    pub fn line(mut self, l: LineStyle) -> Self {
        self.line = l;
        self
    }

    /// Builder: set the marker.
    pub fn marker(mut self, m: Marker) -> Self {
        self.marker = m;
        self
    }
}

/// Default colours (Tableau 10).
pub const PALETTE: [[u8; 3]; 8] = [
    [31, 119, 180],
    [214, 39, 40],
    [44, 160, 44],
    [255, 127, 14],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
];

/// Plot layout and labels.
#[derive(Clone, Debug, PartialEq)]
pub struct PlotSpec {
    /// Title above the plot.
    pub title: String,
    /// x-axis label.
    pub x_label: String,
    /// y-axis label (drawn vertically).
    pub y_label: String,
    /// Logarithmic y axis.
    pub log_y: bool,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

impl Default for PlotSpec {
    fn default() -> Self {
        Self {
            title: "RMSE vs number of samples (oversampled zone)".to_owned(),
            x_label: "total samples per oversampled pixel (n1 + n2)".to_owned(),
            y_label: "RMSE".to_owned(),
            log_y: false,
            width: 900,
            height: 560,
        }
    }
}

const MARGIN_LEFT: u32 = 96;
const MARGIN_RIGHT: u32 = 24;
const MARGIN_TOP: u32 = 44;
const MARGIN_BOTTOM: u32 = 64;
/// Em size (pixels) of all plot text.
const TEXT_SIZE: f32 = 16.0;
const BLACK_RGB: [u8; 3] = [0, 0, 0];

/// "Nice" tick values (1, 2, 5 × 10^k steps) covering [lo, hi], about
/// `target` of them.
pub fn nice_ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    if !lo.is_finite() || !hi.is_finite() || hi <= lo {
        return vec![lo];
    }
    let raw = (hi - lo) / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

/// Tick values for a log axis over [lo, hi] (values, not logs): 1-2-5 per
/// decade if the range spans ≥ 1 decade, else nice linear ticks.
pub fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    if lo.is_nan() || lo <= 0.0 || hi / lo < 10.0 {
        return nice_ticks(lo, hi, 5);
    }
    let mut t = Vec::new();
    for e in (lo.log10().floor() as i32)..=(hi.log10().ceil() as i32) {
        for m in [1.0, 2.0, 5.0] {
            let v = m * 10f64.powi(e);
            if v >= lo && v <= hi {
                t.push(v);
            }
        }
    }
    if t.len() > 12 {
        t.retain(|v| (v.log10().fract()).abs() < 1e-9 || (v.log10().fract() - 1.0).abs() < 1e-9);
    }
    t
}

/// Compact tick label: integers without decimals, otherwise 3 significant
/// digits (scientific notation for very small/large values).
pub fn tick_label(v: f64) -> String {
    if v == 0.0 {
        return "0".to_owned();
    }
    let a = v.abs();
    if !(1e-3..1e5).contains(&a) {
        return format!("{v:.1e}");
    }
    if (v - v.round()).abs() < 1e-9 * a.max(1.0) {
        return format!("{}", v.round() as i64);
    }
    let decimals = (2 - a.log10().floor() as i32).max(0) as usize;
    let s = format!("{v:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        s
    }
}

fn plot_err<E: std::fmt::Debug>(e: E) -> io::Error {
    io::Error::other(format!("plot drawing failed: {e:?}"))
}

/// Draws the series into an RGB8 buffer (`width × height × 3`) — see
/// [`write_plot`] for the file version.
pub fn render_plot(spec: &PlotSpec, series: &[Series]) -> io::Result<Vec<u8>> {
    let (w, h) = (spec.width, spec.height);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    let ty = |y: f64| if spec.log_y { y.max(1e-300).log10() } else { y };

    let pts: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|s| s.points.iter().copied())
        .filter(|(x, y)| x.is_finite() && y.is_finite() && (!spec.log_y || *y > 0.0))
        .collect();
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in &pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(ty(y));
        y1 = y1.max(ty(y));
    }
    if pts.is_empty() {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    let pad = |lo: f64, hi: f64, f: f64| {
        let d = if hi > lo {
            (hi - lo) * f
        } else {
            lo.abs().max(1.0) * 0.1
        };
        (lo - d, hi + d)
    };
    let (x0, x1) = pad(x0, x1, 0.06);
    let (y0, y1) = pad(y0, y1, 0.10);
    let (y0, y1) = if !spec.log_y && y0 < 0.0 && pts.iter().all(|p| p.1 >= 0.0) {
        (0.0, y1)
    } else {
        (y0, y1)
    };

    let x_ticks = nice_ticks(x0, x1, 8);
    let y_ticks: Vec<(f64, f64)> = if spec.log_y {
        log_ticks(10f64.powf(y0), 10f64.powf(y1))
            .into_iter()
            .map(|v| (v, v.log10()))
            .collect()
    } else {
        nice_ticks(y0, y1, 6).into_iter().map(|v| (v, v)).collect()
    };

    let mut texts: Vec<(i64, i64, String, bool)> = Vec::new();
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        let mut chart = ChartBuilder::on(&root)
            .margin_left(MARGIN_LEFT)
            .margin_right(MARGIN_RIGHT)
            .margin_top(MARGIN_TOP)
            .margin_bottom(MARGIN_BOTTOM)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(plot_err)?;
        let grid = RGBColor(225, 225, 225);
        for &t in &x_ticks {
            chart
                .draw_series(LineSeries::new([(t, y0), (t, y1)], grid))
                .map_err(plot_err)?;
        }
        for &(_, t) in &y_ticks {
            chart
                .draw_series(LineSeries::new([(x0, t), (x1, t)], grid))
                .map_err(plot_err)?;
        }
        chart
            .plotting_area()
            .draw(&Rectangle::new([(x0, y0), (x1, y1)], BLACK.stroke_width(1)))
            .map_err(plot_err)?;

        let mut palette = PALETTE.iter().cycle();
        let mut legend: Vec<(String, RGBColor, LineStyle, Marker)> = Vec::new();
        for s in series {
            let c = s.color.unwrap_or_else(|| *palette.next().expect("cycle"));
            let color = RGBColor(c[0], c[1], c[2]);
            let data: Vec<(f64, f64)> = s
                .points
                .iter()
                .filter(|(x, y)| x.is_finite() && y.is_finite() && (!spec.log_y || *y > 0.0))
                .map(|&(x, y)| (x, ty(y)))
                .collect();
            let style = color.stroke_width(2);
            match s.line {
                LineStyle::Solid => chart.draw_series(LineSeries::new(data.clone(), style)),
                LineStyle::Dashed => {
                    chart.draw_series(DashedLineSeries::new(data.clone(), 9, 6, style))
                }
            }
            .map_err(plot_err)?;
            draw_markers(&mut chart, &data, color, s.marker)?;
            legend.push((s.name.clone(), color, s.line, s.marker));
        }

        // tick labels
        let (px0, py0) = chart.backend_coord(&(x0, y0));
        let (px1, py1) = chart.backend_coord(&(x1, y1));
        let th = text::text_height(TEXT_SIZE) as i64;
        for &t in &x_ticks {
            let (px, _) = chart.backend_coord(&(t, y0));
            let s = tick_label(t);
            let tw = text::text_width(&s, TEXT_SIZE) as i64;
            texts.push((i64::from(px) - tw / 2, i64::from(py0) + 8, s, false));
        }
        for &(v, t) in &y_ticks {
            let (_, py) = chart.backend_coord(&(x0, t));
            let s = tick_label(v);
            let tw = text::text_width(&s, TEXT_SIZE) as i64;
            texts.push((i64::from(px0) - 8 - tw, i64::from(py) - th / 2, s, false));
        }
        // title, axis labels
        let tw = text::text_width(&spec.title, TEXT_SIZE) as i64;
        texts.push(((i64::from(w) - tw) / 2, 14, spec.title.clone(), false));
        let tw = text::text_width(&spec.x_label, TEXT_SIZE) as i64;
        let cx = (i64::from(px0) + i64::from(px1)) / 2;
        texts.push((
            cx - tw / 2,
            i64::from(py0) + 14 + th,
            spec.x_label.clone(),
            false,
        ));
        let tw = text::text_width(&spec.y_label, TEXT_SIZE) as i64;
        let cy = (i64::from(py0) + i64::from(py1)) / 2;
        texts.push((12, cy - tw / 2, spec.y_label.clone(), true));

        // legend box, top right inside the plot area
        if !legend.is_empty() {
            let line_h = th + 8;
            let name_w = legend
                .iter()
                .map(|l| text::text_width(&l.0, TEXT_SIZE) as i64)
                .max()
                .unwrap_or(0);
            let bw = name_w + 56;
            let bh = line_h * legend.len() as i64 + 8;
            let bx = i64::from(px1) - bw - 10;
            let by = i64::from(py1) + 10;
            let rect =
                |a: i64, b: i64, c: i64, d: i64| [(a as i32, b as i32), (c as i32, d as i32)];
            root.draw(&Rectangle::new(
                rect(bx, by, bx + bw, by + bh),
                WHITE.filled(),
            ))
            .map_err(plot_err)?;
            root.draw(&Rectangle::new(
                rect(bx, by, bx + bw, by + bh),
                RGBColor(120, 120, 120).stroke_width(1),
            ))
            .map_err(plot_err)?;
            for (k, (name, color, line, marker)) in legend.iter().enumerate() {
                let yc = (by + 4 + line_h * k as i64 + line_h / 2) as i32;
                let (xa, xb) = ((bx + 8) as i32, (bx + 40) as i32);
                let style = color.stroke_width(2);
                match line {
                    LineStyle::Solid => {
                        root.draw(&PathElement::new(vec![(xa, yc), (xb, yc)], style))
                    }
                    LineStyle::Dashed => root
                        .draw(&PathElement::new(vec![(xa, yc), (xa + 12, yc)], style))
                        .and_then(|_| {
                            root.draw(&PathElement::new(vec![(xb - 12, yc), (xb, yc)], style))
                        }),
                }
                .map_err(plot_err)?;
                draw_marker_px(&root, ((xa + xb) / 2, yc), *color, *marker)?;
                texts.push((bx + 48, i64::from(yc) - th / 2, name.clone(), false));
            }
        }
        root.present().map_err(plot_err)?;
    }
    for (x, y, s, vertical) in texts {
        text::draw_text(
            &mut buf, w as usize, h as usize, x, y, &s, TEXT_SIZE, BLACK_RGB, vertical,
        );
    }
    Ok(buf)
}

type Chart<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

fn draw_markers(
    chart: &mut Chart<'_, '_>,
    data: &[(f64, f64)],
    color: RGBColor,
    marker: Marker,
) -> io::Result<()> {
    let style = color.filled();
    match marker {
        Marker::Circle => chart.draw_series(data.iter().map(|&p| Circle::new(p, 5, style))),
        Marker::Triangle => {
            chart.draw_series(data.iter().map(|&p| TriangleMarker::new(p, 6, style)))
        }
        Marker::Cross => chart.draw_series(
            data.iter()
                .map(|&p| Cross::new(p, 5, color.stroke_width(2))),
        ),
        Marker::Square => chart.draw_series(
            data.iter()
                .map(|&p| EmptyElement::at(p) + Rectangle::new([(-4, -4), (4, 4)], style)),
        ),
    }
    .map_err(plot_err)?;
    Ok(())
}

fn draw_marker_px(
    root: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    p: (i32, i32),
    color: RGBColor,
    marker: Marker,
) -> io::Result<()> {
    let style = color.filled();
    match marker {
        Marker::Circle => root.draw(&Circle::new(p, 5, style)),
        Marker::Triangle => root.draw(&TriangleMarker::new(p, 6, style)),
        Marker::Cross => root.draw(&Cross::new(p, 5, color.stroke_width(2))),
        Marker::Square => {
            root.draw(&(EmptyElement::at(p) + Rectangle::new([(-4, -4), (4, 4)], style)))
        }
    }
    .map_err(plot_err)
}

/// Writes the plot as PNG to `path` and its data as `path` with extension
/// `.csv` (columns `series,x,y`). Returns the CSV path.
pub fn write_plot(
    path: impl AsRef<Path>,
    spec: &PlotSpec,
    series: &[Series],
) -> io::Result<std::path::PathBuf> {
    let path = path.as_ref();
    let buf = render_plot(spec, series)?;
    let img = image::RgbImage::from_raw(spec.width, spec.height, buf)
        .ok_or_else(|| io::Error::other("plot buffer has the wrong size"))?;
    super::image_out::write_rgb8_png(path, &img)?;
    let csv_path = path.with_extension("csv");
    let mut csv = csv::Writer::from_path(&csv_path)?;
    csv.write_record(["series", "x", "y"])?;
    for s in series {
        for (x, y) in &s.points {
            csv.write_record([s.name.clone(), x.to_string(), y.to_string()])?;
        }
    }
    csv.flush()?;
    Ok(csv_path)
}
