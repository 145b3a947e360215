//! The simulator against physics and its own configuration: round trips through the true
//! sensor models, what each bundled calibration leaves as error, static accelerometer angles,
//! the bundled trial's validity and reproducibility, and the realism of the gait.
//!
//! Every bound is derived from configured values (count resolution, noise densities, the
//! calibration protocols' error magnitudes), not tuned to the output.

// The checks walk several per-axis, per-sample arrays in step; indices read clearer than zips.
#![allow(clippy::needless_range_loop)]

use std::path::Path;
use std::sync::OnceLock;

use optimizer::calibration::convert::{convert_segment, counts_for};
use optimizer::calibration::{CalibrationFile, ImuCalibration, RateCorrection};
use optimizer::inputs::{accel_angle_deg, integrate_trapezoidal};
use optimizer::simulate::{GRAVITY, SEGMENTS, SimulatedTrial, SimulationConfig, simulate};
use optimizer::trial::PhysicalImu;
use optimizer::trial::import::{ImportOptions, import_dir};

const BUNDLED_SEED: u64 = 2016;

fn bundled_dir() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../datasets/bundled-walk"))
}

/// The bundled trial's simulation, made once.
fn bundled() -> &'static SimulatedTrial {
    static SIM: OnceLock<SimulatedTrial> = OnceLock::new();
    SIM.get_or_init(|| simulate(&SimulationConfig::new(BUNDLED_SEED)))
}

fn convert(cal: &CalibrationFile, sim: &SimulatedTrial, seg: usize) -> PhysicalImu {
    let o = &sim.outputs[seg];
    convert_segment(cal, &cal.imus[SEGMENTS[seg]], &o.acc_counts, &o.gyr_counts, Some(&o.temperature_c))
}

/// Sagittal rate (deg/s) of physical signals under the segment's manifest mapping.
fn sagittal_rate(sim: &SimulatedTrial, seg: usize, p: &PhysicalImu) -> Vec<f64> {
    let g = sim.true_sensors[seg].mounting.sagittal_mapping().gyro_axis;
    p.gyr[g.axis].iter().map(|w| g.sign() * w).collect()
}

fn rms(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x * x, n + 1));
    (s / n as f64).sqrt()
}

fn row_abs_sum(m: &[[f64; 3]; 3], dm: &[[f64; 3]; 3], dt: f64, i: usize) -> f64 {
    (0..3).map(|j| (m[i][j] + dm[i][j] * dt).abs()).sum()
}

#[test]
fn the_exact_calibration_recovers_the_physical_signals_within_the_count_resolution() {
    let mut config = SimulationConfig::new(31);
    config.duration_s = 10.0;
    config.sensor_noise = false;
    let sim = simulate(&config);
    assert_eq!(sim.clipped_samples, 0);
    let exact = sim.exact_calibration();
    for (seg, name) in SEGMENTS.iter().enumerate() {
        let model = &exact.imus[*name];
        let got = convert(&exact, &sim, seg);
        let want = &sim.true_physical[seg];
        let temps = &sim.outputs[seg].temperature_c;
        for k in 0..sim.imu_time_s.len() {
            let dt = temps[k] - model.reference_temperature;
            let a = &model.accelerometer;
            let g = &model.gyroscope;
            // Rounding moves each count by at most ½; the conversion maps that through M(T).
            let acc_bound: [f64; 3] = std::array::from_fn(|i| 0.5 * row_abs_sum(&a.gain, &a.gain_per_degc, dt, i));
            // The gyroscope also sees the accelerometer's rounding through G, and the rate
            // table's scale (within ±1%).
            let acc_err_sum: f64 = acc_bound.iter().sum();
            let g_row_max =
                g.g_sensitivity.iter().map(|r| r.iter().map(|x| x.abs()).fold(0.0, f64::max)).fold(0.0, f64::max);
            for i in 0..3 {
                let gyro_bound = 1.01 * row_abs_sum(&g.gain, &g.gain_per_degc, dt, i) * (0.5 + g_row_max * acc_err_sum);
                let ea = (got.acc[i][k] - want.acc[i][k]).abs();
                let eg = (got.gyr[i][k] - want.gyr[i][k]).abs();
                // 1e-9 for floating-point round-off in the inverse and the conversion.
                assert!(ea <= acc_bound[i] + 1e-9, "{name} acc axis {i} sample {k}: {ea} > {}", acc_bound[i]);
                assert!(eg <= gyro_bound + 1e-9, "{name} gyr axis {i} sample {k}: {eg} > {gyro_bound}");
            }
        }
        // Without rounding the round trip is exact (counts_for inverts convert_segment).
        let k = 123;
        let acc = std::array::from_fn(|i| want.acc[i][k]);
        let gyr = std::array::from_fn(|i| want.gyr[i][k]);
        let (ua, ug) = counts_for(&exact, model, acc, gyr, temps[k]);
        let back = convert_segment(&exact, model, &ua.map(|x| vec![x]), &ug.map(|x| vec![x]), Some(&[temps[k]]));
        for i in 0..3 {
            assert!((back.acc[i][0] - acc[i]).abs() < 1e-9 && (back.gyr[i][0] - gyr[i]).abs() < 1e-9);
        }
    }
}

#[test]
fn the_accelerometer_angle_of_a_static_segment_is_its_true_angle() {
    for pose in
        [[-5.0, 20.0, -30.0, 10.0], [0.0, 0.0, 0.0, 0.0], [-20.0, 60.0, -80.0, 45.0], [10.0, -15.0, 35.0, -60.0]]
    {
        let mut config = SimulationConfig::new(7);
        config.duration_s = 10.0;
        config.static_pose_deg = Some(pose);
        let sim = simulate(&config);
        let exact = sim.exact_calibration();
        // Noise of one window-mean sample per axis (density × √(f/2)), the bias instability
        // (5 SD: a hard bound in practice) and rounding, in m/s²; the angle error is at most
        // the in-plane error over g.
        let n = &config.accel_noise;
        let white = n.density * (config.imu_rate_hz / 2.0).sqrt();
        for seg in 0..4 {
            let map = sim.true_sensors[seg].mounting.sagittal_mapping();
            let m = &sim.true_sensors[seg].model.accelerometer;
            let q = 0.5 * (0..3).map(|i| row_abs_sum(&m.gain, &m.gain_per_degc, 5.0, i)).fold(0.0, f64::max);
            let per_axis = 5.0 * white + 5.0 * n.bias_sd + q;
            let bound_deg = (2.0f64.sqrt() * per_axis / GRAVITY).to_degrees();
            let p = convert(&exact, &sim, seg);
            let angles: Vec<f64> = (0..sim.imu_time_s.len())
                .map(|k| accel_angle_deg([p.acc[0][k], p.acc[1][k], p.acc[2][k]], &map))
                .collect();
            let worst = angles.iter().map(|a| (a - pose[seg]).abs()).fold(0.0, f64::max);
            assert!(
                worst <= bound_deg,
                "{} at {}°: worst error {worst:.4}° > {bound_deg:.4}°",
                SEGMENTS[seg],
                pose[seg]
            );
            // The mean converges on the truth: white noise averages down, the bias stays.
            let mean = angles.iter().sum::<f64>() / angles.len() as f64;
            let mean_bound = (2.0f64.sqrt() * (5.0 * white / (angles.len() as f64).sqrt() + 5.0 * n.bias_sd + q)
                / GRAVITY)
                .to_degrees();
            assert!((mean - pose[seg]).abs() <= mean_bound, "{}: mean {mean} vs {}", SEGMENTS[seg], pose[seg]);
            assert!(sim.truth_deg[seg].iter().all(|t| *t == pose[seg]));
        }
    }
}

/// Integrated sagittal gyro angle (trapezoidal, started at the true angle) against the truth
/// over samples `range`: the error at every sample.
fn gyro_angle_error(sim: &SimulatedTrial, seg: usize, rate: &[f64], range: std::ops::Range<usize>) -> Vec<f64> {
    let dt = 1.0 / sim.config.imu_rate_hz;
    let omega = integrate_trapezoidal(&rate[range.clone()], dt);
    let truth = &sim.truth_deg[seg][range];
    omega.iter().zip(truth).map(|(o, t)| o + truth[0] - t).collect()
}

/// The true velocity-dependent scale of `axis` at rate `w`.
fn true_scale(model: &ImuCalibration, axis: usize, w: f64) -> f64 {
    let w = if w.abs() < 1e-3 { 1e-3 } else { w };
    model.gyroscope.rate_correction.apply(axis, w) / w
}

/// How far a fitted scale table (linear between its rates) departs from the true scale at
/// `w`, before its fit error: the true scale's curvature between the turntable's stages.
fn table_interpolation_error(cal_imu: &ImuCalibration, model: &ImuCalibration, axis: usize, w: f64) -> f64 {
    let RateCorrection::Table { rates_deg_s, valid_range_deg_s, .. } = &cal_imu.gyroscope.rate_correction else {
        return 0.0;
    };
    let rates = rates_deg_s.clone();
    let scales: [Vec<f64>; 3] = std::array::from_fn(|a| rates.iter().map(|&r| true_scale(model, a, r)).collect());
    let table = RateCorrection::Table { rates_deg_s: rates, scales, valid_range_deg_s: *valid_range_deg_s };
    let w = if w.abs() < 1e-3 { 1e-3 } else { w };
    (table.apply(axis, w) / w - true_scale(model, axis, w)).abs()
}

/// Standard errors count as this many: a practical hard bound for white-noise errors.
const SE_BOUND: f64 = 5.0;

/// The fit's model of error of one fitted IMU's gyroscope axis: bounds on each parameter's
/// error, from the file's standard errors (the session's white noise, [`SE_BOUND`] of them)
/// and the equipment errors its plan states — the hand-turned wheel's stop error h on a
/// stated angle θ scales the gyroscope gain by at most h/(θ − h); the turntable's rate
/// accuracy scales gain and table by at most that fraction. Temperature coefficients are
/// secants between the heat chamber's extreme plateaus, each off by the same fraction.
#[derive(Debug)]
struct GyroErrorModel {
    /// deg/s at T₀, and its temperature coefficient (deg/s per °C).
    offset: f64,
    offset_tc: f64,
    /// Relative scale error (constant part), and its temperature coefficient (per °C).
    scale: f64,
    scale_tc: f64,
    /// Relative error of the coupling from each other axis.
    misalignment: f64,
    /// g-sensitivity error, deg/s per m/s² of each accelerometer axis.
    g_sensitivity: f64,
    /// Relative error of the velocity table at its rates (0 without a table).
    table: f64,
}

fn gyro_error_model(sim: &SimulatedTrial, cal: &CalibrationFile, seg: &str, ax: usize) -> GyroErrorModel {
    let plan = if cal.protocol == "simplified" { &sim.config.simplified } else { &sim.config.complex };
    let se = |path: String| cal.provenance.standard_errors.get(&format!("imus.{seg}.{path}")).copied().unwrap_or(0.0);
    let equipment = |spec: &optimizer::simulate::sessions::SessionSpec| match spec.protocol {
        optimizer::calibration::Protocol::Turntable => spec.stage_rate_accuracy,
        _ => {
            let (h, theta) = (spec.hand_turn_error_deg, spec.rotation_angle_deg.abs());
            h / (theta - h)
        }
    };
    let (main, temperature) = (equipment(&plan.main), equipment(&plan.temperature));
    let t = &plan.temperature.temperatures_c;
    let span = t.iter().fold(f64::MIN, |a, &x| a.max(x)) - t.iter().fold(f64::MAX, |a, &x| a.min(x));
    let g = &cal.imus[seg].gyroscope;
    let m = g.gain[ax][ax].abs();
    let table = match &g.rate_correction {
        RateCorrection::Table { scales, .. } => {
            main + SE_BOUND
                * (0..scales[ax].len())
                    .map(|k| se(format!("gyroscope.rate_correction.scales[{ax}][{k}]")))
                    .fold(0.0, f64::max)
        }
        _ => 0.0,
    };
    GyroErrorModel {
        offset: SE_BOUND * se(format!("gyroscope.bias[{ax}]")) * m,
        offset_tc: SE_BOUND * se(format!("gyroscope.bias_per_degc[{ax}]")) * m,
        scale: main + SE_BOUND * se(format!("gyroscope.gain[{ax}][{ax}]")) / m,
        scale_tc: 2.0 * temperature / span + SE_BOUND * se(format!("gyroscope.gain_per_degc[{ax}][{ax}]")) / m,
        misalignment: (0..3)
            .filter(|&j| j != ax)
            .map(|j| {
                (SE_BOUND * se(format!("gyroscope.gain[{ax}][{j}]")) + main * g.gain[ax][j].abs()) / g.gain[j][j].abs()
            })
            .fold(0.0, f64::max),
        g_sensitivity: (0..3)
            .map(|j| SE_BOUND * se(format!("gyroscope.g_sensitivity[{ax}][{j}]")) * m)
            .fold(0.0, f64::max),
        table,
    }
}

#[test]
fn every_trial_calibration_was_fitted_from_sessions_and_states_its_errors() {
    let sim = bundled();
    for (i, (path, cal)) in sim.calibrations.iter().enumerate() {
        let want = if i < 2 { ("simplified", "ferraris") } else { ("complex", "turntable") };
        assert_eq!(cal.protocol, want.0, "{path}");
        assert!(cal.check().is_empty(), "{path}: {:?}", cal.check());
        let p = &cal.provenance;
        assert!(p.method.contains(if i < 2 { "hand-turned" } else { "turntable" }), "{path}: {}", p.method);
        for seg in SEGMENTS {
            let model = &cal.imus[seg];
            // Each IMU's fit names its residuals and a standard error for every fitted part.
            assert!(p.residuals.keys().any(|k| k.starts_with(&format!("{seg}.static."))), "{path} {seg}");
            for part in
                ["gyroscope.gain[0][0]", "gyroscope.bias[2]", "accelerometer.bias[1]", "gyroscope.bias_per_degc[0]"]
            {
                assert!(p.standard_errors.contains_key(&format!("imus.{seg}.{part}")), "{path} {seg} {part}");
            }
            // Two sessions per IMU, recorded for this calibration.
            let dirs: Vec<&str> = sim
                .calibration_sessions
                .iter()
                .filter(|(c, d, ..)| path.contains(c.as_str()) && d.starts_with(seg))
                .map(|(_, d, ..)| d.as_str())
                .collect();
            assert_eq!(dirs, [format!("{seg}-{}", want.1), format!("{seg}-temperature")], "{path}");
            // Only the complex protocol has a velocity term; both have temperature terms.
            assert_eq!(matches!(model.gyroscope.rate_correction, RateCorrection::Table { .. }), i >= 2, "{path}");
            assert!(model.gyroscope.bias_per_degc.iter().all(|b| *b != 0.0), "{path} {seg}");
        }
    }
}

#[test]
fn each_fitted_calibration_is_within_its_model_of_error_of_the_true_sensors() {
    // Per IMU and sagittal gyroscope axis, the realised errors against the true sensor at
    // 25 °C: offset at rest (gravity along the segment's long axis) and scale at ±150 deg/s.
    // The offset must be within the fit's model of error for both protocols; the scale only
    // for the complex one — the simplified fit has no velocity term, so its scale at 150 deg/s
    // is also off by the true scale's change between the wheel's rates and 150 deg/s.
    let sim = bundled();
    let exact = sim.exact_calibration();
    println!(
        "{:>5} {:>8} {:>10} {:>10} {:>12} {:>12}",
        "cal", "segment", "scale_%", "bound_%", "offset_dps", "bound_dps"
    );
    for (path, cal) in &sim.calibrations {
        for (seg, name) in SEGMENTS.iter().enumerate() {
            let ts = &sim.true_sensors[seg];
            let ax = ts.mounting.sagittal_mapping().gyro_axis.axis;
            let up = ts.mounting.sagittal_mapping().accel_cos_axis.axis;
            let b = gyro_error_model(sim, cal, name, ax);
            let imu = &cal.imus[*name];
            let gyro = |acc: [f64; 3], w: [f64; 3]| {
                let (ua, ug) = counts_for(&exact, &ts.model, acc, w, 25.0);
                convert_segment(cal, imu, &ua.map(|x| vec![x]), &ug.map(|x| vec![x]), Some(&[25.0])).gyr[ax][0]
            };
            let mut g = [0.0; 3];
            g[up] = GRAVITY;
            let offset = gyro(g, [0.0; 3]);
            let offset_bound = b.offset + b.g_sensitivity * GRAVITY;
            let scale: f64 = [150.0, -150.0]
                .iter()
                .map(|&r| {
                    let mut w = [0.0; 3];
                    w[ax] = r;
                    (gyro(g, w) - offset) / r - 1.0
                })
                .sum::<f64>()
                / 2.0;
            let scale_bound = b.scale + b.table + table_interpolation_error(imu, &ts.model, ax, 150.0) + b.misalignment;
            println!(
                "{:>5} {name:>8} {:>+10.3} {:>10.3} {offset:>+12.4} {offset_bound:>12.4}",
                &path[13..17],
                100.0 * scale,
                100.0 * scale_bound
            );
            assert!(offset.abs() <= offset_bound, "{path} {name}: offset {offset} > {offset_bound}");
            if cal.protocol == "complex" {
                assert!(scale.abs() <= scale_bound, "{path} {name}: scale error {scale} > {scale_bound}");
            }
        }
    }
}

#[test]
fn complex_calibrations_stay_within_the_error_their_fits_allow_and_simplified_ones_do_not() {
    let sim = bundled();
    let cfg = &sim.config;
    let dt = 1.0 / cfg.imu_rate_hz;
    // The paper's 15 s validation-length window, starting after the 10 s trim.
    let range = 500..1250;
    let exact = sim.exact_calibration();
    println!("RMS of the integrated sagittal gyro angle against truth over 10–25 s (deg):");
    println!("{:>8} {:>8} {:>8} {:>8} {:>8} {:>8}", "segment", "exact", "cal1", "cal2", "cal3", "cal4");
    let (mut simplified_errors, mut complex_bounds) = (Vec::new(), Vec::new());
    for seg in 0..4 {
        let name = SEGMENTS[seg];
        let model = &sim.true_sensors[seg].model;
        let map = sim.true_sensors[seg].mounting.sagittal_mapping();
        let pe = convert(&exact, sim, seg);
        let rate_exact = sagittal_rate(sim, seg, &pe);
        let rms_exact = rms(gyro_angle_error(sim, seg, &rate_exact, range.clone()).into_iter());
        let temps = &sim.outputs[seg].temperature_c[range.clone()];
        let dt_max = temps.iter().map(|t| (t - model.reference_temperature).abs()).fold(0.0, f64::max);
        let dt_range = temps.iter().fold(f64::MIN, |a, &t| a.max(t)) - temps.iter().fold(f64::MAX, |a, &t| a.min(t));
        let ax = map.gyro_axis.axis;
        let series = |f: &dyn Fn(usize) -> f64| integrate_trapezoidal(&range.clone().map(f).collect::<Vec<_>>(), dt);
        let net_w = series(&|k| pe.gyr[ax][k]);
        let net_other: Vec<Vec<f64>> = (0..3).filter(|&a| a != ax).map(|a| series(&|k| pe.gyr[a][k])).collect();
        let net_acc: Vec<Vec<f64>> = (0..3).map(|a| series(&|k| pe.acc[a][k])).collect();
        let mut line = format!("{name:>8} {rms_exact:>8.3}");
        let mut bounds = Vec::new();
        for cal_name in ["cal1", "cal2", "cal3", "cal4"] {
            let cal = sim.calibration(cal_name).unwrap();
            let rate = sagittal_rate(sim, seg, &convert(cal, sim, seg));
            let e = rms(gyro_angle_error(sim, seg, &rate, range.clone()).into_iter());
            line += &format!(" {e:>8.3}");
            if cal.protocol != "complex" {
                simplified_errors.push(e);
                continue;
            }
            // Bound on the angle error ∫(ω_complex − ω_exact) from the fit's model of error.
            // Terms with a constant coefficient act on the net change of what they multiply (a
            // scale error c gives c·∫ω, not c·∫|ω|); terms that vary with rate or temperature
            // act on ∫|ω|:
            // * offset and its temperature term: × t;
            // * constant scale error and the mean temperature part of the scale: × |∫ω|;
            // * the scale's temperature change within the window, the table's error and its
            //   interpolation between the stage rates: × ∫|ω|;
            // * misalignment into the out-of-plane axes: × |∫ω_other|;
            // * g-sensitivity error: × |∫a|.
            let imu = &cal.imus[name];
            let b = gyro_error_model(sim, cal, name, ax);
            let offset = b.offset + b.offset_tc * dt_max;
            let constant_scale = b.scale + b.scale_tc * dt_max;
            let abs_w = series(&|k| {
                let w = pe.gyr[ax][k];
                (b.scale_tc * dt_range + b.table + table_interpolation_error(imu, model, ax, w)) * w.abs()
            });
            let bound_angle = (0..range.len()).map(|j| {
                let t = j as f64 * dt;
                // 2% for the sensitivity tolerance the gain carries into every term.
                1.02 * (offset * t
                    + constant_scale * net_w[j].abs()
                    + abs_w[j]
                    + b.misalignment * net_other.iter().map(|o| o[j].abs()).sum::<f64>()
                    + b.g_sensitivity * net_acc.iter().map(|a| a[j].abs()).sum::<f64>())
            });
            // ‖e_complex‖ ≤ ‖e_exact‖ + ‖∫(ω_complex − ω_exact)‖ (both integrate the same counts).
            let bound = rms_exact + rms(bound_angle);
            assert!(e <= bound, "{name} {cal_name}: {e:.3}° exceeds the bound {bound:.3}°");
            bounds.push(bound);
        }
        println!("{line}   (complex bounds {:.3}, {:.3})", bounds[0], bounds[1]);
        complex_bounds.extend(bounds);
    }
    // The simplified calibrations leave errors beyond anything the complex fits allow. Per
    // segment that need not hold in every repetition (offset, scale and temperature errors
    // have random signs and may nearly cancel on one segment), so the claim is on the mean
    // over segments and repetitions; the rate-driven part is checked segment by segment in
    // `simplified_calibrations_drift_over_strides_…`.
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (s_mean, c_mean) = (mean(&simplified_errors), mean(&complex_bounds));
    println!("mean simplified {s_mean:.3}°, mean complex bound {c_mean:.3}°");
    assert!(s_mean > c_mean, "simplified mean {s_mean:.3}° within the complex bound {c_mean:.3}°");
}

/// The scale a fit without a velocity term absorbs from the true sensor: the rate-weighted
/// mean of the true scale over the hand-turned rotation's rate profile
/// θ̇(t) = (2θ/T) sin²(πt/T) (the recorder's), ∫ω dt / ∫ω/s(ω) dt.
fn absorbed_scale(model: &ImuCalibration, axis: usize, spec: &optimizer::simulate::sessions::SessionSpec) -> f64 {
    let n = (spec.rotation_s * spec.sample_rate_hz).round() as usize;
    let peak = 2.0 * spec.rotation_angle_deg / spec.rotation_s;
    let (mut num, mut den) = (0.0, 0.0);
    for k in 0..n {
        let w = peak * (std::f64::consts::PI * k as f64 / n as f64).sin().powi(2);
        if w.abs() > 1e-9 {
            num += w;
            den += w / true_scale(model, axis, w);
        }
    }
    num / den
}

#[test]
fn simplified_calibrations_drift_over_strides_with_the_rate_and_complex_ones_do_not() {
    // The motion-induced part of a calibration's rate error: its error on the recorded counts
    // minus its error on counts of the same instant with the rate set to zero (same
    // acceleration, same temperature), which removes offsets and g-sensitivity. Integrated
    // from one right heel strike to another, whole strides apart, a constant scale error
    // contributes only scale × the small stride-to-stride change of angle, while the velocity
    // dependence of the true scale, s(ω) = 1 + k₁ω/500 + k₂(ω/500)², leaves a drift of about
    // k₁/500·∫ω² dt that no constant scale can absorb. The bounds come from each fit's model
    // of error (standard errors and equipment errors, `gyro_error_model`).
    let sim = bundled();
    let cfg = &sim.config;
    let spec = &cfg.sensor;
    let dt = 1.0 / cfg.imu_rate_hz;
    let right: Vec<f64> = sim.heel_strikes.iter().filter(|h| h.right).map(|h| h.time_s).collect();
    let t0 = *right.iter().find(|&&t| t >= 10.0).unwrap();
    let t1 = *right.iter().rev().find(|&&t| t <= 25.0).unwrap();
    let (k0, k1) = ((t0 * cfg.imu_rate_hz).round() as usize, (t1 * cfg.imu_rate_hz).round() as usize);
    let exact = sim.exact_calibration();
    let integral = |v: &[f64]| integrate_trapezoidal(v, dt).last().copied().unwrap();
    for seg in [2, 3] {
        let name = SEGMENTS[seg];
        let ts = &sim.true_sensors[seg];
        let model = &ts.model;
        let axis = ts.mounting.sagittal_mapping().gyro_axis.axis;
        let pe = convert(&exact, sim, seg);
        let w: Vec<f64> = pe.gyr[axis][k0..=k1].to_vec();
        let others: Vec<Vec<f64>> = (0..3).filter(|&a| a != axis).map(|a| pe.gyr[a][k0..=k1].to_vec()).collect();
        let int_w = integral(&w).abs();
        let int_abs_w = integral(&w.iter().map(|x| x.abs()).collect::<Vec<_>>());
        let int_others: f64 = others.iter().map(|o| integral(o).abs()).sum();
        let temps = &sim.outputs[seg].temperature_c[k0..=k1];
        let dt_max = temps.iter().map(|t| (t - model.reference_temperature).abs()).fold(0.0, f64::max);
        let dt_range = temps.iter().fold(f64::MIN, |a, &t| a.max(t)) - temps.iter().fold(f64::MAX, |a, &t| a.min(t));
        // Counts of the same instants with zero rate.
        let n = k1 - k0 + 1;
        let mut ua0: [Vec<f64>; 3] = std::array::from_fn(|_| Vec::with_capacity(n));
        let mut ug0: [Vec<f64>; 3] = std::array::from_fn(|_| Vec::with_capacity(n));
        for k in k0..=k1 {
            let acc = std::array::from_fn(|i| sim.true_physical[seg].acc[i][k]);
            let (ua, ug) = counts_for(&exact, model, acc, [0.0; 3], sim.outputs[seg].temperature_c[k]);
            for i in 0..3 {
                ua0[i].push(ua[i]);
                ug0[i].push(ug[i]);
            }
        }
        let motion_drift = |cal: &CalibrationFile| {
            let imu = &cal.imus[name];
            let o = &sim.outputs[seg];
            let slice = |v: &[Vec<f64>; 3]| -> [Vec<f64>; 3] { std::array::from_fn(|i| v[i][k0..=k1].to_vec()) };
            let (acc, gyr) = (slice(&o.acc_counts), slice(&o.gyr_counts));
            let recorded = convert_segment(cal, imu, &acc, &gyr, Some(temps));
            let still = convert_segment(cal, imu, &ua0, &ug0, Some(temps));
            let e: Vec<f64> = (0..n).map(|j| recorded.gyr[axis][j] - still.gyr[axis][j] - w[j]).collect();
            integral(&e).abs()
        };
        let true_tc = spec.gyro_sensitivity_tc_per_c;
        // The velocity error no constant scale can absorb, from the true sensor's profile: a
        // fit without a velocity term absorbs s̄, the true scale averaged over its rotations'
        // rates, and leaves ∫(s̄ − s(ω))ω dt (sensor-axis rate ω = sign · sagittal rate).
        let sign = ts.mounting.sagittal_mapping().gyro_axis.sign();
        let s_bar = absorbed_scale(model, axis, &cfg.simplified.main);
        let velocity_error =
            integral(&w.iter().map(|x| (s_bar - true_scale(model, axis, sign * x)) * x).collect::<Vec<_>>()).abs();
        let (mut lows, mut highs) = (Vec::new(), Vec::new());
        for cal_name in ["cal1", "cal2", "cal3", "cal4"] {
            let cal = sim.calibration(cal_name).unwrap();
            let b = gyro_error_model(sim, cal, name, axis);
            // The calibration's own errors: constant scale (on the net angle change and,
            // through s(ω) ≠ 1, on 1% of ∫|ω|), misalignment (net change of the out-of-plane
            // angles) and the temperature terms.
            let own = b.scale * 1.01 * (int_w + 0.01 * int_abs_w)
                + b.misalignment * 1.01 * int_others
                + b.scale_tc * (dt_max * int_w + dt_range * int_abs_w)
                + b.scale * true_tc * dt_max * int_abs_w;
            let d = motion_drift(cal);
            if cal.protocol == "simplified" {
                // At least that velocity error (1% off for ω′ ≠ ω), less the fit's own errors.
                let low = 0.99 * velocity_error - own;
                println!("{name} {cal_name} (simplified): drift {d:.3}° ≥ {low:.3}°");
                assert!(d >= low, "{name} {cal_name}: drift {d:.3}° below {low:.3}°");
                lows.push(low);
            } else {
                // At most the table's error and interpolation on ∫|ω|, plus its own errors.
                let imu = &cal.imus[name];
                let interp: f64 = integral(
                    &w.iter()
                        .map(|x| (b.table + table_interpolation_error(imu, model, axis, *x)) * 1.01 * x.abs())
                        .collect::<Vec<_>>(),
                );
                let high = interp + own;
                println!("{name} {cal_name} (complex): drift {d:.3}° ≤ {high:.3}°");
                assert!(d <= high, "{name} {cal_name}: drift {d:.3}° above {high:.3}°");
                highs.push(high);
            }
        }
        let (low, high) = (lows.iter().fold(f64::MAX, |a, &x| a.min(x)), highs.iter().fold(0.0, |a: f64, &x| a.max(x)));
        assert!(low > high, "{name}: the bounds do not separate the protocols ({low:.3}° vs {high:.3}°)");
    }
}

#[test]
fn the_bundled_trial_validates() {
    let trial = import_dir(bundled_dir(), &ImportOptions::default()).expect("the bundled trial is valid");
    assert_eq!(trial.segments.len(), 4);
    assert_eq!(trial.joints.len(), 3);
    assert_eq!(trial.calibrations.len(), 4);
    assert_eq!(trial.len(), 3000);
    assert_eq!(trial.calibration_names(), ["cal1", "cal2", "cal3", "cal4"]);
    let protocols: Vec<&str> = trial.calibrations.iter().map(|c| c.file.protocol.as_str()).collect();
    assert_eq!(protocols, ["simplified", "simplified", "complex", "complex"]);
    assert!(trial.segments.iter().all(|s| s.truth_deg.is_some() && s.temperature_c.is_some()));
    // The imported truth is the simulator's (6 decimals on disk).
    let sim = bundled();
    for (seg, rec) in trial.segments.iter().enumerate() {
        let t = rec.truth_deg.as_ref().unwrap();
        assert!(t.iter().zip(&sim.truth_deg[seg]).all(|(a, b)| (a - b).abs() <= 5e-7));
        // The optical reference, resampled from 100 Hz by import, sits within its marker noise.
        let noise = rms(rec.reference_deg.iter().zip(t).map(|(r, t)| r - t));
        assert!(
            noise < 1.5 * sim.config.optical_noise_deg[seg] && noise > 0.5 * sim.config.optical_noise_deg[seg],
            "{noise}"
        );
    }
    // Potentiometers: within the linearity error plus noise and ADC step of the true joints.
    let p = &sim.config.potentiometer;
    let limit = p.max_linearity_error_deg() + 5.0 * p.noise_deg + p.step_deg();
    for j in &trial.joints {
        let prox = trial.segments[j.proximal].truth_deg.as_ref().unwrap();
        let dist = trial.segments[j.distal].truth_deg.as_ref().unwrap();
        let worst = (0..trial.len())
            .map(|k| (j.angle_deg[k] - (j.sign * (prox[k] - dist[k]) + j.offset_deg)).abs())
            .fold(0.0, f64::max);
        assert!(worst <= limit, "{}: {worst} > {limit}", j.name);
    }
}

#[test]
fn regenerating_the_bundled_trial_gives_identical_bytes() {
    let dir = tempfile::tempdir().unwrap();
    bundled().write(dir.path()).unwrap();
    let mut files = Vec::new();
    for entry in walk(bundled_dir()) {
        let rel = entry.strip_prefix(bundled_dir()).unwrap().to_path_buf();
        files.push(rel);
    }
    files.sort();
    let mut regenerated: Vec<_> =
        walk(dir.path()).into_iter().map(|p| p.strip_prefix(dir.path()).unwrap().to_path_buf()).collect();
    regenerated.sort();
    assert_eq!(files, regenerated, "the same set of files");
    for rel in &files {
        let a = std::fs::read(bundled_dir().join(rel)).unwrap();
        let b = std::fs::read(dir.path().join(rel)).unwrap();
        assert!(a == b, "{} differs from a regeneration with seed {BUNDLED_SEED}", rel.display());
    }
}

fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() { out.extend(walk(&p)) } else { out.push(p) }
    }
    out
}

#[test]
fn the_gait_is_in_the_stated_bands() {
    let sim = bundled();
    let range = |v: &[f64]| v.iter().fold((f64::MAX, f64::MIN), |(lo, hi), &x| (lo.min(x), hi.max(x)));
    let n = sim.imu_time_s.len();
    let t = &sim.truth_deg;
    let (trunk, thigh) = (range(&t[0]), range(&t[1]));
    let knee: Vec<f64> = (0..n).map(|k| t[1][k] - t[2][k]).collect();
    let ankle: Vec<f64> = (0..n).map(|k| t[3][k] - t[2][k]).collect();
    let (kr, ar) = (range(&knee), range(&ankle));
    println!("trunk {trunk:?} thigh {thigh:?} knee {kr:?} ankle {ar:?}");
    // Thigh about +25/−15°, knee flexion peak about 55°, ankle about ±15°, trunk a few degrees
    // of forward lean.
    assert!((20.0..=30.0).contains(&thigh.1) && (-20.0..=-10.0).contains(&thigh.0));
    assert!((50.0..=60.0).contains(&kr.1) && (0.0..=8.0).contains(&kr.0));
    assert!((8.0..=18.0).contains(&ar.1) && (-18.0..=-10.0).contains(&ar.0));
    assert!(trunk.1 < 0.0 && trunk.0 > -10.0 && (1.0..=8.0).contains(&(trunk.1 - trunk.0)));

    // Stride periods from right heel strike to right heel strike.
    let right: Vec<f64> = sim.heel_strikes.iter().filter(|h| h.right).map(|h| h.time_s).collect();
    assert!(right.len() >= 30);
    for w in right.windows(2) {
        assert!((1.6..=2.0).contains(&(w[1] - w[0])), "stride of {} s", w[1] - w[0]);
    }

    // Each stride: a loading-response knee bump in early stance and the swing peak.
    let dt = 1.0 / sim.config.imu_rate_hz;
    for w in right.windows(2) {
        let (a, b) = ((w[0] / dt).ceil() as usize, ((w[1] / dt).floor() as usize).min(n - 1));
        let len = b - a;
        let early = &knee[a..a + len * 30 / 100];
        let bump = early.iter().fold(f64::MIN, |m, &x| m.max(x));
        assert!((12.0..=25.0).contains(&bump), "loading-response peak {bump}");
        assert!(bump > early[0] + 5.0 && bump > *early.last().unwrap() + 2.0, "no loading-response bump");
        let swing = knee[a + len * 55 / 100..b].iter().fold(f64::MIN, |m, &x| m.max(x));
        assert!((48.0..=62.0).contains(&swing), "swing peak {swing}");
    }

    // The foot accelerometer (true specific force, window means) shows a heel-strike peak
    // after every right heel strike: above 1.2 g (the configured impact is 2 g × 0.8…1.2 on
    // top of gravity, attenuated by the 20 ms window mean), and clearly above mid-stance.
    let foot = &sim.true_physical[3];
    let norm: Vec<f64> = (0..n).map(|k| (0..3).map(|i| foot.acc[i][k].powi(2)).sum::<f64>().sqrt()).collect();
    for &hs in right.iter().filter(|&&t| t + 1.0 < sim.config.duration_s) {
        let k = (hs / dt).round() as usize;
        let peak = norm[k.saturating_sub(1)..k + 5].iter().fold(f64::MIN, |m, &x| m.max(x));
        let mid_stance = norm[k + 25];
        assert!(peak > 1.2 * GRAVITY, "heel strike at {hs:.2} s: peak {peak:.2} m/s²");
        assert!(peak > mid_stance + 2.0, "heel strike at {hs:.2} s: peak {peak:.2} vs mid-stance {mid_stance:.2}");
    }
    assert_eq!(sim.clipped_samples, 0);
}

#[test]
fn the_sensors_warm_up_by_one_to_two_degrees() {
    let sim = bundled();
    for o in &sim.outputs {
        let rise = o.temperature_c.last().unwrap() - o.temperature_c[0];
        assert!((1.0..=2.0).contains(&rise), "{rise}");
        assert!(o.temperature_c.windows(2).all(|w| w[1] >= w[0]));
    }
}

#[test]
fn different_seeds_give_different_trials_and_the_same_seed_the_same() {
    let mut a = SimulationConfig::new(1);
    a.duration_s = 5.0;
    let mut b = a.clone();
    b.seed = 2;
    let (x, y, z) = (simulate(&a), simulate(&a), simulate(&b));
    assert_eq!(x.outputs, y.outputs);
    assert_eq!(x.truth_deg, y.truth_deg);
    assert_ne!(x.outputs, z.outputs);
    assert_ne!(x.truth_deg, z.truth_deg);
}
