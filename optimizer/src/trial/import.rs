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

use super::clock::{self, ClockVerdict};
use super::manifest::C3dAngles;
use super::manifest::{
    AngleTable, CsvDialect, ImuFormat, MANIFEST_FILE_NAMES, MANIFEST_FORMAT_VERSION, Manifest, TimeUnit, TrialDocument,
};
use super::problems::{InvalidTrial, Location, Problems, name_list};
pub use super::tables::document_from_dir;
use super::tables::{ReadRules, Table, parse_columns, parse_csv};
use super::{JointRecording, NamedCalibration, Repair, SagittalMapping, SegmentRecording, Trial};
use super::{c3d, dialect, gaps, schema};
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
                name_list(&self.files.keys().cloned().collect::<Vec<_>>(), 20)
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
    let trial = Importer {
        mf: manifest_file,
        m: &manifest,
        files,
        problems: &mut problems,
        tables: BTreeMap::new(),
        repairs: Vec::new(),
    }
    .run(options);
    match trial {
        Some(t) if problems.is_empty() => Ok(t),
        _ => Err(InvalidTrial { problems: problems.into_vec() }),
    }
}

/// Parse the manifest, reporting every schema problem at once (see [`super::schema`]), then
/// the values a manifest may hold but that this trial would ignore.
fn parse_manifest(file: &str, value: Value, problems: &mut Problems) -> Option<Manifest> {
    let Value::Object(mut map) = value else {
        problems.file(file, "expected a table of fields at the top level");
        return None;
    };
    // An editor's schema reference is allowed and means nothing to import.
    map.remove("$schema");
    match map.get("format_version") {
        Some(v) if v.as_u64() != Some(u64::from(MANIFEST_FORMAT_VERSION)) => {
            problems.field(file, "format_version", format!("expected {MANIFEST_FORMAT_VERSION}, found {v}"));
            map.insert("format_version".into(), Value::from(MANIFEST_FORMAT_VERSION));
        }
        Some(_) => {}
        None => {
            problems.field(
                file,
                "format_version",
                format!("missing required field (expected {MANIFEST_FORMAT_VERSION})"),
            );
            map.insert("format_version".into(), Value::from(MANIFEST_FORMAT_VERSION));
        }
    }
    // A well-formed manifest goes on to be checked with its data even when it holds values
    // that would be ignored (they are problems, but do not hide the others).
    let manifest: Option<Manifest> = schema::deserialize_reporting_all(file, "", Value::Object(map), problems);
    if let Some(m) = &manifest {
        report_ignored_values(file, m, problems);
    }
    manifest
}

/// Values that are well-formed but would have no effect on this trial: a user who wrote
/// them meant something import would not do.
fn report_ignored_values(file: &str, m: &Manifest, problems: &mut Problems) {
    if m.imu.format == ImuFormat::Raw {
        for (key, set) in [("acc_unit", m.imu.acc_unit.is_some()), ("gyr_unit", m.imu.gyr_unit.is_some())] {
            if set {
                problems.field(
                    file,
                    &format!("imu.{key}"),
                    "the IMU data are raw counts (imu.format = \"raw\"), which the calibrations convert; a unit of physical data would be ignored — leave it out",
                );
            }
        }
    }
    if m.imu.format == ImuFormat::Physical {
        for (i, s) in m.segments.iter().enumerate() {
            if s.temperature_column.is_some() {
                problems.field(
                    file,
                    &format!("segments[{i}].temperature_column"),
                    "the IMU data are physical (imu.format = \"physical\"): no calibration uses a temperature, so it would be ignored — leave it out or list the column under imu.ignored_columns",
                );
            }
        }
    }
    if m.truth.as_ref().is_some_and(|t| t.allow_gaps) {
        problems.field(
            file,
            "truth.allow_gaps",
            "only the reference may have gaps (they are not scored); the truth must be complete",
        );
    }
    let mut dialects: Vec<(&str, &CsvDialect)> = vec![("imu.csv", &m.imu.csv), ("reference.csv", &m.reference.csv)];
    dialects.extend(m.joints.iter().map(|j| ("joints.csv", &j.csv)));
    dialects.extend(m.truth.iter().map(|t| ("truth.csv", &t.csv)));
    for (field, d) in dialects {
        dialect::check_dialect(file, field, d, problems);
    }
    let mut offsets = vec![("imu", m.imu.time_offset_s), ("reference", m.reference.time_offset_s)];
    offsets.extend(m.joints.iter().map(|j| ("joints", j.time_offset_s)));
    offsets.extend(m.truth.iter().map(|t| ("truth", t.time_offset_s)));
    for (section, offset) in offsets {
        if !offset.is_finite() || offset.abs() > 1e6 {
            problems.field(
                file,
                &format!("{section}.time_offset_s"),
                format!("expected seconds within ±1e6, found {offset}"),
            );
        }
    }
    if let Some(r) = &m.imu.clock_repair
        && !(0.0..0.5).contains(&r.max_jitter_fraction)
    {
        problems.field(
            file,
            "imu.clock_repair.max_jitter_fraction",
            format!("expected a fraction of the sample period in [0, 0.5), found {}", r.max_jitter_fraction),
        );
    }
    if let Some(g) = m.joints.as_ref().and_then(|j| j.max_gap_s)
        && !(g.is_finite() && g >= 0.0)
    {
        problems.field(file, "joints.max_gap_s", format!("expected a non-negative number of seconds, found {g}"));
    }
}

/// How a stream's empty or NaN cells are treated.
#[derive(Clone, Copy, Debug, PartialEq)]
enum GapRule {
    /// They are problems.
    Refuse,
    /// They stay gaps (NaN) on the IMU clock and are not scored (the reference).
    NotScored,
    /// Gaps up to this many seconds are interpolated (joint sensors).
    Interpolate { max_gap_s: f64 },
}

/// One table as one section of the manifest uses it.
struct StreamUse<'m> {
    /// The manifest section: `imu`, `reference`, `joints` or `truth`.
    section: &'static str,
    file: &'m str,
    time_column: &'m str,
    time_unit: TimeUnit,
    time_offset_s: f64,
    /// The data columns (not the time column).
    columns: Vec<String>,
    ignored: &'m [String],
    dialect: &'m CsvDialect,
    gaps: GapRule,
    /// Set when `file` is a C3D file (the reference only).
    c3d: Option<&'m C3dAngles>,
    /// Factor to the trial's units (degrees for angle streams; 1 for the IMU).
    scale: f64,
}

impl StreamUse<'_> {
    /// The hint appended to a refused gap cell: the manifest key that would accept it.
    fn gap_hint(&self) -> Option<&'static str> {
        match (self.section, self.gaps) {
            ("reference", GapRule::Refuse) => {
                Some("an occlusion gap? set reference.allow_gaps = true to leave it unscored")
            }
            ("joints", GapRule::Refuse) => Some("a sensor gap? set joints.max_gap_s to interpolate short ones"),
            _ => None,
        }
    }
}

/// Every table the manifest uses, the IMU first.
fn stream_uses(m: &Manifest) -> Vec<StreamUse<'_>> {
    let mut imu_cols = Vec::new();
    for s in &m.segments {
        imu_cols.extend(s.acc_columns.iter().cloned());
        imu_cols.extend(s.gyr_columns.iter().cloned());
        imu_cols.extend(s.temperature_column.iter().cloned());
    }
    fn angles<'m>(section: &'static str, t: &'m AngleTable, gaps: GapRule) -> StreamUse<'m> {
        StreamUse {
            section,
            file: &t.file,
            time_column: if t.c3d.is_some() { c3d::TIME_COLUMN } else { &t.time_column },
            time_unit: if t.c3d.is_some() { TimeUnit::Seconds } else { t.time_unit },
            time_offset_s: t.time_offset_s,
            columns: match &t.c3d {
                Some(spec) => spec.segments.keys().cloned().collect(),
                None => t.columns.values().cloned().collect(),
            },
            ignored: &t.ignored_columns,
            dialect: &t.csv,
            gaps,
            c3d: t.c3d.as_ref(),
            scale: if t.c3d.is_some() { 1.0 } else { t.angle_unit.to_degrees() },
        }
    }
    let mut out = vec![StreamUse {
        section: "imu",
        file: &m.imu.file,
        time_column: &m.imu.time_column,
        time_unit: m.imu.time_unit,
        time_offset_s: m.imu.time_offset_s,
        columns: imu_cols,
        ignored: &m.imu.ignored_columns,
        dialect: &m.imu.csv,
        gaps: GapRule::Refuse,
        c3d: None,
        scale: 1.0,
    }];
    let reference_gaps = if m.reference.allow_gaps { GapRule::NotScored } else { GapRule::Refuse };
    out.push(angles("reference", &m.reference, reference_gaps));
    if let Some(t) = &m.truth {
        out.push(angles("truth", t, GapRule::Refuse));
    }
    if let Some(j) = &m.joints {
        out.push(StreamUse {
            section: "joints",
            file: &j.file,
            time_column: &j.time_column,
            time_unit: j.time_unit,
            time_offset_s: j.time_offset_s,
            columns: j.sensors.iter().map(|s| s.column.clone()).collect(),
            ignored: &j.ignored_columns,
            dialect: &j.csv,
            gaps: j.max_gap_s.map_or(GapRule::Refuse, |max_gap_s| GapRule::Interpolate { max_gap_s }),
            c3d: None,
            scale: j.angle_unit.to_degrees(),
        });
    }
    out
}

/// The factor to degrees of an angle section's `angle_unit`.
fn m_angle_unit(m: &Manifest, section: &str) -> f64 {
    match section {
        "reference" => m.reference.angle_unit.to_degrees(),
        "truth" => m.truth.as_ref().map_or(1.0, |t| t.angle_unit.to_degrees()),
        "joints" => m.joints.as_ref().map_or(1.0, |j| j.angle_unit.to_degrees()),
        _ => 1.0,
    }
}

struct Importer<'a> {
    mf: &'a str,
    m: &'a Manifest,
    files: &'a dyn FileLookup,
    problems: &'a mut Problems,
    tables: BTreeMap<String, Option<Table>>,
    repairs: Vec<Repair>,
}

/// A resampled stream (reference, truth, joints): column → values on the IMU clock.
type Resampled = BTreeMap<String, Vec<f64>>;

/// The streams on the IMU clock, by manifest section.
struct OnImuClock {
    reference: Option<Resampled>,
    truth: Option<Option<Resampled>>,
    joints: Option<Option<Resampled>>,
}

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

/// `rows` as a short list for a message: `12, 13 and 4 more`.
fn row_list(rows: &[usize]) -> String {
    let shown: Vec<String> = rows.iter().take(5).map(usize::to_string).collect();
    let more = rows.len().saturating_sub(5);
    if more > 0 { format!("{} and {more} more", shown.join(", ")) } else { shown.join(", ") }
}

impl Importer<'_> {
    /// The steps of import, in order; each reports its own problems and later steps skip
    /// what an earlier one found broken.
    fn run(mut self, options: &ImportOptions) -> Option<Trial> {
        let m = self.m;
        let (segment_names, joint_links) = self.check_manifest();
        let streams = stream_uses(m);
        self.load_tables(&streams);
        let imu_time = self.imu_clock(&streams[0]);
        let on_clock = imu_time.as_ref().map(|t| self.resample_streams(&streams[1..], t));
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
        self.assemble(imu_time?, on_clock?, joint_links, calibrations)
    }

    /// The manifest's own consistency: names, rate, segments, the tables' segment keys and
    /// the joints' links (returned as segment indices).
    fn check_manifest(&mut self) -> (Vec<String>, Vec<(usize, usize)>) {
        let (m, mf) = (self.m, self.mf);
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
        (segment_names, joint_links)
    }

    /// Load every table once (in the dialect its first user names), record which columns
    /// each part uses or ignores, and report missing, extra and needlessly ignored columns.
    fn load_tables(&mut self, streams: &[StreamUse]) {
        for (i, s) in streams.iter().enumerate() {
            if let Some(first) = streams[..i].iter().find(|o| o.file == s.file)
                && first.dialect != s.dialect
            {
                self.problems.field(
                    self.mf,
                    &format!("{}.csv", s.section),
                    format!(
                        "{} is also read by {} with another csv dialect; give both the same",
                        s.file, first.section
                    ),
                );
            }
            let sharing: Vec<&StreamUse> = streams.iter().filter(|o| o.file == s.file).collect();
            let gap_columns: BTreeSet<String> =
                sharing.iter().filter(|o| o.gaps != GapRule::Refuse).flat_map(|o| o.columns.iter().cloned()).collect();
            let rules = ReadRules {
                dialect: sharing[0].dialect,
                gap_columns,
                gap_hint: sharing.iter().find_map(|o| o.gap_hint()),
            };
            // A C3D table comes out in degrees: its angle unit is applied as it is read.
            self.load_table(s.file, &rules, sharing[0].c3d.map(|spec| (spec, m_angle_unit(self.m, s.section))));
            if let Some(Some(t)) = self.tables.get_mut(s.file) {
                t.used.insert(s.time_column.to_string());
                t.used.extend(s.columns.iter().cloned());
                t.ignored.extend(s.ignored.iter().cloned());
            }
        }
        for s in streams {
            self.require_columns(s.file, std::iter::once(&s.time_column.to_string()).chain(s.columns.iter()));
            self.check_ignored_columns(s);
        }
        self.report_extra_columns();
    }

    /// An `ignored_columns` entry the file lacks, or one the manifest uses after all.
    fn check_ignored_columns(&mut self, s: &StreamUse) {
        let Some(Some(t)) = self.tables.get(s.file) else { return };
        for (i, c) in s.ignored.iter().enumerate() {
            let field = format!("{}.ignored_columns[{i}]", s.section);
            if !t.columns.contains_key(c) {
                self.problems.field(
                    self.mf,
                    &field,
                    format!("{} has no column {c:?} to ignore (the file has: {})", s.file, name_list(&t.headers, 20)),
                );
            } else if t.used.contains(c) {
                self.problems.field(
                    self.mf,
                    &field,
                    format!("column {c:?} is listed as ignored but the manifest uses it"),
                );
            }
        }
    }

    /// The IMU time stamps in seconds (with the stream's offset), checked against the
    /// nominal rate and repaired onto it when the manifest allows and the fault is small.
    fn imu_clock(&mut self, imu: &StreamUse) -> Option<Vec<f64>> {
        let m = self.m;
        let t = self.time_column(imu)?;
        let fs = m.imu.sample_rate_hz;
        if !(fs.is_finite() && fs > 0.0) {
            return None;
        }
        self.check_implied_rate(&t);
        let rows = self.tables.get(imu.file)?.as_ref()?.rows.clone();
        match clock::check_clock(&t, fs, m.imu.clock_repair.as_ref()) {
            ClockVerdict::AsRecorded => Some(t),
            ClockVerdict::Faults(faults) => {
                for (k, msg) in faults {
                    self.problems.cell(imu.file, imu.time_column, rows[k], msg);
                }
                None
            }
            ClockVerdict::Repair { grid, summary } => {
                let table = self.tables.get_mut(imu.file)?.as_mut()?;
                if imu.columns.iter().any(|c| table.bad.contains(c)) {
                    return None; // bad cells already reported; nothing sound to resample
                }
                // The end ticks may lie up to the jitter limit (< T/2) outside the stamps: the
                // spline's end pieces extend there, where clamping would shift the value.
                for c in &imu.columns {
                    if let Some(y) = table.columns.get_mut(c) {
                        *y = CubicSpline::new(&t, y).eval_sorted(&grid);
                    }
                }
                self.repairs.push(Repair {
                    location: Location {
                        file: imu.file.to_string(),
                        column: Some(imu.time_column.to_string()),
                        ..Default::default()
                    },
                    message: summary,
                });
                Some(grid)
            }
        }
    }

    /// The sample rate the time steps imply must be the nominal one: the median step, or
    /// with a clock repair (where jitter makes consecutive steps alternate) the mean one.
    fn check_implied_rate(&mut self, t: &[f64]) {
        let m = self.m;
        let fs = m.imu.sample_rate_hz;
        let step = if m.imu.clock_repair.is_some() {
            (t[t.len() - 1] - t[0]) / (t.len() - 1) as f64
        } else {
            let mut dts: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
            dts.sort_by(f64::total_cmp);
            dts[dts.len() / 2]
        };
        let implied = 1.0 / step;
        if (implied - fs).abs() > 0.005 * fs {
            self.problems.field(
                self.mf,
                "imu.sample_rate_hz",
                format!("the sample rate is {fs} Hz but the time stamps of {} imply {implied:.3} Hz", m.imu.file),
            );
        }
    }

    /// Every stream but the IMU, on the IMU clock.
    fn resample_streams(&mut self, streams: &[StreamUse], imu_time: &[f64]) -> OnImuClock {
        let mut out = OnImuClock { reference: None, truth: Some(None), joints: Some(None) };
        for s in streams {
            let values = self.resample(s, imu_time);
            match s.section {
                "reference" => out.reference = values,
                "truth" => out.truth = values.map(Some),
                "joints" => out.joints = values.map(Some),
                other => unreachable!("no stream section {other}"),
            }
        }
        out
    }

    fn assemble(
        &mut self,
        imu_time: Vec<f64>,
        on_clock: OnImuClock,
        joint_links: Vec<(usize, usize)>,
        calibrations: Vec<NamedCalibration>,
    ) -> Option<Trial> {
        let m = self.m;
        let OnImuClock { reference, truth, joints } = on_clock;
        let (reference, truth, joints) = (reference?, truth?, joints?);
        let imu = self.tables.get(&m.imu.file)?.as_ref()?;
        let (acc_scale, gyr_scale) = match m.imu.format {
            ImuFormat::Raw => (1.0, 1.0),
            ImuFormat::Physical => {
                (m.imu.acc_unit.unwrap_or_default().to_si(), m.imu.gyr_unit.unwrap_or_default().to_deg_per_s())
            }
        };
        let segments = m
            .segments
            .iter()
            .map(|s| {
                let col = |c: &String| imu.columns[c].clone();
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
                    reference_deg: match &m.reference.c3d {
                        Some(_) => reference[&s.name].clone(),
                        None => reference[&m.reference.columns[&s.name]].clone(),
                    },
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
            repairs: std::mem::take(&mut self.repairs),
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
        }
        m.segments.iter().map(|s| s.name.clone()).collect()
    }

    fn check_angle_table_keys(&mut self, which: &str, t: &AngleTable, segments: &[String]) {
        let mf = self.mf;
        if let Some(spec) = &t.c3d {
            if which != "reference" {
                self.problems.field(mf, &format!("{which}.c3d"), "only the reference may be read from a C3D file");
            }
            c3d::check_spec(mf, &format!("{which}.c3d"), spec, segments, self.problems);
            for (key, set) in [
                ("time_column", !t.time_column.is_empty()),
                ("columns", !t.columns.is_empty()),
                ("csv", !t.csv.is_default()),
                ("ignored_columns", !t.ignored_columns.is_empty()),
            ] {
                if set {
                    self.problems.field(
                        mf,
                        &format!("{which}.{key}"),
                        format!(
                            "{} is a C3D file ({which}.c3d), so this CSV setting would be ignored — leave it out",
                            t.file
                        ),
                    );
                }
            }
            return;
        }
        if t.time_column.is_empty() {
            self.problems.field(
                mf,
                &format!("{which}.time_column"),
                "missing required field (the time column of the CSV file)",
            );
        }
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

    fn load_table(&mut self, file: &str, rules: &ReadRules, c3d: Option<(&C3dAngles, f64)>) {
        if self.tables.contains_key(file) {
            return;
        }
        let table = match self.files.get(file) {
            Err(msg) => {
                self.problems.file(file, msg);
                None
            }
            Ok(FileContent::Bytes(bytes)) => match c3d {
                Some((spec, to_degrees)) => c3d::read_angles(file, &bytes, spec, to_degrees, self.problems),
                None => parse_csv(file, &bytes, rules, self.problems),
            },
            Ok(FileContent::Columns(cols)) => parse_columns(file, cols, rules, self.problems),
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
                self.problems.column(file, c, format!("missing column (the file has: {})", name_list(&t.headers, 20)));
            }
        }
    }

    /// Columns no part of the manifest uses: one problem each, or one for all of a file's
    /// when there are many (a wide export should not give a problem per column).
    fn report_extra_columns(&mut self) {
        const EACH_UP_TO: usize = 5;
        for (file, t) in &self.tables {
            let Some(t) = t else { continue };
            let extra: Vec<String> =
                t.headers.iter().filter(|h| !t.used.contains(*h) && !t.ignored.contains(*h)).cloned().collect();
            if extra.len() > EACH_UP_TO {
                self.problems.file(
                    file,
                    format!(
                        "{} extra columns: the manifest does not use them (map them, or list them under ignored_columns): {}",
                        extra.len(),
                        name_list(&extra, EACH_UP_TO)
                    ),
                );
                continue;
            }
            for h in extra {
                self.problems.column(
                    file,
                    &h,
                    "extra column: the manifest does not use it (map it, or list it under ignored_columns)",
                );
            }
        }
    }

    /// A stream's time column in seconds (unit and offset applied), if present and free of
    /// bad cells, strictly increasing and at least four samples long.
    fn time_column(&mut self, s: &StreamUse) -> Option<Vec<f64>> {
        let t = self.tables.get(s.file)?.as_ref()?;
        if t.bad.contains(s.time_column) {
            return None;
        }
        let raw = t.columns.get(s.time_column)?;
        let secs: Vec<f64> = raw.iter().map(|x| x * s.time_unit.to_seconds() + s.time_offset_s).collect();
        let mut ok = true;
        for k in 1..secs.len() {
            if !(secs[k] > secs[k - 1]) {
                self.problems.cell(
                    s.file,
                    s.time_column,
                    t.rows[k],
                    format!("time must increase strictly; {} follows {}", raw[k], raw[k - 1]),
                );
                ok = false;
            }
        }
        if secs.len() < 4 {
            self.problems.file(s.file, format!("expected at least 4 rows of data, found {}", secs.len()));
            ok = false;
        }
        ok.then_some(secs)
    }

    /// Resample a stream's columns to the IMU times `target`, scaled to the trial's units;
    /// its gaps are kept (reference), interpolated (short joint gaps) or reported.
    fn resample(&mut self, s: &StreamUse, target: &[f64]) -> Option<Resampled> {
        let own_time = self.time_column(s)?;
        let t = self.tables.get(s.file)?.as_ref()?;
        if s.columns.iter().any(|c| t.bad.contains(c) || !t.columns.contains_key(c)) {
            return None;
        }
        // Allow half an IMU sample of clock offset at either end; beyond it, refuse to extrapolate.
        let tol = 0.5 * (target[1] - target[0]);
        let (first, last) = (own_time[0], own_time[own_time.len() - 1]);
        let (need_first, need_last) = (target[0], target[target.len() - 1]);
        if first > need_first + tol || last < need_last - tol {
            self.problems.column(
                s.file,
                s.time_column,
                format!(
                    "the stream covers {first:.3}–{last:.3} s but the IMU data span {need_first:.3}–{need_last:.3} s; every stream must cover the IMU time span{}",
                    if s.time_offset_s != 0.0 { format!(" (after {}.time_offset_s = {})", s.section, s.time_offset_s) } else { String::new() }
                ),
            );
            return None;
        }
        let same_clock = own_time.len() == target.len() && own_time.iter().zip(target).all(|(a, b)| a == b);
        let rows = t.rows.clone();
        let mut out = BTreeMap::new();
        let mut ok = true;
        for c in &s.columns {
            let y = self.tables[s.file].as_ref()?.columns[c].clone();
            let y = &y;
            let runs = gaps::gap_runs(y);
            if !runs.is_empty() && !self.check_gaps(s, c, y, &runs, &own_time, &rows) {
                ok = false;
                continue;
            }
            let keep_gaps = s.gaps == GapRule::NotScored;
            let values = if same_clock && (runs.is_empty() || keep_gaps) {
                y.clone()
            } else if same_clock {
                // Only the gap samples change: every recorded sample stays exactly as it was.
                let filled = gaps::resample(&own_time, y, &own_time, false);
                y.iter().zip(filled).map(|(v, f)| if v.is_nan() { f } else { *v }).collect()
            } else {
                gaps::resample(&own_time, y, target, keep_gaps)
            };
            if keep_gaps && !runs.is_empty() {
                let unscored = values.iter().filter(|v| v.is_nan()).count();
                self.repairs.push(Repair {
                    location: Location { file: s.file.to_string(), column: Some(c.clone()), ..Default::default() },
                    message: format!(
                        "{} empty or NaN cell(s) in {} gap(s) (rows {}): {unscored} of {} IMU samples ({:.1}%) have no reference and are not scored",
                        runs.iter().map(|(a, b)| b - a + 1).sum::<usize>(),
                        runs.len(),
                        row_list(&runs.iter().map(|(a, _)| rows[*a]).collect::<Vec<_>>()),
                        values.len(),
                        100.0 * unscored as f64 / values.len() as f64,
                    ),
                });
            }
            out.insert(c.clone(), values.into_iter().map(|v| v * s.scale).collect());
        }
        ok.then_some(out)
    }

    /// Whether a column's gaps are acceptable under its stream's rule (reporting those that
    /// are not, and recording the interpolations that will be made).
    fn check_gaps(
        &mut self,
        s: &StreamUse,
        column: &str,
        y: &[f64],
        runs: &[(usize, usize)],
        own_time: &[f64],
        rows: &[usize],
    ) -> bool {
        let finite = y.iter().filter(|v| !v.is_nan()).count();
        if finite < 2 {
            self.problems.column(
                s.file,
                column,
                format!("expected at least 2 values, found {finite} (the rest are gaps)"),
            );
            return false;
        }
        let GapRule::Interpolate { max_gap_s } = s.gaps else {
            if s.gaps == GapRule::Refuse && s.c3d.is_some() {
                // A CSV's gap cells were reported as they were read; a C3D's invalid markers are
                // only known now.
                self.problems.column(
                    s.file,
                    column,
                    format!(
                        "invalid (occluded) markers in {} stretch(es) from frame {} ({})",
                        runs.len(),
                        row_list(&runs.iter().map(|(a, _)| rows[*a]).collect::<Vec<_>>()),
                        s.gap_hint().unwrap_or_default()
                    ),
                );
                return false;
            }
            return true; // NotScored: any gap is fine; Refuse: the cells were already reported
        };
        let mut ok = true;
        let mut filled = Vec::new();
        for &(a, b) in runs {
            let at = format!("rows {}–{}", rows[a], rows[b]);
            if a == 0 || b == y.len() - 1 {
                self.problems.column(
                    s.file,
                    column,
                    format!(
                        "a gap at the {} of the stream ({at}) cannot be interpolated; trim the trial or fill it",
                        if a == 0 { "start" } else { "end" }
                    ),
                );
                ok = false;
                continue;
            }
            let span = own_time[b + 1] - own_time[a - 1];
            if span > max_gap_s {
                self.problems.column(s.file, column, format!(
                    "a gap of {span:.3} s ({at}) is longer than joints.max_gap_s = {max_gap_s} s, the longest interpolated"
                ));
                ok = false;
            } else {
                filled.push(format!("{at} ({span:.3} s)"));
            }
        }
        if ok {
            self.repairs.push(Repair {
                location: Location { file: s.file.to_string(), column: Some(column.to_string()), ..Default::default() },
                message: format!(
                    "{} gap(s) interpolated by cubic spline: {}",
                    filled.len(),
                    filled.iter().take(5).cloned().collect::<Vec<_>>().join(", ")
                        + &if filled.len() > 5 { format!(" and {} more", filled.len() - 5) } else { String::new() }
                ),
            });
        }
        ok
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
