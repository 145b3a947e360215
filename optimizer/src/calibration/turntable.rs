//! The turntable protocol (the paper's complex protocol): the six static poses plus
//! constant-rate stages about each axis in both directions at several rates (labels like
//! `x_+100`, `z_-500`, deg/s).
//!
//! * Accelerometer, gyroscope bias and g-sensitivity: the static half of the Ferraris closed
//!   form ([`super::ferraris::solve_static`]).
//! * Gyroscope gain: with `v_k` each stage's mean counts less bias and `G a`, the linear least
//!   squares `M_g = (Σ ω_k v_kᵀ)(Σ v_k v_kᵀ)⁻¹` against the stage rates `ω_k = rate · e_axis`.
//! * Velocity-dependent correction `r` (SPEC §4), per axis from the stages about it, where
//!   `ω′_k = (M_g v_k)_axis` and the true rate is the stage's: either a scale table
//!   `s(ω′) = rate / ω′` at the stage rates (interpolated linearly, held beyond), or an odd
//!   polynomial `rate ≈ c₁ω′ + c₃ω′³ + …` by linear least squares. Both state their valid range,
//!   the largest stage rate. An odd polynomial cannot represent a scale that differs between
//!   the two directions (an even term in the rate); the table can (see docs/calibration.md).
//!
//! Standard errors: each section mean's white-noise error, propagated by the delta method.

use std::collections::BTreeMap;

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

use super::ferraris::{gather, solve_static};
use super::fit::{FitOptions, ImuFit, Parts, RateForm, model_standard_errors};
use super::session::{Part, Session};
use super::{GyroscopeModel, ImuCalibration, LinearSensorModel, RateCorrection};

/// One stage: axis, stated rate (deg/s) and sample count.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Stage {
    axis: usize,
    rate: f64,
    samples: usize,
}

/// Inputs as one vector: 6 poses × (acc mean, gyro mean), then per stage (acc mean, gyro mean).
fn solve(x: &[f64], pose_samples: &[usize; 6], stages: &[Stage], o: &FitOptions) -> Option<ImuCalibration> {
    let at = |k: usize| Vector3::new(x[k], x[k + 1], x[k + 2]);
    let pose_acc: [Vector3<f64>; 6] = std::array::from_fn(|p| at(6 * p));
    let pose_gyr: [Vector3<f64>; 6] = std::array::from_fn(|p| at(6 * p + 3));
    let st = solve_static(&pose_acc, &pose_gyr, pose_samples, o.gravity_m_s2)?;
    let v: Vec<Vector3<f64>> = stages
        .iter()
        .enumerate()
        .map(|(i, _)| st.corrected_gyro_sum(&at(36 + 6 * i), &at(36 + 6 * i + 3), 1))
        .collect();
    let mut wv = Matrix3::zeros();
    let mut vv = Matrix3::zeros();
    for (s, v) in stages.iter().zip(&v) {
        let w = Vector3::from_fn(|i, _| if i == s.axis { s.rate } else { 0.0 });
        wv += w * v.transpose();
        vv += v * v.transpose();
    }
    let gain = wv * vv.try_inverse()?;
    let range = stages.iter().map(|s| s.rate.abs()).fold(0.0, f64::max);
    // Per axis: (ω′, true rate) of its stages, by ω′.
    let pairs: [Vec<(f64, f64)>; 3] = std::array::from_fn(|axis| {
        let mut p: Vec<(f64, f64)> =
            stages.iter().zip(&v).filter(|(s, _)| s.axis == axis).map(|(s, v)| ((gain * v)[axis], s.rate)).collect();
        p.sort_by(|a, b| a.0.total_cmp(&b.0));
        p
    });
    let rate_correction = match o.rate_form {
        RateForm::Table => {
            let mut grid: Vec<f64> = stages.iter().map(|s| s.rate).collect();
            grid.sort_by(f64::total_cmp);
            grid.dedup();
            let scales = std::array::from_fn(|axis| {
                let p = &pairs[axis];
                let s: Vec<(f64, f64)> = p.iter().map(|(w, r)| (*w, r / w)).collect();
                grid.iter().map(|&g| interpolate(&s, g)).collect()
            });
            RateCorrection::Table { rates_deg_s: grid, scales, valid_range_deg_s: range }
        }
        RateForm::OddPolynomial { degree } => {
            let terms = degree.div_ceil(2);
            let mut coefficients: [Vec<f64>; 3] = Default::default();
            for axis in 0..3 {
                let p = &pairs[axis];
                // rate/R = Σ d_j (ω′/R)^(2j+1), conditioned by the range R; c_j = d_j R^(−2j).
                let a = DMatrix::from_fn(p.len(), terms, |k, j| (p[k].0 / range).powi(2 * j as i32 + 1));
                let b = DVector::from_iterator(p.len(), p.iter().map(|(_, r)| r / range));
                let d = a.clone().svd(true, true).solve(&b, 1e-12).ok()?;
                coefficients[axis] = (0..terms).map(|j| d[j] / range.powi(2 * j as i32)).collect();
            }
            RateCorrection::OddPolynomial { coefficients, valid_range_deg_s: Some(range) }
        }
    };
    let rows = |x: &Matrix3<f64>| -> [[f64; 3]; 3] { std::array::from_fn(|i| std::array::from_fn(|j| x[(i, j)])) };
    Some(ImuCalibration {
        reference_temperature: o.reference_temperature_c,
        accelerometer: LinearSensorModel {
            gain: rows(&st.acc_gain),
            gain_per_degc: [[0.0; 3]; 3],
            bias: st.acc_bias.into(),
            bias_per_degc: [0.0; 3],
        },
        gyroscope: GyroscopeModel {
            gain: rows(&gain),
            gain_per_degc: [[0.0; 3]; 3],
            bias: st.gyr_bias.into(),
            bias_per_degc: [0.0; 3],
            g_sensitivity: rows(&st.g_sensitivity),
            rate_correction,
        },
    })
}

/// Linear interpolation in sorted `(x, y)` pairs, held constant beyond the ends.
fn interpolate(p: &[(f64, f64)], x: f64) -> f64 {
    match p {
        [] => 1.0,
        [only] => only.1,
        _ => {
            if x <= p[0].0 {
                return p[0].1;
            }
            if x >= p[p.len() - 1].0 {
                return p[p.len() - 1].1;
            }
            let i = p.partition_point(|q| q.0 <= x) - 1;
            let u = (x - p[i].0) / (p[i + 1].0 - p[i].0);
            p[i].1 + u * (p[i + 1].1 - p[i].1)
        }
    }
}

pub(crate) fn fit(session: &Session, parts: &Parts, o: &FitOptions) -> Result<ImuFit, String> {
    let (stats, pose_sd) = gather(session, parts);
    let mut x = stats.to_vec()[..36].to_vec();
    let mut sd = pose_sd[..36].to_vec();
    let mut stages = Vec::new();
    for (part, s) in &parts.items {
        if let Part::Stage { axis, rate_deg_s } = part {
            let (a, g) = session.means(s.range());
            let (sa, sg) = session.spreads(s.range());
            let rn = (s.len() as f64).sqrt();
            x.extend(a.iter().chain(&g));
            sd.extend(sa.iter().chain(&sg).map(|v| v / rn));
            stages.push(Stage { axis: *axis, rate: *rate_deg_s, samples: s.len() });
        }
    }
    let model = solve(&x, &stats.pose_samples, &stages, o)
        .ok_or("the poses or stages do not span the three axes (a matrix of the fit is singular)")?;
    let standard_errors = model_standard_errors(|x| solve(x, &stats.pose_samples, &stages, o), &x, &sd);
    let form = match o.rate_form {
        RateForm::Table => "a per-axis scale table at the stage rates".to_string(),
        RateForm::OddPolynomial { degree } => format!("a per-axis odd polynomial of degree {degree}"),
    };
    let total_s: f64 = stages.iter().map(|s| s.samples as f64).sum::<f64>() / session.sample_rate_hz;
    Ok(ImuFit {
        model,
        standard_errors,
        residuals: BTreeMap::new(),
        method: format!(
            "Turntable protocol: six static poses (accelerometer gain, misalignment, bias; gyroscope bias and \
             g-sensitivity, g = {} m/s²) and {} constant-rate stages ({total_s:.0} s) for the gyroscope gain by \
             linear least squares and the velocity-dependent correction as {form}, valid to ±{} deg/s. Standard \
             errors: white-noise sampling error of each section's mean, propagated by the delta method.",
            o.gravity_m_s2,
            stages.len(),
            stages.iter().map(|s| s.rate.abs()).fold(0.0, f64::max)
        ),
    })
}
