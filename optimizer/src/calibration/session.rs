//! Calibration sessions (SPEC §15): one IMU's raw recording, its sections, and every problem
//! that keeps it from being fitted.
//!
//! A session is read from one CSV (`acc_x..z`, `gyr_x..z` in counts, optional
//! `temperature_c`, optional `part` naming each row's section with imucal's labels) or from a
//! directory with a `session.toml` manifest (`docs/calibration.md`). Sections come from the
//! labels when there are any — a manifest's section list or the `part` column — and are
//! otherwise found automatically ([`detect_sections`]): static stretches by a windowed gyro and
//! accelerometer spread, rotations as the motion between them. Labels always win.
//!
//! Nothing here fits anything; [`super::fit`] checks a session against a protocol (missing
//! poses, motion in a static part, saturation, short rotations, poses not spanning the axes,
//! unknown labels) and reports every problem at once.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::trial::{Problem, Problems};

/// The columns a session CSV must have, in counts.
pub const ACC_COLUMNS: [&str; 3] = ["acc_x", "acc_y", "acc_z"];
pub const GYR_COLUMNS: [&str; 3] = ["gyr_x", "gyr_y", "gyr_z"];
/// The optional label and temperature columns.
pub const PART_COLUMN: &str = "part";
pub const TEMPERATURE_COLUMN: &str = "temperature_c";
/// The manifest file of a session directory.
pub const MANIFEST_FILE: &str = "session.toml";
/// Most rows a session may have (about three hours at 1 kHz): bounds what one upload allocates.
pub const MAX_ROWS: usize = 10_000_000;

/// One IMU's recording.
#[derive(Clone, Debug, PartialEq)]
pub struct Session {
    /// What problems and provenance call it (the file or directory name).
    pub name: String,
    pub sample_rate_hz: f64,
    pub acc: [Vec<f64>; 3],
    pub gyr: [Vec<f64>; 3],
    pub temperature_c: Option<Vec<f64>>,
    /// The sections as labelled (a manifest's list or the `part` column); `None`: unlabelled.
    pub labelled: Option<Vec<Section>>,
    /// The file the samples came from (for problem locations) and the file row of sample 0
    /// (1-based, the header being row 1).
    pub data_file: String,
    pub first_row: usize,
    /// Protocol settings a manifest gives (CLI flags override them).
    pub settings: SessionSettings,
}

/// A labelled or detected stretch of samples `start..end`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Section {
    pub label: String,
    pub start: usize,
    /// Exclusive.
    pub end: usize,
}

impl Section {
    pub fn range(&self) -> std::ops::Range<usize> {
        self.start..self.end
    }
    pub fn len(&self) -> usize {
        self.end - self.start
    }
    pub fn is_empty(&self) -> bool {
        self.end <= self.start
    }
}

/// What a label means.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Part {
    /// `x_p`…`z_a`: a static pose with `axis` along gravity, reading +g (`positive`) or −g.
    Pose { axis: usize, positive: bool },
    /// `static`: a static pose in any orientation (multipose, temperature).
    Static,
    /// `x_rot`…`z_rot`: a rotation of the stated angle about `axis`.
    Rotation { axis: usize },
    /// `x_+100`, `z_-250`: a constant-rate turntable stage about `axis` at `rate_deg_s`.
    Stage { axis: usize, rate_deg_s: f64 },
    /// `motion`: the rotation between two static poses (multipose).
    Motion,
}

/// The six pose labels in imucal's order and the three rotation labels.
pub const POSE_LABELS: [&str; 6] = ["x_p", "x_a", "y_p", "y_a", "z_p", "z_a"];
pub const ROTATION_LABELS: [&str; 3] = ["x_rot", "y_rot", "z_rot"];
const AXES: [char; 3] = ['x', 'y', 'z'];

impl Part {
    /// Parse a label; `None` when it is not one kftune knows.
    pub fn parse(label: &str) -> Option<Part> {
        if let Some(i) = POSE_LABELS.iter().position(|l| *l == label) {
            return Some(Part::Pose { axis: i / 2, positive: i % 2 == 0 });
        }
        if let Some(axis) = ROTATION_LABELS.iter().position(|l| *l == label) {
            return Some(Part::Rotation { axis });
        }
        match label {
            "static" => return Some(Part::Static),
            "motion" => return Some(Part::Motion),
            _ => {}
        }
        let mut chars = label.chars();
        let first = chars.next()?;
        let axis = AXES.iter().position(|&c| c == first)?;
        let rest = chars.as_str().strip_prefix('_')?;
        if !(rest.starts_with('+') || rest.starts_with('-')) {
            return None;
        }
        let rate: f64 = rest.parse().ok()?;
        (rate.is_finite() && rate != 0.0).then_some(Part::Stage { axis, rate_deg_s: rate })
    }

    pub fn is_static(&self) -> bool {
        matches!(self, Part::Pose { .. } | Part::Static)
    }

    /// The label of a pose (inverse of [`Part::parse`] for poses).
    pub fn pose_label(axis: usize, positive: bool) -> &'static str {
        POSE_LABELS[2 * axis + usize::from(!positive)]
    }
}

/// Settings a session manifest may carry; every one has a default and a CLI flag.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionSettings {
    /// The IMU's name in the calibration file written (`imu` by default).
    #[serde(default)]
    pub imu: Option<String>,
    /// The stated angle of each `*_rot` rotation, degrees, signed as the gyro reads it
    /// (imucal's convention: −360).
    #[serde(default)]
    pub rotation_angle_deg: Option<f64>,
    /// Local gravity, m/s² (imucal: 9.81).
    #[serde(default)]
    pub gravity_m_s2: Option<f64>,
    /// T₀ of the fitted model, °C.
    #[serde(default)]
    pub reference_temperature_c: Option<f64>,
    /// Largest |count| the sensor can output; samples there are saturated.
    #[serde(default)]
    pub full_scale_counts: Option<f64>,
}

/// `session.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SessionManifest {
    /// The CSV with the samples, relative to the directory.
    data: String,
    sample_rate_hz: f64,
    #[serde(flatten)]
    settings: SessionSettings,
    /// Sections by sample index (`end` exclusive); when given, a `part` column is ignored.
    #[serde(default)]
    sections: Vec<Section>,
}

/// Read a session: a directory with [`MANIFEST_FILE`], or one CSV (then `sample_rate_hz` is
/// required). A manifest's rate is overridden by `sample_rate_hz` when both are given.
pub fn read_session(path: &Path, sample_rate_hz: Option<f64>) -> Result<Session, Vec<Problem>> {
    let mut problems = Problems::new();
    let shown = path.display().to_string();
    if path.is_dir() {
        let manifest_path = path.join(MANIFEST_FILE);
        let text = match std::fs::read_to_string(&manifest_path) {
            Ok(t) => t,
            Err(e) => {
                problems.file(&format!("{shown}/{MANIFEST_FILE}"), format!("cannot read the session manifest: {e}"));
                return Err(problems.into_vec());
            }
        };
        let manifest: SessionManifest = match toml::from_str(&text) {
            Ok(m) => m,
            Err(e) => {
                problems.file(MANIFEST_FILE, format!("not a valid session manifest: {}", e.message()));
                return Err(problems.into_vec());
            }
        };
        let rate = sample_rate_hz.unwrap_or(manifest.sample_rate_hz);
        let data_path = path.join(&manifest.data);
        let bytes = std::fs::read(&data_path).map_err(|e| {
            let mut p = Problems::new();
            p.file(&manifest.data, format!("cannot read the session data: {e}"));
            p.into_vec()
        })?;
        let mut session = parse_session_csv(&bytes, &manifest.data, rate)?;
        session.name = path.file_name().map_or(shown.clone(), |n| n.to_string_lossy().into_owned());
        session.settings = manifest.settings;
        if !manifest.sections.is_empty() {
            let n = session.len();
            for (i, s) in manifest.sections.iter().enumerate() {
                if s.end > n || s.start >= s.end {
                    problems.field(
                        MANIFEST_FILE,
                        &format!("sections[{i}]"),
                        format!(
                            "section {:?} spans samples {}..{}, expected start < end ≤ {n} (the data's length)",
                            s.label, s.start, s.end
                        ),
                    );
                }
            }
            if !problems.is_empty() {
                return Err(problems.into_vec());
            }
            session.labelled = Some(manifest.sections);
        }
        return Ok(session);
    }
    let Some(rate) = sample_rate_hz else {
        problems.file(&shown, "a session CSV needs --sample-rate-hz (only a session directory's manifest states it)");
        return Err(problems.into_vec());
    };
    let bytes = std::fs::read(path).map_err(|e| {
        let mut p = Problems::new();
        p.file(&shown, format!("cannot read the session: {e}"));
        p.into_vec()
    })?;
    let name = path.file_name().map_or(shown.clone(), |n| n.to_string_lossy().into_owned());
    parse_session_csv(&bytes, &name, rate)
}

/// Parse a session CSV (the form `POST /api/calibrations` receives). Every malformed cell
/// and missing column is reported.
pub fn parse_session_csv(bytes: &[u8], name: &str, sample_rate_hz: f64) -> Result<Session, Vec<Problem>> {
    let mut problems = Problems::new();
    let mut reader = csv::ReaderBuilder::new().trim(csv::Trim::All).from_reader(bytes);
    let headers = match reader.headers() {
        Ok(h) => h.clone(),
        Err(e) => {
            problems.file(name, format!("cannot read the CSV header: {e}"));
            return Err(problems.into_vec());
        }
    };
    let find = |c: &str| headers.iter().position(|h| h == c);
    let mut numeric_columns = Vec::new();
    for c in ACC_COLUMNS.iter().chain(&GYR_COLUMNS) {
        match find(c) {
            Some(i) => numeric_columns.push((*c, i)),
            None => problems.column(name, c, "is missing (a session needs acc_x..z and gyr_x..z in counts)"),
        }
    }
    let temp_col = find(TEMPERATURE_COLUMN);
    let part_col = find(PART_COLUMN);
    if !problems.is_empty() {
        return Err(problems.into_vec());
    }
    let mut acc: [Vec<f64>; 3] = Default::default();
    let mut gyr: [Vec<f64>; 3] = Default::default();
    let mut temp = Vec::new();
    let mut parts: Vec<String> = Vec::new();
    for (k, record) in reader.records().enumerate() {
        let row = k + 2;
        if k >= MAX_ROWS {
            problems.file(name, format!("has more than {MAX_ROWS} rows"));
            break;
        }
        let record = match record {
            Ok(r) => r,
            Err(e) => {
                problems.row(name, row, format!("cannot be read: {e}"));
                continue;
            }
        };
        let mut number = |column: &str, i: usize| -> f64 {
            let cell = record.get(i).unwrap_or("");
            match cell.parse::<f64>() {
                Ok(x) if x.is_finite() => x,
                _ => {
                    problems.cell(name, column, row, format!("expected a finite number, found {cell:?}"));
                    f64::NAN
                }
            }
        };
        for (j, (c, i)) in numeric_columns.iter().enumerate() {
            let x = number(c, *i);
            if j < 3 { acc[j].push(x) } else { gyr[j - 3].push(x) }
        }
        if let Some(i) = temp_col {
            temp.push(number(TEMPERATURE_COLUMN, i));
        }
        if let Some(i) = part_col {
            parts.push(record.get(i).unwrap_or("").to_string());
        }
    }
    if acc[0].is_empty() && problems.is_empty() {
        problems.file(name, "has no samples");
    }
    if !(sample_rate_hz.is_finite() && sample_rate_hz > 0.0) {
        problems.file(name, format!("the sample rate must be a positive number of Hz, found {sample_rate_hz}"));
    }
    if !problems.is_empty() {
        return Err(problems.into_vec());
    }
    let labelled = part_col.map(|_| runs_of(&parts));
    Ok(Session {
        name: name.to_string(),
        sample_rate_hz,
        acc,
        gyr,
        temperature_c: temp_col.map(|_| temp),
        labelled,
        data_file: name.to_string(),
        first_row: 2,
        settings: SessionSettings::default(),
    })
}

/// Contiguous runs of equal labels; empty labels and `-` mark unlabelled rows (transitions).
fn runs_of(parts: &[String]) -> Vec<Section> {
    let mut out: Vec<Section> = Vec::new();
    for (k, p) in parts.iter().enumerate() {
        let p = p.as_str();
        if p.is_empty() || p == "-" {
            continue;
        }
        match out.last_mut() {
            Some(last) if last.label == p && last.end == k => last.end = k + 1,
            _ => out.push(Section { label: p.to_string(), start: k, end: k + 1 }),
        }
    }
    out
}

impl Session {
    pub fn len(&self) -> usize {
        self.acc[0].len()
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The file row of sample `k` (for problem locations).
    pub fn row_of(&self, k: usize) -> usize {
        self.first_row + k
    }
    /// The mean accelerometer and gyroscope counts over `range`.
    pub fn means(&self, range: std::ops::Range<usize>) -> ([f64; 3], [f64; 3]) {
        let n = range.len() as f64;
        let mean = |v: &Vec<f64>| v[range.clone()].iter().sum::<f64>() / n;
        (std::array::from_fn(|a| mean(&self.acc[a])), std::array::from_fn(|a| mean(&self.gyr[a])))
    }
    /// The sample standard deviation of the accelerometer and gyroscope counts over `range`.
    pub fn spreads(&self, range: std::ops::Range<usize>) -> ([f64; 3], [f64; 3]) {
        let (ma, mg) = self.means(range.clone());
        let n = range.len() as f64;
        let sd = |v: &Vec<f64>, m: f64| {
            (v[range.clone()].iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt()
        };
        (std::array::from_fn(|a| sd(&self.acc[a], ma[a])), std::array::from_fn(|a| sd(&self.gyr[a], mg[a])))
    }
    /// The mean temperature over `range`, if the session has one.
    pub fn mean_temperature(&self, range: std::ops::Range<usize>) -> Option<f64> {
        let t = self.temperature_c.as_ref()?;
        Some(t[range.clone()].iter().sum::<f64>() / range.len() as f64)
    }
}

/// How [`detect_sections`] tells still from moving.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    /// Window length, s.
    pub window_s: f64,
    /// A window is still when its gyro spread is below this multiple of the quietest
    /// windows' spread (plus one count, for quantised sensors whose floor is near zero)…
    pub gyro_spread_factor: f64,
    /// … and its mean gyro differs from the quietest windows' mean by less than this many
    /// counts per count of that floor…
    pub gyro_offset_factor: f64,
    /// … and its accelerometer direction is steady to this angle, degrees.
    pub accel_steady_deg: f64,
    /// Shortest static stretch kept, s.
    pub min_static_s: f64,
}

impl Default for Detection {
    fn default() -> Self {
        Self {
            window_s: 0.25,
            gyro_spread_factor: 4.0,
            gyro_offset_factor: 6.0,
            accel_steady_deg: 0.5,
            min_static_s: 1.0,
        }
    }
}

/// The gyro mean and spread of the quietest windows (the 10 % with the smallest gyro
/// spread): the session's noise floor and zero-rate output, in counts.
fn noise_floor(session: &Session, w: usize) -> ([f64; 3], f64) {
    let n = session.len();
    let mut windows: Vec<(f64, [f64; 3])> = (0..n / w)
        .map(|i| {
            let (_, mg) = session.means(i * w..(i + 1) * w);
            let (_, sg) = session.spreads(i * w..(i + 1) * w);
            (sg.iter().map(|s| s * s).sum::<f64>().sqrt(), mg)
        })
        .collect();
    windows.sort_by(|a, b| a.0.total_cmp(&b.0));
    let quiet = &windows[..(windows.len() / 10).max(1)];
    let spread = quiet.iter().map(|q| q.0).sum::<f64>() / quiet.len() as f64;
    let mean = std::array::from_fn(|a| quiet.iter().map(|q| q.1[a]).sum::<f64>() / quiet.len() as f64);
    (mean, spread)
}

/// Static stretches (label `static`) and the motion between consecutive ones (label
/// `motion`), found from the data alone. [`super::fit`] names the static stretches by the
/// protocol's labels (poses by the gravity axis, rotations by the integrated rate).
pub fn detect_sections(session: &Session, d: &Detection) -> Vec<Section> {
    let w = ((d.window_s * session.sample_rate_hz).round() as usize).max(3);
    let n = session.len();
    if n < 2 * w {
        return Vec::new();
    }
    let (zero, floor) = noise_floor(session, w);
    let still: Vec<bool> = (0..n / w)
        .map(|i| {
            let r = i * w..(i + 1) * w;
            let (ma, mg) = session.means(r.clone());
            let (sa, sg) = session.spreads(r.clone());
            let spread = sg.iter().map(|s| s * s).sum::<f64>().sqrt();
            let offset = (0..3).map(|a| (mg[a] - zero[a]).powi(2)).sum::<f64>().sqrt();
            // Accelerometer direction steady: its spread, as an angle of the mean vector.
            let norm = ma.iter().map(|x| x * x).sum::<f64>().sqrt();
            let acc_spread = sa.iter().map(|s| s * s).sum::<f64>().sqrt();
            let steady = (acc_spread / norm.max(1e-9)).atan().to_degrees() <= d.accel_steady_deg;
            spread <= d.gyro_spread_factor * floor + 1.0 && offset <= d.gyro_offset_factor * floor + 1.0 && steady
        })
        .collect();
    let min_windows = ((d.min_static_s * session.sample_rate_hz) / w as f64).ceil() as usize;
    let mut statics: Vec<(usize, usize)> = Vec::new();
    let mut i = 0;
    while i < still.len() {
        if still[i] {
            let j = (i..still.len()).find(|&j| !still[j]).unwrap_or(still.len());
            if j - i >= min_windows.max(1) {
                // Keep one window's margin at both ends: the edges may hold the start of motion.
                let (a, b) = ((i + usize::from(i > 0)) * w, (j - usize::from(j < still.len())) * w);
                if b > a {
                    statics.push((a, b));
                }
            }
            i = j;
        } else {
            i += 1;
        }
    }
    let mut out = Vec::new();
    for (k, &(a, b)) in statics.iter().enumerate() {
        if k > 0 {
            let prev_end = statics[k - 1].1;
            out.push(Section { label: "motion".into(), start: prev_end, end: a });
        }
        out.push(Section { label: "static".into(), start: a, end: b });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_parse_to_their_parts() {
        assert_eq!(Part::parse("x_p"), Some(Part::Pose { axis: 0, positive: true }));
        assert_eq!(Part::parse("z_a"), Some(Part::Pose { axis: 2, positive: false }));
        assert_eq!(Part::parse("y_rot"), Some(Part::Rotation { axis: 1 }));
        assert_eq!(Part::parse("z_-250"), Some(Part::Stage { axis: 2, rate_deg_s: -250.0 }));
        assert_eq!(Part::parse("x_+100"), Some(Part::Stage { axis: 0, rate_deg_s: 100.0 }));
        assert_eq!(Part::parse("static"), Some(Part::Static));
        for bad in ["x_100", "w_+100", "x_+0", "xp", "x_rotate", ""] {
            assert_eq!(Part::parse(bad), None, "{bad}");
        }
        for (axis, positive) in [(0, true), (1, false), (2, true)] {
            assert_eq!(Part::parse(Part::pose_label(axis, positive)), Some(Part::Pose { axis, positive }));
        }
    }

    #[test]
    fn a_part_column_becomes_runs_and_blank_rows_are_transitions() {
        let csv = "part,acc_x,acc_y,acc_z,gyr_x,gyr_y,gyr_z\n\
                   x_p,1,2,3,4,5,6\nx_p,1,2,3,4,5,6\n,0,0,0,0,0,0\nx_a,1,2,3,4,5,6\nx_p,1,2,3,4,5,6\n";
        let s = parse_session_csv(csv.as_bytes(), "s.csv", 100.0).unwrap();
        let runs = s.labelled.unwrap();
        let got: Vec<(&str, usize, usize)> = runs.iter().map(|r| (r.label.as_str(), r.start, r.end)).collect();
        assert_eq!(got, vec![("x_p", 0, 2), ("x_a", 3, 4), ("x_p", 4, 5)]);
    }

    #[test]
    fn every_bad_cell_and_missing_column_is_named() {
        let csv = "acc_x,acc_y,acc_z,gyr_x,gyr_y\n1,2,3,4,5\n";
        let e = parse_session_csv(csv.as_bytes(), "s.csv", 100.0).unwrap_err();
        assert_eq!(e.len(), 1);
        assert!(e[0].to_string().contains("gyr_z"), "{}", e[0]);
        let csv = "acc_x,acc_y,acc_z,gyr_x,gyr_y,gyr_z\n1,x,3,4,5,6\n1,2,3,4,inf,6\n";
        let e = parse_session_csv(csv.as_bytes(), "s.csv", 0.0).unwrap_err();
        let text: Vec<String> = e.iter().map(|p| p.to_string()).collect();
        assert_eq!(e.len(), 3, "{text:?}");
        assert!(text.iter().any(|t| t.contains("row 2") && t.contains("acc_y")), "{text:?}");
        assert!(text.iter().any(|t| t.contains("row 3") && t.contains("gyr_y")), "{text:?}");
        assert!(text.iter().any(|t| t.contains("sample rate")), "{text:?}");
    }
}
