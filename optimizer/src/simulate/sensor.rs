//! The true sensors: how each IMU turns what it experiences into raw 16-bit counts.
//!
//! A [`TrueSensor`] is represented *exactly* as a calibration model (an [`ImuCalibration`]
//! of SPEC §4: scale and misalignment, bias, linear temperature terms, g-sensitivity and a
//! velocity-dependent gyroscope scale table), so an exact calibration of the simulated trial
//! exists: the deterministic part of the raw counts is `counts_for(true model, physical, T)`,
//! the inverse of the conversion every calibration uses. On top of it come the stochastic
//! errors the model cannot describe — white noise and bias instability (a first-order
//! Gauss–Markov process) — and the 16-bit output register (rounding, clipping).
//!
//! Signal chain and its timing: the motion is simulated at the internal rate (≥ 1 kHz); the
//! sensor's digital filter is modelled as the mean of the internal samples in a window of one
//! output period *centred* on each output time stamp, a symmetric filter that delays
//! nothing (the optical and potentiometer streams share the trigger, so a delay would be a
//! pure artefact). White noise is generated at the internal rate with the density of the
//! datasheet and averaged the same way, so its output level is density × √(f_out / 2). The
//! sensor model is applied to the window means: the model is affine in the signals apart
//! from the gently curved rate table, whose curvature over one 20 ms window moves the
//! counts by less than 0.1 count. Temperature is read by the on-chip sensor at 0.01 °C
//! resolution and the model is a function of that reading, as in a real calibration.

use nalgebra::Matrix3;

use crate::calibration::convert::counts_for;
use crate::calibration::{CalibrationFile, ImuCalibration};
use crate::numeric::SeededRng;
use crate::trial::{SagittalMapping, SignedAxis};

/// Full scale of the 16-bit output registers.
pub const COUNT_MIN: f64 = -32768.0;
pub const COUNT_MAX: f64 = 32767.0;

/// How the sensor's axes sit on its segment: sensor axis i reads `sign · segment axis`.
/// Always a proper rotation (a signed permutation with determinant +1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Mounting {
    /// For sensor axes x, y, z: the segment axis (0 = x_s, 1 = y_s, 2 = z_s) and whether negated.
    pub axes: [(usize, bool); 3],
}

impl Mounting {
    /// The segment-frame vector `v` in sensor axes.
    pub fn to_sensor(&self, v: [f64; 3]) -> [f64; 3] {
        self.axes.map(|(a, neg)| if neg { -v[a] } else { v[a] })
    }

    /// The sensor axis (with sign) that reads `+segment axis`.
    pub fn sensor_axis_of(&self, segment_axis: usize) -> SignedAxis {
        let (i, (_, neg)) =
            self.axes.iter().enumerate().find(|(_, (a, _))| *a == segment_axis).expect("mounting is a permutation");
        SignedAxis::new(i, *neg)
    }

    /// The manifest mapping this mounting implies: the gyroscope's z_s axis is dθ/dt, the
    /// accelerometer's y_s axis reads g·cos θ and its x_s axis g·sin θ on a static segment.
    pub fn sagittal_mapping(&self) -> SagittalMapping {
        SagittalMapping {
            gyro_axis: self.sensor_axis_of(2),
            accel_cos_axis: self.sensor_axis_of(1),
            accel_sin_axis: self.sensor_axis_of(0),
        }
    }

    /// The rotation matrix from segment to sensor axes.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::from_fn(|i, j| {
            let (a, neg) = self.axes[i];
            if a == j { if neg { -1.0 } else { 1.0 } } else { 0.0 }
        })
    }
}

/// The four mountings (trunk, thigh, shank, foot), all different so that every part of the
/// manifest's axis mapping is exercised.
pub const MOUNTINGS: [Mounting; 4] = [
    // Trunk: x = y_s, y = −x_s, z = z_s → gyro +z, cos +x, sin −y.
    Mounting { axes: [(1, false), (0, true), (2, false)] },
    // Thigh: aligned with the segment → gyro +z, cos +y, sin +x.
    Mounting { axes: [(0, false), (1, false), (2, false)] },
    // Shank: x = z_s, y = y_s, z = −x_s → gyro +x, cos +y, sin −z.
    Mounting { axes: [(2, false), (1, false), (0, true)] },
    // Foot (on the dorsum, z up the shin): x = x_s, y = −z_s, z = y_s → gyro −y, cos +z, sin +x.
    Mounting { axes: [(0, false), (2, true), (1, false)] },
];

/// The stochastic errors of one sensor type, in physical units.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseModel {
    /// White-noise density, units/√Hz (deg/s/√Hz or m/s²/√Hz).
    pub density: f64,
    /// Bias instability: standard deviation of the Gauss–Markov bias, units.
    pub bias_sd: f64,
    /// Its correlation time, s.
    pub bias_correlation_s: f64,
}

/// Self-heating of the sensor: `T(t) = start + rise · (1 − e^{−t/τ})`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Heating {
    pub start_c: f64,
    /// Final rise above the start, °C.
    pub rise_c: f64,
    pub time_constant_s: f64,
}

impl Heating {
    /// The on-chip temperature reading at `t` (0.01 °C resolution), °C.
    pub fn reading_c(&self, t: f64) -> f64 {
        let true_c = self.start_c + self.rise_c * (1.0 - (-t / self.time_constant_s).exp());
        (true_c * 100.0).round() / 100.0
    }
}

/// One IMU as it really is.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrueSensor {
    pub segment: String,
    pub mounting: Mounting,
    /// The exact deterministic model (counts ↔ physical), in the calibration schema.
    pub model: ImuCalibration,
    /// Nominal sensitivities, counts per unit (for expressing noise in counts).
    pub gyro_counts_per_deg_s: f64,
    pub accel_counts_per_m_s2: f64,
    pub gyro_noise: NoiseModel,
    pub accel_noise: NoiseModel,
    pub heating: Heating,
}

/// A sensor's output at the IMU rate.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SensorOutput {
    /// Accelerometer counts x, y, z (integers).
    pub acc_counts: [Vec<f64>; 3],
    /// Gyroscope counts x, y, z (integers).
    pub gyr_counts: [Vec<f64>; 3],
    /// Temperature readings, °C.
    pub temperature_c: Vec<f64>,
    /// Output samples in which some axis hit the end of the 16-bit range.
    pub clipped_samples: usize,
}

/// Window-mean physical signals in sensor axes at the IMU rate (what the model is applied
/// to), plus the window-mean white noise in counts.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SensorInput {
    /// Specific force, m/s², sensor axes.
    pub acc: [Vec<f64>; 3],
    /// Angular rate, deg/s, sensor axes.
    pub gyr: [Vec<f64>; 3],
    /// Window-mean white noise, counts.
    pub acc_noise: [Vec<f64>; 3],
    pub gyr_noise: [Vec<f64>; 3],
}

/// The calibration file wrapper `counts_for` needs for units (the units of every simulated
/// model: m/s², deg/s).
pub fn model_units() -> crate::calibration::CalibrationUnits {
    crate::calibration::fit::fitted_units()
}

/// A first-order Gauss–Markov process sampled exactly at step `dt`, started in its
/// stationary distribution.
pub fn gauss_markov(rng: &mut SeededRng, n: usize, dt: f64, sd: f64, tau: f64) -> Vec<f64> {
    let phi = (-dt / tau).exp();
    let drive = sd * (1.0 - phi * phi).sqrt();
    let mut x = sd * rng.normal();
    (0..n)
        .map(|_| {
            let out = x;
            x = phi * x + drive * rng.normal();
            out
        })
        .collect()
}

impl TrueSensor {
    /// The standard deviation of the white noise per internal sample, counts:
    /// density × √(internal bandwidth) × sensitivity.
    pub fn white_noise_counts(&self, internal_rate_hz: f64) -> (f64, f64) {
        let bw = (internal_rate_hz / 2.0).sqrt();
        (
            self.accel_noise.density * bw * self.accel_counts_per_m_s2,
            self.gyro_noise.density * bw * self.gyro_counts_per_deg_s,
        )
    }

    /// The raw output at the IMU times `times_s` (step `dt`) for the given window means.
    /// `noise` switches white noise and bias instability on; `seed` derives this sensor's
    /// streams.
    pub fn output(&self, input: &SensorInput, times_s: &[f64], dt: f64, noise: bool, seed: u64) -> SensorOutput {
        let n = times_s.len();
        let cal = CalibrationFile {
            format_version: crate::calibration::CALIBRATION_FORMAT_VERSION,
            protocol: "true".into(),
            units: model_units(),
            provenance: Default::default(),
            imus: Default::default(),
        };
        let walk = |kind: &str, axis: usize, m: &NoiseModel, counts_per_unit: f64| -> Vec<f64> {
            if !noise {
                return vec![0.0; n];
            }
            let label = format!("{kind}_bias_instability_{}", ["x", "y", "z"][axis]);
            let mut rng = SeededRng::derived(seed, &["sim", "imu", &self.segment, &label]);
            gauss_markov(&mut rng, n, dt, m.bias_sd * counts_per_unit, m.bias_correlation_s)
        };
        let acc_walk: [Vec<f64>; 3] =
            std::array::from_fn(|a| walk("accel", a, &self.accel_noise, self.accel_counts_per_m_s2));
        let gyr_walk: [Vec<f64>; 3] =
            std::array::from_fn(|a| walk("gyro", a, &self.gyro_noise, self.gyro_counts_per_deg_s));
        let mut out = SensorOutput {
            acc_counts: std::array::from_fn(|_| Vec::with_capacity(n)),
            gyr_counts: std::array::from_fn(|_| Vec::with_capacity(n)),
            temperature_c: Vec::with_capacity(n),
            clipped_samples: 0,
        };
        for (k, &t) in times_s.iter().enumerate() {
            let temp = self.heating.reading_c(t);
            let acc = std::array::from_fn(|a| input.acc[a][k]);
            let gyr = std::array::from_fn(|a| input.gyr[a][k]);
            let (ua, ug) = counts_for(&cal, &self.model, acc, gyr, temp);
            let mut clipped = false;
            let mut quantise = |x: f64| {
                let q = x.round();
                if !(COUNT_MIN..=COUNT_MAX).contains(&q) {
                    clipped = true;
                }
                q.clamp(COUNT_MIN, COUNT_MAX)
            };
            for a in 0..3 {
                let noise_a = if noise { input.acc_noise[a][k] + acc_walk[a][k] } else { 0.0 };
                let noise_g = if noise { input.gyr_noise[a][k] + gyr_walk[a][k] } else { 0.0 };
                out.acc_counts[a].push(quantise(ua[a] + noise_a));
                out.gyr_counts[a].push(quantise(ug[a] + noise_g));
            }
            if clipped {
                out.clipped_samples += 1;
            }
            out.temperature_c.push(temp);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mountings_are_proper_rotations_with_distinct_mappings() {
        for m in MOUNTINGS {
            assert!((m.matrix().determinant() - 1.0).abs() < 1e-12);
        }
        let maps: Vec<_> = MOUNTINGS.iter().map(|m| m.sagittal_mapping()).collect();
        for i in 0..4 {
            for j in i + 1..4 {
                assert_ne!(maps[i], maps[j]);
            }
        }
        let trunk = maps[0];
        assert_eq!(
            (trunk.gyro_axis.to_string(), trunk.accel_cos_axis.to_string(), trunk.accel_sin_axis.to_string()),
            ("+z".into(), "+x".into(), "-y".into())
        );
    }

    #[test]
    fn the_mapping_picks_the_segment_components_back() {
        for m in MOUNTINGS {
            let v = [0.3, -0.7, 1.9];
            let s = m.to_sensor(v);
            let map = m.sagittal_mapping();
            assert_eq!(map.accel_sin_axis.pick(s), v[0]);
            assert_eq!(map.accel_cos_axis.pick(s), v[1]);
            assert_eq!(map.gyro_axis.pick(s), v[2]);
        }
    }

    #[test]
    fn gauss_markov_has_its_stationary_spread() {
        let mut rng = SeededRng::new(1, 2);
        let x = gauss_markov(&mut rng, 200_000, 0.02, 2.0, 0.5);
        let var = x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64;
        assert!((var.sqrt() - 2.0).abs() < 0.1, "{}", var.sqrt());
    }
}
