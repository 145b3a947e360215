//! The equipment-free multipose protocol (Tedaldi, Pretto, Menegatti, ICRA 2014): at least
//! nine static poses in arbitrary orientations, with a rotation (`motion`) between each pair
//! of consecutive poses, fitted by nonlinear least squares.
//!
//! * Accelerometer: `a = M_a (u − b_a)` with `M_a` upper triangular (three scales and three
//!   non-orthogonality terms — a rotation of `M_a` is not observable from gravity alone, so
//!   the accelerometer's x axis and xy plane define the output frame, as Tedaldi's `T_a`),
//!   fitted so that every static pose reads gravity's magnitude: residual `‖a_k‖ − g`.
//! * Gyroscope: `ω = M_g (u − b_g)` with a full `M_g` (scales, misalignment, and the rotation
//!   into the accelerometer frame). Each motion's calibrated rate is integrated to a
//!   rotation R (one exact step per sample); residual `Rᵀ ĝ_before − ĝ_after`, the gravity
//!   direction predicted for the next pose against the one measured there. The bias of each
//!   motion is the mean of the static gyro before and after it (this cancels drift and the
//!   pose-dependent g-sensitivity to first order); the file's `b_g` is the mean over all
//!   static poses. G is not fitted (zero): a static pose cannot separate it from the bias
//!   without the six ±g poses.
//!
//! Standard errors come from the Jacobian at the solution (`σ² (JᵀJ)⁻¹`).

use std::collections::BTreeMap;

use nalgebra::{DVector, Matrix3, UnitQuaternion, Vector3};

use super::fit::{FitOptions, ImuFit, Parts};
use super::least_squares::{Problem, levenberg_marquardt};
use super::session::{Part, Session};
use super::{GyroscopeModel, ImuCalibration, LinearSensorModel, RateCorrection};

fn upper(p: &[f64]) -> Matrix3<f64> {
    Matrix3::new(p[0], p[1], p[2], 0.0, p[3], p[4], 0.0, 0.0, p[5])
}

/// One motion: its sample range and the indices of the static poses before and after.
struct Motion {
    range: std::ops::Range<usize>,
    before: usize,
    after: usize,
}

pub(crate) fn fit(session: &Session, parts: &Parts, o: &FitOptions) -> Result<ImuFit, String> {
    let g = o.gravity_m_s2;
    let mut statics: Vec<(Vector3<f64>, Vector3<f64>, usize)> = Vec::new();
    let mut motions = Vec::new();
    let mut pending: Option<std::ops::Range<usize>> = None;
    for (part, s) in &parts.items {
        if part.is_static() {
            let (a, w) = session.means(s.range());
            statics.push((Vector3::from(a), Vector3::from(w), s.len()));
            if let Some(range) = pending.take()
                && statics.len() >= 2
            {
                motions.push(Motion { range, before: statics.len() - 2, after: statics.len() - 1 });
            }
        } else if *part == Part::Motion {
            pending = Some(s.range());
        }
    }
    if statics.len() < 9 || motions.is_empty() {
        return Err("the multipose fit needs at least 9 static poses with motions between them".into());
    }
    // Accelerometer: ‖M_a (u_k − b)‖ = g.
    let mean_norm = statics.iter().map(|s| s.0.norm()).sum::<f64>() / statics.len() as f64;
    let s0 = g / mean_norm;
    let acc_res = |p: &DVector<f64>| {
        let m = upper(p.as_slice());
        let b = Vector3::new(p[6], p[7], p[8]);
        DVector::from_iterator(statics.len(), statics.iter().map(|(u, _, _)| (m * (u - b)).norm() - g))
    };
    let bias_typical = 0.05 * g / s0;
    let acc_problem = Problem { residuals: &acc_res, typical: [vec![s0; 6], vec![bias_typical; 3]].concat() };
    let acc = levenberg_marquardt(&acc_problem, DVector::from_vec(vec![s0, 0.0, 0.0, s0, 0.0, s0, 0.0, 0.0, 0.0]), 200);
    let acc_gain = upper(acc.x.as_slice());
    let acc_bias = Vector3::new(acc.x[6], acc.x[7], acc.x[8]);
    let gravity_dirs: Vec<Vector3<f64>> =
        statics.iter().map(|(u, _, _)| (acc_gain * (u - acc_bias)).normalize()).collect();
    // Gyroscope.
    let total: usize = statics.iter().map(|s| s.2).sum();
    let gyr_bias = statics.iter().map(|(_, w, n)| w * *n as f64).sum::<Vector3<f64>>() / total as f64;
    let dt = 1.0 / session.sample_rate_hz;
    let rotation = |m: &Matrix3<f64>, mo: &Motion| {
        let b = 0.5 * (statics[mo.before].1 + statics[mo.after].1);
        let mut q = UnitQuaternion::identity();
        for k in mo.range.clone() {
            let u = Vector3::new(session.gyr[0][k], session.gyr[1][k], session.gyr[2][k]);
            q *= UnitQuaternion::from_scaled_axis((m * (u - b)).map(f64::to_radians) * dt);
        }
        q
    };
    let gyr_res = |p: &DVector<f64>| {
        let m = Matrix3::from_row_slice(p.as_slice());
        let mut r = Vec::with_capacity(3 * motions.len());
        for mo in &motions {
            let predicted = rotation(&m, mo).inverse() * gravity_dirs[mo.before];
            r.extend((predicted - gravity_dirs[mo.after]).iter());
        }
        DVector::from_vec(r)
    };
    // Start from a scalar gain: the largest ratio of the gravity turn to the integrated
    // counts (a turn about an axis normal to gravity shows its whole angle).
    let scalar = motions
        .iter()
        .map(|mo| {
            let b = 0.5 * (statics[mo.before].1 + statics[mo.after].1);
            let counts: Vector3<f64> = mo
                .range
                .clone()
                .map(|k| Vector3::new(session.gyr[0][k], session.gyr[1][k], session.gyr[2][k]) - b)
                .sum::<Vector3<f64>>()
                * dt;
            gravity_dirs[mo.before].angle(&gravity_dirs[mo.after]).to_degrees() / counts.norm().max(1e-12)
        })
        .fold(0.0f64, f64::max);
    if !(scalar > 0.0 && scalar.is_finite()) {
        return Err("the motions between poses do not rotate the sensor".into());
    }
    let x0 = DVector::from_row_slice(Matrix3::from_diagonal_element(scalar).transpose().as_slice());
    let gyr_problem = Problem { residuals: &gyr_res, typical: vec![scalar; 9] };
    let gyr = levenberg_marquardt(&gyr_problem, x0, 200);
    let gyr_gain = Matrix3::from_row_slice(gyr.x.as_slice());
    let rows = |x: &Matrix3<f64>| -> [[f64; 3]; 3] { std::array::from_fn(|i| std::array::from_fn(|j| x[(i, j)])) };
    let model = ImuCalibration {
        reference_temperature: o.reference_temperature_c,
        accelerometer: LinearSensorModel {
            gain: rows(&acc_gain),
            gain_per_degc: [[0.0; 3]; 3],
            bias: acc_bias.into(),
            bias_per_degc: [0.0; 3],
        },
        gyroscope: GyroscopeModel {
            gain: rows(&gyr_gain),
            gain_per_degc: [[0.0; 3]; 3],
            bias: gyr_bias.into(),
            bias_per_degc: [0.0; 3],
            g_sensitivity: [[0.0; 3]; 3],
            rate_correction: RateCorrection::None,
        },
    };
    let mut standard_errors = Vec::new();
    if let Some(c) = &acc.covariance {
        let names = ["[0][0]", "[0][1]", "[0][2]", "[1][1]", "[1][2]", "[2][2]"];
        for (i, n) in names.iter().enumerate() {
            standard_errors.push((format!("accelerometer.gain{n}"), c[(i, i)].sqrt()));
        }
        for i in 0..3 {
            standard_errors.push((format!("accelerometer.bias[{i}]"), c[(6 + i, 6 + i)].sqrt()));
        }
    }
    if let Some(c) = &gyr.covariance {
        for i in 0..9 {
            standard_errors.push((format!("gyroscope.gain[{}][{}]", i / 3, i % 3), c[(i, i)].sqrt()));
        }
    }
    let rms = |r: &DVector<f64>| (r.norm_squared() / r.len() as f64).sqrt();
    let residuals = BTreeMap::from([
        ("fit.accel_gravity_norm_rms_m_s2".to_string(), rms(&acc.residuals)),
        ("fit.gyro_gravity_direction_rms".to_string(), rms(&gyr.residuals)),
        ("fit.accel_iterations".to_string(), acc.iterations as f64),
        ("fit.gyro_iterations".to_string(), gyr.iterations as f64),
    ]);
    Ok(ImuFit {
        model,
        standard_errors,
        residuals,
        method: format!(
            "Multipose protocol without equipment (Tedaldi et al., ICRA 2014): {} static poses and {} motions. \
             Accelerometer: upper-triangular gain and bias by Levenberg–Marquardt on ‖a‖ − g (g = {g} m/s²). \
             Gyroscope: full gain by Levenberg–Marquardt on the gravity direction predicted across each motion \
             by the integrated rate; bias from the static poses; no g-sensitivity. Standard errors from σ²(JᵀJ)⁻¹.",
            statics.len(),
            motions.len()
        ),
    })
}
