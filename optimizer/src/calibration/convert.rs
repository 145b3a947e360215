//! The pure conversion (raw trial, calibration) → physical signals, and its inverse.

use nalgebra::Vector3;

use super::file::{CalibrationFile, ImuCalibration};
use crate::trial::{AS_RECORDED, ImuFormat, PhysicalImu, Problem, Problems, Trial};

/// Convert every segment of a raw trial with `cal`. All problems are returned together:
/// a missing IMU, an IMU the trial does not have, a temperature the model needs but the
/// trial lacks, a gain that becomes singular over the trial's temperature range, or a
/// physical trial (nothing to convert).
pub fn convert_trial(trial: &Trial, cal_name: &str, cal: &CalibrationFile) -> Result<Vec<PhysicalImu>, Vec<Problem>> {
    let file = format!("calibration {cal_name}");
    let mut problems = Problems::new();
    if trial.imu_format == ImuFormat::Physical {
        problems.file(&file, "the trial's IMU data are already physical (imu.format = \"physical\"); calibrations convert raw counts only");
        return Err(problems.into_vec());
    }
    for (field, msg) in cal.check() {
        problems.field(&file, &field, msg);
    }
    for name in cal.imus.keys() {
        if trial.segment_index(name).is_none() {
            let known: Vec<&str> = trial.segments.iter().map(|s| s.name.as_str()).collect();
            problems.field(
                &file,
                &format!("imus.{name}"),
                format!("calibrates an IMU the trial does not have (segments: {})", known.join(", ")),
            );
        }
    }
    for seg in &trial.segments {
        let Some(imu) = cal.imus.get(&seg.name) else {
            problems.field(&file, "imus", format!("has no model for segment {:?}", seg.name));
            continue;
        };
        match &seg.temperature_c {
            None if imu.needs_temperature() => problems.field(
                &file,
                &format!("imus.{}", seg.name),
                format!("has temperature terms but segment {:?} has no temperature_column", seg.name),
            ),
            Some(t) => {
                let (lo, hi) = t.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
                for temp in [lo, hi] {
                    if let Some(msg) = cal.singular_at(&seg.name, temp) {
                        problems.field(&file, &format!("imus.{}", seg.name), msg);
                        break;
                    }
                }
            }
            None => {}
        }
    }
    if !problems.is_empty() {
        return Err(problems.into_vec());
    }
    Ok(trial
        .segments
        .iter()
        .map(|seg| {
            let imu = &cal.imus[&seg.name];
            convert_segment(cal, imu, &seg.acc, &seg.gyr, seg.temperature_c.as_deref())
        })
        .collect())
}

/// The physical IMU signals of a trial under one of its calibration names: converted by that
/// calibration, or unchanged for a physical trial's [`AS_RECORDED`].
pub fn physical_signals(trial: &Trial, calibration: &str) -> Result<Vec<PhysicalImu>, Vec<Problem>> {
    if trial.imu_format == ImuFormat::Physical {
        if calibration == AS_RECORDED {
            return Ok(trial.physical_as_recorded().expect("physical trial"));
        }
        return Err(vec![unknown_calibration(trial, calibration)]);
    }
    match trial.calibration(calibration) {
        Some(c) => convert_trial(trial, &c.name, &c.file),
        None => Err(vec![unknown_calibration(trial, calibration)]),
    }
}

fn unknown_calibration(trial: &Trial, name: &str) -> Problem {
    let mut p = Problems::new();
    p.file(
        &format!("calibration {name}"),
        format!("the trial has no calibration {name:?} (it has: {})", trial.calibration_names().join(", ")),
    );
    p.into_vec().remove(0)
}

/// Convert one IMU's raw counts (`temperature_c` may be None when the model has no
/// temperature terms: T = T₀ then).
pub fn convert_segment(
    cal: &CalibrationFile,
    imu: &ImuCalibration,
    acc_counts: &[Vec<f64>; 3],
    gyr_counts: &[Vec<f64>; 3],
    temperature_c: Option<&[f64]>,
) -> PhysicalImu {
    let n = acc_counts[0].len();
    let acc_scale = cal.units.accelerometer.to_si();
    let gyr_scale = cal.units.gyroscope.to_deg_per_s();
    let g_sens = super::file::mat(&imu.gyroscope.g_sensitivity);
    let gyro_linear = imu.gyroscope.linear();
    let mut out =
        PhysicalImu { acc: std::array::from_fn(|_| vec![0.0; n]), gyr: std::array::from_fn(|_| vec![0.0; n]) };
    for k in 0..n {
        let dt = temperature_c.map_or(0.0, |t| t[k] - imu.reference_temperature);
        let ua = Vector3::new(acc_counts[0][k], acc_counts[1][k], acc_counts[2][k]);
        let a = imu.accelerometer.gain_at(dt) * (ua - imu.accelerometer.bias_at(dt)) * acc_scale;
        let ug = Vector3::new(gyr_counts[0][k], gyr_counts[1][k], gyr_counts[2][k]);
        let w_lin = gyro_linear.gain_at(dt) * (ug - gyro_linear.bias_at(dt) - g_sens * a) * gyr_scale;
        for axis in 0..3 {
            out.acc[axis][k] = a[axis];
            out.gyr[axis][k] = imu.gyroscope.rate_correction.apply(axis, w_lin[axis]);
        }
    }
    out
}

/// The raw counts (unquantised) that `imu` converts to the given physical sample:
/// the exact inverse of [`convert_segment`] for one sample. `acc` in m/s², `gyr` in deg/s.
pub fn counts_for(
    cal: &CalibrationFile,
    imu: &ImuCalibration,
    acc: [f64; 3],
    gyr: [f64; 3],
    temperature_c: f64,
) -> ([f64; 3], [f64; 3]) {
    let dt = temperature_c - imu.reference_temperature;
    let a = Vector3::from(acc);
    let ma = imu.accelerometer.gain_at(dt) * cal.units.accelerometer.to_si();
    let ua = ma.try_inverse().expect("accelerometer gain is invertible") * a + imu.accelerometer.bias_at(dt);
    let lin = imu.gyroscope.linear();
    let w_lin = Vector3::from_fn(|axis, _| imu.gyroscope.rate_correction.invert(axis, gyr[axis]));
    let mg = lin.gain_at(dt) * cal.units.gyroscope.to_deg_per_s();
    let ug = mg.try_inverse().expect("gyroscope gain is invertible") * w_lin
        + lin.bias_at(dt)
        + super::file::mat(&imu.gyroscope.g_sensitivity) * a;
    (ua.into(), ug.into())
}
