//! The results table: `results.csv` and the same rows as an aligned terminal
//! table.

use std::io;
use std::path::Path;

/// CSV header (column order of [`ResultRow`]).
pub const HEADER: [&str; 14] = [
    "map",
    "method",
    "point_set",
    "n1",
    "n2",
    "rmse_oversampled",
    "rmse_all",
    "oversampled_fraction",
    "seconds",
    "relmse_oversampled",
    "relmse_all",
    "median_rel_oversampled",
    "median_rel_all",
    "p99_rel_all",
];

/// One (map, method, point set, n1, n2) measurement.
#[derive(Clone, Debug, PartialEq)]
pub struct ResultRow {
    /// Environment map name.
    pub map: String,
    /// Method, e.g. `ABMC` or `AQMC`.
    pub method: String,
    /// Point set, e.g. `sobol`, `fibonacci`, `optimized`.
    pub point_set: String,
    /// First-level samples.
    pub n1: usize,
    /// Second-level samples (in oversampled pixels).
    pub n2: usize,
    /// RMSE over the oversampled pixels.
    pub rmse_oversampled: f64,
    /// RMSE over all surface pixels.
    pub rmse_all: f64,
    /// Fraction of surface pixels oversampled.
    pub oversampled_fraction: f64,
    /// Wall-clock seconds of the render.
    pub seconds: f64,
    /// relMSE (luminance, ε = 1e-2 · mean(r)²) over the oversampled pixels.
    pub relmse_oversampled: f64,
    /// relMSE over all surface pixels.
    pub relmse_all: f64,
    /// Median relative luminance error |x − r| / r over the oversampled pixels.
    pub median_rel_oversampled: f64,
    /// Median relative luminance error over all surface pixels.
    pub median_rel_all: f64,
    /// 99th percentile of the relative luminance error over all surface pixels.
    pub p99_rel_all: f64,
}

impl ResultRow {
    /// The row's fields as strings, in [`HEADER`] order.
    pub fn fields(&self) -> [String; 14] {
        [
            self.map.clone(),
            self.method.clone(),
            self.point_set.clone(),
            self.n1.to_string(),
            self.n2.to_string(),
            format!("{:.6e}", self.rmse_oversampled),
            format!("{:.6e}", self.rmse_all),
            format!("{:.4}", self.oversampled_fraction),
            format!("{:.3}", self.seconds),
            format!("{:.4e}", self.relmse_oversampled),
            format!("{:.4e}", self.relmse_all),
            format!("{:.4e}", self.median_rel_oversampled),
            format!("{:.4e}", self.median_rel_all),
            format!("{:.4e}", self.p99_rel_all),
        ]
    }
}

/// Writes `rows` as CSV to `path`: [`HEADER`], then one record per row (`\n` line ends; the
/// `csv` crate quotes a field only where it must).
pub fn write_csv(path: impl AsRef<Path>, rows: &[ResultRow]) -> io::Result<()> {
    let mut w = csv::Writer::from_path(path)?;
    w.write_record(HEADER)?;
    for r in rows {
        w.write_record(r.fields())?;
    }
    w.flush()
}

/// The rows as an aligned plain-text table (text columns left-aligned,
/// numbers right-aligned).
pub fn format_table(rows: &[ResultRow]) -> String {
    let cells: Vec<[String; 14]> = rows.iter().map(ResultRow::fields).collect();
    let mut widths: Vec<usize> = HEADER.iter().map(|h| h.len()).collect();
    for row in &cells {
        for (w, c) in widths.iter_mut().zip(row) {
            *w = (*w).max(c.chars().count());
        }
    }
    let line = |fields: &[String]| -> String {
        let parts: Vec<String> = fields
            .iter()
            .zip(&widths)
            .enumerate()
            .map(|(k, (f, &w))| {
                if k < 3 {
                    format!("{f:<w$}")
                } else {
                    format!("{f:>w$}")
                }
            })
            .collect();
        parts.join("  ").trim_end().to_owned()
    };
    let header: Vec<String> = HEADER.iter().map(|h| h.to_string()).collect();
    let mut out = line(&header);
    out.push('\n');
    let total: usize = widths.iter().sum::<usize>() + 2 * (widths.len() - 1);
    out.push_str(&"-".repeat(total));
    out.push('\n');
    for row in &cells {
        out.push_str(&line(row));
        out.push('\n');
    }
    out
}

/// Prints [`format_table`] to stdout.
pub fn print_table(rows: &[ResultRow]) {
    print!("{}", format_table(rows));
}
