//! The calibration-file schema (JSON, `format_version` 1) and its self-consistency checks.

use std::collections::BTreeMap;

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::trial::manifest::{AccelerationUnit, AngularRateUnit};

/// The calibration format this version of kftune reads and writes.
pub const CALIBRATION_FORMAT_VERSION: u32 = 1;

/// Largest condition number accepted for a gain matrix: beyond it the matrix is treated as
/// singular (a calibration that throws away an axis).
pub const MAX_GAIN_CONDITION: f64 = 1e8;

/// One calibration: models for every IMU of a trial.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationFile {
    /// Must be [`CALIBRATION_FORMAT_VERSION`].
    pub format_version: u32,
    /// The protocol group the calibration belongs to (`simplified`, `complex`, or any other
    /// label); the statistics can pool calibrations by group.
    pub protocol: String,
    pub units: CalibrationUnits,
    pub provenance: Provenance,
    /// Segment (IMU) name → its models.
    pub imus: BTreeMap<String, ImuCalibration>,
}

/// The units the models are written in.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationUnits {
    /// What `u` is: only `"counts"` is defined.
    pub raw: RawUnit,
    /// Units of the accelerometer model's output (`"m/s2"` or `"g"`).
    pub accelerometer: AccelerationUnit,
    /// Units of the gyroscope model's output before `r` (`"deg/s"` or `"rad/s"`);
    /// `r` itself always works in deg/s.
    pub gyroscope: AngularRateUnit,
    /// Units of `T` and `T₀`: only `"degC"`.
    pub temperature: TemperatureUnit,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum RawUnit {
    #[serde(rename = "counts")]
    Counts,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum TemperatureUnit {
    #[serde(rename = "degC")]
    Celsius,
}

/// Who fitted the calibration, when, how, and how well.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    pub fitted_by: String,
    /// ISO 8601 date or date-time.
    pub fitted_at: String,
    /// The protocol and fitting method in words.
    pub method: String,
    /// Named fit residuals (e.g. `"gyro_rms_deg_s"`), in the units their names state.
    #[serde(default)]
    pub residuals: BTreeMap<String, f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub notes: Option<String>,
    /// The session the calibration was fitted from (file or directory name), when fitted by
    /// `kftune calibrate`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub session: Option<String>,
    /// Standard error of each fitted parameter, named by its path in the file
    /// (`imus.imu.gyroscope.gain[0][0]`), in that parameter's units.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub standard_errors: BTreeMap<String, f64>,
}

/// The models of one IMU.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuCalibration {
    /// T₀, °C.
    pub reference_temperature: f64,
    pub accelerometer: LinearSensorModel,
    pub gyroscope: GyroscopeModel,
}

/// `y = M(T) · (u − b(T))` with `M(T) = M₀ + M₁ (T − T₀)`, `b(T) = b₀ + b₁ (T − T₀)`.
/// Matrices are row-major: `gain[i][j]` multiplies axis j into output axis i.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinearSensorModel {
    /// M₀: output units per count (scale on the diagonal, misalignment off it).
    pub gain: [[f64; 3]; 3],
    /// M₁: change of M per °C.
    #[serde(default = "zero_matrix")]
    pub gain_per_degc: [[f64; 3]; 3],
    /// b₀, counts.
    pub bias: [f64; 3],
    /// b₁, counts per °C.
    #[serde(default)]
    pub bias_per_degc: [f64; 3],
}

/// The gyroscope model: a linear model, g-sensitivity and the rate correction `r`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GyroscopeModel {
    pub gain: [[f64; 3]; 3],
    #[serde(default = "zero_matrix")]
    pub gain_per_degc: [[f64; 3]; 3],
    pub bias: [f64; 3],
    #[serde(default)]
    pub bias_per_degc: [f64; 3],
    /// G: counts per m/s² of acceleration (row-major); zero by default.
    #[serde(default = "zero_matrix")]
    pub g_sensitivity: [[f64; 3]; 3],
    #[serde(default)]
    pub rate_correction: RateCorrection,
}

fn zero_matrix() -> [[f64; 3]; 3] {
    [[0.0; 3]; 3]
}

/// The velocity-dependent gyroscope correction `ω = r(ω′)`, per axis, in deg/s.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum RateCorrection {
    /// `ω = ω′`.
    #[default]
    None,
    /// `ω = c₁ ω′ + c₃ ω′³ + c₅ ω′⁵ + …`; `coefficients[axis] = [c₁, c₃, c₅, …]`; valid
    /// for `|ω′| ≤ valid_range_deg_s` when the file states a range (a fitted one does).
    OddPolynomial {
        coefficients: [Vec<f64>; 3],
        #[serde(default, skip_serializing_if = "Option::is_none")]
        valid_range_deg_s: Option<f64>,
    },
    /// `ω = s₊ ω′` for `ω′ ≥ 0`, `ω = s₋ ω′` otherwise.
    AsymmetricScale { positive: [f64; 3], negative: [f64; 3] },
    /// `ω = s(ω′) · ω′` with `s` interpolated linearly in `rates_deg_s` (strictly increasing)
    /// and held constant beyond its ends; valid for `|ω′| ≤ valid_range_deg_s`.
    Table { rates_deg_s: Vec<f64>, scales: [Vec<f64>; 3], valid_range_deg_s: f64 },
}

impl RateCorrection {
    /// `r` on one axis.
    pub fn apply(&self, axis: usize, w: f64) -> f64 {
        match self {
            RateCorrection::None => w,
            RateCorrection::OddPolynomial { coefficients, .. } => {
                let w2 = w * w;
                let mut power = w;
                let mut acc = 0.0;
                for c in &coefficients[axis] {
                    acc += c * power;
                    power *= w2;
                }
                acc
            }
            RateCorrection::AsymmetricScale { positive, negative } => {
                if w >= 0.0 {
                    positive[axis] * w
                } else {
                    negative[axis] * w
                }
            }
            RateCorrection::Table { rates_deg_s, scales, .. } => table_scale(rates_deg_s, &scales[axis], w) * w,
        }
    }

    /// `r⁻¹` on one axis: the ω′ with `r(ω′) = w` (r is checked to be increasing).
    pub fn invert(&self, axis: usize, w: f64) -> f64 {
        match self {
            RateCorrection::None => w,
            RateCorrection::AsymmetricScale { positive, negative } => {
                if w >= 0.0 {
                    w / positive[axis]
                } else {
                    w / negative[axis]
                }
            }
            _ => {
                // r is increasing; bracket the root, then bisect to full precision.
                let f = |x: f64| self.apply(axis, x) - w;
                let mut half = w.abs().max(1.0);
                while f(-half) > 0.0 || f(half) < 0.0 {
                    half *= 2.0;
                    assert!(half < 1e12, "rate correction is not invertible near {w}");
                }
                let (mut lo, mut hi) = (-half, half);
                for _ in 0..200 {
                    let mid = 0.5 * (lo + hi);
                    if mid == lo || mid == hi {
                        break;
                    }
                    if f(mid) < 0.0 { lo = mid } else { hi = mid }
                }
                0.5 * (lo + hi)
            }
        }
    }

    /// The range of ω′ in which the correction was fitted, if it states one.
    pub fn valid_range_deg_s(&self) -> Option<f64> {
        match self {
            RateCorrection::Table { valid_range_deg_s, .. } => Some(*valid_range_deg_s),
            RateCorrection::OddPolynomial { valid_range_deg_s, .. } => *valid_range_deg_s,
            _ => None,
        }
    }
}

fn table_scale(rates: &[f64], scales: &[f64], w: f64) -> f64 {
    let n = rates.len();
    if w <= rates[0] {
        return scales[0];
    }
    if w >= rates[n - 1] {
        return scales[n - 1];
    }
    let i = rates.partition_point(|&r| r <= w) - 1;
    let u = (w - rates[i]) / (rates[i + 1] - rates[i]);
    scales[i] + u * (scales[i + 1] - scales[i])
}

pub(crate) fn mat(m: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| m[i][j])
}

pub(crate) fn vec3(v: &[f64; 3]) -> Vector3<f64> {
    Vector3::new(v[0], v[1], v[2])
}

/// The 2-norm condition number of a 3×3 matrix (∞ when singular).
pub(crate) fn condition_number(m: &Matrix3<f64>) -> f64 {
    let sv = m.singular_values();
    let (max, min) = (sv.max(), sv.min());
    if min <= 0.0 || !min.is_finite() { f64::INFINITY } else { max / min }
}

impl LinearSensorModel {
    pub(crate) fn gain_at(&self, dt: f64) -> Matrix3<f64> {
        mat(&self.gain) + mat(&self.gain_per_degc) * dt
    }
    pub(crate) fn bias_at(&self, dt: f64) -> Vector3<f64> {
        vec3(&self.bias) + vec3(&self.bias_per_degc) * dt
    }
    pub(crate) fn has_temperature_terms(&self) -> bool {
        self.gain_per_degc.iter().flatten().chain(&self.bias_per_degc).any(|&x| x != 0.0)
    }
}

impl GyroscopeModel {
    pub(crate) fn linear(&self) -> LinearSensorModel {
        LinearSensorModel {
            gain: self.gain,
            gain_per_degc: self.gain_per_degc,
            bias: self.bias,
            bias_per_degc: self.bias_per_degc,
        }
    }
}

impl ImuCalibration {
    /// Whether converting this IMU needs its temperature.
    pub fn needs_temperature(&self) -> bool {
        self.accelerometer.has_temperature_terms() || self.gyroscope.linear().has_temperature_terms()
    }
}

impl CalibrationFile {
    /// Parse a calibration from JSON text; the error names the field and what was expected.
    pub fn from_json(text: &str) -> Result<Self, String> {
        let de = &mut serde_json::Deserializer::from_str(text);
        serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            if path == "." { e.inner().to_string() } else { format!("{path}: {}", e.inner()) }
        })
    }

    /// Parse from an already-parsed JSON value (the REST form).
    pub fn from_value(value: serde_json::Value) -> Result<Self, String> {
        serde_path_to_error::deserialize(value).map_err(|e| {
            let path = e.path().to_string();
            if path == "." { e.inner().to_string() } else { format!("{path}: {}", e.inner()) }
        })
    }

    pub fn to_json_pretty(&self) -> String {
        serde_json::to_string_pretty(self).expect("calibration serialises")
    }

    /// Problems with the file on its own: version, non-finite numbers, singular gains,
    /// malformed or non-invertible rate corrections. Each is `(field path, message)`.
    pub fn check(&self) -> Vec<(String, String)> {
        let mut out = Vec::new();
        if self.format_version != CALIBRATION_FORMAT_VERSION {
            out.push((
                "format_version".into(),
                format!("expected {CALIBRATION_FORMAT_VERSION}, found {}", self.format_version),
            ));
        }
        if self.imus.is_empty() {
            out.push(("imus".into(), "expected at least one IMU".into()));
        }
        for (name, imu) in &self.imus {
            let base = format!("imus.{name}");
            if !imu.reference_temperature.is_finite() {
                out.push((format!("{base}.reference_temperature"), "expected a finite number".into()));
            }
            check_linear(&mut out, &format!("{base}.accelerometer"), &imu.accelerometer);
            check_linear(&mut out, &format!("{base}.gyroscope"), &imu.gyroscope.linear());
            if imu.gyroscope.g_sensitivity.iter().flatten().any(|x| !x.is_finite()) {
                out.push((format!("{base}.gyroscope.g_sensitivity"), "expected finite numbers".into()));
            }
            check_rate(&mut out, &format!("{base}.gyroscope.rate_correction"), &imu.gyroscope.rate_correction);
        }
        out
    }

    /// Whether the gains stay invertible at temperature `t_c` (checked over a trial's range).
    pub fn singular_at(&self, imu: &str, t_c: f64) -> Option<String> {
        let cal = self.imus.get(imu)?;
        let dt = t_c - cal.reference_temperature;
        for (which, model) in [("accelerometer", &cal.accelerometer), ("gyroscope", &cal.gyroscope.linear())] {
            let c = condition_number(&model.gain_at(dt));
            if c > MAX_GAIN_CONDITION {
                return Some(format!(
                    "the {which} gain M(T) is singular at {t_c:.1} °C (condition number {c:.3e} > {MAX_GAIN_CONDITION:.0e})"
                ));
            }
        }
        None
    }
}

fn check_linear(out: &mut Vec<(String, String)>, base: &str, m: &LinearSensorModel) {
    let finite = m.gain.iter().flatten().chain(m.gain_per_degc.iter().flatten()).chain(&m.bias).chain(&m.bias_per_degc);
    if finite.into_iter().any(|x| !x.is_finite()) {
        out.push((base.into(), "expected finite numbers in gain, gain_per_degc, bias and bias_per_degc".into()));
        return;
    }
    let c = condition_number(&mat(&m.gain));
    if c > MAX_GAIN_CONDITION {
        out.push((
            format!("{base}.gain"),
            format!("the gain matrix is singular (condition number {c:.3e} > {MAX_GAIN_CONDITION:.0e}): it would lose an axis"),
        ));
    }
}

fn check_rate(out: &mut Vec<(String, String)>, base: &str, r: &RateCorrection) {
    match r {
        RateCorrection::None => {}
        RateCorrection::OddPolynomial { coefficients, valid_range_deg_s } => {
            if valid_range_deg_s.is_some_and(|r| !(r.is_finite() && r > 0.0)) {
                out.push((format!("{base}.valid_range_deg_s"), "expected a positive number".into()));
            }
            for (axis, c) in coefficients.iter().enumerate() {
                if c.is_empty() || c.iter().any(|x| !x.is_finite()) {
                    out.push((
                        format!("{base}.coefficients[{axis}]"),
                        "expected at least one finite coefficient".into(),
                    ));
                    continue;
                }
                // r must be increasing over its range of use, or it cannot be inverted: over
                // the stated valid range, or ±600 deg/s when none is stated.
                let range = valid_range_deg_s.filter(|r| r.is_finite() && *r > 0.0).unwrap_or(600.0);
                let step = 2.0 * range / 1000.0;
                let increasing = (0..1000).all(|k| {
                    let w = -range + step * k as f64;
                    let (a, b) = (r.apply(axis, w), r.apply(axis, w + step));
                    b > a
                });
                if !increasing {
                    out.push((
                        format!("{base}.coefficients[{axis}]"),
                        format!(
                            "the polynomial must increase over ±{range} deg/s (a rate correction maps rates one to one)"
                        ),
                    ));
                }
            }
        }
        RateCorrection::AsymmetricScale { positive, negative } => {
            for axis in 0..3 {
                if !(positive[axis] > 0.0
                    && negative[axis] > 0.0
                    && positive[axis].is_finite()
                    && negative[axis].is_finite())
                {
                    out.push((base.to_string(), format!("axis {axis}: scales must be finite and positive")));
                }
            }
        }
        RateCorrection::Table { rates_deg_s, scales, valid_range_deg_s } => {
            if rates_deg_s.len() < 2
                || rates_deg_s.windows(2).any(|w| !(w[1] > w[0]))
                || rates_deg_s.iter().any(|x| !x.is_finite())
            {
                out.push((
                    format!("{base}.rates_deg_s"),
                    "expected at least two finite, strictly increasing rates".into(),
                ));
            }
            for (axis, s) in scales.iter().enumerate() {
                if s.len() != rates_deg_s.len() {
                    out.push((
                        format!("{base}.scales[{axis}]"),
                        format!("expected {} scales (one per rate), found {}", rates_deg_s.len(), s.len()),
                    ));
                } else if s.iter().any(|x| !(x.is_finite() && *x > 0.0)) {
                    out.push((format!("{base}.scales[{axis}]"), "expected finite, positive scales".into()));
                }
            }
            if !(valid_range_deg_s.is_finite() && *valid_range_deg_s > 0.0) {
                out.push((format!("{base}.valid_range_deg_s"), "expected a positive number".into()));
            }
        }
    }
}
