//! Import: read a trial (directory, uploaded files or one JSON document), check everything,
//! and return a [`Trial`] or every problem found (SPEC §3).
//!
//! Import is pure: it reads, it never writes. It goes on after a problem wherever the rest
//! can still be checked, so a user fixes an export in one pass. Streams sampled on their own
//! clocks (potentiometers at 1 kHz, optical at 100 Hz) are resampled to the IMU time stamps
//! with a not-a-knot cubic spline.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Component, Path, PathBuf};

use serde_json::Value;

use super::manifest::{
    AngleTable, ImuFormat, ImuTable, JointTable, MANIFEST_FILE_NAMES, MANIFEST_FORMAT_VERSION, Manifest, SegmentSpec,
    TimeUnit, TrialDocument,
};
use super::problems::{InvalidTrial, Problems};
use super::{JointRecording, NamedCalibration, SagittalMapping, SegmentRecording, Trial};
use crate::calibration::CalibrationFile;
use crate::numeric::CubicSpline;
use crate::protocol::Protocol;

/// What import checks beyond the data themselves.
#[derive(Clone, Debug, Default)]
pub struct ImportOptions {
    /// A protocol the trial must be long enough for (SPEC §7); `None` (the default) skips the
    /// check: whether a trial is long enough is judged against the study's own protocol when
    /// a study is set up (SPEC §3), never against a default the user did not choose.
    pub protocol: Option<Protocol>,
}

/// The content of one file a manifest refers to.
pub enum FileContent<'a> {
    /// Bytes as read from disk or uploaded (CSV text, calibration JSON text).
    Bytes(std::borrow::Cow<'a, [u8]>),
    /// A table given as columns (the JSON document form).
    Columns(&'a BTreeMap<String, Vec<Value>>),
    /// A calibration given as a JSON value (the JSON document form).
    Json(&'a Value),
}

/// Where the files a manifest names come from.
pub trait FileLookup {
    /// The content of `name` (a path relative to the trial), or why it is not available.
    fn get(&self, name: &str) -> Result<FileContent<'_>, String>;
}

/// Files of a trial directory. Names must stay inside the directory.
pub struct DirectoryFiles {
    root: PathBuf,
}

impl DirectoryFiles {
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }
}

/// Whether a manifest's file name is a plain relative path that stays inside the trial.
pub fn is_safe_relative_path(name: &str) -> bool {
    let p = Path::new(name);
    !name.is_empty()
        && !name.contains('\\')
        && p.components().all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
}

impl FileLookup for DirectoryFiles {
    fn get(&self, name: &str) -> Result<FileContent<'_>, String> {
        if !is_safe_relative_path(name) {
            return Err("expected a relative path inside the trial directory (no '..', no absolute path)".into());
        }
        std::fs::read(self.root.join(name))
            .map(|b| FileContent::Bytes(b.into()))
            .map_err(|e| format!("cannot read {}: {e}", self.root.join(name).display()))
    }
}

/// Uploaded files by name (multipart form). Names are only keys, never paths on disk.
pub struct UploadedFiles<'a> {
    pub files: &'a BTreeMap<String, Vec<u8>>,
}

impl FileLookup for UploadedFiles<'_> {
    fn get(&self, name: &str) -> Result<FileContent<'_>, String> {
        match self.files.get(name) {
            Some(b) => Ok(FileContent::Bytes(std::borrow::Cow::Borrowed(b))),
            None => Err(format!(
                "no uploaded file is named {name:?} (uploaded: {})",
                self.files.keys().cloned().collect::<Vec<_>>().join(", ")
            )),
        }
    }
}

impl FileLookup for TrialDocument {
    fn get(&self, name: &str) -> Result<FileContent<'_>, String> {
        if let Some(t) = self.tables.get(name) {
            return Ok(FileContent::Columns(t));
        }
        if let Some(c) = self.calibrations.get(name) {
            return Ok(FileContent::Json(c));
        }
        Err(format!("the document has no table or calibration named {name:?}"))
    }
}

/// Import a trial directory.
pub fn import_dir(dir: &Path, options: &ImportOptions) -> Result<Trial, InvalidTrial> {
    let mut problems = Problems::new();
    let Some(manifest_name) = MANIFEST_FILE_NAMES.iter().find(|n| dir.join(n).is_file()) else {
        problems.file(
            &dir.display().to_string(),
            format!("expected a manifest named {} in the trial directory", MANIFEST_FILE_NAMES.join(" or ")),
        );
        return Err(InvalidTrial { problems: problems.into_vec() });
    };
    let text = match std::fs::read_to_string(dir.join(manifest_name)) {
        Ok(t) => t,
        Err(e) => {
            problems.file(manifest_name, format!("cannot read the manifest: {e}"));
            return Err(InvalidTrial { problems: problems.into_vec() });
        }
    };
    let manifest = parse_manifest_text(manifest_name, &text)?;
    import_with(manifest_name, manifest, &DirectoryFiles::new(dir), options)
}

/// Import a trial given as one JSON document.
pub fn import_document(doc: &TrialDocument, options: &ImportOptions) -> Result<Trial, InvalidTrial> {
    import_with("manifest", doc.manifest.clone(), doc, options)
}

/// Parse manifest text (TOML for `*.toml`, JSON otherwise) into a JSON value.
pub fn parse_manifest_text(file: &str, text: &str) -> Result<Value, InvalidTrial> {
    let parsed: Result<Value, String> = if file.ends_with(".toml") {
        toml::from_str::<toml::Value>(text)
            .map_err(|e| format!("not valid TOML: {}", e.message().trim()) + &span_line(text, e.span()))
            .and_then(|v| serde_json::to_value(v).map_err(|e| e.to_string()))
    } else {
        serde_json::from_str(text).map_err(|e| format!("not valid JSON: {e}"))
    };
    parsed.map_err(|msg| {
        let mut p = Problems::new();
        p.file(file, msg);
        InvalidTrial { problems: p.into_vec() }
    })
}

fn span_line(text: &str, span: Option<std::ops::Range<usize>>) -> String {
    span.map(|s| format!(" (line {})", text[..s.start.min(text.len())].lines().count().max(1))).unwrap_or_default()
}

/// Import from a parsed manifest and a source of the files it names.
pub fn import_with(
    manifest_file: &str,
    manifest: Value,
    files: &dyn FileLookup,
    options: &ImportOptions,
) -> Result<Trial, InvalidTrial> {
    let mut problems = Problems::new();
    let manifest = match parse_manifest(manifest_file, manifest, &mut problems) {
        Some(m) => m,
        None => {
            return Err(InvalidTrial { problems: problems.into_vec() });
        }
    };
    let trial = Importer { mf: manifest_file, m: &manifest, files, problems: &mut problems, tables: BTreeMap::new() }
        .run(options);
    match trial {
        Some(t) if problems.is_empty() => Ok(t),
        _ => Err(InvalidTrial { problems: problems.into_vec() }),
    }
}

/// Deserialize the manifest section by section so that problems in different sections are
/// all reported, each with its field path.
fn parse_manifest(file: &str, value: Value, problems: &mut Problems) -> Option<Manifest> {
    let Value::Object(map) = value else {
        problems.file(file, "expected a table of fields at the top level");
        return None;
    };
    const KNOWN: [&str; 10] = [
        "format_version",
        "name",
        "metadata",
        "imu",
        "segments",
        "reference",
        "joints",
        "truth",
        "calibrations",
        "$schema",
    ];
    for key in map.keys() {
        if !KNOWN.contains(&key.as_str()) {
            problems.field(file, key, format!("unknown field; expected one of {}", KNOWN[..9].join(", ")));
        }
    }
    if let Some(v) = map.get("format_version")
        && v.as_u64() != Some(u64::from(MANIFEST_FORMAT_VERSION))
    {
        problems.field(file, "format_version", format!("expected {MANIFEST_FORMAT_VERSION}, found {v}"));
    }
    // Deserialize each section on its own, so that one bad section does not hide the others.
    fn section<T: serde::de::DeserializeOwned>(
        file: &str,
        path: &str,
        v: Option<&Value>,
        required: bool,
        problems: &mut Problems,
    ) -> Option<T> {
        match v {
            None if required => {
                problems.field(file, path, "missing required field");
                None
            }
            None => None,
            Some(v) => match serde_path_to_error::deserialize::<_, T>(v.clone()) {
                Ok(t) => Some(t),
                Err(e) => {
                    let inner = e.path().to_string();
                    let field = if inner == "." { path.to_string() } else { format!("{path}.{inner}") };
                    problems.field(file, &field, e.inner().to_string());
                    None
                }
            },
        }
    }
    let name: Option<String> = section(file, "name", map.get("name"), true, problems);
    let metadata = section(file, "metadata", map.get("metadata"), false, problems).unwrap_or_default();
    let imu: Option<ImuTable> = section(file, "imu", map.get("imu"), true, problems);
    let segments: Option<Vec<SegmentSpec>> = match map.get("segments") {
        Some(Value::Array(items)) => {
            let parsed: Vec<Option<SegmentSpec>> = items
                .iter()
                .enumerate()
                .map(|(i, v)| section(file, &format!("segments[{i}]"), Some(v), true, problems))
                .collect();
            parsed.into_iter().collect()
        }
        Some(_) => {
            problems.field(file, "segments", "expected a list of segments");
            None
        }
        None => {
            problems.field(file, "segments", "missing required field");
            None
        }
    };
    let reference: Option<AngleTable> = section(file, "reference", map.get("reference"), true, problems);
    let joints: Option<JointTable> = section(file, "joints", map.get("joints"), false, problems);
    let truth: Option<AngleTable> = section(file, "truth", map.get("truth"), false, problems);
    let calibrations: Vec<String> =
        section(file, "calibrations", map.get("calibrations"), false, problems).unwrap_or_default();
    let format_version = map.get("format_version").and_then(Value::as_u64);
    if format_version.is_none() {
        problems.field(file, "format_version", format!("missing required field (expected {MANIFEST_FORMAT_VERSION})"));
    }
    let (name, imu, segments, reference) = (name?, imu?, segments?, reference?);
    if map.get("joints").is_some() && joints.is_none() || map.get("truth").is_some() && truth.is_none() {
        return None;
    }
    Some(Manifest {
        format_version: format_version? as u32,
        name,
        metadata,
        imu,
        segments,
        reference,
        joints,
        truth,
        calibrations,
    })
}

/// A parsed table: numeric columns (NaN where a cell was bad, already reported).
struct Table {
    /// Header order.
    headers: Vec<String>,
    columns: BTreeMap<String, Vec<f64>>,
    /// Columns with at least one bad cell: derived checks (monotonic time …) skip them.
    bad: BTreeSet<String>,
    /// Columns some part of the manifest uses.
    used: BTreeSet<String>,
    /// Columns the manifest declares as deliberately unused.
    ignored: BTreeSet<String>,
}

struct Importer<'a> {
    mf: &'a str,
    m: &'a Manifest,
    files: &'a dyn FileLookup,
    problems: &'a mut Problems,
    tables: BTreeMap<String, Option<Table>>,
}

/// A resampled stream (reference, truth, joints): column → values on the IMU clock.
type Resampled = BTreeMap<String, Vec<f64>>;

fn valid_name(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 64
        && s.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_' || b == b'-')
}

/// The longest trial name, in characters.
pub const MAX_NAME_CHARS: usize = 200;

/// What is wrong with a trial name, if anything: names are shown in listings, tables and
/// logs, so they are bounded and free of control characters (NUL, newlines, escapes).
pub fn name_problem(name: &str) -> Option<String> {
    let chars = name.chars().count();
    if chars > MAX_NAME_CHARS {
        return Some(format!("expected a name of at most {MAX_NAME_CHARS} characters, found {chars}"));
    }
    name.chars().position(char::is_control).map(|at| {
        let c = name.chars().nth(at).unwrap_or_default();
        format!("expected a name without control characters, found {c:?} at character {}", at + 1)
    })
}

fn file_stem(path: &str) -> String {
    Path::new(path).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| path.to_string())
}

impl Importer<'_> {
    fn run(mut self, options: &ImportOptions) -> Option<Trial> {
        let m = self.m;
        let mf = self.mf;
        if m.name.trim().is_empty() {
            self.problems.field(mf, "name", "expected a non-empty name");
        } else if let Some(problem) = name_problem(&m.name) {
            self.problems.field(mf, "name", problem);
        }
        if !(m.imu.sample_rate_hz.is_finite() && m.imu.sample_rate_hz > 0.0) {
            self.problems.field(
                mf,
                "imu.sample_rate_hz",
                format!("expected a positive sample rate in Hz, found {}", m.imu.sample_rate_hz),
            );
        }
        let segment_names = self.check_segments();
        self.check_angle_table_keys("reference", &m.reference, &segment_names);
        if let Some(t) = &m.truth {
            self.check_angle_table_keys("truth", t, &segment_names);
        }
        let joint_links = self.check_joints(&segment_names);

        // Register the columns each part uses, then load and check the tables.
        let mut uses: Vec<(String, String, Vec<String>, Vec<String>)> = Vec::new(); // file, time col, columns, ignored
        let mut imu_cols = Vec::new();
        for s in &m.segments {
            imu_cols.extend(s.acc_columns.iter().cloned());
            imu_cols.extend(s.gyr_columns.iter().cloned());
            imu_cols.extend(s.temperature_column.iter().cloned());
        }
        uses.push((m.imu.file.clone(), m.imu.time_column.clone(), imu_cols, m.imu.ignored_columns.clone()));
        uses.push((
            m.reference.file.clone(),
            m.reference.time_column.clone(),
            m.reference.columns.values().cloned().collect(),
            m.reference.ignored_columns.clone(),
        ));
        if let Some(t) = &m.truth {
            uses.push((
                t.file.clone(),
                t.time_column.clone(),
                t.columns.values().cloned().collect(),
                t.ignored_columns.clone(),
            ));
        }
        if let Some(j) = &m.joints {
            uses.push((
                j.file.clone(),
                j.time_column.clone(),
                j.sensors.iter().map(|s| s.column.clone()).collect(),
                j.ignored_columns.clone(),
            ));
        }
        for (file, time, cols, ignored) in &uses {
            self.load_table(file);
            if let Some(Some(t)) = self.tables.get_mut(file) {
                t.used.insert(time.clone());
                t.used.extend(cols.iter().cloned());
                t.ignored.extend(ignored.iter().cloned());
            }
        }
        for (file, time, cols, _) in &uses {
            self.require_columns(file, std::iter::once(time).chain(cols.iter()));
        }
        self.report_extra_columns();

        // The IMU clock.
        let imu_time = self.time_column(&m.imu.file, &m.imu.time_column, m.imu.time_unit);
        if let Some(t) = &imu_time {
            self.check_imu_clock(t);
        }
        // Other streams, resampled to the IMU clock.
        let reference = imu_time.as_ref().and_then(|t| {
            self.resample(
                &m.reference.file,
                &m.reference.time_column,
                m.reference.time_unit,
                &m.reference.columns.values().cloned().collect::<Vec<_>>(),
                t,
                m.reference.angle_unit.to_degrees(),
            )
        });
        let truth = match (&m.truth, &imu_time) {
            (Some(tt), Some(t)) => self
                .resample(
                    &tt.file,
                    &tt.time_column,
                    tt.time_unit,
                    &tt.columns.values().cloned().collect::<Vec<_>>(),
                    t,
                    tt.angle_unit.to_degrees(),
                )
                .map(Some),
            (Some(_), None) => None,
            (None, _) => Some(None),
        };
        let joints = match (&m.joints, &imu_time) {
            (Some(j), Some(t)) => self
                .resample(
                    &j.file,
                    &j.time_column,
                    j.time_unit,
                    &j.sensors.iter().map(|s| s.column.clone()).collect::<Vec<_>>(),
                    t,
                    j.angle_unit.to_degrees(),
                )
                .map(Some),
            (Some(_), None) => None,
            (None, _) => Some(None),
        };

        let calibrations = self.load_calibrations(&segment_names);

        if let (Some(t), Some(p)) = (&imu_time, &options.protocol) {
            if !self.problems.is_empty() {
                // The length check is only meaningful on a clock already known to be sound.
            } else if let Err(msg) = p.layout(t.len(), m.imu.sample_rate_hz) {
                self.problems.file(&m.imu.file, msg);
            }
        }
        if !self.problems.is_empty() {
            return None;
        }

        // Everything checked: assemble.
        let imu_time = imu_time?;
        let (reference, truth, joints) = (reference?, truth?, joints?);
        let imu = self.tables.get(&m.imu.file)?.as_ref()?;
        let segments = m
            .segments
            .iter()
            .map(|s| {
                let col = |c: &String| imu.columns[c].clone();
                let (acc_scale, gyr_scale) = match m.imu.format {
                    ImuFormat::Raw => (1.0, 1.0),
                    ImuFormat::Physical => (m.imu.acc_unit.to_si(), m.imu.gyr_unit.to_deg_per_s()),
                };
                let scaled = |c: &String, k: f64| col(c).into_iter().map(|x| x * k).collect::<Vec<f64>>();
                SegmentRecording {
                    name: s.name.clone(),
                    mapping: SagittalMapping {
                        gyro_axis: s.gyro_axis,
                        accel_cos_axis: s.accel_cos_axis,
                        accel_sin_axis: s.accel_sin_axis,
                    },
                    acc: std::array::from_fn(|i| scaled(&s.acc_columns[i], acc_scale)),
                    gyr: std::array::from_fn(|i| scaled(&s.gyr_columns[i], gyr_scale)),
                    temperature_c: s.temperature_column.as_ref().map(col),
                    reference_deg: reference[&m.reference.columns[&s.name]].clone(),
                    truth_deg: truth.as_ref().map(|tr| tr[&m.truth.as_ref().unwrap().columns[&s.name]].clone()),
                }
            })
            .collect();
        let joints = match (&m.joints, joints) {
            (Some(spec), Some(values)) => spec
                .sensors
                .iter()
                .zip(joint_links)
                .map(|(j, (p, d))| JointRecording {
                    name: j.name.clone(),
                    proximal: p,
                    distal: d,
                    sign: j.sign,
                    offset_deg: j.offset_deg,
                    angle_deg: values[&j.column].clone(),
                })
                .collect(),
            _ => Vec::new(),
        };
        Some(Trial {
            name: m.name.clone(),
            metadata: m.metadata.clone(),
            sample_rate_hz: m.imu.sample_rate_hz,
            time_s: imu_time,
            imu_format: m.imu.format,
            segments,
            joints,
            calibrations,
        })
    }

    fn check_segments(&mut self) -> Vec<String> {
        let (mf, m) = (self.mf, self.m);
        if m.segments.is_empty() {
            self.problems.field(mf, "segments", "expected at least one segment");
        }
        let mut seen = BTreeSet::new();
        for (i, s) in m.segments.iter().enumerate() {
            let f = format!("segments[{i}]");
            if !valid_name(&s.name) {
                self.problems.field(
                    mf,
                    &format!("{f}.name"),
                    format!("expected a lower-case name of letters, digits, '_' or '-', found {:?}", s.name),
                );
            }
            if !seen.insert(s.name.clone()) {
                self.problems.field(mf, &format!("{f}.name"), format!("segment {:?} is listed twice", s.name));
            }
            if s.accel_cos_axis.axis == s.accel_sin_axis.axis {
                self.problems.field(
                    mf,
                    &format!("{f}.accel_sin_axis"),
                    format!("must be a different axis from accel_cos_axis ({})", s.accel_cos_axis),
                );
            }
            if m.imu.format == ImuFormat::Raw && s.temperature_column.is_none() {
                // Not a problem by itself: calibrations without temperature terms need none.
            }
        }
        m.segments.iter().map(|s| s.name.clone()).collect()
    }

    fn check_angle_table_keys(&mut self, which: &str, t: &AngleTable, segments: &[String]) {
        for key in t.columns.keys() {
            if !segments.contains(key) {
                self.problems.field(
                    self.mf,
                    &format!("{which}.columns.{key}"),
                    format!("unknown segment {key:?} (segments: {})", segments.join(", ")),
                );
            }
        }
        for s in segments {
            if !t.columns.contains_key(s) {
                self.problems.field(
                    self.mf,
                    &format!("{which}.columns"),
                    format!("expected a column for segment {s:?}"),
                );
            }
        }
    }

    fn check_joints(&mut self, segments: &[String]) -> Vec<(usize, usize)> {
        let Some(j) = &self.m.joints else {
            return Vec::new();
        };
        let mf = self.mf;
        let mut links = Vec::new();
        let mut seen = BTreeSet::new();
        for (i, s) in j.sensors.iter().enumerate() {
            let f = format!("joints.sensors[{i}]");
            if !valid_name(&s.name) {
                self.problems.field(
                    mf,
                    &format!("{f}.name"),
                    format!("expected a lower-case name, found {:?}", s.name),
                );
            }
            if !seen.insert(s.name.clone()) {
                self.problems.field(mf, &format!("{f}.name"), format!("joint {:?} is listed twice", s.name));
            }
            let mut find = |side: &str, name: &str| {
                let idx = segments.iter().position(|x| x == name);
                if idx.is_none() {
                    self.problems.field(
                        mf,
                        &format!("{f}.{side}"),
                        format!("unknown segment {name:?} (segments: {})", segments.join(", ")),
                    );
                }
                idx
            };
            let (p, d) = (find("proximal", &s.proximal), find("distal", &s.distal));
            if p.is_some() && p == d {
                self.problems.field(mf, &format!("{f}.distal"), "proximal and distal must be different segments");
            }
            if s.sign != 1.0 && s.sign != -1.0 {
                self.problems.field(mf, &format!("{f}.sign"), format!("expected 1 or -1, found {}", s.sign));
            }
            if !s.offset_deg.is_finite() {
                self.problems.field(mf, &format!("{f}.offset_deg"), "expected a finite number");
            }
            links.push((p.unwrap_or(0), d.unwrap_or(0)));
        }
        if j.sensors.is_empty() {
            self.problems.field(
                mf,
                "joints.sensors",
                "expected at least one joint sensor (or leave out the joints section)",
            );
        }
        links
    }

    fn load_table(&mut self, file: &str) {
        if self.tables.contains_key(file) {
            return;
        }
        let table = match self.files.get(file) {
            Err(msg) => {
                self.problems.file(file, msg);
                None
            }
            Ok(FileContent::Bytes(bytes)) => parse_csv(file, &bytes, self.problems),
            Ok(FileContent::Columns(cols)) => parse_columns(file, cols, self.problems),
            Ok(FileContent::Json(_)) => {
                self.problems.file(file, "expected a table, found a calibration");
                None
            }
        };
        self.tables.insert(file.to_string(), table);
    }

    fn require_columns<'c>(&mut self, file: &str, cols: impl Iterator<Item = &'c String>) {
        let Some(Some(t)) = self.tables.get(file) else {
            return;
        };
        let missing: Vec<&String> = cols.filter(|c| !t.columns.contains_key(*c)).collect();
        let mut reported = BTreeSet::new();
        for c in missing {
            if reported.insert(c.clone()) {
                self.problems.column(file, c, format!("missing column (the file has: {})", t.headers.join(", ")));
            }
        }
    }

    fn report_extra_columns(&mut self) {
        for (file, t) in &self.tables {
            let Some(t) = t else { continue };
            for h in &t.headers {
                if !t.used.contains(h) && !t.ignored.contains(h) {
                    self.problems.column(
                        file,
                        h,
                        "extra column: the manifest does not use it (map it, or list it under ignored_columns)",
                    );
                }
            }
        }
    }

    /// A table's time column in seconds, if present and free of bad cells.
    fn time_column(&mut self, file: &str, column: &str, unit: TimeUnit) -> Option<Vec<f64>> {
        let t = self.tables.get(file)?.as_ref()?;
        if t.bad.contains(column) {
            return None;
        }
        let raw = t.columns.get(column)?;
        let secs: Vec<f64> = raw.iter().map(|x| x * unit.to_seconds()).collect();
        let mut ok = true;
        for k in 1..secs.len() {
            if !(secs[k] > secs[k - 1]) {
                self.problems.cell(
                    file,
                    column,
                    k + 2,
                    format!("time must increase strictly; {} follows {}", raw[k], raw[k - 1]),
                );
                ok = false;
            }
        }
        if secs.len() < 4 {
            self.problems.file(file, format!("expected at least 4 rows of data, found {}", secs.len()));
            ok = false;
        }
        ok.then_some(secs)
    }

    fn check_imu_clock(&mut self, t: &[f64]) {
        let m = self.m;
        let fs = m.imu.sample_rate_hz;
        if !(fs.is_finite() && fs > 0.0) || t.len() < 2 {
            return;
        }
        let mut dts: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
        let nominal = 1.0 / fs;
        for (k, dt) in dts.iter().enumerate() {
            if (dt - nominal).abs() > 0.25 * nominal {
                self.problems.cell(
                    &m.imu.file,
                    &m.imu.time_column,
                    k + 3,
                    format!("irregular time step: expected {nominal:.6} s (imu.sample_rate_hz = {fs}) within 25%, found a step of {dt:.6} s"),
                );
            }
        }
        dts.sort_by(f64::total_cmp);
        let median = dts[dts.len() / 2];
        let implied = 1.0 / median;
        if (implied - fs).abs() > 0.005 * fs {
            self.problems.field(
                self.mf,
                "imu.sample_rate_hz",
                format!("the sample rate is {fs} Hz but the time stamps of {} imply {implied:.3} Hz", m.imu.file),
            );
        }
    }

    /// Resample `columns` of `file` to the IMU times `target`, scaled by `scale`.
    fn resample(
        &mut self,
        file: &str,
        time_col: &str,
        unit: TimeUnit,
        columns: &[String],
        target: &[f64],
        scale: f64,
    ) -> Option<Resampled> {
        let own_time = self.time_column(file, time_col, unit)?;
        let t = self.tables.get(file)?.as_ref()?;
        if columns.iter().any(|c| t.bad.contains(c) || !t.columns.contains_key(c)) {
            return None;
        }
        // Allow half an IMU sample of clock offset at either end; beyond it, refuse to extrapolate.
        let tol = 0.5 * (target[1] - target[0]);
        let (first, last) = (own_time[0], own_time[own_time.len() - 1]);
        let (need_first, need_last) = (target[0], target[target.len() - 1]);
        if first > need_first + tol || last < need_last - tol {
            self.problems.column(
                file,
                time_col,
                format!(
                    "the stream covers {first:.3}–{last:.3} s but the IMU data span {need_first:.3}–{need_last:.3} s; every stream must cover the IMU time span"
                ),
            );
            return None;
        }
        let same_clock = own_time.len() == target.len() && own_time.iter().zip(target).all(|(a, b)| a == b);
        let mut out = BTreeMap::new();
        for c in columns {
            let y = &t.columns[c];
            let values = if same_clock {
                y.clone()
            } else {
                let clamped: Vec<f64> = target.iter().map(|&x| x.clamp(first, last)).collect();
                CubicSpline::new(&own_time, y).eval_sorted(&clamped)
            };
            out.insert(c.clone(), values.into_iter().map(|v| v * scale).collect());
        }
        Some(out)
    }

    fn load_calibrations(&mut self, segments: &[String]) -> Vec<NamedCalibration> {
        let (mf, m) = (self.mf, self.m);
        match m.imu.format {
            ImuFormat::Raw if m.calibrations.is_empty() => {
                self.problems.field(
                    mf,
                    "calibrations",
                    "raw IMU data (imu.format = \"raw\") need at least one calibration file",
                );
            }
            ImuFormat::Physical if !m.calibrations.is_empty() => {
                self.problems.field(mf, "calibrations", "the IMU data are physical (imu.format = \"physical\"); calibration files convert raw counts and cannot be applied");
            }
            _ => {}
        }
        let mut out = Vec::new();
        let mut names = BTreeSet::new();
        for (i, path) in m.calibrations.iter().enumerate() {
            let name = file_stem(path);
            if !valid_name(&name) {
                self.problems.field(mf, &format!("calibrations[{i}]"), format!("the file stem {name:?} names the calibration and must be lower-case letters, digits, '_' or '-'"));
            }
            if !names.insert(name.clone()) {
                self.problems.field(
                    mf,
                    &format!("calibrations[{i}]"),
                    format!("two calibration files are named {name:?}"),
                );
                continue;
            }
            let parsed = match self.files.get(path) {
                Err(msg) => Err(msg),
                Ok(FileContent::Bytes(b)) => match std::str::from_utf8(&b) {
                    Ok(text) => CalibrationFile::from_json(text),
                    Err(_) => Err("expected UTF-8 JSON text".into()),
                },
                Ok(FileContent::Json(v)) => CalibrationFile::from_value(v.clone()),
                Ok(FileContent::Columns(_)) => Err("expected a calibration, found a table".into()),
            };
            let cal = match parsed {
                Ok(c) => c,
                Err(msg) => {
                    self.problems.file(path, msg);
                    continue;
                }
            };
            for (field, msg) in cal.check() {
                self.problems.field(path, &field, msg);
            }
            for imu in cal.imus.keys() {
                if !segments.contains(imu) {
                    self.problems.field(
                        path,
                        &format!("imus.{imu}"),
                        format!("calibrates an IMU the trial does not have (segments: {})", segments.join(", ")),
                    );
                }
            }
            for s in &m.segments {
                match cal.imus.get(&s.name) {
                    None => self.problems.field(path, "imus", format!("has no model for segment {:?}", s.name)),
                    Some(imu) if imu.needs_temperature() && s.temperature_column.is_none() => self.problems.field(
                        path,
                        &format!("imus.{}", s.name),
                        format!("has temperature terms, but segment {:?} has no temperature_column", s.name),
                    ),
                    Some(_) => {
                        if let Some(tc) = &s.temperature_column {
                            let temps =
                                self.tables.get(&m.imu.file).and_then(|t| t.as_ref()).and_then(|t| t.columns.get(tc));
                            if let Some(temps) = temps {
                                let lo = temps.iter().copied().fold(f64::INFINITY, f64::min);
                                let hi = temps.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                                for temp in [lo, hi].into_iter().filter(|t| t.is_finite()) {
                                    if let Some(msg) = cal.singular_at(&s.name, temp) {
                                        self.problems.field(path, &format!("imus.{}", s.name), msg);
                                        break;
                                    }
                                }
                            }
                        }
                    }
                }
            }
            out.push(NamedCalibration { name, file: cal });
        }
        out
    }
}

/// Parse CSV bytes: a header row, then numeric rows. Every bad cell and ragged row is reported.
fn parse_csv(file: &str, bytes: &[u8], problems: &mut Problems) -> Option<Table> {
    let mut reader = csv::ReaderBuilder::new().has_headers(true).flexible(true).trim(csv::Trim::All).from_reader(bytes);
    let headers: Vec<String> = match reader.headers() {
        Ok(h) => h.iter().map(str::to_string).collect(),
        Err(e) => {
            problems.file(file, format!("cannot read the CSV header: {e}"));
            return None;
        }
    };
    if headers.is_empty() || headers.iter().all(String::is_empty) {
        problems.file(file, "expected a header row naming the columns");
        return None;
    }
    let mut seen = BTreeSet::new();
    let mut dup = false;
    for h in &headers {
        if h.is_empty() {
            problems.file(file, "a column has an empty name in the header row");
            dup = true;
        } else if !seen.insert(h.clone()) {
            problems.column(file, h, "the column name appears twice in the header row");
            dup = true;
        }
    }
    if dup {
        return None;
    }
    let mut cols: Vec<Vec<f64>> = vec![Vec::new(); headers.len()];
    let mut bad = BTreeSet::new();
    let mut rows = 0;
    for (i, rec) in reader.records().enumerate() {
        let row = i + 2;
        let rec = match rec {
            Ok(r) => r,
            Err(e) => {
                problems.row(file, row, format!("cannot read the row: {e}"));
                continue;
            }
        };
        if rec.len() != headers.len() {
            problems.row(
                file,
                row,
                format!("expected {} fields (as in the header), found {}", headers.len(), rec.len()),
            );
            continue;
        }
        rows += 1;
        for (j, cell) in rec.iter().enumerate() {
            let v = parse_cell(cell).unwrap_or_else(|msg| {
                problems.cell(file, &headers[j], row, msg);
                bad.insert(headers[j].clone());
                f64::NAN
            });
            cols[j].push(v);
        }
    }
    if rows == 0 {
        problems.file(file, "expected rows of data after the header, found none");
        return None;
    }
    Some(Table {
        columns: headers.iter().cloned().zip(cols).collect(),
        headers,
        bad,
        used: BTreeSet::new(),
        ignored: BTreeSet::new(),
    })
}

fn parse_cell(cell: &str) -> Result<f64, String> {
    if cell.is_empty() {
        return Err("missing value: expected a number".into());
    }
    match cell.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(format!("expected a finite number, found {cell}")),
        Err(_) => Err(format!("expected a number, found {:?}", truncate(cell))),
    }
}

fn truncate(s: &str) -> String {
    if s.chars().count() > 24 { s.chars().take(24).collect::<String>() + "…" } else { s.to_string() }
}

/// Parse a table given as JSON columns.
fn parse_columns(file: &str, cols: &BTreeMap<String, Vec<Value>>, problems: &mut Problems) -> Option<Table> {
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
    if lens.iter().next().copied().unwrap_or(0) == 0 {
        problems.file(file, "expected rows of data, found none");
        return None;
    }
    let mut bad = BTreeSet::new();
    let mut columns = BTreeMap::new();
    for (name, cells) in cols {
        let values: Vec<f64> = cells
            .iter()
            .enumerate()
            .map(|(i, v)| {
                let parsed = match v {
                    Value::Number(n) => {
                        n.as_f64().filter(|x| x.is_finite()).ok_or_else(|| "expected a finite number".to_string())
                    }
                    Value::Null => Err("missing value (null): expected a number".into()),
                    Value::String(s) => parse_cell(s.trim()),
                    other => Err(format!("expected a number, found {other}")),
                };
                parsed.unwrap_or_else(|msg| {
                    // JSON tables have no header row: row i+1 is the i-th value (1-based).
                    problems.cell(file, name, i + 1, msg);
                    bad.insert(name.clone());
                    f64::NAN
                })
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
    })
}

/// Read a trial directory into one JSON document ([`TrialDocument`]) without checking the
/// data: tables become columns of cells (numbers where a cell parses as one, text otherwise,
/// so import reports them exactly as it would for the CSV), calibrations become JSON values.
/// Problems that prevent building the document (no manifest, unreadable files, bad CSV
/// structure) are returned.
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
    let str_at = |v: &Value, path: &[&str]| -> Option<String> {
        let mut cur = v;
        for p in path {
            cur = cur.get(p)?;
        }
        cur.as_str().map(str::to_string)
    };
    let table_files: Vec<String> =
        [&["imu", "file"][..], &["reference", "file"], &["joints", "file"], &["truth", "file"]]
            .iter()
            .filter_map(|p| str_at(&manifest, p))
            .collect();
    for file in table_files {
        if tables.contains_key(&file) {
            continue;
        }
        match lookup.get(&file) {
            Ok(FileContent::Bytes(bytes)) => {
                let mut reader = csv::ReaderBuilder::new().flexible(true).trim(csv::Trim::All).from_reader(&bytes[..]);
                let headers: Vec<String> = match reader.headers() {
                    Ok(h) => h.iter().map(str::to_string).collect(),
                    Err(e) => {
                        problems.file(&file, format!("cannot read the CSV header: {e}"));
                        continue;
                    }
                };
                let mut cols: BTreeMap<String, Vec<Value>> = headers.iter().map(|h| (h.clone(), Vec::new())).collect();
                for (i, rec) in reader.records().enumerate() {
                    match rec {
                        Ok(r) if r.len() == headers.len() => {
                            for (h, cell) in headers.iter().zip(r.iter()) {
                                let v = cell
                                    .parse::<f64>()
                                    .ok()
                                    .filter(|x| x.is_finite())
                                    .and_then(serde_json::Number::from_f64)
                                    .map(Value::Number)
                                    .unwrap_or_else(|| Value::String(cell.to_string()));
                                cols.get_mut(h).expect("header column").push(v);
                            }
                        }
                        Ok(r) => problems.row(
                            &file,
                            i + 2,
                            format!("expected {} fields (as in the header), found {}", headers.len(), r.len()),
                        ),
                        Err(e) => problems.row(&file, i + 2, format!("cannot read the row: {e}")),
                    }
                }
                tables.insert(file, cols);
            }
            Ok(_) => {}
            Err(msg) => problems.file(&file, msg),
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
