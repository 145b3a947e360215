//! `kftune validate` and `kftune tune` as a user runs them: exit codes, Table 1 on stdout,
//! the JSON of SPEC §13, and the same numbers for the same seed at any thread count.

use std::path::{Path, PathBuf};
use std::process::Command;

fn kftune() -> Command {
    Command::new(env!("CARGO_BIN_EXE_kftune"))
}

fn bundled() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/bundled-walk")
}

#[test]
fn validate_accepts_the_bundled_trial_and_lists_every_problem_of_a_broken_one() {
    let out = kftune().arg("validate").arg(bundled()).output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("valid") && text.contains("3000 samples") && text.contains("cal1, cal2, cal3, cal4"),
        "{text}"
    );

    let tmp = tempfile::tempdir().unwrap();
    for f in ["trial.toml", "imu.csv", "joints.csv", "reference.csv", "truth.csv"] {
        std::fs::copy(bundled().join(f), tmp.path().join(f)).unwrap();
    }
    // No calibrations directory, and a typo in a column name.
    let imu = std::fs::read_to_string(tmp.path().join("imu.csv")).unwrap().replacen("foot_gyr_z", "foot_gyro_z", 1);
    std::fs::write(tmp.path().join("imu.csv"), imu).unwrap();
    let out = kftune().arg("validate").arg(tmp.path()).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("calibrations/cal1.json") && text.contains("calibrations/cal4.json"), "{text}");
    assert!(
        text.contains("\"foot_gyr_z\": missing column") && text.contains("\"foot_gyro_z\": extra column"),
        "{text}"
    );
}

fn tune(json: &Path, threads: usize) -> (String, serde_json::Value) {
    let out = kftune()
        .args([
            "tune",
            "--filters",
            "local,markovian",
            "--calibrations",
            "cal1,cal3",
            "--population",
            "12",
            "--generations",
            "3",
            "--seed",
            "9",
            // The paper's objective, whose per-window structure the checks below count.
            "--objective",
            "window",
        ])
        .arg("--threads")
        .arg(threads.to_string())
        .arg("--json")
        .arg(json)
        .arg(bundled())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
    (String::from_utf8(out.stdout).unwrap(), v)
}

#[test]
fn tune_prints_table_1_and_writes_the_json_of_the_contract() {
    let tmp = tempfile::tempdir().unwrap();
    let (text, v) = tune(&tmp.path().join("a.json"), 2);
    for needle in [
        "local",
        "markovian",
        "gyro-only",
        "accel-only",
        "trunk",
        "foot",
        "mean",
        "accel use",
        "Repeated-measures ANOVA",
    ] {
        assert!(text.contains(needle), "missing {needle}: {text}");
    }
    // SPEC §13: parameters, results, evaluations, statistics with their fields.
    let p = &v["parameters"][0];
    for k in ["filter", "calibration", "start", "training_rmse_deg", "values"] {
        assert!(!p[k].is_null(), "parameters lack {k}");
    }
    let r = &v["results"][0];
    for k in ["filter", "calibration", "segment", "rmse_deg_mean", "rmse_deg_sd", "me_deg_mean"] {
        assert!(!r[k].is_null(), "results lack {k}");
    }
    let e = &v["evaluations"][0];
    for k in ["filter", "calibration", "opt_start", "val_start", "segment", "rmse_deg", "me_deg", "accel_fraction"] {
        assert!(!e[k].is_null(), "evaluations lack {k}");
    }
    assert!(v["statistics"]["anova"]["effects"].as_array().unwrap().len() == 7);
    // 2 filters × 2 calibrations × 6 starts, each validated 6 times on 4 segments.
    assert_eq!(v["parameters"].as_array().unwrap().len(), 24);
    assert_eq!(v["evaluations"].as_array().unwrap().len(), 24 * 6 * 4);
}

#[test]
fn same_seed_same_numbers_at_one_and_two_threads() {
    let tmp = tempfile::tempdir().unwrap();
    let (_, a) = tune(&tmp.path().join("a.json"), 1);
    let (_, b) = tune(&tmp.path().join("b.json"), 2);
    for key in ["parameters", "results", "evaluations", "statistics", "convergence"] {
        assert_eq!(a[key], b[key], "{key} differs between 1 and 2 threads");
    }
}

#[test]
fn tune_refuses_an_invalid_configuration_naming_the_field() {
    let out = kftune().args(["tune", "--population", "2", "--calibrations", "cal9"]).arg(bundled()).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("ga.population") && err.contains("cal9"), "{err}");
}

#[test]
fn filters_all_tunes_every_filter_and_reports_the_vqf_baseline() {
    let tmp = tempfile::tempdir().unwrap();
    let json = tmp.path().join("all.json");
    let out = kftune()
        .args(["tune", "--filters", "all", "--calibrations", "cal1", "--population", "8", "--generations", "1"])
        .arg("--json")
        .arg(&json)
        .arg(bundled())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let result: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let filters: Vec<&str> =
        result["config"]["filters"].as_array().unwrap().iter().map(|f| f.as_str().unwrap()).collect();
    assert_eq!(
        filters,
        [
            "local",
            "matricial",
            "markovian",
            "complementary",
            "complementary-pi",
            "soft",
            "lp-local",
            "local-rts",
            "matricial-rts",
            "markovian-rts",
            "soft-rts",
            "lp-local-rts",
        ]
    );
    let methods: std::collections::BTreeSet<&str> =
        result["results"].as_array().unwrap().iter().map(|r| r["filter"].as_str().unwrap()).collect();
    for m in filters.iter().chain(&["gyro-only", "accel-only", "vqf"]) {
        assert!(methods.contains(m), "{m} missing from the results: {methods:?}");
    }
    let table = String::from_utf8(out.stdout).unwrap();
    assert!(table.contains("vqf") && table.contains("complementary-pi") && table.contains("soft"), "{table}");
}

#[test]
fn quiet_prints_table_1_only_and_csv_writes_every_table_anova_reads() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("tables");
    let out = kftune()
        .args(["tune", "--quiet", "--filters", "local,markovian", "--calibrations", "cal1,cal3"])
        .args(["--population", "8", "--generations", "2", "--seed", "4", "--csv"])
        .arg(&dir)
        .arg(bundled())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("Kalman filters") && text.contains("accel use") && text.contains("trunk"), "{text}");
    for absent in ["Repeated-measures ANOVA", "evaluations in", "GA runs (", "wrote"] {
        assert!(!text.contains(absent), "--quiet printed {absent:?}: {text}");
    }
    // Table 1's lines are as wide as each other (sized to their content, not fixed widths).
    for block in text.split("\n\n").filter(|b| b.contains('│')) {
        let widths: Vec<usize> = block.lines().skip(1).map(|l| l.chars().count()).collect();
        assert!(widths.windows(2).all(|w| w[0] == w[1]), "{block}");
    }
    let header = |name: &str| {
        let text = std::fs::read_to_string(dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(text.lines().count() > 1, "{name} has no rows");
        text.lines().next().unwrap().to_string()
    };
    assert!(header("evaluations.csv").starts_with("trial,subject,filter,calibration,group"));
    assert!(header("parameters.csv").contains("parameter,value"));
    assert!(header("convergence.csv").contains("generation,best_cost"));
    assert!(header("results.csv").contains("rmse_deg_mean"));
    assert!(header("baselines.csv").contains("rmse_deg"));
    assert_eq!(header("statistics.csv"), "subject,calibration,filter,segment,rmse_deg");
    // kftune anova reads the files as they are.
    for (file, subject) in [("statistics.csv", "subject"), ("evaluations.csv", "subject")] {
        let out = kftune()
            .arg("anova")
            .arg(dir.join(file))
            .args(["--subject", subject, "--factor", "calibration", "--factor", "filter", "--factor", "segment"])
            .args(["--value", "rmse_deg"])
            .output()
            .unwrap();
        assert!(out.status.success(), "{file}: {}", String::from_utf8_lossy(&out.stderr));
        assert!(String::from_utf8_lossy(&out.stdout).contains("calibration:filter"), "{file}");
    }
}
