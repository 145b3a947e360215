//! The trial model (SPEC §3): one walking recording, every stream on the IMU's time base.
//!
//! [`manifest`] is the on-disk schema a lab writes; [`import`] reads a directory or a
//! [`manifest::TrialDocument`], checks everything and returns a [`Trial`] or *all* the
//! [`Problem`]s it found; [`write`] writes a trial directory (the simulator uses it).

mod c3d;
mod clock;
mod dialect;
mod gaps;
pub mod import;
pub mod manifest;
pub mod problems;
mod schema;
mod tables;
pub mod write;

use serde::{Deserialize, Serialize};

pub use manifest::{ImuFormat, Manifest, Metadata, NamedCalibration, SignedAxis};
pub use problems::{Location, Problem, Problems};

/// One imported trial. All vectors have `time_s.len()` samples.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Trial {
    pub name: String,
    pub metadata: Metadata,
    /// The nominal IMU sample rate (checked against `time_s` on import).
    pub sample_rate_hz: f64,
    /// IMU time stamps in seconds: the common time base of every stream below.
    pub time_s: Vec<f64>,
    pub imu_format: ImuFormat,
    pub segments: Vec<SegmentRecording>,
    pub joints: Vec<JointRecording>,
    /// The calibrations carried by the trial (empty for physical IMU data).
    pub calibrations: Vec<NamedCalibration>,
    /// What import repaired (clock faults, gaps), as `kftune validate` reports it.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub repairs: Vec<Repair>,
}

/// One repair import made to the recorded data (a clock put onto its nominal ticks, a
/// joint-sensor gap interpolated, reference gaps left unscored): where, and what was done.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Repair {
    #[serde(flatten)]
    pub location: Location,
    pub message: String,
}

impl std::fmt::Display for Repair {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        Problem { location: self.location.clone(), message: self.message.clone() }.fmt(f)
    }
}

/// Serde for series that may hold NaN (reference gaps): NaN is written as `null`, which JSON
/// has instead of NaN, and read back as NaN.
mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(v.iter().map(|x| (!x.is_nan()).then_some(*x)))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        let v: Vec<Option<f64>> = Vec::deserialize(d)?;
        Ok(v.into_iter().map(|x| x.unwrap_or(f64::NAN)).collect())
    }
}

/// How a segment's IMU axes map onto the sagittal plane (see [`manifest::SegmentSpec`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SagittalMapping {
    pub gyro_axis: SignedAxis,
    pub accel_cos_axis: SignedAxis,
    pub accel_sin_axis: SignedAxis,
}

/// One segment's recorded signals.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SegmentRecording {
    pub name: String,
    pub mapping: SagittalMapping,
    /// Accelerometer x, y, z: raw counts, or m/s² for physical trials.
    pub acc: [Vec<f64>; 3],
    /// Gyroscope x, y, z: raw counts, or deg/s for physical trials.
    pub gyr: [Vec<f64>; 3],
    /// Sensor temperature, °C.
    pub temperature_c: Option<Vec<f64>>,
    /// Optical reference absolute angle, degrees, resampled to the IMU clock; NaN where the
    /// reference has a gap (those samples are not scored).
    #[serde(with = "nan_as_null")]
    pub reference_deg: Vec<f64>,
    /// True absolute angle (synthetic trials), degrees.
    pub truth_deg: Option<Vec<f64>>,
}

/// One joint sensor, resampled to the IMU clock.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct JointRecording {
    pub name: String,
    /// Index into [`Trial::segments`].
    pub proximal: usize,
    /// Index into [`Trial::segments`].
    pub distal: usize,
    pub sign: f64,
    pub offset_deg: f64,
    /// Measured relative angle, degrees.
    pub angle_deg: Vec<f64>,
}

/// One segment's IMU signals in physical units, as a calibration (or the recording itself)
/// gives them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PhysicalImu {
    /// Acceleration x, y, z in m/s² (specific force).
    pub acc: [Vec<f64>; 3],
    /// Angular rate x, y, z in deg/s.
    pub gyr: [Vec<f64>; 3],
}

/// The name a physical trial's single, implicit "calibration" is known by.
pub const AS_RECORDED: &str = "as-recorded";

impl Trial {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.time_s.len()
    }

    pub fn is_empty(&self) -> bool {
        self.time_s.is_empty()
    }

    /// Duration from the first to the last sample, seconds.
    pub fn duration_s(&self) -> f64 {
        match (self.time_s.first(), self.time_s.last()) {
            (Some(a), Some(b)) => b - a,
            _ => 0.0,
        }
    }

    /// The sample period implied by the nominal rate, seconds.
    pub fn dt(&self) -> f64 {
        1.0 / self.sample_rate_hz
    }

    pub fn segment_index(&self, name: &str) -> Option<usize> {
        self.segments.iter().position(|s| s.name == name)
    }

    /// The names under which the trial's IMU data can be analysed: its calibrations, or
    /// [`AS_RECORDED`] for a physical trial.
    pub fn calibration_names(&self) -> Vec<String> {
        match self.imu_format {
            ImuFormat::Physical => vec![AS_RECORDED.to_string()],
            ImuFormat::Raw => self.calibrations.iter().map(|c| c.name.clone()).collect(),
        }
    }

    pub fn calibration(&self, name: &str) -> Option<&NamedCalibration> {
        self.calibrations.iter().find(|c| c.name == name)
    }

    /// The IMU signals of a physical trial, unchanged (None for raw trials).
    pub fn physical_as_recorded(&self) -> Option<Vec<PhysicalImu>> {
        (self.imu_format == ImuFormat::Physical)
            .then(|| self.segments.iter().map(|s| PhysicalImu { acc: s.acc.clone(), gyr: s.gyr.clone() }).collect())
    }
}
