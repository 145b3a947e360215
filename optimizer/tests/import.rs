//! Import and validation: the bundled trial imports; a set of broken trials, each made from
//! it by one (or several) edits, is rejected with the right message naming the place; import
//! writes nothing; the JSON document form imports to the same trial; streams on other clocks
//! are resampled faithfully.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use optimizer::trial::import::{ImportOptions, document_from_dir, import_dir, import_document};
use optimizer::trial::{Problem, Trial};

fn bundled() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets/bundled-walk")
}

/// A fresh copy of the bundled trial.
fn copy_bundled() -> tempfile::TempDir {
    let tmp = tempfile::tempdir().unwrap();
    copy_dir(&bundled(), tmp.path());
    tmp
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let target = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), target).unwrap();
        }
    }
}

/// Every file's path, length and content hash, to prove nothing was written.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, (u64, u64)> {
    let mut out = BTreeMap::new();
    for e in walk(dir) {
        let bytes = std::fs::read(&e).unwrap();
        let hash =
            bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(*b)).wrapping_mul(0x100_0000_01b3));
        out.insert(e.strip_prefix(dir).unwrap().to_path_buf(), (bytes.len() as u64, hash));
    }
    out
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() { out.extend(walk(&p)) } else { out.push(p) }
    }
    out
}

fn edit(dir: &Path, file: &str, f: impl FnOnce(String) -> String) {
    let p = dir.join(file);
    let text = std::fs::read_to_string(&p).unwrap();
    std::fs::write(&p, f(text)).unwrap();
}

/// Replace the cell of `column` in data row `row` (0-based, after the header) of a CSV file.
fn set_cell(dir: &Path, file: &str, column: &str, row: usize, value: &str) {
    edit(dir, file, |text| {
        let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
        let idx =
            lines[0].split(',').position(|h| h == column).unwrap_or_else(|| panic!("{file} has no column {column}"));
        let mut cells: Vec<String> = lines[row + 1].split(',').map(str::to_string).collect();
        cells[idx] = value.to_string();
        lines[row + 1] = cells.join(",");
        lines.join("\n") + "\n"
    });
}

fn problems_of(dir: &Path) -> Vec<Problem> {
    let before = snapshot(dir);
    let result = import_dir(dir, &ImportOptions::default());
    assert_eq!(snapshot(dir), before, "import must not write anything");
    match result {
        Ok(_) => panic!("the broken trial imported"),
        Err(e) => e.problems,
    }
}

/// Assert that some problem mentions all `needles` (in its rendered form).
fn assert_problem(problems: &[Problem], needles: &[&str]) {
    let rendered: Vec<String> = problems.iter().map(|p| p.to_string()).collect();
    assert!(
        rendered.iter().any(|r| needles.iter().all(|n| r.contains(n))),
        "no problem mentions {needles:?}; problems:\n{}",
        rendered.join("\n")
    );
}

#[test]
fn the_bundled_trial_imports() {
    let t = import_dir(&bundled(), &ImportOptions::default()).unwrap();
    assert_eq!(t.len(), 3000);
    assert_eq!(t.segments.len(), 4);
    assert_eq!(t.joints.len(), 3);
    assert_eq!(t.calibration_names(), ["cal1", "cal2", "cal3", "cal4"]);
}

#[test]
fn broken_trials_are_rejected_with_the_right_message() {
    type Breaker = fn(&Path);
    let cases: Vec<(&str, Breaker, Vec<&str>)> = vec![
        (
            "missing column",
            |d| edit(d, "imu.csv", |t| t.replacen("thigh_acc_y", "thigh_acc_yy", 1)),
            vec!["imu.csv", "thigh_acc_y", "missing column"],
        ),
        (
            "extra column",
            |d| edit(d, "imu.csv", |t| t.replacen("thigh_acc_y", "thigh_acc_yy", 1)),
            vec!["imu.csv", "thigh_acc_yy", "extra column"],
        ),
        (
            "text where a number belongs",
            |d| set_cell(d, "imu.csv", "shank_gyr_z", 41, "abc"),
            vec!["imu.csv", "row 43", "shank_gyr_z", "expected a number, found \"abc\""],
        ),
        (
            "NaN",
            |d| set_cell(d, "reference.csv", "foot_deg", 9, "NaN"),
            vec!["reference.csv", "row 11", "foot_deg", "finite number"],
        ),
        (
            "infinity",
            |d| set_cell(d, "imu.csv", "trunk_temp_c", 0, "inf"),
            vec!["imu.csv", "row 2", "trunk_temp_c", "finite number"],
        ),
        (
            "empty cell",
            |d| set_cell(d, "joints.csv", "knee_deg", 100, ""),
            vec!["joints.csv", "row 102", "knee_deg", "missing value"],
        ),
        (
            "ragged row",
            |d| edit(d, "reference.csv", |t| t.replacen("\n0.010,", "\n0.010,1.0,", 1)),
            vec!["reference.csv", "row 3", "expected 5 fields", "found 6"],
        ),
        (
            "non-monotonic time",
            |d| set_cell(d, "imu.csv", "time_s", 200, "3.000"),
            vec!["imu.csv", "time_s", "must increase strictly"],
        ),
        (
            "irregular time",
            |d| set_cell(d, "imu.csv", "time_s", 200, "3.990"),
            vec!["imu.csv", "time_s", "irregular time step"],
        ),
        (
            "sample rate disagreeing with the time stamps",
            |d| edit(d, "trial.toml", |t| t.replacen("sample_rate_hz = 50.0", "sample_rate_hz = 100.0", 1)),
            vec!["sample_rate_hz", "imply 50.000 Hz"],
        ),
        (
            "unknown segment in a joint",
            |d| edit(d, "trial.toml", |t| t.replacen("distal = \"foot\"", "distal = \"toe\"", 1)),
            vec!["joints.sensors[2].distal", "unknown segment \"toe\""],
        ),
        (
            "calibration for an IMU that does not exist",
            |d| edit(d, "calibrations/cal2.json", |t| t.replacen("\"thigh\":", "\"arm\":", 1)),
            vec!["calibrations/cal2.json", "imus.arm", "does not have"],
        ),
        (
            "calibration missing a segment",
            |d| edit(d, "calibrations/cal2.json", |t| t.replacen("\"thigh\":", "\"arm\":", 1)),
            vec!["calibrations/cal2.json", "no model for segment \"thigh\""],
        ),
        (
            "singular calibration matrix",
            |d| {
                edit(d, "calibrations/cal3.json", |t| {
                    let mut v: serde_json::Value = serde_json::from_str(&t).unwrap();
                    v["imus"]["shank"]["gyroscope"]["gain"][2] = v["imus"]["shank"]["gyroscope"]["gain"][1].clone();
                    serde_json::to_string_pretty(&v).unwrap()
                })
            },
            vec!["calibrations/cal3.json", "imus.shank.gyroscope.gain", "singular"],
        ),
        (
            "unit mismatch",
            |d| {
                edit(d, "calibrations/cal4.json", |t| {
                    t.replacen("\"gyroscope\": \"deg/s\"", "\"gyroscope\": \"deg/h\"", 1)
                })
            },
            vec!["calibrations/cal4.json", "units.gyroscope", "deg/h"],
        ),
        (
            "raw counts with a calibration needing temperature the trial lacks",
            |d| {
                edit(d, "trial.toml", |t| {
                    t.replacen("temperature_column = \"foot_temp_c\"\n", "", 1).replacen(
                        "\"foot_temp_c\"",
                        "\"foot_temp_c_unused\"",
                        0,
                    )
                })
            },
            vec!["imus.foot", "temperature terms"],
        ),
        (
            "bad axis",
            |d| edit(d, "trial.toml", |t| t.replacen("gyro_axis = \"-y\"", "gyro_axis = \"w\"", 1)),
            vec!["segments[3].gyro_axis", "expected an axis"],
        ),
        (
            "unknown manifest field",
            |d| edit(d, "trial.toml", |t| t.replacen("format_version = 1", "format_version = 1\nsampel_rate = 50", 1)),
            vec!["sampel_rate", "unknown field"],
        ),
        (
            "reference not covering the IMU time span",
            |d| {
                edit(d, "reference.csv", |t| {
                    let lines: Vec<&str> = t.lines().collect();
                    lines[..lines.len() - 300].join("\n") + "\n"
                })
            },
            vec!["reference.csv", "every stream must cover the IMU time span"],
        ),
        (
            "physical data with calibrations",
            |d| edit(d, "trial.toml", |t| t.replacen("format = \"raw\"", "format = \"physical\"", 1)),
            vec!["calibrations", "physical"],
        ),
    ];
    for (name, breaker, needles) in cases {
        let tmp = copy_bundled();
        breaker(tmp.path());
        println!("case: {name}");
        let problems = problems_of(tmp.path());
        assert_problem(&problems, &needles);
        // The rest of the trial is fine: no unrelated noise beyond the edit's consequences.
        assert!(problems.len() <= 6, "{name}: {} problems: {:#?}", problems.len(), problems);
    }
}

#[test]
fn length_is_judged_only_against_a_protocol_given_to_import() {
    // SPEC §3: import alone checks that the trial holds data; the study's protocol (not a
    // default the user did not choose) judges its length.
    let tmp = copy_bundled();
    for f in ["imu.csv", "truth.csv"] {
        edit(tmp.path(), f, |t| t.lines().take(1 + 50 * 30).collect::<Vec<_>>().join("\n") + "\n");
    }
    assert_eq!(import_dir(tmp.path(), &ImportOptions::default()).unwrap().len(), 50 * 30);
    let protocol = Some(optimizer::protocol::Protocol::default());
    let e = import_dir(tmp.path(), &ImportOptions { protocol }).unwrap_err();
    assert_problem(&e.problems, &["imu.csv", "30.0 s long", "needs at least 34.0 s"]);
    // Too few rows to hold data is still refused.
    let tmp = copy_bundled();
    for f in ["imu.csv", "truth.csv"] {
        edit(tmp.path(), f, |t| t.lines().take(3).collect::<Vec<_>>().join("\n") + "\n");
    }
    assert_problem(&problems_of(tmp.path()), &["imu.csv", "at least 4 rows"]);
}

#[test]
fn every_problem_is_reported_at_once() {
    let tmp = copy_bundled();
    let d = tmp.path();
    set_cell(d, "imu.csv", "trunk_acc_x", 10, "x");
    set_cell(d, "imu.csv", "trunk_acc_x", 11, "y");
    set_cell(d, "joints.csv", "hip_deg", 5, "NaN");
    edit(d, "trial.toml", |t| t.replacen("proximal = \"thigh\"", "proximal = \"femur\"", 1));
    edit(d, "calibrations/cal1.json", |t| t.replacen("\"raw\": \"counts\"", "\"raw\": \"volts\"", 1));
    let problems = problems_of(d);
    assert_problem(&problems, &["imu.csv", "rows 12, 13", "trunk_acc_x", "expected a number"]);
    assert_problem(&problems, &["joints.csv", "hip_deg", "finite number"]);
    assert_problem(&problems, &["joints.sensors[1].proximal", "femur"]);
    assert_problem(&problems, &["calibrations/cal1.json", "units.raw", "volts"]);
}

#[test]
fn repeated_cell_problems_are_folded() {
    let tmp = copy_bundled();
    edit(tmp.path(), "imu.csv", |t| t.replace(",27.23,", ",warm,"));
    let problems = problems_of(tmp.path());
    let p = problems.iter().find(|p| p.location.column.as_deref() == Some("trunk_temp_c")).unwrap();
    assert_eq!(p.location.rows.len(), 5);
    assert!(p.location.more_rows > 0);
}

#[test]
fn file_names_cannot_leave_the_trial_directory() {
    let tmp = copy_bundled();
    edit(tmp.path(), "trial.toml", |t| t.replacen("file = \"reference.csv\"", "file = \"../reference.csv\"", 1));
    assert_problem(&problems_of(tmp.path()), &["../reference.csv", "inside the trial directory"]);
}

#[test]
fn the_json_document_imports_to_the_same_trial() {
    let from_dir = import_dir(&bundled(), &ImportOptions::default()).unwrap();
    let doc = document_from_dir(&bundled()).unwrap();
    let text = serde_json::to_string(&doc).unwrap();
    let doc: optimizer::trial::manifest::TrialDocument = serde_json::from_str(&text).unwrap();
    let from_doc = import_document(&doc, &ImportOptions::default()).unwrap();
    assert_eq!(serde_json::to_value(&from_dir).unwrap(), serde_json::to_value(&from_doc).unwrap());
}

#[test]
fn json_document_problems_name_the_cells() {
    let mut doc = document_from_dir(&bundled()).unwrap();
    let imu = doc.tables.get_mut("imu.csv").unwrap();
    imu.get_mut("foot_gyr_x").unwrap()[7] = serde_json::Value::Null;
    imu.get_mut("foot_gyr_y").unwrap().pop();
    let e = import_document(&doc, &ImportOptions::default()).unwrap_err();
    assert_problem(&e.problems, &["imu.csv", "same length", "foot_gyr_y: 2999"]);
}

#[test]
fn streams_on_other_clocks_are_resampled_to_the_imu_clock() {
    let t: Trial = import_dir(&bundled(), &ImportOptions::default()).unwrap();
    // Joints at 1 kHz → 50 Hz: compare with the joint model applied to the true angles.
    for j in &t.joints {
        let truth_p = t.segments[j.proximal].truth_deg.as_ref().unwrap();
        let truth_d = t.segments[j.distal].truth_deg.as_ref().unwrap();
        let err: Vec<f64> =
            (0..t.len()).map(|k| j.angle_deg[k] - (j.sign * (truth_p[k] - truth_d[k]) + j.offset_deg)).collect();
        let rms = (err.iter().map(|e| e * e).sum::<f64>() / err.len() as f64).sqrt();
        // The potentiometers' own error (0.25 % of 340° linearity, 0.03° noise, 12-bit ADC)
        // bounds this; a resampling fault would show as degrees.
        assert!(rms < 0.9, "{}: {rms}", j.name);
    }
    // Optical at 100 Hz → 50 Hz: within the marker noise of the truth.
    for s in &t.segments {
        let truth = s.truth_deg.as_ref().unwrap();
        let rms = (s.reference_deg.iter().zip(truth).map(|(a, b)| (a - b) * (a - b)).sum::<f64>() / truth.len() as f64)
            .sqrt();
        assert!(rms < 0.5, "{}: {rms}", s.name);
    }
}
