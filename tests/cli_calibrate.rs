//! `kftune calibrate` end to end: the "done when" command on imucal's annotated
//! session (read in place from ../shared, skipped when absent unless KFTUNE_REQUIRE_SHARED is
//! set), a bad session (exit 1, every problem, nothing written), and simulated sessions of
//! every protocol written by `kftune simulate --calibration-sessions`.

use std::path::{Path, PathBuf};
use std::process::Command;

use nalgebra::{Matrix3, Vector3};
use optimizer::calibration::CalibrationFile;

fn kftune() -> Command {
    Command::new(env!("CARGO_BIN_EXE_kftune"))
}

/// `<shared>/data/imucal-ferraris`, or `None` (skip) when absent and not required.
fn imucal_dir() -> Option<PathBuf> {
    let shared = std::env::var_os("KFTUNE_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared"));
    let dir = shared.join("data/imucal-ferraris");
    if dir.is_dir() {
        return Some(dir);
    }
    let required = std::env::var_os("KFTUNE_REQUIRE_SHARED").is_some_and(|v| !v.is_empty() && v != "0");
    assert!(!required, "KFTUNE_REQUIRE_SHARED is set but {} is absent", dir.display());
    println!("SKIPPED: {} is absent — nothing was checked", dir.display());
    None
}

fn matrix(v: &serde_json::Value) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| v[i][j].as_f64().unwrap())
}

fn vector(v: &serde_json::Value) -> Vector3<f64> {
    Vector3::from_fn(|i, _| v[i].as_f64().unwrap())
}

#[test]
fn calibrate_reproduces_imucal_ferraris_result() {
    let Some(dir) = imucal_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("cal.json");
    let run = kftune()
        .args(["calibrate", "--protocol", "ferraris", "--sample-rate-hz", "204.8", "--out"])
        .arg(&out)
        .arg(dir.join("annotated_session.csv"))
        .output()
        .unwrap();
    assert!(run.status.success(), "{}{}", String::from_utf8_lossy(&run.stdout), String::from_utf8_lossy(&run.stderr));
    let file = CalibrationFile::from_json(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let imu = &file.imus["imu"];
    let imucal: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("example_cal.json")).unwrap()).unwrap();
    // imucal: acc = (K_a R_a)⁻¹ (raw − b_a), gyr = (K_g R_g)⁻¹ (raw − K_ga acc − b_g): the same
    // model as the file's M_a, b_a, M_g, b_g, G, so every parameter must agree.
    let m_a = (matrix(&imucal["K_a"]) * matrix(&imucal["R_a"])).try_inverse().unwrap();
    let m_g = (matrix(&imucal["K_g"]) * matrix(&imucal["R_g"])).try_inverse().unwrap();
    let close = |name: &str, ours: f64, theirs: f64, scale: f64| {
        assert!((ours - theirs).abs() <= 1e-9 * scale, "{name}: {ours} vs imucal's {theirs}");
    };
    let mat = |m: &[[f64; 3]; 3]| Matrix3::from_fn(|i, j| m[i][j]);
    for (name, ours, theirs) in [
        ("accelerometer gain", mat(&imu.accelerometer.gain), m_a),
        ("gyroscope gain", mat(&imu.gyroscope.gain), m_g),
        ("g-sensitivity", mat(&imu.gyroscope.g_sensitivity), matrix(&imucal["K_ga"])),
    ] {
        for (o, t) in ours.iter().zip(theirs.iter()) {
            close(name, *o, *t, theirs.amax());
        }
    }
    for (name, ours, theirs) in [
        ("accelerometer bias", Vector3::from(imu.accelerometer.bias), vector(&imucal["b_a"])),
        ("gyroscope bias", Vector3::from(imu.gyroscope.bias), vector(&imucal["b_g"])),
    ] {
        for (o, t) in ours.iter().zip(theirs.iter()) {
            close(name, *o, *t, theirs.amax());
        }
    }
}

#[test]
fn a_bad_session_lists_every_problem_and_writes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let csv = tmp.path().join("bad.csv");
    // Two poses only, one unknown label, and a saturated sample.
    let mut text = String::from("part,acc_x,acc_y,acc_z,gyr_x,gyr_y,gyr_z\n");
    for k in 0..400 {
        let (part, ax) = if k < 200 { ("x_p", 2048.0) } else { ("x_up", -2048.0) };
        let gz = if k == 10 { 32767.0 } else { 1.0 };
        text.push_str(&format!("{part},{ax},3,5,2,-1,{gz}\n"));
    }
    std::fs::write(&csv, text).unwrap();
    let out = tmp.path().join("cal.json");
    let run = kftune()
        .args(["calibrate", "--protocol", "ferraris", "--sample-rate-hz", "100", "--out"])
        .arg(&out)
        .arg(&csv)
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(1));
    let listed = String::from_utf8_lossy(&run.stdout);
    for want in [
        "unknown label \"x_up\"",
        "missing pose x_a",
        "missing pose z_p",
        "missing rotation z_rot",
        "saturation in \"x_p\"",
    ] {
        assert!(listed.contains(want), "{want:?} not in:\n{listed}");
    }
    assert!(!out.exists(), "nothing may be written for a bad session");
}

#[test]
fn simulated_sessions_of_every_protocol_calibrate() {
    let tmp = tempfile::tempdir().unwrap();
    let sessions = tmp.path().join("sessions");
    let run = kftune()
        .args(["simulate", "--seed", "5", "--duration", "5", "--out"])
        .arg(tmp.path().join("trial"))
        .arg("--calibration-sessions")
        .arg(&sessions)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    for protocol in ["ferraris", "turntable", "multipose", "temperature"] {
        let out = tmp.path().join(format!("{protocol}.json"));
        let run = kftune()
            .args(["calibrate", "--protocol", protocol, "--imu", "shank", "--out"])
            .arg(&out)
            .arg(sessions.join(format!("shank-{protocol}")))
            .output()
            .unwrap();
        assert!(
            run.status.success(),
            "{protocol}: {}{}",
            String::from_utf8_lossy(&run.stdout),
            String::from_utf8_lossy(&run.stderr)
        );
        let file = CalibrationFile::from_json(&std::fs::read_to_string(&out).unwrap()).unwrap();
        assert!(file.check().is_empty(), "{protocol}: {:?}", file.check());
        assert!(file.imus.contains_key("shank") && !file.provenance.standard_errors.is_empty(), "{protocol}");
    }
    // The temperature protocol combined with the turntable's.
    let out = tmp.path().join("combined.json");
    let run = kftune()
        .args(["calibrate", "--protocol", "turntable", "--imu", "shank", "--temperature-session"])
        .arg(sessions.join("shank-temperature"))
        .arg("--out")
        .arg(&out)
        .arg(sessions.join("shank-turntable"))
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let file = CalibrationFile::from_json(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let shank = &file.imus["shank"];
    assert!(shank.gyroscope.bias_per_degc.iter().any(|b| *b != 0.0), "temperature terms added");
    assert!(matches!(shank.gyroscope.rate_correction, optimizer::calibration::RateCorrection::Table { .. }));
}
