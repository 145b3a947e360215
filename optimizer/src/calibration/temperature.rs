//! The temperature protocol: the Ferraris session repeated across a temperature ramp (a heat
//! chamber, or the sensor warming up), each pose and rotation recorded at two or more
//! temperatures. It fits the linear temperature model of SPEC §4 — `b(T) = b₀ + b₁(T − T₀)`,
//! `M(T) = M₀ + M₁(T − T₀)` — for both sensors, so it combines the Ferraris fit with b₁, M₁.
//!
//! Method: each pose's mean counts are regressed on temperature (ordinary least squares over
//! its sections), which gives every pose at any temperature T, hence the static half of the
//! Ferraris closed form at T. Each rotation's integral is corrected with the static model at
//! its own temperature and regressed on temperature per axis (held constant when all of an
//! axis's rotations share one temperature — then the gyroscope gain gets no temperature
//! term). The model at T₀ gives M₀, b₀ and G; M₁ and b₁ are the secants between the coldest
//! and warmest temperature of the session (b(T) is exactly linear under this model, M(T) is
//! the inverse of a linear function and the secant is its best linear description over the
//! range recorded).

use std::collections::BTreeMap;

use nalgebra::{Matrix3, Vector3};

use super::ferraris::{StaticModel, solve_static};
use super::fit::{FitOptions, ImuFit, Parts, model_standard_errors};
use super::session::{Part, Session};
use super::{GyroscopeModel, ImuCalibration, LinearSensorModel, RateCorrection};

/// A section's kind and sample count (the fixed part of the inputs).
#[derive(Clone, Copy, Debug)]
enum Run {
    Pose { index: usize, samples: usize },
    Rotation { axis: usize, samples: usize },
}

/// One static section of a pose: temperature, mean accelerometer and gyro counts.
type PosePoint = (f64, Vector3<f64>, Vector3<f64>);

/// Ordinary least squares of `y` on `t`: (value at `t0`, slope); a constant when the `t`
/// do not spread.
fn regress(points: &[(f64, Vector3<f64>)], t0: f64) -> (Vector3<f64>, Vector3<f64>) {
    let n = points.len() as f64;
    let tm = points.iter().map(|p| p.0).sum::<f64>() / n;
    let ym = points.iter().map(|p| p.1).sum::<Vector3<f64>>() / n;
    let stt: f64 = points.iter().map(|p| (p.0 - tm).powi(2)).sum();
    if stt < 1e-9 {
        return (ym, Vector3::zeros());
    }
    let slope = points.iter().map(|p| (p.1 - ym) * (p.0 - tm)).sum::<Vector3<f64>>() / stt;
    (ym + slope * (t0 - tm), slope)
}

/// Inputs per run: temperature, then acc and gyro (means for poses, sums for rotations).
fn solve(x: &[f64], runs: &[Run], o: &FitOptions, fs: f64) -> Option<ImuCalibration> {
    let at = |k: usize| Vector3::new(x[k], x[k + 1], x[k + 2]);
    let t0 = o.reference_temperature_c;
    let mut pose_points: [Vec<PosePoint>; 6] = Default::default();
    let mut pose_samples = [0usize; 6];
    for (i, run) in runs.iter().enumerate() {
        if let Run::Pose { index, samples } = run {
            pose_points[*index].push((x[7 * i], at(7 * i + 1), at(7 * i + 4)));
            pose_samples[*index] += samples;
        }
    }
    let temps: Vec<f64> = pose_points.iter().flatten().map(|p| p.0).collect();
    let lo = temps.iter().cloned().fold(f64::INFINITY, f64::min);
    let hi = temps.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let acc_fit: Vec<_> =
        pose_points.iter().map(|p| regress(&p.iter().map(|q| (q.0, q.1)).collect::<Vec<_>>(), t0)).collect();
    let gyr_fit: Vec<_> =
        pose_points.iter().map(|p| regress(&p.iter().map(|q| (q.0, q.2)).collect::<Vec<_>>(), t0)).collect();
    let static_at = |t: f64| -> Option<StaticModel> {
        let acc: [Vector3<f64>; 6] = std::array::from_fn(|p| acc_fit[p].0 + acc_fit[p].1 * (t - t0));
        let gyr: [Vector3<f64>; 6] = std::array::from_fn(|p| gyr_fit[p].0 + gyr_fit[p].1 * (t - t0));
        solve_static(&acc, &gyr, &pose_samples, o.gravity_m_s2)
    };
    // Rotation integrals corrected at their own temperature.
    let mut rot_points: [Vec<(f64, Vector3<f64>)>; 3] = Default::default();
    for (i, run) in runs.iter().enumerate() {
        if let Run::Rotation { axis, samples } = run {
            let t = x[7 * i];
            let st = static_at(t)?;
            rot_points[*axis].push((t, st.corrected_gyro_sum(&at(7 * i + 1), &at(7 * i + 4), *samples) / fs));
        }
    }
    let rot_fit: Vec<_> = rot_points.iter().map(|p| regress(p, t0)).collect();
    let model_at = |t: f64| -> Option<(StaticModel, Matrix3<f64>)> {
        let st = static_at(t)?;
        let w = Matrix3::from_fn(|i, axis| rot_fit[axis].0[i] + rot_fit[axis].1[i] * (t - t0));
        Some((st, (w / o.rotation_angle_deg).try_inverse()?))
    };
    let (st0, mg0) = model_at(t0)?;
    let (st_lo, mg_lo) = model_at(lo)?;
    let (st_hi, mg_hi) = model_at(hi)?;
    let span = hi - lo;
    let rows = |x: &Matrix3<f64>| -> [[f64; 3]; 3] { std::array::from_fn(|i| std::array::from_fn(|j| x[(i, j)])) };
    let per_degc = |a: Matrix3<f64>, b: Matrix3<f64>| rows(&((b - a) / span));
    let per_degc_v = |a: Vector3<f64>, b: Vector3<f64>| -> [f64; 3] { ((b - a) / span).into() };
    Some(ImuCalibration {
        reference_temperature: t0,
        accelerometer: LinearSensorModel {
            gain: rows(&st0.acc_gain),
            gain_per_degc: per_degc(st_lo.acc_gain, st_hi.acc_gain),
            bias: st0.acc_bias.into(),
            bias_per_degc: per_degc_v(st_lo.acc_bias, st_hi.acc_bias),
        },
        gyroscope: GyroscopeModel {
            gain: rows(&mg0),
            gain_per_degc: per_degc(mg_lo, mg_hi),
            bias: st0.gyr_bias.into(),
            bias_per_degc: per_degc_v(st_lo.gyr_bias, st_hi.gyr_bias),
            g_sensitivity: rows(&st0.g_sensitivity),
            rate_correction: RateCorrection::None,
        },
    })
}

pub(crate) fn fit(session: &Session, parts: &Parts, o: &FitOptions) -> Result<ImuFit, String> {
    let temps = session.temperature_c.as_ref().ok_or("the temperature protocol needs a temperature_c column")?;
    let mut runs = Vec::new();
    let mut x = Vec::new();
    let mut sd = Vec::new();
    let mut static_gyr_sd = Vector3::zeros();
    let mut static_acc_sd = Vector3::zeros();
    let mut statics = 0.0f64;
    for (part, s) in &parts.items {
        if let Part::Pose { axis, positive } = part {
            let t = temps[s.range()].iter().sum::<f64>() / s.len() as f64;
            let (a, g) = session.means(s.range());
            let (sa, sg) = session.spreads(s.range());
            let rn = (s.len() as f64).sqrt();
            x.push(t);
            x.extend(a.iter().chain(&g));
            sd.push(0.0);
            sd.extend(sa.iter().chain(&sg).map(|v| v / rn));
            static_acc_sd += Vector3::from(sa);
            static_gyr_sd += Vector3::from(sg);
            statics += 1.0;
            runs.push(Run::Pose { index: 2 * axis + usize::from(!positive), samples: s.len() });
        }
    }
    static_acc_sd /= statics.max(1.0);
    static_gyr_sd /= statics.max(1.0);
    for (part, s) in &parts.items {
        if let Part::Rotation { axis } = part {
            let t = temps[s.range()].iter().sum::<f64>() / s.len() as f64;
            let sum = |v: &Vec<f64>| v[s.range()].iter().sum::<f64>();
            x.push(t);
            x.extend(session.acc.iter().map(sum));
            x.extend(session.gyr.iter().map(sum));
            let rn = (s.len() as f64).sqrt();
            sd.push(0.0);
            sd.extend(static_acc_sd.iter().chain(static_gyr_sd.iter()).map(|v| v * rn));
            runs.push(Run::Rotation { axis: *axis, samples: s.len() });
        }
    }
    let fs = session.sample_rate_hz;
    let model =
        solve(&x, &runs, o, fs).ok_or("the poses or rotations do not span the three axes at some temperature")?;
    let standard_errors = model_standard_errors(|x| solve(x, &runs, o, fs), &x, &sd);
    let rot_temps: Vec<f64> =
        runs.iter().enumerate().filter(|(_, r)| matches!(r, Run::Rotation { .. })).map(|(i, _)| x[7 * i]).collect();
    let rot_span = rot_temps.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
        - rot_temps.iter().cloned().fold(f64::INFINITY, f64::min);
    let pose_temps: Vec<f64> =
        runs.iter().enumerate().filter(|(_, r)| matches!(r, Run::Pose { .. })).map(|(i, _)| x[7 * i]).collect();
    let lo = pose_temps.iter().cloned().fold(f64::INFINITY, f64::min);
    let hi = pose_temps.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    Ok(ImuFit {
        model,
        standard_errors,
        residuals: BTreeMap::from([
            ("fit.temperature_low_degc".to_string(), lo),
            ("fit.temperature_high_degc".to_string(), hi),
        ]),
        method: format!(
            "Temperature protocol: the Ferraris closed form (g = {} m/s², rotations of {}°) at every temperature, from \
             each pose's counts regressed on temperature over {} static sections ({lo:.1}–{hi:.1} °C) and each \
             rotation's integral regressed per axis over {} rotations; M₀, b₀ and G at T₀ = {} °C, M₁ and b₁ the \
             secants over the recorded range{}. Standard errors: white-noise sampling error of each section, \
             propagated by the delta method (temperatures taken as exact).",
            o.gravity_m_s2,
            o.rotation_angle_deg,
            pose_temps.len(),
            rot_temps.len(),
            o.reference_temperature_c,
            if rot_span >= 2.0 { "" } else { " (the rotations share one temperature: no gyroscope gain term)" }
        ),
    })
}
