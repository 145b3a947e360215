//! The true sensor parameters and the four calibrations of the trial (SPEC §12).
//!
//! [`SensorSpec`] holds the part-level figures a MEMS datasheet gives (sensitivity and its
//! tolerance, cross-axis sensitivity, zero-rate/zero-g offset, temperature coefficients,
//! g-sensitivity, nonlinearity of the gyroscope scale); [`true_model`] draws one IMU's exact
//! model from them. The trial's calibrations are *fitted*, as a lab makes them: each
//! [`CalibrationPlan`] records calibration sessions from every IMU's true model
//! ([`super::sessions`]) with its equipment's errors and fits them with kftune's own
//! protocols ([`crate::calibration`]):
//!
//! * *simplified* (cal1, cal2): Ferraris with 90° turns on a hand-turned wheel, each stopping
//!   within ±2° of its mark; no velocity-dependent term;
//! * *complex* (cal3, cal4): a rate turntable at ±100…450 deg/s (rate accuracy ±0.01 %), with
//!   a per-axis scale table at the stage rates.
//!
//! Both get their temperature terms from a heat-chamber session with the same equipment.

use std::collections::BTreeMap;

use nalgebra::Matrix3;

use super::sensor::model_units;
use super::sessions::{SessionNoise, SessionSpec, record_session};
use crate::calibration::{
    CALIBRATION_FORMAT_VERSION, CalibrationFile, Fit, FitOptions, GyroscopeModel, ImuCalibration, LinearSensorModel,
    Protocol, Provenance, RateCorrection, Session, fit_session,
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

/// How one protocol of the trial makes its calibration: the sessions it records from each
/// IMU's true sensor and fits (SPEC §15). The sessions' seeds are set per calibration and
/// IMU from the trial seed; the ones here are placeholders.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationPlan {
    /// The file's `protocol` group (`simplified`, `complex`), which the study pools by.
    pub group: String,
    /// The session the model at room temperature is fitted from (ferraris or turntable).
    pub main: SessionSpec,
    /// The heat-chamber session the temperature terms (b₁, M₁) come from (protocol
    /// `temperature`), added by [`crate::calibration::with_temperature_terms`].
    pub temperature: SessionSpec,
    /// The equipment in words, for the provenance.
    pub equipment: String,
}

/// Room temperature of the sessions at one temperature, °C.
const ROOM_C: f64 = 25.0;
/// The heat chamber's plateaus, °C.
const CHAMBER_C: [f64; 3] = [10.0, 25.0, 40.0];

impl CalibrationPlan {
    /// The paper's simplified protocol: six static poses and a 90° turn about each axis on a
    /// hand-turned wheel (about a second per turn), each turn stopping within ±2° of its mark
    /// — so every gyro scale is off by up to 2/88 ≈ 2.3 % (θ/(θ + δ) − 1) — fitted by the
    /// Ferraris closed form; the same wheel in a heat chamber gives the temperature terms.
    /// There is no velocity-dependent term: the scale is fitted at the wheel's rates.
    pub fn simplified(noise: SessionNoise) -> Self {
        let mut main = SessionSpec::new(Protocol::Ferraris, 0);
        main.rotation_angle_deg = 90.0;
        main.hand_turn_error_deg = 2.0;
        main.rotation_s = 1.0;
        main.temperatures_c = vec![ROOM_C];
        main.noise = noise;
        let mut temperature = main.clone();
        temperature.protocol = Protocol::Temperature;
        temperature.temperatures_c = CHAMBER_C.to_vec();
        Self {
            group: "simplified".into(),
            main,
            temperature,
            equipment: "Simplified protocol: six static poses and one 90° turn about each axis on a hand-turned \
                        wheel (about 1 s per turn; each turn stops within ±2° of its mark), at 25 °C; the same \
                        poses and turns in a heat chamber at 10, 25 and 40 °C for the temperature terms."
                .into(),
        }
    }

    /// The paper's complex protocol: six static poses and a rate turntable at ±100…450 deg/s
    /// about each axis (rate accuracy ±0.01 %), fitted with a per-axis scale table at the
    /// stage rates; the turntable in a heat chamber (360° turns, whose angle is off by at most
    /// the same 0.01 %) gives the temperature terms.
    pub fn complex(noise: SessionNoise) -> Self {
        let accuracy = 1e-4;
        let mut main = SessionSpec::new(Protocol::Turntable, 0);
        main.stage_rate_accuracy = accuracy;
        main.temperatures_c = vec![ROOM_C];
        main.noise = noise;
        let mut temperature = SessionSpec::new(Protocol::Temperature, 0);
        temperature.rotation_angle_deg = 360.0;
        temperature.hand_turn_error_deg = 360.0 * accuracy;
        temperature.temperatures_c = CHAMBER_C.to_vec();
        temperature.noise = noise;
        let equipment = format!(
            "Complex protocol: six static poses and a rate turntable (rate accuracy ±{} %) at ±{} deg/s about \
                 each axis, {} s per stage, at 25 °C; 360° turntable turns in a heat chamber at 10, 25 and 40 °C \
                 for the temperature terms.",
            accuracy * 100.0,
            main.stage_rates_deg_s.iter().map(|r| r.to_string()).collect::<Vec<_>>().join(", "),
            main.stage_s
        );
        Self { group: "complex".into(), main, temperature, equipment }
    }
}

/// A calibration of the trial and the sessions it was fitted from.
#[derive(Clone, Debug)]
pub struct FittedCalibration {
    pub file: CalibrationFile,
    /// (directory name `<segment>-<protocol>`, session, how it was recorded), per IMU the
    /// main session then the temperature session.
    pub sessions: Vec<(String, Session, SessionSpec)>,
}

/// Record `plan`'s sessions from every IMU's true model (`sensors`: segment → model) and fit
/// them into the calibration `name` (e.g. `cal1`), seeded from `seed` and the name.
pub fn fit_trial_calibration(
    name: &str,
    plan: &CalibrationPlan,
    sensors: &BTreeMap<String, ImuCalibration>,
    seed: u64,
    fitted_at: &str,
) -> Result<FittedCalibration, String> {
    let mut imus = BTreeMap::new();
    let mut residuals = BTreeMap::new();
    let mut standard_errors = BTreeMap::new();
    let mut sessions = Vec::new();
    let mut method = String::new();
    for (seg, truth) in sensors {
        let mut rng = SeededRng::derived(seed, &["sim", "calibration", name, seg]);
        let mut fit_one = |template: &SessionSpec| -> Result<Fit, String> {
            let spec = SessionSpec { seed: rng.next_u64(), noise_seed: rng.next_u64(), ..template.clone() };
            let mut session = record_session(truth, &spec);
            let dir = format!("{seg}-{}", spec.protocol.name());
            session.name = format!("{name}/{dir}");
            let options = FitOptions {
                imu: seg.clone(),
                group: Some(plan.group.clone()),
                fitted_by: "kftune simulate".into(),
                fitted_at: fitted_at.into(),
                ..FitOptions::default()
            }
            .with_settings(&spec.settings());
            let fit = fit_session(&session, spec.protocol, &options).map_err(|problems| {
                let listed: Vec<String> = problems.iter().map(|p| p.to_string()).collect();
                format!(
                    "{name}, {seg}: the simulated {} session does not fit: {}",
                    spec.protocol.name(),
                    listed.join("; ")
                )
            })?;
            sessions.push((dir, session, spec));
            Ok(fit)
        };
        let mut fit = fit_one(&plan.main)?;
        let temperature = fit_one(&plan.temperature)?;
        let room = plan.main.temperatures_c.first().copied().unwrap_or(ROOM_C);
        crate::calibration::with_temperature_terms(&mut fit, &temperature, Some(room));
        let summaries = |prefix: &str, r: &BTreeMap<String, f64>| -> Vec<(String, f64)> {
            r.iter().filter(|(k, _)| !k.contains('@')).map(|(k, v)| (format!("{seg}.{prefix}{k}"), *v)).collect()
        };
        residuals.extend(summaries("", &fit.file.provenance.residuals));
        residuals.extend(summaries("temperature.", &temperature.file.provenance.residuals));
        standard_errors.extend(fit.file.provenance.standard_errors.clone());
        if method.is_empty() {
            method = format!("{} {}", plan.equipment, fit.file.provenance.method);
        }
        imus.extend(fit.file.imus);
    }
    let provenance = Provenance {
        fitted_by: "kftune simulate (fitted from simulated calibration sessions of the true sensors)".into(),
        fitted_at: fitted_at.into(),
        method,
        residuals,
        notes: Some(format!(
            "Synthetic: every IMU's {} and temperature sessions were recorded by the simulator from its true sensor \
             model (white noise at the trial's densities, 16-bit counts, the equipment errors stated in the method; \
             trial seed {seed}) and fitted by kftune's {} and temperature protocols. Residuals are the fits' own \
             (`<segment>.<kind>.<name>_rms`; `<segment>.temperature.…` for the heat-chamber session); `kftune \
             simulate --calibration-sessions DIR` writes the sessions.",
            plan.main.protocol.name(),
            plan.main.protocol.name()
        )),
        session: Some(format!(
            "{name}/<segment>-{} and {name}/<segment>-temperature (simulated)",
            plan.main.protocol.name()
        )),
        standard_errors,
    };
    Ok(FittedCalibration { file: calibration_file(&plan.group, provenance, imus), sessions })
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
