//! The Ferraris protocol (Ferraris et al. 1995, as imucal implements it): six static poses
//! (±x, ±y, ±z along gravity) and one rotation of a stated angle about each axis.
//!
//! Closed form, equation by equation as in imucal's `FerrarisCalibration.compute`, so that the
//! fitted model converts a session to imucal's physical values (the regression pair in
//! `tests/calibration_real.rs`):
//!
//! * accelerometer: with `U₊`, `U₋` the 3×3 matrices whose columns are the mean counts of the
//!   `+axis` and `−axis` poses, `b_a = diag(U₊ + U₋)/2` and `K_a R_a = (U₊ − U₋)/(2g)`, so
//!   `M_a = (K_a R_a)⁻¹ = 2g (U₊ − U₋)⁻¹`;
//! * gyroscope: `b_g` is the mean of every static sample; the g-sensitivity
//!   `G = (V₊ − V₋)/(2g)` from the poses' mean gyro counts; with `W` the matrix whose column i
//!   is the rotation about axis i's integral `Σ (u_g − G a − b_g) / f_s` (a from the fitted
//!   accelerometer, a rectangle-rule sum as imucal's), `K_g R_g = W / angle`, so
//!   `M_g = angle · W⁻¹`.
//!
//! The fit only needs per-section sums ([`FerrarisStats`]), which is also how the standard
//! errors are found: each sum's sampling error (white noise, from the static spreads) is
//! propagated through the closed form by central differences ([`super::fit::propagate`]).

use std::collections::BTreeMap;

use nalgebra::{Matrix3, Vector3};

use super::fit::{FitOptions, ImuFit, Parts, propagate};
use super::session::{Part, Session};
use super::{GyroscopeModel, ImuCalibration, LinearSensorModel, RateCorrection};

/// What the closed form needs from a session: per pose (imucal's order x_p, x_a, y_p, y_a,
/// z_p, z_a) the mean counts and the number of samples; per rotation axis the summed counts.
#[derive(Clone, Debug, PartialEq)]
pub struct FerrarisStats {
    pub pose_acc: [Vector3<f64>; 6],
    pub pose_gyr: [Vector3<f64>; 6],
    pub pose_samples: [usize; 6],
    /// Σ u_a and Σ u_g over each rotation, and its sample count.
    pub rot_acc_sum: [Vector3<f64>; 3],
    pub rot_gyr_sum: [Vector3<f64>; 3],
    pub rot_samples: [usize; 3],
}

/// The fitted linear models (accelerometer in m/s² per count, gyroscope in deg/s per count,
/// G in counts per m/s²).
#[derive(Clone, Debug, PartialEq)]
pub struct FerrarisModel {
    pub acc_gain: Matrix3<f64>,
    pub acc_bias: Vector3<f64>,
    pub gyr_gain: Matrix3<f64>,
    pub gyr_bias: Vector3<f64>,
    pub g_sensitivity: Matrix3<f64>,
}

/// What the six static poses alone give: accelerometer gain and bias, gyroscope bias and
/// g-sensitivity (imucal's equations 19–23 and 9).
#[derive(Clone, Debug, PartialEq)]
pub struct StaticModel {
    pub acc_gain: Matrix3<f64>,
    pub acc_bias: Vector3<f64>,
    pub gyr_bias: Vector3<f64>,
    pub g_sensitivity: Matrix3<f64>,
}

/// The static half of the closed form; `None` when the poses do not span the axes.
pub fn solve_static(
    pose_acc: &[Vector3<f64>; 6],
    pose_gyr: &[Vector3<f64>; 6],
    pose_samples: &[usize; 6],
    gravity: f64,
) -> Option<StaticModel> {
    let plus = Matrix3::from_columns(&[pose_acc[0], pose_acc[2], pose_acc[4]]);
    let minus = Matrix3::from_columns(&[pose_acc[1], pose_acc[3], pose_acc[5]]);
    let sum = plus + minus;
    let acc_bias = Vector3::from_fn(|i, _| sum[(i, i)] / 2.0);
    let acc_gain = ((plus - minus) / (2.0 * gravity)).try_inverse()?;
    let total: usize = pose_samples.iter().sum();
    let gyr_bias = pose_gyr.iter().zip(pose_samples).map(|(m, &n)| m * n as f64).sum::<Vector3<f64>>() / total as f64;
    let g_plus = Matrix3::from_columns(&[pose_gyr[0], pose_gyr[2], pose_gyr[4]]);
    let g_minus = Matrix3::from_columns(&[pose_gyr[1], pose_gyr[3], pose_gyr[5]]);
    let g_sensitivity = (g_plus - g_minus) / (2.0 * gravity);
    Some(StaticModel { acc_gain, acc_bias, gyr_bias, g_sensitivity })
}

impl StaticModel {
    /// The gyro counts of a stretch with summed counts `acc_sum`, `gyr_sum` over `n`
    /// samples, less bias and g-sensitivity: `Σ (u_g − G a − b_g)`.
    pub fn corrected_gyro_sum(&self, acc_sum: &Vector3<f64>, gyr_sum: &Vector3<f64>, n: usize) -> Vector3<f64> {
        let n = n as f64;
        let acc = self.acc_gain * (acc_sum - self.acc_bias * n);
        gyr_sum - self.g_sensitivity * acc - self.gyr_bias * n
    }
}

/// The closed form. `None` when a matrix to invert is singular (poses or rotations that do
/// not span the axes; the session checks name that before).
pub fn solve(s: &FerrarisStats, gravity: f64, angle_deg: f64, sample_rate_hz: f64) -> Option<FerrarisModel> {
    let st = solve_static(&s.pose_acc, &s.pose_gyr, &s.pose_samples, gravity)?;
    let w = Matrix3::from_fn(|i, axis| {
        st.corrected_gyro_sum(&s.rot_acc_sum[axis], &s.rot_gyr_sum[axis], s.rot_samples[axis])[i] / sample_rate_hz
    });
    let gyr_gain = (w / angle_deg).try_inverse()?;
    Some(FerrarisModel {
        acc_gain: st.acc_gain,
        acc_bias: st.acc_bias,
        gyr_gain,
        gyr_bias: st.gyr_bias,
        g_sensitivity: st.g_sensitivity,
    })
}

impl FerrarisStats {
    /// The statistics as one vector (for propagating their errors) and back.
    pub fn to_vec(&self) -> Vec<f64> {
        let mut v = Vec::with_capacity(54);
        for p in 0..6 {
            v.extend(self.pose_acc[p].iter());
            v.extend(self.pose_gyr[p].iter());
        }
        for a in 0..3 {
            v.extend(self.rot_acc_sum[a].iter());
            v.extend(self.rot_gyr_sum[a].iter());
        }
        v
    }

    pub fn with_vec(&self, v: &[f64]) -> Self {
        let mut out = self.clone();
        let at = |k: usize| Vector3::new(v[k], v[k + 1], v[k + 2]);
        for p in 0..6 {
            out.pose_acc[p] = at(6 * p);
            out.pose_gyr[p] = at(6 * p + 3);
        }
        for a in 0..3 {
            out.rot_acc_sum[a] = at(36 + 6 * a);
            out.rot_gyr_sum[a] = at(36 + 6 * a + 3);
        }
        out
    }
}

impl FerrarisModel {
    /// The parameters in the calibration file's order, with their names there (relative
    /// to the IMU's entry).
    pub fn named(&self) -> Vec<(String, f64)> {
        let mut out = Vec::new();
        let mut mat = |name: &str, m: &Matrix3<f64>| {
            for i in 0..3 {
                for j in 0..3 {
                    out.push((format!("{name}[{i}][{j}]"), m[(i, j)]));
                }
            }
        };
        mat("accelerometer.gain", &self.acc_gain);
        mat("gyroscope.gain", &self.gyr_gain);
        mat("gyroscope.g_sensitivity", &self.g_sensitivity);
        for (name, b) in [("accelerometer.bias", &self.acc_bias), ("gyroscope.bias", &self.gyr_bias)] {
            for i in 0..3 {
                out.push((format!("{name}[{i}]"), b[i]));
            }
        }
        out
    }
}

/// Gather the closed form's statistics from a session's labelled parts: a label's samples
/// are all of its sections together (imucal groups rows by label). With them, the standard
/// error of each statistic under white noise: a mean's is the spread over √n, a rotation
/// sum's the static spread times √n.
pub(crate) fn gather(session: &Session, parts: &Parts) -> (FerrarisStats, Vec<f64>) {
    let pooled =
        |ranges: &[std::ops::Range<usize>]| -> (Vector3<f64>, Vector3<f64>, usize, Vector3<f64>, Vector3<f64>) {
            let n: usize = ranges.iter().map(|r| r.len()).sum();
            let mut sa = Vector3::zeros();
            let mut sg = Vector3::zeros();
            for r in ranges {
                for k in r.clone() {
                    sa += Vector3::new(session.acc[0][k], session.acc[1][k], session.acc[2][k]);
                    sg += Vector3::new(session.gyr[0][k], session.gyr[1][k], session.gyr[2][k]);
                }
            }
            let (ma, mg) = (sa / n as f64, sg / n as f64);
            let mut va = Vector3::zeros();
            let mut vg = Vector3::zeros();
            for r in ranges {
                for k in r.clone() {
                    va += (Vector3::new(session.acc[0][k], session.acc[1][k], session.acc[2][k]) - ma).map(|x| x * x);
                    vg += (Vector3::new(session.gyr[0][k], session.gyr[1][k], session.gyr[2][k]) - mg).map(|x| x * x);
                }
            }
            let d = (n as f64 - 1.0).max(1.0);
            (sa, sg, n, (va / d).map(f64::sqrt), (vg / d).map(f64::sqrt))
        };
    let mut stats = FerrarisStats {
        pose_acc: [Vector3::zeros(); 6],
        pose_gyr: [Vector3::zeros(); 6],
        pose_samples: [0; 6],
        rot_acc_sum: [Vector3::zeros(); 3],
        rot_gyr_sum: [Vector3::zeros(); 3],
        rot_samples: [0; 3],
    };
    let mut sd = vec![0.0; 54];
    let mut static_acc_sd = Vector3::zeros();
    let mut static_gyr_sd = Vector3::zeros();
    for p in 0..6 {
        let (axis, positive) = (p / 2, p % 2 == 0);
        let ranges = parts.ranges(|q| *q == Part::Pose { axis, positive });
        let (sa, sg, n, da, dg) = pooled(&ranges);
        stats.pose_acc[p] = sa / n as f64;
        stats.pose_gyr[p] = sg / n as f64;
        stats.pose_samples[p] = n;
        let rn = (n as f64).sqrt();
        for i in 0..3 {
            sd[6 * p + i] = da[i] / rn;
            sd[6 * p + 3 + i] = dg[i] / rn;
        }
        static_acc_sd += da / 6.0;
        static_gyr_sd += dg / 6.0;
    }
    for axis in 0..3 {
        let ranges = parts.ranges(|q| *q == Part::Rotation { axis });
        let (sa, sg, n, _, _) = pooled(&ranges);
        stats.rot_acc_sum[axis] = sa;
        stats.rot_gyr_sum[axis] = sg;
        stats.rot_samples[axis] = n;
        let rn = (n as f64).sqrt();
        for i in 0..3 {
            sd[36 + 6 * axis + i] = static_acc_sd[i] * rn;
            sd[36 + 6 * axis + 3 + i] = static_gyr_sd[i] * rn;
        }
    }
    (stats, sd)
}

/// The linear models as a calibration-file entry (no temperature terms, no rate correction).
pub(crate) fn to_imu(m: &FerrarisModel, reference_temperature_c: f64) -> ImuCalibration {
    let rows = |x: &Matrix3<f64>| -> [[f64; 3]; 3] { std::array::from_fn(|i| std::array::from_fn(|j| x[(i, j)])) };
    ImuCalibration {
        reference_temperature: reference_temperature_c,
        accelerometer: LinearSensorModel {
            gain: rows(&m.acc_gain),
            gain_per_degc: [[0.0; 3]; 3],
            bias: m.acc_bias.into(),
            bias_per_degc: [0.0; 3],
        },
        gyroscope: GyroscopeModel {
            gain: rows(&m.gyr_gain),
            gain_per_degc: [[0.0; 3]; 3],
            bias: m.gyr_bias.into(),
            bias_per_degc: [0.0; 3],
            g_sensitivity: rows(&m.g_sensitivity),
            rate_correction: RateCorrection::None,
        },
    }
}

/// Fit the Ferraris protocol to a checked session.
pub(crate) fn fit(session: &Session, parts: &Parts, o: &FitOptions) -> Result<ImuFit, String> {
    let (stats, sd) = gather(session, parts);
    let fs = session.sample_rate_hz;
    let model = solve(&stats, o.gravity_m_s2, o.rotation_angle_deg, fs)
        .ok_or("the poses or rotations do not span the three axes (a matrix of the closed form is singular)")?;
    let values = |x: &[f64]| {
        solve(&stats.with_vec(x), o.gravity_m_s2, o.rotation_angle_deg, fs)
            .map(|m| m.named().into_iter().map(|(_, v)| v).collect::<Vec<f64>>())
    };
    let errors = propagate(values, &stats.to_vec(), &sd).unwrap_or_default();
    let standard_errors = model.named().into_iter().map(|(k, _)| k).zip(errors).collect();
    Ok(ImuFit {
        model: to_imu(&model, o.reference_temperature_c),
        standard_errors,
        residuals: BTreeMap::new(),
        method: format!(
            "Ferraris protocol (imucal's closed form): six static poses for accelerometer gain, misalignment and \
             bias, gyroscope bias and g-sensitivity; one rotation of {}° about each axis for gyroscope gain and \
             misalignment (rectangle-rule integral); g = {} m/s². Standard errors: white-noise sampling error of \
             each section's mean or sum, propagated by the delta method.",
            o.rotation_angle_deg, o.gravity_m_s2
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Statistics an exact sensor (`a = M_a(u − b_a)`, `ω = M_g(u − b_g − G a)`) produces.
    fn exact_stats(model: &FerrarisModel, g: f64, angle: f64, fs: f64) -> FerrarisStats {
        let acc_counts = |a: Vector3<f64>| model.acc_gain.try_inverse().unwrap() * a + model.acc_bias;
        let gyr_counts = |w: Vector3<f64>, a: Vector3<f64>| {
            model.gyr_gain.try_inverse().unwrap() * w + model.gyr_bias + model.g_sensitivity * a
        };
        let pose =
            |p: usize| Vector3::from_fn(|i, _| if i == p / 2 { if p.is_multiple_of(2) { g } else { -g } } else { 0.0 });
        let n_rot = 1000;
        FerrarisStats {
            pose_acc: std::array::from_fn(|p| acc_counts(pose(p))),
            pose_gyr: std::array::from_fn(|p| gyr_counts(Vector3::zeros(), pose(p))),
            // Equal counts: imucal's b_g is the mean of every static sample, which includes
            // G·a of each pose; only with equal counts does that average to zero.
            pose_samples: [500; 6],
            // A rotation at a constant rate about axis i, with gravity along axis i (as in
            // imucal's protocol), so the specific force is constant through it.
            rot_acc_sum: std::array::from_fn(|i| acc_counts(pose(2 * i)) * n_rot as f64),
            rot_gyr_sum: std::array::from_fn(|i| {
                let w = Vector3::from_fn(|k, _| if k == i { angle * fs / n_rot as f64 } else { 0.0 });
                gyr_counts(w, pose(2 * i)) * n_rot as f64
            }),
            rot_samples: [n_rot; 3],
        }
    }

    #[test]
    fn the_closed_form_recovers_an_exact_sensor() {
        let model = FerrarisModel {
            acc_gain: Matrix3::new(2.4e-3, 1e-5, -2e-5, 3e-6, 2.38e-3, 1e-5, -1e-5, 2e-5, 2.41e-3),
            acc_bias: Vector3::new(12.0, -30.0, 4.0),
            gyr_gain: Matrix3::new(0.0152, 1e-4, -5e-5, -1e-4, 0.0154, 2e-5, 3e-5, -2e-5, 0.0151),
            gyr_bias: Vector3::new(130.0, -40.0, 12.0),
            g_sensitivity: Matrix3::new(0.3, -0.1, 0.05, 0.02, 0.2, -0.04, 0.1, 0.0, -0.3),
        };
        let stats = exact_stats(&model, 9.81, -90.0, 200.0);
        let fit = solve(&stats, 9.81, -90.0, 200.0).unwrap();
        for ((name, want), (_, got)) in model.named().iter().zip(fit.named()) {
            assert!((got - want).abs() <= 1e-9 * want.abs().max(1e-3), "{name}: {got} vs {want}");
        }
    }

    #[test]
    fn a_degenerate_session_is_no_solution() {
        let model = FerrarisModel {
            acc_gain: Matrix3::identity(),
            acc_bias: Vector3::zeros(),
            gyr_gain: Matrix3::identity(),
            gyr_bias: Vector3::zeros(),
            g_sensitivity: Matrix3::zeros(),
        };
        let mut stats = exact_stats(&model, 9.81, 360.0, 100.0);
        stats.pose_acc[2] = stats.pose_acc[3];
        assert!(solve(&stats, 9.81, 360.0, 100.0).is_none());
    }
}
