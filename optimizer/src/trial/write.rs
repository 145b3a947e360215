//! Writing a trial directory in the canonical on-disk form (manifest + CSV + calibrations).

use std::path::Path;

use super::manifest::Manifest;
use crate::calibration::CalibrationFile;

/// How a column's numbers are written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NumberFormat {
    /// Integers (raw counts); values are rounded.
    Integer,
    /// A fixed number of decimals.
    Decimals(usize),
}

/// One CSV file to write: columns in order, all of one length.
#[derive(Clone, Debug)]
pub struct CsvTable {
    pub file: String,
    pub columns: Vec<(String, NumberFormat, Vec<f64>)>,
}

/// Write `manifest` as `trial.toml`, each table as CSV and each calibration as pretty JSON,
/// under `dir` (created if missing). Output is deterministic: the same inputs give the same
/// bytes.
pub fn write_trial_dir(
    dir: &Path,
    manifest: &Manifest,
    tables: &[CsvTable],
    calibrations: &[(String, CalibrationFile)],
) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let toml = toml::to_string_pretty(manifest).map_err(std::io::Error::other)?;
    std::fs::write(dir.join("trial.toml"), toml)?;
    for t in tables {
        write_csv(&dir.join(&t.file), t)?;
    }
    for (path, cal) in calibrations {
        let p = dir.join(path);
        if let Some(parent) = p.parent() {
            std::fs::create_dir_all(parent)?;
        }
        std::fs::write(p, cal.to_json_pretty() + "\n")?;
    }
    Ok(())
}

fn write_csv(path: &Path, t: &CsvTable) -> std::io::Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)?;
    }
    let n = t.columns.first().map_or(0, |c| c.2.len());
    assert!(t.columns.iter().all(|c| c.2.len() == n), "{}: columns of different lengths", t.file);
    let mut w = csv::Writer::from_path(path)?;
    w.write_record(t.columns.iter().map(|c| c.0.as_str()))?;
    let mut cells: Vec<String> = vec![String::new(); t.columns.len()];
    for k in 0..n {
        for (cell, (_, fmt, values)) in cells.iter_mut().zip(&t.columns) {
            *cell = format_number(values[k], *fmt);
        }
        w.write_record(&cells)?;
    }
    w.flush()
}

fn format_number(v: f64, fmt: NumberFormat) -> String {
    let s = match fmt {
        NumberFormat::Integer => format!("{}", v.round() as i64),
        NumberFormat::Decimals(d) => format!("{v:.d$}"),
    };
    // Avoid "-0" / "-0.000": the same value must always be written the same way.
    if s.starts_with('-') && s[1..].bytes().all(|b| b == b'0' || b == b'.') { s[1..].to_string() } else { s }
}
