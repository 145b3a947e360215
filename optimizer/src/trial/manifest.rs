//! The trial manifest: how a lab describes its own export (SPEC §3).
//!
//! A trial on disk is a directory holding a manifest (`trial.toml` or `trial.json`), CSV
//! files and calibration files. The manifest names the lab's own columns, units and axis
//! signs, so a real export is described rather than rewritten. The same content also travels
//! as one JSON document, [`TrialDocument`], whose `tables` hold the CSV columns inline.
//!
//! These types are the schema only; [`crate::trial::import`] checks them and the data.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::calibration::CalibrationFile;

/// The manifest format this version of kftune reads and writes.
pub const MANIFEST_FORMAT_VERSION: u32 = 1;

/// File names a trial directory's manifest may have, in the order they are looked for.
pub const MANIFEST_FILE_NAMES: [&str; 2] = ["trial.toml", "trial.json"];

/// The whole manifest.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Must be [`MANIFEST_FORMAT_VERSION`].
    pub format_version: u32,
    /// A short name for the trial.
    pub name: String,
    /// Calibration files, relative to the trial directory. A calibration is named by its
    /// file stem (`calibrations/cal1.json` is `cal1`). Required for `raw` IMU data,
    /// forbidden for `physical` data.
    #[serde(default)]
    pub calibrations: Vec<String>,
    #[serde(default)]
    pub metadata: Metadata,
    /// The IMU stream; its time stamps are the trial's common time base.
    pub imu: ImuTable,
    /// One entry per segment (IMU), proximal to distal by convention.
    pub segments: Vec<SegmentSpec>,
    /// The optical reference angles, one column per segment.
    pub reference: AngleTable,
    /// Joint-angle sensors (potentiometers, encoders); optional.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joints: Option<JointTable>,
    /// True segment angles (synthetic trials only), one column per segment; kept for tests.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth: Option<AngleTable>,
}

/// Free-form facts about the recording.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Metadata {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub subject: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed_kmh: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub notes: Option<String>,
}

/// Whether IMU columns hold raw sensor counts or physical units.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImuFormat {
    /// Raw counts, converted to physical units by each of the trial's calibrations.
    Raw,
    /// Already in physical units (see [`ImuTable::acc_unit`] and [`ImuTable::gyr_unit`]).
    Physical,
}

/// Time stamps in a table's time column.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum TimeUnit {
    #[default]
    #[serde(rename = "s")]
    Seconds,
    #[serde(rename = "ms")]
    Milliseconds,
}

impl TimeUnit {
    pub fn to_seconds(self) -> f64 {
        match self {
            TimeUnit::Seconds => 1.0,
            TimeUnit::Milliseconds => 1e-3,
        }
    }
}

/// Acceleration units of physical IMU data.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum AccelerationUnit {
    #[default]
    #[serde(rename = "m/s2")]
    MetresPerSecondSquared,
    #[serde(rename = "g")]
    StandardGravity,
}

impl AccelerationUnit {
    /// Factor to m/s².
    pub fn to_si(self) -> f64 {
        match self {
            AccelerationUnit::MetresPerSecondSquared => 1.0,
            AccelerationUnit::StandardGravity => crate::STANDARD_GRAVITY,
        }
    }
}

/// Angular-rate units of physical IMU data.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum AngularRateUnit {
    #[default]
    #[serde(rename = "deg/s")]
    DegreesPerSecond,
    #[serde(rename = "rad/s")]
    RadiansPerSecond,
}

impl AngularRateUnit {
    /// Factor to deg/s.
    pub fn to_deg_per_s(self) -> f64 {
        match self {
            AngularRateUnit::DegreesPerSecond => 1.0,
            AngularRateUnit::RadiansPerSecond => 180.0 / std::f64::consts::PI,
        }
    }
}

/// Angle units of reference, truth and joint columns.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum AngleUnit {
    #[default]
    #[serde(rename = "deg")]
    Degrees,
    #[serde(rename = "rad")]
    Radians,
}

impl AngleUnit {
    /// Factor to degrees.
    pub fn to_degrees(self) -> f64 {
        match self {
            AngleUnit::Degrees => 1.0,
            AngleUnit::Radians => 180.0 / std::f64::consts::PI,
        }
    }
}

/// The IMU table: one CSV file, one row per sample, all segments side by side.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuTable {
    pub file: String,
    pub time_column: String,
    #[serde(default)]
    pub time_unit: TimeUnit,
    /// The nominal sample rate; it must agree with the time stamps.
    pub sample_rate_hz: f64,
    pub format: ImuFormat,
    /// Units of physical data (default m/s²); only for `physical` data — on raw counts a
    /// unit would be ignored, so import reports it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub acc_unit: Option<AccelerationUnit>,
    /// Units of physical data (default deg/s); only for `physical` data.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gyr_unit: Option<AngularRateUnit>,
    /// How the CSV file is written.
    #[serde(default, skip_serializing_if = "CsvDialect::is_default")]
    pub csv: CsvDialect,
    /// Seconds added to every time stamp of this stream (after `time_unit`).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub time_offset_s: f64,
    /// Repair small clock faults onto the nominal clock; without it any fault is a problem.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clock_repair: Option<ClockRepair>,
    /// Columns of `file` that are deliberately unused (e.g. magnetometer); any other
    /// unused column is reported, since it usually means a mistyped mapping.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub ignored_columns: Vec<String>,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

fn is_false(b: &bool) -> bool {
    !*b
}

/// How a CSV file is written (SPEC §3, real exports): the lab's own dialect, not rewritten.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CsvDialect {
    /// The field delimiter, one ASCII character (`","`, `";"`, `"\t"`).
    #[serde(default = "CsvDialect::default_delimiter")]
    pub delimiter: char,
    /// The decimal separator: `"."` or `","` (decimal commas need another delimiter).
    #[serde(default = "CsvDialect::default_decimal")]
    pub decimal: char,
    /// Lines starting with this prefix (e.g. `"//"` of an MT Manager export) are skipped
    /// wherever they are.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub comment: Option<String>,
    /// Lines skipped at the top of the file before anything else (a preamble).
    #[serde(default)]
    pub skip_lines: usize,
    /// Whether the first (remaining) line names the columns.
    #[serde(default = "CsvDialect::default_header")]
    pub header: bool,
    /// The column names of a file without a header row (`header = false`), in order.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub column_names: Option<Vec<String>>,
}

impl CsvDialect {
    fn default_delimiter() -> char {
        ','
    }
    fn default_decimal() -> char {
        '.'
    }
    fn default_header() -> bool {
        true
    }
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

impl Default for CsvDialect {
    fn default() -> Self {
        Self { delimiter: ',', decimal: '.', comment: None, skip_lines: 0, header: true, column_names: None }
    }
}

/// Limits within which IMU clock faults are repaired onto the nominal clock
/// `t₀ + k/sample_rate_hz` by cubic-spline resampling (and reported); beyond them they are
/// problems.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClockRepair {
    /// Samples missing from the clock in total (a step of 2T drops one).
    #[serde(default)]
    pub max_dropped_samples: usize,
    /// Largest distance of a time stamp from its nominal tick, as a fraction of T.
    #[serde(default = "ClockRepair::default_jitter")]
    pub max_jitter_fraction: f64,
}

impl ClockRepair {
    fn default_jitter() -> f64 {
        0.25
    }
}

/// One segment's IMU: its columns and how its axes map onto the sagittal plane.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegmentSpec {
    /// Segment name: lower-case letters, digits, `_` or `-` (`trunk`, `thigh`, `shank`, `foot`).
    pub name: String,
    /// Accelerometer x, y, z columns.
    pub acc_columns: [String; 3],
    /// Gyroscope x, y, z columns.
    pub gyr_columns: [String; 3],
    /// Sensor temperature in °C, needed by calibrations with temperature terms.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub temperature_column: Option<String>,
    /// The gyroscope axis (with sign) whose rate is dθ/dt, e.g. `"+z"` or `"-y"`.
    pub gyro_axis: SignedAxis,
    /// The accelerometer axis (with sign) reading `+g·cos θ` when the segment is static.
    pub accel_cos_axis: SignedAxis,
    /// The accelerometer axis (with sign) reading `+g·sin θ` when the segment is static.
    pub accel_sin_axis: SignedAxis,
}

/// A table of angles with one column per segment (reference or truth), or (reference only)
/// a C3D file with [`AngleTable::c3d`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AngleTable {
    pub file: String,
    /// Required for a CSV table; a C3D file's time comes from its frame rate.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub time_column: String,
    #[serde(default)]
    pub time_unit: TimeUnit,
    #[serde(default)]
    pub angle_unit: AngleUnit,
    /// Segment name → column name (CSV tables).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub columns: BTreeMap<String, String>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub ignored_columns: Vec<String>,
    #[serde(default, skip_serializing_if = "CsvDialect::is_default")]
    pub csv: CsvDialect,
    /// Seconds added to every time stamp of this stream (after `time_unit`).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub time_offset_s: f64,
    /// Empty or NaN cells (occlusion) are accepted: those samples are not scored. Only for
    /// the reference.
    #[serde(default, skip_serializing_if = "is_false")]
    pub allow_gaps: bool,
    /// `file` is a C3D file, and this says where each segment's angle is in it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub c3d: Option<C3dAngles>,
}

/// The reference angles in a C3D file (SPEC §3): per segment from two or three markers
/// projected on the sagittal plane, or from an angle channel. Frame f (0-based) is at
/// `f / POINT:RATE` seconds (plus the table's `time_offset_s`); a marker with a negative
/// residual (the C3D mark of an invalid point) is a gap.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct C3dAngles {
    /// The lab axes spanning the sagittal plane, `[forward, up]` with signs, e.g.
    /// `["+x", "+z"]`: a segment's angle is atan2(forward, up) of its direction (0° pointing
    /// up, positive tilting forward), unwrapped over time.
    pub plane: [SignedAxis; 2],
    /// Segment name → where its angle is, one entry per segment.
    pub segments: BTreeMap<String, C3dSegmentAngle>,
}

/// Where one segment's angle is in a C3D file: `markers` or `angle` (not both).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct C3dSegmentAngle {
    /// Two marker labels `[a, b]`: the direction from b to a; three `[a, b, c]`: from the
    /// midpoint of b and c (e.g. the lateral and medial knee) to a.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub markers: Vec<String>,
    /// A point label holding angles (e.g. `"RThighAngles"`), in the table's `angle_unit`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub angle: Option<String>,
    /// Which component of `angle` is the sagittal angle, with its sign (`"+x"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub component: Option<SignedAxis>,
    /// Degrees added to the angle (mounting of the markers relative to the IMU's zero).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub offset_deg: f64,
}

/// The joint-sensor table and the joints in it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointTable {
    pub file: String,
    pub time_column: String,
    #[serde(default)]
    pub time_unit: TimeUnit,
    #[serde(default)]
    pub angle_unit: AngleUnit,
    pub sensors: Vec<JointSpec>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub ignored_columns: Vec<String>,
    #[serde(default, skip_serializing_if = "CsvDialect::is_default")]
    pub csv: CsvDialect,
    /// Seconds added to every time stamp of this stream (after `time_unit`).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub time_offset_s: f64,
    /// Gaps (empty or NaN cells) up to this long, in seconds, are interpolated and reported;
    /// longer ones, or any gap without this key, are problems.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_gap_s: Option<f64>,
}

/// One joint sensor: measured angle θe = sign·(θ_proximal − θ_distal) + offset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointSpec {
    /// Joint name (`hip`, `knee`, `ankle`, …).
    pub name: String,
    pub column: String,
    pub proximal: String,
    pub distal: String,
    /// +1 or −1.
    pub sign: f64,
    /// Offset in degrees (after unit conversion of the column).
    #[serde(default)]
    pub offset_deg: f64,
}

/// A sensor axis with a sign: `+x`, `-y`, `z` (= `+z`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct SignedAxis {
    /// 0, 1, 2 for x, y, z.
    pub axis: usize,
    /// True when the sign is negative.
    pub negative: bool,
}

impl SignedAxis {
    pub const fn new(axis: usize, negative: bool) -> Self {
        Self { axis, negative }
    }

    /// +1.0 or −1.0.
    pub fn sign(self) -> f64 {
        if self.negative { -1.0 } else { 1.0 }
    }

    /// The signed component of a 3-vector.
    pub fn pick(self, v: [f64; 3]) -> f64 {
        self.sign() * v[self.axis]
    }
}

impl TryFrom<String> for SignedAxis {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        let t = s.trim();
        let (negative, rest) = match t.as_bytes().first() {
            Some(b'-') => (true, &t[1..]),
            Some(b'+') => (false, &t[1..]),
            _ => (false, t),
        };
        let axis = match rest {
            "x" | "X" => 0,
            "y" | "Y" => 1,
            "z" | "Z" => 2,
            _ => {
                return Err(format!("expected an axis such as \"+x\", \"-y\" or \"z\", found {s:?}"));
            }
        };
        Ok(Self { axis, negative })
    }
}

impl From<SignedAxis> for String {
    fn from(a: SignedAxis) -> String {
        format!("{}{}", if a.negative { '-' } else { '+' }, ["x", "y", "z"][a.axis])
    }
}

impl std::fmt::Display for SignedAxis {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&String::from(*self))
    }
}

/// A whole trial as one JSON document (the REST form of a trial directory).
///
/// `tables` maps each file name the manifest mentions to its columns (column name → cells;
/// a cell that is not a number — `null`, text — is reported like a bad CSV cell);
/// `calibrations` maps each calibration path the manifest lists to its content.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrialDocument {
    pub manifest: serde_json::Value,
    pub tables: BTreeMap<String, BTreeMap<String, Vec<serde_json::Value>>>,
    #[serde(default)]
    pub calibrations: BTreeMap<String, serde_json::Value>,
}

/// A calibration file with the name it is known by (its file stem).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NamedCalibration {
    pub name: String,
    pub file: CalibrationFile,
}
