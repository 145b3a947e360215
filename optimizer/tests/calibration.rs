//! Calibration fitting checked against the truth: sessions of every protocol recorded by
//! the simulator from a known sensor model (`simulate::sessions`), fitted, and compared with
//! that model; how the hand-turned angle's error propagates to gyro scale; multipose against
//! Ferraris on the same sensor; and every bad-session case.
//!
//! Tolerances are stated per protocol and noise level (`SessionNoise::NONE` = quantisation
//! only, `TYPICAL` = a consumer MEMS IMU at 200 Hz); docs/calibration.md lists the errors
//! measured.

use nalgebra::{Matrix3, Vector3};
use optimizer::calibration::convert::counts_for;
use optimizer::calibration::session::Section;
use optimizer::calibration::{FitOptions, ImuCalibration, Protocol, RateCorrection, RateForm, Session, fit_session};
use optimizer::numeric::SeededRng;
use optimizer::simulate::calibrations::{SensorSpec, true_model};
use optimizer::simulate::sessions::{SessionNoise, SessionSpec, record_session, strip_labels};

fn mat(m: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| m[i][j])
}

/// A true sensor: the simulator's datasheet draw; `linear` drops the velocity-dependent
/// scale (for protocols that do not model it).
fn truth(seed: u64, linear: bool) -> ImuCalibration {
    let mut rng = SeededRng::derived(seed, &["test", "calibration_truth"]);
    let mut m = true_model(&SensorSpec::default(), &mut rng);
    if linear {
        m.gyroscope.rate_correction = RateCorrection::None;
    }
    m
}

fn options(spec: &SessionSpec) -> FitOptions {
    FitOptions::default().with_settings(&spec.settings())
}

fn fit(model: &ImuCalibration, spec: &SessionSpec) -> ImuCalibration {
    let session = record_session(model, spec);
    let f = fit_session(&session, spec.protocol, &options(spec)).unwrap_or_else(|p| {
        panic!(
            "{} session must fit: {}",
            spec.protocol.name(),
            p.iter().map(|p| p.to_string()).collect::<Vec<_>>().join("; ")
        )
    });
    f.file.imus["imu"].clone()
}

/// Relative Frobenius error of a gain matrix.
fn rel(fitted: &Matrix3<f64>, truth: &Matrix3<f64>) -> f64 {
    (fitted - truth).norm() / truth.norm()
}

/// The errors of a fitted model against the truth at T₀ (all in physical units):
/// accelerometer gain (relative), accelerometer offset (m/s², at rest), gyroscope gain
/// (relative), gyroscope offset (deg/s at rest in the +z-up pose).
struct Errors {
    acc_gain: f64,
    acc_offset_m_s2: f64,
    gyr_gain: f64,
    gyr_offset_deg_s: f64,
}

fn errors(fitted: &ImuCalibration, truth: &ImuCalibration) -> Errors {
    let ma = mat(&truth.accelerometer.gain);
    let mg = mat(&truth.gyroscope.gain);
    let fa = mat(&fitted.accelerometer.gain);
    let fg = mat(&fitted.gyroscope.gain);
    let ba = Vector3::from(truth.accelerometer.bias) - Vector3::from(fitted.accelerometer.bias);
    // At rest with +z up: the true counts, converted by the fitted model.
    let a = Vector3::new(0.0, 0.0, 9.81);
    let ug = mg.try_inverse().unwrap() * Vector3::zeros()
        + Vector3::from(truth.gyroscope.bias)
        + mat(&truth.gyroscope.g_sensitivity) * a;
    let fitted_rate = fg * (ug - Vector3::from(fitted.gyroscope.bias) - mat(&fitted.gyroscope.g_sensitivity) * a);
    Errors {
        acc_gain: rel(&fa, &ma),
        acc_offset_m_s2: (fa * ba).norm(),
        gyr_gain: rel(&fg, &mg),
        gyr_offset_deg_s: fitted_rate.norm(),
    }
}

/// The rotation Q with `fitted ≈ Q · truth` for a frame-free fit (multipose): the polar
/// factor of fitted · truth⁻¹.
fn frame(fitted: &Matrix3<f64>, truth: &Matrix3<f64>) -> Matrix3<f64> {
    let x = fitted * truth.try_inverse().unwrap();
    let svd = x.svd(true, true);
    svd.u.unwrap() * svd.v_t.unwrap()
}

#[test]
fn ferraris_recovers_the_true_sensor_at_each_noise_level() {
    let model = truth(1, true);
    // (noise, accel gain, accel offset m/s², gyro gain, gyro offset deg/s). Without noise the
    // rounding of a constant reading is not averaged out: up to half a count per axis, i.e.
    // 1.2e-4 of the accelerometer's 2g span (4096 counts/g), 1.2e-3 m/s² of offset, and
    // 0.5/65.5 = 7.6e-3 deg/s of gyro offset per axis. Typical noise dithers the rounding;
    // its white part averages to ~0.3 count over a 3 s pose.
    for (noise, tol) in
        [(SessionNoise::NONE, (3e-4, 3e-3, 3e-4, 1.5e-2)), (SessionNoise::TYPICAL, (3e-4, 3e-3, 3e-4, 1.5e-2))]
    {
        let mut spec = SessionSpec::new(Protocol::Ferraris, 2);
        spec.noise = noise;
        let e = errors(&fit(&model, &spec), &model);
        println!(
            "ferraris {noise:?}: acc gain {:.1e}, acc offset {:.1e} m/s², gyro gain {:.1e}, gyro offset {:.1e} deg/s",
            e.acc_gain, e.acc_offset_m_s2, e.gyr_gain, e.gyr_offset_deg_s
        );
        assert!(e.acc_gain < tol.0, "acc gain {}", e.acc_gain);
        assert!(e.acc_offset_m_s2 < tol.1, "acc offset {}", e.acc_offset_m_s2);
        assert!(e.gyr_gain < tol.2, "gyro gain {}", e.gyr_gain);
        assert!(e.gyr_offset_deg_s < tol.3, "gyro offset {}", e.gyr_offset_deg_s);
    }
}

#[test]
fn the_hand_turned_angle_error_becomes_gyro_scale_error_of_minus_delta_over_the_turn() {
    // Stated 90° turns (the paper's wheel) that really turn 90° + δ: M_g = stated · W⁻¹ with W
    // proportional to the real angle, so every axis's scale is off by stated/(stated+δ) − 1.
    // Measured against the fit of an exact 90° session of the same sensor, which cancels what
    // quantisation leaves in both (~3e-4 of scale).
    let model = truth(3, true);
    let scales = |delta: f64| -> [f64; 3] {
        let mut spec = SessionSpec::new(Protocol::Ferraris, 4);
        spec.rotation_angle_deg = -90.0;
        spec.rotation_angle_error_deg = delta;
        spec.noise = SessionNoise::NONE;
        let fitted = fit(&model, &spec);
        let mg = mat(&model.gyroscope.gain);
        let fg = mat(&fitted.gyroscope.gain);
        // Per axis: the scale the fit gives a rate about that axis, against the truth's.
        std::array::from_fn(|axis| (fg * mg.try_inverse().unwrap().column(axis).into_owned())[axis])
    };
    let exact = scales(0.0);
    for delta in [0.5, 1.0, 2.0] {
        let expected = 90.0 / (90.0 + delta) - 1.0;
        let s = scales(delta);
        for axis in 0..3 {
            let got = s[axis] / exact[axis] - 1.0;
            println!("δ = {delta}°: axis {axis} scale error {got:.5} (predicted {expected:.5})");
            // What remains is the rounding of the rotation's samples, ~1e-5 of the integral.
            assert!((got - expected).abs() < 5e-5, "δ = {delta}: axis {axis} {got} vs {expected}");
        }
    }
}

#[test]
fn multipose_recovers_the_sensor_up_to_its_frame() {
    let model = truth(5, true);
    for (noise, tol) in [(SessionNoise::NONE, (3e-4, 1e-3)), (SessionNoise::TYPICAL, (1e-3, 3e-3))] {
        let mut spec = SessionSpec::new(Protocol::Multipose, 6);
        spec.noise = noise;
        let fitted = fit(&model, &spec);
        let (ma, fa) = (mat(&model.accelerometer.gain), mat(&fitted.accelerometer.gain));
        let q = frame(&fa, &ma);
        let acc = rel(&(q.transpose() * fa), &ma);
        let gyr = rel(&(q.transpose() * mat(&fitted.gyroscope.gain)), &mat(&model.gyroscope.gain));
        println!("multipose {noise:?}: acc gain {acc:.1e}, gyro gain {gyr:.1e} (in the true frame)");
        assert!(acc < tol.0, "acc {acc}");
        assert!(gyr < tol.1, "gyro {gyr}");
    }
}

#[test]
fn multipose_without_equipment_is_at_least_as_accurate_as_the_hand_wheel_ferraris() {
    // The same sensor; Ferraris as the paper's simplified protocol (90° hand turns, 1° off),
    // multipose with no reference at all. Compared in the true frame, gyro gain and
    // accelerometer gain.
    let model = truth(7, true);
    let mut ferraris = SessionSpec::new(Protocol::Ferraris, 8);
    ferraris.rotation_angle_deg = -90.0;
    ferraris.rotation_angle_error_deg = 1.0;
    let f = errors(&fit(&model, &ferraris), &model);
    let m_fit = fit(&model, &SessionSpec::new(Protocol::Multipose, 8));
    let q = frame(&mat(&m_fit.accelerometer.gain), &mat(&model.accelerometer.gain));
    let m_gyr = rel(&(q.transpose() * mat(&m_fit.gyroscope.gain)), &mat(&model.gyroscope.gain));
    let m_acc = rel(&(q.transpose() * mat(&m_fit.accelerometer.gain)), &mat(&model.accelerometer.gain));
    println!(
        "gyro gain: multipose {m_gyr:.1e}, ferraris {:.1e}; acc gain: multipose {m_acc:.1e}, ferraris {:.1e}",
        f.gyr_gain, f.acc_gain
    );
    assert!(m_gyr <= f.gyr_gain, "multipose gyro {m_gyr} vs ferraris {}", f.gyr_gain);
}

/// The rate error of `fitted` against `truth` about each axis at `rates` (deg/s), largest.
fn worst_rate_error(fitted: &ImuCalibration, truth: &ImuCalibration, rates: &[f64]) -> f64 {
    let file = optimizer::calibration::CalibrationFile {
        format_version: 1,
        protocol: "t".into(),
        units: optimizer::calibration::fit::fitted_units(),
        provenance: Default::default(),
        imus: Default::default(),
    };
    let mut worst = 0.0f64;
    for axis in 0..3 {
        for &w in rates {
            let mut up = [0.0; 3];
            up[axis] = 9.81;
            let mut rate = [0.0; 3];
            rate[axis] = w;
            let (ua, ug) = counts_for(&file, truth, up, rate, truth.reference_temperature);
            let p = optimizer::calibration::convert::convert_segment(
                &file,
                fitted,
                &ua.map(|x| vec![x]),
                &ug.map(|x| vec![x]),
                None,
            );
            worst = worst.max((p.gyr[axis][0] - w).abs());
        }
    }
    worst
}

#[test]
fn turntable_recovers_the_velocity_dependent_scale_as_a_table() {
    let model = truth(9, false);
    let rates: Vec<f64> = [-450.0, -420.0, -300.0, -250.0, -100.0, 100.0, 150.0, 300.0, 350.0, 450.0].into();
    for (noise, tol) in [(SessionNoise::NONE, 0.02), (SessionNoise::TYPICAL, 0.05)] {
        let mut spec = SessionSpec::new(Protocol::Turntable, 10);
        spec.noise = noise;
        let fitted = fit(&model, &spec);
        let table = worst_rate_error(&fitted, &model, &rates);
        // Without the correction (the same linear part), for scale: the velocity term's size.
        let mut linear = fitted.clone();
        linear.gyroscope.rate_correction = RateCorrection::None;
        let none = worst_rate_error(&linear, &model, &rates);
        println!("turntable {noise:?}: worst rate error with table {table:.3} deg/s, without {none:.3} deg/s");
        assert!(table < tol, "table {table}");
        assert!(none > 10.0 * table, "the velocity term must matter: {none} vs {table}");
        assert!(
            matches!(fitted.gyroscope.rate_correction, RateCorrection::Table { valid_range_deg_s, .. } if valid_range_deg_s == 450.0)
        );
    }
}

#[test]
fn an_odd_polynomial_fits_a_symmetric_velocity_term_but_not_an_asymmetric_one() {
    let rates: Vec<f64> = [-450.0, -300.0, -100.0, 100.0, 300.0, 450.0].into();
    let mut spec = SessionSpec::new(Protocol::Turntable, 11);
    spec.noise = SessionNoise::NONE;
    let opts = FitOptions { rate_form: RateForm::OddPolynomial { degree: 5 }, ..options(&spec) };
    // Symmetric truth: s(ω) = 1 + k₂ (ω/500)², an odd polynomial ω + k₂ω³/500² exactly.
    let mut symmetric = truth(12, false);
    if let RateCorrection::Table { rates_deg_s, scales, .. } = &mut symmetric.gyroscope.rate_correction {
        for (axis, s) in scales.iter_mut().enumerate() {
            let k2 = [0.003, -0.002, 0.0025][axis];
            for (v, w) in s.iter_mut().zip(rates_deg_s.iter()) {
                *v = 1.0 + k2 * (w / 500.0).powi(2);
            }
        }
    }
    let fit_with = |model: &ImuCalibration| {
        let session = record_session(model, &spec);
        fit_session(&session, Protocol::Turntable, &opts).unwrap().file.imus["imu"].clone()
    };
    let sym = worst_rate_error(&fit_with(&symmetric), &symmetric, &rates);
    let asymmetric = truth(12, false);
    let asym = worst_rate_error(&fit_with(&asymmetric), &asymmetric, &rates);
    println!(
        "odd polynomial, degree 5: worst rate error {sym:.3} deg/s (symmetric truth), {asym:.3} deg/s (asymmetric)"
    );
    assert!(sym < 0.02, "symmetric {sym}");
    assert!(asym > 5.0 * sym, "asymmetric {asym} vs symmetric {sym}");
}

#[test]
fn temperature_recovers_the_linear_temperature_terms() {
    let model = truth(13, true);
    for noise in [SessionNoise::NONE, SessionNoise::TYPICAL] {
        let mut spec = SessionSpec::new(Protocol::Temperature, 14);
        spec.noise = noise;
        let fitted = fit(&model, &spec);
        // Offsets' temperature coefficients, in physical units per °C.
        let ma = mat(&model.accelerometer.gain);
        let mg = mat(&model.gyroscope.gain);
        let db_a =
            ma * (Vector3::from(fitted.accelerometer.bias_per_degc) - Vector3::from(model.accelerometer.bias_per_degc));
        let db_g = mg * (Vector3::from(fitted.gyroscope.bias_per_degc) - Vector3::from(model.gyroscope.bias_per_degc));
        let dm_a = rel(&mat(&fitted.accelerometer.gain_per_degc), &mat(&model.accelerometer.gain_per_degc));
        let dm_g = rel(&mat(&fitted.gyroscope.gain_per_degc), &mat(&model.gyroscope.gain_per_degc));
        println!(
            "temperature {noise:?}: accel offset TC error {:.1e} m/s²/°C, gyro offset TC error {:.1e} deg/s/°C, \
             accel gain TC {dm_a:.1e} relative, gyro gain TC {dm_g:.1e} relative",
            db_a.norm(),
            db_g.norm()
        );
        let e = errors(&fitted, &model);
        assert!(db_a.norm() < 2e-4, "accel offset TC {}", db_a.norm());
        assert!(db_g.norm() < 2e-3, "gyro offset TC {}", db_g.norm());
        // The gain changes by ~6e-3 over the 30 °C ramp; each plateau's rounding (1.2e-4 of
        // the gain) is ~2 % of that change.
        assert!(dm_a < 0.1 && dm_g < 0.1, "gain TC {dm_a} {dm_g}");
        assert!(e.acc_gain < 1e-3 && e.gyr_gain < 1e-3, "at T₀: {} {}", e.acc_gain, e.gyr_gain);
    }
}

#[test]
fn detection_without_labels_finds_the_same_sections_and_the_same_fit() {
    let model = truth(15, true);
    for protocol in [Protocol::Ferraris, Protocol::Multipose] {
        let spec = SessionSpec::new(protocol, 16);
        let session = record_session(&model, &spec);
        let labelled = fit_session(&session, protocol, &options(&spec)).unwrap();
        let detected = fit_session(&strip_labels(session), protocol, &options(&spec))
            .unwrap_or_else(|p| panic!("{}: {p:?}", protocol.name()));
        let labels = |f: &optimizer::calibration::Fit| {
            // Detection also finds the holds before and after each rotation (more samples of
            // that pose), so the sets of labels are compared.
            let mut l: Vec<String> = f.sections.iter().map(|s| s.label.clone()).collect();
            l.sort();
            l.dedup();
            l
        };
        assert_eq!(labels(&labelled), labels(&detected), "{}", protocol.name());
        let (a, b) = (&labelled.file.imus["imu"], &detected.file.imus["imu"]);
        let d = rel(&mat(&b.gyroscope.gain), &mat(&a.gyroscope.gain));
        let d_acc = rel(&mat(&b.accelerometer.gain), &mat(&a.accelerometer.gain));
        println!("{}: detected vs labelled gyro gain {d:.1e}, acc gain {d_acc:.1e}", protocol.name());
        assert!(d < 1e-3 && d_acc < 1e-3, "{}: {d} {d_acc}", protocol.name());
    }
}

// --- bad sessions -------------------------------------------------------------------------

fn ferraris_session() -> (Session, FitOptions) {
    let spec = SessionSpec::new(Protocol::Ferraris, 20);
    (record_session(&truth(21, true), &spec), options(&spec))
}

fn problems(session: &Session, protocol: Protocol, o: &FitOptions) -> Vec<String> {
    match fit_session(session, protocol, o) {
        Ok(_) => Vec::new(),
        Err(p) => p.iter().map(|p| p.to_string()).collect(),
    }
}

fn relabel(session: &mut Session, from: &str, to: &str) {
    for s in session.labelled.as_mut().unwrap() {
        if s.label == from {
            s.label = to.into();
        }
    }
}

fn section<'a>(session: &'a Session, label: &str) -> &'a Section {
    session.labelled.as_ref().unwrap().iter().find(|s| s.label == label).unwrap()
}

#[test]
fn a_good_session_has_no_problems() {
    let (s, o) = ferraris_session();
    assert_eq!(problems(&s, Protocol::Ferraris, &o), Vec::<String>::new());
}

#[test]
fn every_problem_of_a_bad_session_is_named_at_once() {
    let (mut s, o) = ferraris_session();
    // Missing pose: y_a dropped.
    s.labelled.as_mut().unwrap().retain(|x| x.label != "y_a");
    // Unknown label.
    relabel(&mut s, "z_a", "z_down");
    // Saturation in x_p.
    let xp = section(&s, "x_p").clone();
    s.gyr[1][xp.start + 10] = 32767.0;
    // Motion during static part y_p: tilt the accelerometer reading by ~10° for half of it.
    let yp = section(&s, "y_p").clone();
    for k in yp.start + yp.len() / 2..yp.end {
        let (a0, a1) = (s.acc[0][k], s.acc[1][k]);
        let (c, sn) = (10f64.to_radians().cos(), 10f64.to_radians().sin());
        s.acc[0][k] = c * a0 - sn * a1;
        s.acc[1][k] = sn * a0 + c * a1;
    }
    // Rotation short of its angle: z_rot loses its last 30 %.
    let zr = section(&s, "z_rot").clone();
    s.labelled.as_mut().unwrap().iter_mut().find(|x| x.label == "z_rot").unwrap().end = zr.start + zr.len() * 7 / 10;
    let p = problems(&s, Protocol::Ferraris, &o);
    let has = |what: &[&str]| p.iter().any(|m| what.iter().all(|w| m.contains(w)));
    assert!(has(&["missing pose y_a"]), "{p:#?}");
    assert!(has(&["unknown label \"z_down\"", "column \"part\""]), "{p:#?}");
    assert!(has(&["missing pose z_a"]), "{p:#?}");
    assert!(has(&["saturation in \"x_p\"", &format!("row {}", xp.start + 12)]), "{p:#?}");
    assert!(has(&["motion during static part \"y_p\""]), "{p:#?}");
    assert!(has(&["rotation \"z_rot\" is short of its stated angle"]), "{p:#?}");
    assert_eq!(p.len(), 6, "{p:#?}");
}

#[test]
fn a_mislabelled_pose_and_a_missing_rotation_are_named() {
    let (mut s, o) = ferraris_session();
    relabel(&mut s, "x_p", "tmp");
    relabel(&mut s, "x_a", "x_p");
    relabel(&mut s, "tmp", "x_a");
    s.labelled.as_mut().unwrap().retain(|x| x.label != "y_rot");
    let p = problems(&s, Protocol::Ferraris, &o);
    assert!(p.iter().any(|m| m.contains("pose \"x_p\" reads gravity along −x rather than +x")), "{p:#?}");
    assert!(p.iter().any(|m| m.contains("pose \"x_a\" reads gravity along +x rather than −x")), "{p:#?}");
    assert!(p.iter().any(|m| m.contains("missing rotation y_rot")), "{p:#?}");
}

#[test]
fn labels_of_another_protocol_are_named() {
    let (s, o) = ferraris_session();
    let p = problems(&s, Protocol::Turntable, &o);
    assert!(p.iter().any(|m| m.contains("label \"x_rot\" is not part of the turntable protocol")), "{p:#?}");
    assert!(p.iter().any(|m| m.contains("missing turntable stage about x in the positive direction")), "{p:#?}");
}

#[test]
fn multipose_poses_that_do_not_span_the_axes_are_named() {
    // Every pose a turn about the sensor's z axis from z-up: gravity always along z.
    let model = truth(22, true);
    let mut spec = SessionSpec::new(Protocol::Multipose, 23);
    spec.multipose_poses = 4;
    let mut s = record_session(&model, &spec);
    let p = problems(&s, Protocol::Multipose, &options(&spec));
    assert!(p.iter().any(|m| m.contains("at least 9 static poses, found 4")), "{p:#?}");
    // Planar gravity directions: replace every static pose by the first one's samples.
    let spec = SessionSpec::new(Protocol::Multipose, 23);
    s = record_session(&model, &spec);
    let first = section(&s, "static").clone();
    let statics: Vec<Section> = s.labelled.as_ref().unwrap().iter().filter(|x| x.label == "static").cloned().collect();
    for st in &statics {
        for k in st.range() {
            let src = first.start + (k - st.start) % first.len();
            for a in 0..3 {
                s.acc[a][k] = s.acc[a][src];
            }
        }
    }
    let p = problems(&s, Protocol::Multipose, &options(&spec));
    assert!(p.iter().any(|m| m.contains("do not span the axes")), "{p:#?}");
}

#[test]
fn a_temperature_session_at_one_temperature_is_named() {
    let model = truth(24, true);
    let mut spec = SessionSpec::new(Protocol::Temperature, 25);
    spec.temperatures_c = vec![25.0];
    let s = record_session(&model, &spec);
    let p = problems(&s, Protocol::Temperature, &options(&spec));
    assert!(p.iter().any(|m| m.contains("pose x_p is recorded at one temperature only")), "{p:#?}");
    let mut no_temp = s.clone();
    no_temp.temperature_c = None;
    let p = problems(&no_temp, Protocol::Temperature, &options(&spec));
    assert!(p.iter().any(|m| m.contains("temperature_c") && m.contains("missing")), "{p:#?}");
}

#[test]
fn fitting_is_deterministic() {
    let model = truth(26, true);
    let spec = SessionSpec::new(Protocol::Multipose, 27);
    let a = fit_session(&record_session(&model, &spec), Protocol::Multipose, &options(&spec)).unwrap();
    let b = fit_session(&record_session(&model, &spec), Protocol::Multipose, &options(&spec)).unwrap();
    assert_eq!(a, b);
}

#[test]
fn standard_errors_match_the_spread_over_repeated_sessions() {
    // The same sensor and motions recorded 24 times with independent white noise: each reported standard
    // error must be the spread of its parameter over the repetitions, within the sampling
    // error of a 24-sample spread (a factor ~1.4 either way at 95 %; 1.6 allowed).
    let model = truth(30, true);
    for (protocol, names) in [
        (
            Protocol::Ferraris,
            ["imus.imu.accelerometer.bias[0]", "imus.imu.gyroscope.gain[1][1]", "imus.imu.gyroscope.bias[2]"],
        ),
        (
            Protocol::Multipose,
            ["imus.imu.accelerometer.bias[0]", "imus.imu.gyroscope.gain[1][1]", "imus.imu.accelerometer.gain[2][2]"],
        ),
    ] {
        let mut values: Vec<[f64; 3]> = Vec::new();
        let mut reported = [0.0; 3];
        for seed in 0..24 {
            let spec = SessionSpec { noise_seed: 100 + seed, ..SessionSpec::new(protocol, 99) };
            let f = fit_session(&record_session(&model, &spec), protocol, &options(&spec)).unwrap();
            let flat = flatten_numbers(&serde_json::to_value(&f.file).unwrap(), String::new());
            values.push(names.map(|n| flat[n]));
            for (i, n) in names.iter().enumerate() {
                reported[i] += f.file.provenance.standard_errors[*n] / 24.0;
            }
        }
        for i in 0..3 {
            let mean = values.iter().map(|v| v[i]).sum::<f64>() / 24.0;
            let sd = (values.iter().map(|v| (v[i] - mean).powi(2)).sum::<f64>() / 23.0).sqrt();
            let ratio = reported[i] / sd;
            println!(
                "{} {}: reported SE {:.3e}, spread over 24 sessions {sd:.3e} (ratio {ratio:.2})",
                protocol.name(),
                names[i],
                reported[i]
            );
            assert!(
                (1.0 / 1.6..=1.6).contains(&ratio),
                "{} {}: SE {} vs spread {sd}",
                protocol.name(),
                names[i],
                reported[i]
            );
        }
    }
}

/// Every number of a JSON value by its path (`accelerometer.gain[0][1]`), from the IMU entry.
fn flatten_numbers(v: &serde_json::Value, path: String) -> std::collections::BTreeMap<String, f64> {
    let mut out = std::collections::BTreeMap::new();
    match v {
        serde_json::Value::Number(n) => {
            out.insert(path, n.as_f64().unwrap());
        }
        serde_json::Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                out.extend(flatten_numbers(x, format!("{path}[{i}]")));
            }
        }
        serde_json::Value::Object(m) => {
            for (k, x) in m {
                let p = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
                out.extend(flatten_numbers(x, p));
            }
        }
        _ => {}
    }
    out
}

#[test]
fn the_temperature_terms_combine_with_a_turntable_fit() {
    // A turntable session at 35 °C and a temperature session (10–40 °C) of a sensor with
    // temperature terms: combined, the file converts the stage rates right at 15 °C too.
    let model = truth(40, false);
    let mut tt = SessionSpec::new(Protocol::Turntable, 41);
    tt.temperatures_c = vec![35.0];
    let mut base = fit_session(&record_session(&model, &tt), Protocol::Turntable, &options(&tt)).unwrap();
    let plain = base.file.imus["imu"].clone();
    let ts = SessionSpec::new(Protocol::Temperature, 42);
    let t_fit = fit_session(&record_session(&model, &ts), Protocol::Temperature, &options(&ts)).unwrap();
    optimizer::calibration::with_temperature_terms(&mut base, &t_fit, Some(35.0));
    let combined = &base.file.imus["imu"];
    let file = optimizer::calibration::CalibrationFile {
        format_version: 1,
        protocol: "t".into(),
        units: optimizer::calibration::fit::fitted_units(),
        provenance: Default::default(),
        imus: Default::default(),
    };
    let error_at = |fitted: &ImuCalibration, temp: f64| {
        let mut worst = 0.0f64;
        for axis in 0..3 {
            for w in [-300.0, 100.0, 300.0] {
                let mut up = [0.0; 3];
                up[(axis + 1) % 3] = 9.81;
                let mut rate = [0.0; 3];
                rate[axis] = w;
                let (ua, ug) = counts_for(&file, &model, up, rate, temp);
                let p = optimizer::calibration::convert::convert_segment(
                    &file,
                    fitted,
                    &ua.map(|x| vec![x]),
                    &ug.map(|x| vec![x]),
                    Some(&[temp]),
                );
                worst = worst.max((p.gyr[axis][0] - w).abs());
            }
        }
        worst
    };
    let (plain_err, combined_err) = (error_at(&plain, 15.0), error_at(combined, 15.0));
    println!(
        "turntable fitted at 35 °C, rates at 15 °C: worst error {plain_err:.3} deg/s alone, {combined_err:.3} deg/s with the temperature terms"
    );
    assert!(combined_err < 0.5 * plain_err, "{combined_err} vs {plain_err}");
    assert!(error_at(combined, 35.0) < 0.1, "at the turntable's own temperature: {}", error_at(combined, 35.0));
}
