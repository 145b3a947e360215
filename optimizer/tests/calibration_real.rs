//! The imucal regression pair (SPEC §15): fitting imucal's annotated Ferraris session
//! (`<shared>/data/imucal-ferraris/annotated_session.csv`, raw counts at 204.8 Hz) must give a
//! calibration that converts the session's raw samples to the physical values imucal's own
//! result (`example_cal.json`) gives, to 1e-6 relative. imucal's model is applied here
//! independently of kftune's conversion: acc = R_a⁻¹ K_a⁻¹ (raw − b_a),
//! gyr = R_g⁻¹ K_g⁻¹ (raw − K_ga·acc − b_g).
//!
//! The data are read in place and the test skips when they are absent (failing instead when
//! KFTUNE_REQUIRE_SHARED is set, as in CI).

mod common;

use std::path::Path;

use common::real::{self, Loaded};
use nalgebra::{Matrix3, Vector3};
use optimizer::calibration::convert::convert_segment;
use optimizer::calibration::{FitOptions, Protocol, Session, fit_session, read_session};

struct Imucal {
    session: Session,
    acc_mat: Matrix3<f64>,
    b_a: Vector3<f64>,
    gyr_mat: Matrix3<f64>,
    k_ga: Matrix3<f64>,
    b_g: Vector3<f64>,
}

fn read(dir: &Path) -> Result<Imucal, String> {
    let session = read_session(&dir.join("annotated_session.csv"), Some(204.8))
        .map_err(|p| p.iter().map(|p| p.to_string()).collect::<Vec<_>>().join("; "))?;
    let text = std::fs::read_to_string(dir.join("example_cal.json")).map_err(|e| e.to_string())?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| e.to_string())?;
    let m = |k: &str| -> Result<Matrix3<f64>, String> {
        let rows = v[k].as_array().ok_or(format!("example_cal.json: {k} is not a matrix"))?;
        Ok(Matrix3::from_fn(|i, j| rows[i][j].as_f64().unwrap_or(f64::NAN)))
    };
    let vec = |k: &str| -> Result<Vector3<f64>, String> {
        let x = v[k].as_array().ok_or(format!("example_cal.json: {k} is not a vector"))?;
        Ok(Vector3::from_fn(|i, _| x[i].as_f64().unwrap_or(f64::NAN)))
    };
    let inv = |x: Matrix3<f64>| x.try_inverse().ok_or("example_cal.json: a singular matrix".to_string());
    Ok(Imucal {
        session,
        acc_mat: inv(m("R_a")?)? * inv(m("K_a")?)?,
        b_a: vec("b_a")?,
        gyr_mat: inv(m("R_g")?)? * inv(m("K_g")?)?,
        k_ga: m("K_ga")?,
        b_g: vec("b_g")?,
    })
}

#[test]
fn ferraris_fit_reproduces_imucal_physical_values() {
    let data = match real::load("imucal-ferraris", read) {
        Loaded::Present(d) => d,
        Loaded::Absent(missing) => {
            println!("SKIPPED ferraris_fit_reproduces_imucal_physical_values: {} — nothing was checked", missing.0);
            return;
        }
    };
    let s = &data.session;
    let fit = fit_session(s, Protocol::Ferraris, &FitOptions::default())
        .unwrap_or_else(|p| panic!("the session must fit: {p:?}"));
    let imu = &fit.file.imus["imu"];
    let ours = convert_segment(&fit.file, imu, &s.acc, &s.gyr, None);
    let (mut worst_acc, mut worst_gyr) = (0.0f64, 0.0f64);
    for k in 0..s.len() {
        let raw_a = Vector3::new(s.acc[0][k], s.acc[1][k], s.acc[2][k]);
        let raw_g = Vector3::new(s.gyr[0][k], s.gyr[1][k], s.gyr[2][k]);
        let acc = data.acc_mat * (raw_a - data.b_a);
        let gyr = data.gyr_mat * (raw_g - data.k_ga * acc - data.b_g);
        let our_a = Vector3::new(ours.acc[0][k], ours.acc[1][k], ours.acc[2][k]);
        let our_g = Vector3::new(ours.gyr[0][k], ours.gyr[1][k], ours.gyr[2][k]);
        // Relative to the sample's magnitude; at rest the gyro reads a fraction of a deg/s,
        // so its floor is 1 deg/s (1e-6 deg/s absolute there).
        worst_acc = worst_acc.max((our_a - acc).norm() / acc.norm());
        worst_gyr = worst_gyr.max((our_g - gyr).norm() / gyr.norm().max(1.0));
    }
    println!(
        "imucal pair: worst relative difference acc {worst_acc:.2e}, gyr {worst_gyr:.2e} over {} samples",
        s.len()
    );
    assert!(worst_acc <= 1e-6, "accelerometer differs from imucal by {worst_acc:e} relative");
    assert!(worst_gyr <= 1e-6, "gyroscope differs from imucal by {worst_gyr:e} relative");
    // The file states where it came from and how well it fits.
    let p = &fit.file.provenance;
    assert_eq!(p.session.as_deref(), Some("annotated_session.csv"));
    assert!(p.residuals.contains_key("static.accel_error_m_s2_rms"), "{:?}", p.residuals.keys());
    assert!(p.standard_errors.get("imus.imu.gyroscope.gain[0][0]").is_some_and(|e| *e > 0.0));
}

/// The second pair: imucal's example session (already in m/s² and deg/s, 102.4 Hz) with its
/// section list (`start`/`end` samples, end exclusive as imucal's `iloc[start:end]`); the
/// fitted calibration applied to the session reproduces `ferraris_example.csv` (imucal's
/// calibrated first 50 rows).
#[test]
fn ferraris_fit_of_imucal_example_session_reproduces_its_calibrated_rows() {
    type Example = (Session, Vec<[f64; 6]>);
    let read = |dir: &Path| -> Result<Example, String> {
        let bytes = std::fs::read(dir.join("example_ferraris_session.csv")).map_err(|e| e.to_string())?;
        let mut session =
            optimizer::calibration::session::parse_session_csv(&bytes, "example_ferraris_session.csv", 102.4)
                .map_err(|p| format!("{p:?}"))?;
        let list: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join("example_ferraris_session_list.json")).map_err(|e| e.to_string())?,
        )
        .map_err(|e| e.to_string())?;
        let sections = list
            .as_object()
            .ok_or("the section list is not an object")?
            .iter()
            .map(|(label, r)| optimizer::calibration::session::Section {
                label: label.clone(),
                start: r["start"].as_u64().unwrap_or(0) as usize,
                end: r["end"].as_u64().unwrap_or(0) as usize,
            })
            .collect();
        session.labelled = Some(sections);
        let mut rows = Vec::new();
        let mut reader = csv::Reader::from_path(dir.join("ferraris_example.csv")).map_err(|e| e.to_string())?;
        let headers = reader.headers().map_err(|e| e.to_string())?.clone();
        let col = |name: &str| headers.iter().position(|h| h == name).ok_or(format!("ferraris_example.csv: no {name}"));
        let cols = [col("acc_x")?, col("acc_y")?, col("acc_z")?, col("gyr_x")?, col("gyr_y")?, col("gyr_z")?];
        for record in reader.records() {
            let record = record.map_err(|e| e.to_string())?;
            rows.push(cols.map(|c| record[c].parse::<f64>().unwrap_or(f64::NAN)));
        }
        Ok((session, rows))
    };
    let (session, expected) = match real::load("imucal-ferraris", read) {
        Loaded::Present(d) => d,
        Loaded::Absent(missing) => {
            println!(
                "SKIPPED ferraris_fit_of_imucal_example_session_reproduces_its_calibrated_rows: {} — nothing was checked",
                missing.0
            );
            return;
        }
    };
    let fit = fit_session(&session, Protocol::Ferraris, &FitOptions::default())
        .unwrap_or_else(|p| panic!("the example session must fit: {p:?}"));
    let ours = convert_segment(&fit.file, &fit.file.imus["imu"], &session.acc, &session.gyr, None);
    assert_eq!(expected.len(), 50);
    let mut worst = 0.0f64;
    for (k, row) in expected.iter().enumerate() {
        for axis in 0..3 {
            worst = worst.max((ours.acc[axis][k] - row[axis]).abs() / row[axis].abs().max(1.0));
            worst = worst.max((ours.gyr[axis][k] - row[3 + axis]).abs() / row[3 + axis].abs().max(1.0));
        }
    }
    println!("imucal example session: worst relative difference {worst:.2e} over 50 rows");
    assert!(worst <= 1e-6, "differs from imucal's calibrated rows by {worst:e}");
}
