//! Tables of numbers: a CSV file read in its dialect, or columns of a JSON document, turned
//! into numeric columns with every bad cell reported; and the directory → JSON document
//! conversion that keeps a CSV's cells as they are so import reports them the same way.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use serde_json::Value;

use super::dialect::{RawCsv, normalise_decimal, read_csv};
use super::import::{DirectoryFiles, FileContent, FileLookup, parse_manifest_text};
use super::manifest::{CsvDialect, MANIFEST_FILE_NAMES, TrialDocument};
use super::problems::{InvalidTrial, Problems};

/// A parsed table: numeric columns (NaN where a cell was bad, already reported, or an
/// accepted gap).
pub(crate) struct Table {
    /// Header order.
    pub headers: Vec<String>,
    pub columns: BTreeMap<String, Vec<f64>>,
    /// Columns with at least one bad cell: derived checks (monotonic time …) skip them.
    pub bad: BTreeSet<String>,
    /// Columns some part of the manifest uses.
    pub used: BTreeSet<String>,
    /// Columns the manifest declares as deliberately unused.
    pub ignored: BTreeSet<String>,
    /// The row each sample came from, as problems name it (the line in a CSV file, the
    /// 1-based position in a JSON column).
    pub rows: Vec<usize>,
}

/// How one table is to be read: its dialect, the columns whose empty or NaN cells are
/// accepted gaps, and a hint appended to a refused gap cell's message.
pub(crate) struct ReadRules<'a> {
    pub dialect: &'a CsvDialect,
    pub gap_columns: BTreeSet<String>,
    pub gap_hint: Option<&'static str>,
}

/// A cell that is a gap (empty, or NaN in any spelling).
fn is_gap_cell(cell: &str) -> bool {
    cell.is_empty() || cell.eq_ignore_ascii_case("nan")
}

/// Parse CSV bytes in their dialect: a header row (or the manifest's names), then numeric
/// rows. Every bad cell and ragged row is reported.
pub(crate) fn parse_csv(file: &str, bytes: &[u8], rules: &ReadRules, problems: &mut Problems) -> Option<Table> {
    let RawCsv { headers, records } = read_csv(file, bytes, rules.dialect, problems)?;
    if records.is_empty() {
        problems.file(file, "expected rows of data after the header, found none");
        return None;
    }
    let mut cols: Vec<Vec<f64>> = vec![Vec::with_capacity(records.len()); headers.len()];
    let mut bad = BTreeSet::new();
    let mut rows = Vec::with_capacity(records.len());
    for (line, cells) in &records {
        rows.push(*line);
        for (j, cell) in cells.iter().enumerate() {
            let name = &headers[j];
            let v = if rules.gap_columns.contains(name) && is_gap_cell(cell) {
                f64::NAN
            } else {
                parse_cell(&normalise_decimal(cell, rules.dialect), rules.gap_hint).unwrap_or_else(|msg| {
                    problems.cell(file, name, *line, msg);
                    bad.insert(name.clone());
                    f64::NAN
                })
            };
            cols[j].push(v);
        }
    }
    Some(Table {
        columns: headers.iter().cloned().zip(cols).collect(),
        headers,
        bad,
        used: BTreeSet::new(),
        ignored: BTreeSet::new(),
        rows,
    })
}

pub(crate) fn parse_cell(cell: &str, gap_hint: Option<&str>) -> Result<f64, String> {
    let hint = gap_hint.map(|h| format!(" ({h})")).unwrap_or_default();
    if cell.is_empty() {
        return Err(format!("missing value: expected a number{hint}"));
    }
    match cell.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(format!(
            "expected a finite number, found {cell}{}",
            if cell.eq_ignore_ascii_case("nan") { hint } else { String::new() }
        )),
        Err(_) => Err(format!("expected a number, found {:?}", truncate(cell))),
    }
}

fn truncate(s: &str) -> String {
    if s.chars().count() > 24 { s.chars().take(24).collect::<String>() + "…" } else { s.to_string() }
}

/// Parse a table given as JSON columns (`null` cells are gaps where gaps are accepted).
pub(crate) fn parse_columns(
    file: &str,
    cols: &BTreeMap<String, Vec<Value>>,
    rules: &ReadRules,
    problems: &mut Problems,
) -> Option<Table> {
    if cols.is_empty() {
        problems.file(file, "expected at least one column");
        return None;
    }
    let lens: BTreeSet<usize> = cols.values().map(Vec::len).collect();
    if lens.len() > 1 {
        let desc: Vec<String> = cols.iter().map(|(k, v)| format!("{k}: {}", v.len())).collect();
        problems.file(file, format!("columns must have the same length, found {}", desc.join(", ")));
        return None;
    }
    let len = lens.iter().next().copied().unwrap_or(0);
    if len == 0 {
        problems.file(file, "expected rows of data, found none");
        return None;
    }
    let mut bad = BTreeSet::new();
    let mut columns = BTreeMap::new();
    for (name, cells) in cols {
        let gap_ok = rules.gap_columns.contains(name);
        let values: Vec<f64> = cells
            .iter()
            .enumerate()
            .map(|(i, v)| {
                let parsed = match v {
                    Value::Null if gap_ok => Ok(f64::NAN),
                    Value::String(s) if gap_ok && is_gap_cell(s.trim()) => Ok(f64::NAN),
                    Value::Number(n) => {
                        n.as_f64().filter(|x| x.is_finite()).ok_or_else(|| "expected a finite number".to_string())
                    }
                    Value::Null => Err(format!(
                        "missing value (null): expected a number{}",
                        rules.gap_hint.map(|h| format!(" ({h})")).unwrap_or_default()
                    )),
                    Value::String(s) => parse_cell(s.trim(), rules.gap_hint),
                    other => Err(format!("expected a number, found {other}")),
                };
                match parsed {
                    Ok(x) => x,
                    Err(msg) => {
                        // JSON tables have no header row: row i+1 is the i-th value (1-based).
                        problems.cell(file, name, i + 1, msg);
                        bad.insert(name.clone());
                        f64::NAN
                    }
                }
            })
            .collect();
        columns.insert(name.clone(), values);
    }
    Some(Table {
        headers: cols.keys().cloned().collect(),
        columns,
        bad,
        used: BTreeSet::new(),
        ignored: BTreeSet::new(),
        rows: (1..=len).collect(),
    })
}

/// Read a trial directory into one JSON document ([`TrialDocument`]) without checking the
/// data: tables become columns of cells (numbers where a cell parses as one in the file's
/// dialect, text otherwise, so import reports them exactly as it would for the CSV),
/// calibrations become JSON values. Problems that prevent building the document (no
/// manifest, unreadable files, bad CSV structure) are returned.
pub fn document_from_dir(dir: &Path) -> Result<TrialDocument, InvalidTrial> {
    let mut problems = Problems::new();
    let Some(manifest_name) = MANIFEST_FILE_NAMES.iter().find(|n| dir.join(n).is_file()) else {
        problems.file(
            &dir.display().to_string(),
            format!("expected a manifest named {}", MANIFEST_FILE_NAMES.join(" or ")),
        );
        return Err(InvalidTrial { problems: problems.into_vec() });
    };
    let text = std::fs::read_to_string(dir.join(manifest_name)).map_err(|e| {
        let mut p = Problems::new();
        p.file(manifest_name, format!("cannot read the manifest: {e}"));
        InvalidTrial { problems: p.into_vec() }
    })?;
    let manifest = parse_manifest_text(manifest_name, &text)?;
    let lookup = DirectoryFiles::new(dir);
    let mut tables = BTreeMap::new();
    let mut calibrations = BTreeMap::new();
    for section in ["imu", "reference", "joints", "truth"] {
        let Some(file) = manifest.get(section).and_then(|s| s.get("file")).and_then(Value::as_str) else {
            continue;
        };
        if tables.contains_key(file) {
            continue;
        }
        // A C3D reference travels as the angles it gives: a time column and one per segment.
        let c3d_spec: Option<super::manifest::C3dAngles> =
            manifest.get(section).and_then(|s| s.get("c3d")).and_then(|d| serde_json::from_value(d.clone()).ok());
        if let Some(spec) = c3d_spec {
            match lookup.get(file) {
                Ok(FileContent::Bytes(bytes)) => {
                    let unit: super::manifest::AngleUnit = manifest
                        .get(section)
                        .and_then(|s| s.get("angle_unit"))
                        .and_then(|u| serde_json::from_value(u.clone()).ok())
                        .unwrap_or_default();
                    if let Some(t) = super::c3d::read_angles(file, &bytes, &spec, unit.to_degrees(), &mut problems) {
                        let cols = t
                            .columns
                            .into_iter()
                            .map(|(k, v)| {
                                let cells = v
                                    .into_iter()
                                    .map(|x| serde_json::Number::from_f64(x).map_or(Value::Null, Value::Number))
                                    .collect();
                                (k, cells)
                            })
                            .collect();
                        tables.insert(file.to_string(), cols);
                    }
                }
                Ok(_) => {}
                Err(msg) => problems.file(file, msg),
            }
            continue;
        }
        // A dialect import would refuse is read as the default one; import reports it.
        let dialect: CsvDialect = manifest
            .get(section)
            .and_then(|s| s.get("csv"))
            .and_then(|d| serde_json::from_value(d.clone()).ok())
            .unwrap_or_default();
        match lookup.get(file) {
            Ok(FileContent::Bytes(bytes)) => {
                let Some(raw) = read_csv(file, &bytes, &dialect, &mut problems) else { continue };
                let mut cols: BTreeMap<String, Vec<Value>> =
                    raw.headers.iter().map(|h| (h.clone(), Vec::new())).collect();
                for (_, cells) in &raw.records {
                    for (h, cell) in raw.headers.iter().zip(cells) {
                        let v = normalise_decimal(cell, &dialect)
                            .parse::<f64>()
                            .ok()
                            .filter(|x| x.is_finite())
                            .and_then(serde_json::Number::from_f64)
                            .map(Value::Number)
                            .unwrap_or_else(|| Value::String(cell.to_string()));
                        cols.get_mut(h).expect("header column").push(v);
                    }
                }
                tables.insert(file.to_string(), cols);
            }
            Ok(_) => {}
            Err(msg) => problems.file(file, msg),
        }
    }
    if let Some(list) = manifest.get("calibrations").and_then(Value::as_array) {
        for path in list.iter().filter_map(Value::as_str) {
            match lookup.get(path) {
                Ok(FileContent::Bytes(bytes)) => match serde_json::from_slice::<Value>(&bytes) {
                    Ok(v) => {
                        calibrations.insert(path.to_string(), v);
                    }
                    Err(e) => problems.file(path, format!("not valid JSON: {e}")),
                },
                Ok(_) => {}
                Err(msg) => problems.file(path, msg),
            }
        }
    }
    if !problems.is_empty() {
        return Err(InvalidTrial { problems: problems.into_vec() });
    }
    Ok(TrialDocument { manifest, tables, calibrations })
}
