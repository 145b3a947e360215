//! The true sensor parameters and the four calibrations of the trial (SPEC §12).
//!
//! [`SensorSpec`] holds the part-level figures a MEMS datasheet gives (sensitivity and its
//! tolerance, cross-axis sensitivity, zero-rate/zero-g offset, temperature coefficients,
//! g-sensitivity, nonlinearity of the gyroscope scale); [`true_model`] draws one IMU's exact
//! model from them. A calibration is the true model seen through a protocol's errors,
//! [`CalibrationErrors`]:
//!
//! * *simplified* (six static poses for the accelerometer; 90° turns on a hand-turned wheel
//!   for the gyroscope; a heat chamber for linear temperature terms): the gyroscope scale is
//!   fitted at the wheel's rate in both directions, so it absorbs the mean of the true scale
//!   there but no velocity dependence; its angle reference (a hand-turned 90°) leaves a scale
//!   error of 0.5–2%; offsets and temperature terms are coarse; g-sensitivity is not modelled;
//! * *complex* (turntable at ±100…500 deg/s): the velocity-dependent scale is fitted as a
//!   table at the turntable's rates, and every residual is about an order of magnitude
//!   smaller. The accelerometer is calibrated in six poses by both protocols, so its errors
//!   differ less between them.
//!
//! Every error is drawn with a magnitude in `[min, max]` and a random sign, so the configured
//! maxima are hard bounds (the tests derive their margins from them).

use std::collections::BTreeMap;

use nalgebra::Matrix3;

use super::sensor::model_units;
use crate::calibration::convert::{convert_segment, counts_for};
use crate::calibration::{
    CALIBRATION_FORMAT_VERSION, CalibrationFile, GyroscopeModel, ImuCalibration, LinearSensorModel, Provenance,
    RateCorrection,
};
use crate::numeric::SeededRng;

/// Standard gravity for datasheet units (mg, dps/g).
const G0: f64 = crate::STANDARD_GRAVITY;

/// The reference temperature of every model, °C.
pub const REFERENCE_TEMPERATURE_C: f64 = 25.0;

/// Datasheet-level figures of the IMU part (typical consumer/industrial MEMS, e.g. the
/// MPU-6500/ICM-20600 or BMI160 families, at ±500 deg/s and ±8 g).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorSpec {
    /// Nominal gyroscope sensitivity, counts per deg/s (65.5 at ±500 deg/s).
    pub gyro_counts_per_deg_s: f64,
    /// Sensitivity tolerance, fraction (each axis drawn in ±).
    pub gyro_sensitivity_tolerance: f64,
    /// Cross-axis sensitivity, fraction (each off-diagonal term in ±).
    pub gyro_cross_axis: f64,
    /// Zero-rate offset at 25 °C, deg/s (±).
    pub gyro_offset_deg_s: f64,
    /// Zero-rate offset temperature coefficient, deg/s per °C (±).
    pub gyro_offset_tc_deg_s_per_c: f64,
    /// Sensitivity temperature coefficient, fraction per °C (±).
    pub gyro_sensitivity_tc_per_c: f64,
    /// g-sensitivity (linear acceleration sensitivity), deg/s per g (each term in ±).
    pub gyro_g_sensitivity_deg_s_per_g: f64,
    /// Velocity-dependent scale: s(ω) = 1 + k₁·ω/500 + k₂·(ω/500)²; |k₁| drawn in this range.
    pub gyro_scale_slope: (f64, f64),
    /// |k₂| at most this.
    pub gyro_scale_curvature: f64,
    /// Spacing of the true scale table over ±500 deg/s, deg/s.
    pub gyro_table_step_deg_s: f64,
    /// Nominal accelerometer sensitivity, counts per g (4096 at ±8 g).
    pub accel_counts_per_g: f64,
    pub accel_sensitivity_tolerance: f64,
    pub accel_cross_axis: f64,
    /// Zero-g offset, mg (±).
    pub accel_offset_mg: f64,
    /// Zero-g offset temperature coefficient, mg per °C (±).
    pub accel_offset_tc_mg_per_c: f64,
    pub accel_sensitivity_tc_per_c: f64,
}

impl Default for SensorSpec {
    fn default() -> Self {
        Self {
            gyro_counts_per_deg_s: 65.5,
            gyro_sensitivity_tolerance: 0.02,
            gyro_cross_axis: 0.01,
            gyro_offset_deg_s: 2.0,
            gyro_offset_tc_deg_s_per_c: 0.03,
            gyro_sensitivity_tc_per_c: 3e-4,
            gyro_g_sensitivity_deg_s_per_g: 0.05,
            gyro_scale_slope: (0.003, 0.006),
            gyro_scale_curvature: 0.003,
            gyro_table_step_deg_s: 25.0,
            accel_counts_per_g: 4096.0,
            accel_sensitivity_tolerance: 0.02,
            accel_cross_axis: 0.01,
            accel_offset_mg: 40.0,
            accel_offset_tc_mg_per_c: 0.5,
            accel_sensitivity_tc_per_c: 2e-4,
        }
    }
}

/// A draw with magnitude in `[lo, hi]` and a random sign.
fn signed(rng: &mut SeededRng, lo: f64, hi: f64) -> f64 {
    let m = rng.uniform_in(lo, hi);
    if rng.chance(0.5) { -m } else { m }
}

fn to_rows(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))
}

fn from_rows(m: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| m[i][j])
}

/// The gain matrix (units per count) of a sensor with per-axis sensitivity `counts_per_unit`
/// × (1 + e) and cross-axis coupling `c`: counts = diag(S)(I + C)·x, so M = ((I + C))⁻¹ diag(S)⁻¹.
fn gain_from(rng: &mut SeededRng, counts_per_unit: f64, tolerance: f64, cross: f64) -> Matrix3<f64> {
    let s = Matrix3::from_diagonal(&nalgebra::Vector3::from_fn(|_, _| {
        counts_per_unit * (1.0 + signed(rng, 0.0, tolerance))
    }));
    let c = Matrix3::from_fn(|i, j| if i == j { 1.0 } else { signed(rng, 0.0, cross) });
    (s * c).try_inverse().expect("a near-identity matrix is invertible")
}

/// The true velocity-dependent scale of one axis.
fn scale_profile(k1: f64, k2: f64, w: f64) -> f64 {
    let x = w / 500.0;
    1.0 + k1 * x + k2 * x * x
}

/// Draw one IMU's exact model.
pub fn true_model(spec: &SensorSpec, rng: &mut SeededRng) -> ImuCalibration {
    // Gyroscope.
    let mg = gain_from(rng, spec.gyro_counts_per_deg_s, spec.gyro_sensitivity_tolerance, spec.gyro_cross_axis);
    // M(T) = M₀(1 − tc·ΔT) per output axis: the sensitivity grows by tc per °C.
    let tc_g = nalgebra::Vector3::from_fn(|_, _| signed(rng, 0.0, spec.gyro_sensitivity_tc_per_c));
    let mg1 = -Matrix3::from_diagonal(&tc_g) * mg;
    let bias_g: [f64; 3] =
        std::array::from_fn(|_| signed(rng, 0.0, spec.gyro_offset_deg_s) * spec.gyro_counts_per_deg_s);
    let bias_g1: [f64; 3] =
        std::array::from_fn(|_| signed(rng, 0.0, spec.gyro_offset_tc_deg_s_per_c) * spec.gyro_counts_per_deg_s);
    let g_per_m_s2 = spec.gyro_g_sensitivity_deg_s_per_g * spec.gyro_counts_per_deg_s / G0;
    let g_sens = Matrix3::from_fn(|_, _| signed(rng, 0.0, g_per_m_s2));
    let k: [(f64, f64); 3] = std::array::from_fn(|_| {
        (signed(rng, spec.gyro_scale_slope.0, spec.gyro_scale_slope.1), signed(rng, 0.0, spec.gyro_scale_curvature))
    });
    let steps = (500.0 / spec.gyro_table_step_deg_s).round() as i64;
    let rates: Vec<f64> = (-steps..=steps).map(|i| i as f64 * spec.gyro_table_step_deg_s).collect();
    let scales = std::array::from_fn(|a| rates.iter().map(|&w| scale_profile(k[a].0, k[a].1, w)).collect());
    // Accelerometer.
    let accel_counts_per_m_s2 = spec.accel_counts_per_g / G0;
    let ma = gain_from(rng, accel_counts_per_m_s2, spec.accel_sensitivity_tolerance, spec.accel_cross_axis);
    let tc_a = nalgebra::Vector3::from_fn(|_, _| signed(rng, 0.0, spec.accel_sensitivity_tc_per_c));
    let ma1 = -Matrix3::from_diagonal(&tc_a) * ma;
    let counts_per_mg = spec.accel_counts_per_g / 1000.0;
    let bias_a: [f64; 3] = std::array::from_fn(|_| signed(rng, 0.0, spec.accel_offset_mg) * counts_per_mg);
    let bias_a1: [f64; 3] = std::array::from_fn(|_| signed(rng, 0.0, spec.accel_offset_tc_mg_per_c) * counts_per_mg);
    ImuCalibration {
        reference_temperature: REFERENCE_TEMPERATURE_C,
        accelerometer: LinearSensorModel {
            gain: to_rows(&ma),
            gain_per_degc: to_rows(&ma1),
            bias: bias_a,
            bias_per_degc: bias_a1,
        },
        gyroscope: GyroscopeModel {
            gain: to_rows(&mg),
            gain_per_degc: to_rows(&mg1),
            bias: bias_g,
            bias_per_degc: bias_g1,
            g_sensitivity: to_rows(&g_sens),
            rate_correction: RateCorrection::Table { rates_deg_s: rates, scales, valid_range_deg_s: 500.0 },
        },
    }
}

/// The residual errors a calibration protocol leaves. Scale-type errors are fractions; each
/// `(min, max)` is the range of an error's magnitude (sign random), a single number is the
/// maximum magnitude.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationErrors {
    /// Gyroscope scale error per axis, fraction.
    pub gyro_scale: (f64, f64),
    /// Gyroscope misalignment error (off-diagonal terms of the gain, relative).
    pub gyro_misalignment: f64,
    /// Gyroscope offset error at 25 °C, deg/s.
    pub gyro_bias_deg_s: (f64, f64),
    /// Relative error of the offset temperature coefficient.
    pub gyro_bias_tc_relative: f64,
    /// Relative error of the sensitivity temperature coefficient.
    pub gyro_scale_tc_relative: f64,
    /// Relative error of the g-sensitivity; `None`: not modelled (G = 0).
    pub gyro_g_sensitivity_relative: Option<f64>,
    /// The fitted velocity-dependent correction; `None`: none (a single scale per axis,
    /// fitted at `scale_fit_rate_deg_s` in both directions).
    pub velocity_table: Option<VelocityFit>,
    /// The rate at which a protocol without a velocity term fits its scale, deg/s.
    pub scale_fit_rate_deg_s: f64,
    /// Accelerometer scale error, fraction.
    pub accel_scale: f64,
    pub accel_misalignment: f64,
    /// Accelerometer offset error, mg.
    pub accel_bias_mg: f64,
    /// Relative error of the accelerometer temperature terms (offset and sensitivity).
    pub accel_tc_relative: f64,
}

/// A velocity-dependent scale table fitted at given rates.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VelocityFit {
    /// Turntable rates, deg/s (increasing).
    pub rates_deg_s: Vec<f64>,
    /// Error of each fitted scale, fraction (maximum magnitude).
    pub scale_residual: f64,
}

impl CalibrationErrors {
    /// The simplified protocol (SPEC §12: gyro scale error 0.5–2%, no velocity term, coarse
    /// offsets and temperature terms).
    pub fn simplified() -> Self {
        Self {
            gyro_scale: (0.005, 0.02),
            gyro_misalignment: 0.003,
            gyro_bias_deg_s: (0.02, 0.06),
            gyro_bias_tc_relative: 0.3,
            gyro_scale_tc_relative: 0.3,
            gyro_g_sensitivity_relative: None,
            velocity_table: None,
            scale_fit_rate_deg_s: 150.0,
            accel_scale: 0.003,
            accel_misalignment: 0.002,
            accel_bias_mg: 3.0,
            accel_tc_relative: 0.3,
        }
    }

    /// The complex protocol: a turntable at ±100…500 deg/s, residuals about ten times smaller.
    pub fn complex() -> Self {
        Self {
            gyro_scale: (0.0, 0.001),
            gyro_misalignment: 0.0003,
            gyro_bias_deg_s: (0.0, 0.005),
            gyro_bias_tc_relative: 0.03,
            gyro_scale_tc_relative: 0.03,
            gyro_g_sensitivity_relative: Some(0.1),
            velocity_table: Some(VelocityFit {
                rates_deg_s: vec![-500.0, -400.0, -300.0, -200.0, -100.0, 100.0, 200.0, 300.0, 400.0, 500.0],
                scale_residual: 0.0001,
            }),
            scale_fit_rate_deg_s: 150.0,
            accel_scale: 0.0015,
            accel_misalignment: 0.001,
            accel_bias_mg: 1.5,
            accel_tc_relative: 0.1,
        }
    }
}

/// A linear model's gain seen through a scale error per axis and a misalignment error.
fn perturbed_gain(
    rng: &mut SeededRng,
    gain: &[[f64; 3]; 3],
    scale: (f64, f64),
    misalignment: f64,
    extra: [f64; 3],
) -> Matrix3<f64> {
    let e = Matrix3::from_fn(|i, j| {
        if i == j { (1.0 + signed(rng, scale.0, scale.1)) * extra[i] } else { signed(rng, 0.0, misalignment) }
    });
    e * from_rows(gain)
}

/// One IMU's model under a protocol with `errors`, given its true model.
pub fn calibrated_model(
    truth: &ImuCalibration,
    errors: &CalibrationErrors,
    spec: &SensorSpec,
    rng: &mut SeededRng,
) -> ImuCalibration {
    let tg = &truth.gyroscope;
    let RateCorrection::Table { rates_deg_s, scales, .. } = &tg.rate_correction else {
        panic!("the true gyroscope model has a scale table");
    };
    let true_scale = |axis: usize, w: f64| {
        RateCorrection::Table { rates_deg_s: rates_deg_s.clone(), scales: scales.clone(), valid_range_deg_s: 500.0 }
            .apply(axis, w)
            / w
    };
    // Without a velocity term, the fitted scale is the mean of the true scale at ± the fit rate.
    let (extra, rate_correction) = match &errors.velocity_table {
        None => {
            let w = errors.scale_fit_rate_deg_s;
            (std::array::from_fn(|a| 0.5 * (true_scale(a, w) + true_scale(a, -w))), RateCorrection::None)
        }
        Some(fit) => {
            let table = std::array::from_fn(|a| {
                fit.rates_deg_s
                    .iter()
                    .map(|&w| true_scale(a, w) * (1.0 + signed(rng, 0.0, fit.scale_residual)))
                    .collect()
            });
            (
                [1.0; 3],
                RateCorrection::Table { rates_deg_s: fit.rates_deg_s.clone(), scales: table, valid_range_deg_s: 500.0 },
            )
        }
    };
    let gain = perturbed_gain(rng, &tg.gain, errors.gyro_scale, errors.gyro_misalignment, extra);
    // Temperature terms: the true ones with a relative error.
    let rel = |rng: &mut SeededRng, x: f64, r: f64| x * (1.0 + signed(rng, 0.0, r));
    let gain_tc = {
        let tc = from_rows(&tg.gain_per_degc);
        let f = nalgebra::Vector3::from_fn(|_, _| 1.0 + signed(rng, 0.0, errors.gyro_scale_tc_relative));
        Matrix3::from_diagonal(&f) * tc
    };
    let bias: [f64; 3] = std::array::from_fn(|a| {
        tg.bias[a] + signed(rng, errors.gyro_bias_deg_s.0, errors.gyro_bias_deg_s.1) * spec.gyro_counts_per_deg_s
    });
    let bias_tc: [f64; 3] = std::array::from_fn(|a| rel(rng, tg.bias_per_degc[a], errors.gyro_bias_tc_relative));
    let g_sensitivity = match errors.gyro_g_sensitivity_relative {
        None => [[0.0; 3]; 3],
        Some(r) => std::array::from_fn(|i| std::array::from_fn(|j| rel(rng, tg.g_sensitivity[i][j], r))),
    };
    // Accelerometer.
    let ta = &truth.accelerometer;
    let a_gain = perturbed_gain(rng, &ta.gain, (0.0, errors.accel_scale), errors.accel_misalignment, [1.0; 3]);
    let a_gain_tc = {
        let f = nalgebra::Vector3::from_fn(|_, _| 1.0 + signed(rng, 0.0, errors.accel_tc_relative));
        Matrix3::from_diagonal(&f) * from_rows(&ta.gain_per_degc)
    };
    let counts_per_mg = spec.accel_counts_per_g / 1000.0;
    let a_bias: [f64; 3] = std::array::from_fn(|a| ta.bias[a] + signed(rng, 0.0, errors.accel_bias_mg) * counts_per_mg);
    let a_bias_tc: [f64; 3] = std::array::from_fn(|a| rel(rng, ta.bias_per_degc[a], errors.accel_tc_relative));
    ImuCalibration {
        reference_temperature: truth.reference_temperature,
        accelerometer: LinearSensorModel {
            gain: to_rows(&a_gain),
            gain_per_degc: to_rows(&a_gain_tc),
            bias: a_bias,
            bias_per_degc: a_bias_tc,
        },
        gyroscope: GyroscopeModel {
            gain: to_rows(&gain),
            gain_per_degc: to_rows(&gain_tc),
            bias,
            bias_per_degc: bias_tc,
            g_sensitivity,
            rate_correction,
        },
    }
}

/// A calibration file around per-IMU models.
pub fn calibration_file(
    protocol: &str,
    provenance: Provenance,
    imus: BTreeMap<String, ImuCalibration>,
) -> CalibrationFile {
    CalibrationFile {
        format_version: CALIBRATION_FORMAT_VERSION,
        protocol: protocol.into(),
        units: model_units(),
        provenance,
        imus,
    }
}

/// The residuals a lab would report for `cal`, computed against the true models at the
/// protocol's own conditions (at 25 °C): the gyroscope rate error at ±100…500 deg/s about
/// each axis, the angle error of 90° turns at the fit rate, the offset error at rest, and the
/// accelerometer error in the six gravity poses.
pub fn residuals(
    cal: &CalibrationFile,
    truths: &BTreeMap<String, ImuCalibration>,
    fit_rate: f64,
) -> BTreeMap<String, f64> {
    let exact = calibration_file("exact", Provenance::default(), truths.clone());
    let mut rate_sq = Vec::new();
    let mut turn_sq = Vec::new();
    let mut bias_sq = Vec::new();
    let mut acc_sq = Vec::new();
    let g = 9.81;
    for (name, truth) in truths {
        let imu = &cal.imus[name];
        // Convert one sample of counts with `imu` (temperature at T₀).
        let convert = |ua: [f64; 3], ug: [f64; 3]| {
            let p = convert_segment(cal, imu, &ua.map(|x| vec![x]), &ug.map(|x| vec![x]), None);
            (p.acc.map(|v| v[0]), p.gyr.map(|v| v[0]))
        };
        let t0 = truth.reference_temperature;
        for axis in 0..3 {
            let mut unit = [0.0; 3];
            for sign in [1.0, -1.0] {
                unit[axis] = sign * g;
                // At rest in a gravity pose.
                let (ua, ug) = counts_for(&exact, truth, unit, [0.0; 3], t0);
                let (a, w) = convert(ua, ug);
                acc_sq.extend((0..3).map(|i| (a[i] - unit[i]).powi(2)));
                bias_sq.push(w[axis].powi(2));
                let mut up = [0.0; 3];
                up[(axis + 1) % 3] = g;
                for rate in [100.0, 200.0, 300.0, 400.0, 500.0, fit_rate] {
                    let mut wv = [0.0; 3];
                    wv[axis] = sign * rate;
                    let (ua, ug) = counts_for(&exact, truth, up, wv, t0);
                    let (_, w) = convert(ua, ug);
                    if rate == fit_rate {
                        // A 90° turn at the fit rate: angle error = 90° × relative rate error.
                        turn_sq.push((90.0 * (w[axis] - wv[axis]) / rate).powi(2));
                    } else {
                        rate_sq.push((w[axis] - wv[axis]).powi(2));
                    }
                }
            }
        }
    }
    let rms = |v: &[f64]| (v.iter().sum::<f64>() / v.len() as f64).sqrt();
    let round = |x: f64| (x * 1e6).round() / 1e6;
    BTreeMap::from([
        ("accel_six_pose_rms_m_s2".to_string(), round(rms(&acc_sq))),
        ("gyro_offset_rms_deg_s".to_string(), round(rms(&bias_sq))),
        ("gyro_rate_rms_deg_s_at_100_to_500".to_string(), round(rms(&rate_sq))),
        ("gyro_turn_90_rms_deg".to_string(), round(rms(&turn_sq))),
    ])
}
