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

/// How far the complex protocol's table (linear between its rates) departs from the true
/// scale at `w`, before its fit residual.
fn complex_interpolation_error(sim: &SimulatedTrial, model: &ImuCalibration, axis: usize, w: f64) -> f64 {
    let rates = sim.config.complex.velocity_table.as_ref().expect("complex protocol has a table").rates_deg_s.clone();
    let scales: [Vec<f64>; 3] = std::array::from_fn(|a| rates.iter().map(|&r| true_scale(model, a, r)).collect());
    let table = RateCorrection::Table { rates_deg_s: rates, scales, valid_range_deg_s: 500.0 };
    let w = if w.abs() < 1e-3 { 1e-3 } else { w };
    (table.apply(axis, w) / w - true_scale(model, axis, w)).abs()
}

#[test]
fn complex_calibrations_stay_within_the_error_their_residuals_allow_and_simplified_ones_do_not() {
    let sim = bundled();
    let cfg = &sim.config;
    let c = &cfg.complex;
    let spec = &cfg.sensor;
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
        // Bound on the angle error ∫(ω_complex − ω_exact) from the complex protocol's
        // configured error magnitudes. Terms with a constant coefficient act on the net change
        // of what they multiply (a scale error c gives c·∫ω, not c·∫|ω|); terms that vary with
        // rate or temperature act on ∫|ω|:
        // * offset and its temperature term, and the accelerometer offset seen through G: × t;
        // * constant scale error and the mean temperature part of the scale: × |∫ω|;
        // * the scale's temperature change within the window, the table residual and the
        //   table's interpolation error: × ∫|ω|;
        // * misalignment into the out-of-plane axes: × |∫ω_other|;
        // * g-sensitivity error (and the accelerometer's scale error seen through G): × |∫a|.
        let g_dps_per_m_s2 = spec.gyro_g_sensitivity_deg_s_per_g / optimizer::STANDARD_GRAVITY;
        let dt_range = temps.iter().fold(f64::MIN, |a, &t| a.max(t)) - temps.iter().fold(f64::MAX, |a, &t| a.min(t));
        let offset = c.gyro_bias_deg_s.1
            + c.gyro_bias_tc_relative * spec.gyro_offset_tc_deg_s_per_c * dt_max
            + g_dps_per_m_s2 * 3.0 * c.accel_bias_mg * 1e-3 * optimizer::STANDARD_GRAVITY;
        let scale_tc = c.gyro_scale_tc_relative * spec.gyro_sensitivity_tc_per_c;
        let constant_scale = c.gyro_scale.1 + scale_tc * dt_max;
        let residual = c.velocity_table.as_ref().unwrap().scale_residual;
        let g_rel = c.gyro_g_sensitivity_relative.unwrap() + c.accel_scale + 2.0 * c.accel_misalignment;
        let ax = map.gyro_axis.axis;
        let series = |f: &dyn Fn(usize) -> f64| integrate_trapezoidal(&range.clone().map(f).collect::<Vec<_>>(), dt);
        let net_w = series(&|k| pe.gyr[ax][k]);
        let abs_w = series(&|k| {
            let w = pe.gyr[ax][k];
            (scale_tc * dt_range + residual + complex_interpolation_error(sim, model, ax, w)) * w.abs()
        });
        let net_other: Vec<Vec<f64>> = (0..3).filter(|&a| a != ax).map(|a| series(&|k| pe.gyr[a][k])).collect();
        let net_acc: Vec<Vec<f64>> = (0..3).map(|a| series(&|k| pe.acc[a][k])).collect();
        let bound_angle = (0..range.len()).map(|j| {
            let t = j as f64 * dt;
            // 2% for the sensitivity tolerance the gain carries into every term.
            1.02 * (offset * t
                + constant_scale * net_w[j].abs()
                + abs_w[j]
                + c.gyro_misalignment * net_other.iter().map(|o| o[j].abs()).sum::<f64>()
                + g_rel * g_dps_per_m_s2 * net_acc.iter().map(|a| a[j].abs()).sum::<f64>())
        });
        // ‖e_complex‖ ≤ ‖e_exact‖ + ‖∫(ω_complex − ω_exact)‖ (both integrate the same counts).
        let complex_bound = rms_exact + rms(bound_angle);
        let mut line = format!("{name:>8} {rms_exact:>8.3}");
        let mut simplified = Vec::new();
        for cal_name in ["cal1", "cal2", "cal3", "cal4"] {
            let cal = sim.calibration(cal_name).unwrap();
            let rate = sagittal_rate(sim, seg, &convert(cal, sim, seg));
            let e = rms(gyro_angle_error(sim, seg, &rate, range.clone()).into_iter());
            line += &format!(" {e:>8.3}");
            if cal.protocol == "complex" {
                assert!(e <= complex_bound, "{name} {cal_name}: {e:.3}° exceeds the bound {complex_bound:.3}°");
            } else {
                simplified.push(e);
            }
        }
        println!("{line}   (complex bound {complex_bound:.3})");
        simplified_errors.extend(simplified);
        complex_bounds.push(complex_bound);
    }
    // The simplified calibrations leave errors beyond anything the complex residuals allow.
    // Per segment that need not hold in every repetition (offset, g-sensitivity, scale and
    // temperature errors have random signs and may nearly cancel on one segment), so the
    // claim is on the mean over segments and repetitions; the rate-driven part is checked
    // segment by segment in `simplified_calibrations_drift_over_strides_…`.
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (s_mean, c_mean) = (mean(&simplified_errors), mean(&complex_bounds));
    println!("mean simplified {s_mean:.3}°, mean complex bound {c_mean:.3}°");
    assert!(s_mean > c_mean, "simplified mean {s_mean:.3}° within the complex bound {c_mean:.3}°");
}

#[test]
fn simplified_calibrations_drift_over_strides_with_the_rate_and_complex_ones_do_not() {
    // The motion-induced part of a calibration's rate error: its error on the recorded counts
    // minus its error on counts of the same instant with the rate set to zero (same
    // acceleration, same temperature), which removes offsets and g-sensitivity. Integrated
    // from one right heel strike to another, whole strides apart, a constant scale error
    // contributes only scale × the small stride-to-stride change of angle, while the velocity
    // dependence of the true scale, s(ω) = 1 + k₁ω/500 + k₂(ω/500)², leaves a drift of about
    // k₁/500·∫ω² dt that no constant scale can absorb.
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
        let s = &cfg.simplified;
        let scale_tc = spec.gyro_sensitivity_tc_per_c;
        // The velocity error no constant scale can absorb, from the true sensor's profile: a
        // protocol without a velocity term fits s̄, the mean true scale at ± its fit rate, and
        // leaves ∫(s̄ − s(ω))ω dt (sensor-axis rate ω = sign · sagittal rate).
        let sign = ts.mounting.sagittal_mapping().gyro_axis.sign();
        let fit = s.scale_fit_rate_deg_s;
        let s_bar = 0.5 * (true_scale(model, axis, fit) + true_scale(model, axis, -fit));
        let velocity_error =
            integral(&w.iter().map(|x| (s_bar - true_scale(model, axis, sign * x)) * x).collect::<Vec<_>>()).abs();
        // Lower bound for the simplified protocol: that error (1% off for ω′ ≠ ω), less the
        // largest contributions of the calibration's own errors: the constant scale error (on
        // the net angle change and, through s(ω) ≠ 1, on 1% of ∫|ω|), misalignment (net change
        // of the out-of-plane angles) and the temperature terms.
        let simplified_low = 0.99 * velocity_error
            - s.gyro_scale.1 * 1.01 * (int_w + 0.01 * int_abs_w)
            - s.gyro_misalignment * 1.01 * int_others
            - s.gyro_scale_tc_relative * scale_tc * (dt_max * int_w + dt_range * int_abs_w)
            - s.gyro_scale.1 * scale_tc * dt_max * int_abs_w;
        // Upper bound for the complex protocol: its table residual and interpolation on ∫|ω|,
        // its constant scale and misalignment errors on the net angle changes, temperature terms.
        let c = &cfg.complex;
        let residual = c.velocity_table.as_ref().unwrap().scale_residual;
        let interp: f64 = integral(
            &w.iter()
                .map(|x| (residual + complex_interpolation_error(sim, model, axis, *x)) * 1.01 * x.abs())
                .collect::<Vec<_>>(),
        );
        let complex_high = interp
            + c.gyro_scale.1 * 1.01 * (int_w + 0.01 * int_abs_w)
            + c.gyro_misalignment * 1.01 * int_others
            + c.gyro_scale_tc_relative * scale_tc * (dt_max * int_w + dt_range * int_abs_w)
            + c.gyro_scale.1 * scale_tc * dt_max * int_abs_w;
        println!(
            "{name}: {:.0} s of whole strides; motion-induced drift bounds: simplified ≥ {simplified_low:.3}°, complex ≤ {complex_high:.3}°",
            t1 - t0
        );
        assert!(simplified_low > complex_high, "{name}: the bounds do not separate the protocols");
        for cal_name in ["cal1", "cal2", "cal3", "cal4"] {
            let cal = sim.calibration(cal_name).unwrap();
            let d = motion_drift(cal);
            println!("  {cal_name} ({}): {d:.3}°", cal.protocol);
            if cal.protocol == "simplified" {
                assert!(d >= simplified_low, "{name} {cal_name}: drift {d:.3}° below {simplified_low:.3}°");
            } else {
                assert!(d <= complex_high, "{name} {cal_name}: drift {d:.3}° above {complex_high:.3}°");
            }
        }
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
