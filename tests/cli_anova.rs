//! `kftune anova` end to end: the built binary on small CSV tables in a temporary directory.

use std::path::Path;
use std::process::{Command, Output};

use serde_json::Value;

fn kftune_anova(file: &Path, extra: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_kftune"))
        .arg("anova")
        .arg(file)
        .args(["--subject", "subject", "--factor", "filter", "--value", "rmse"])
        .args(extra)
        .output()
        .expect("the kftune binary runs")
}

/// The one-way case worked by hand in optimizer/src/stats/tests.rs: level means 2, 3, 7,
/// SS = 56, SS_error = 4, F = 42 on (2, 6) df. Rows are shuffled, and a column the analysis
/// does not use is present.
const ONE_WAY: &str = "\
subject,filter,rmse,note
s1,local,1,a
s1,matricial,2,b
s2,matricial,4,
s2,local,2,
s1,markovian,6,
s2,markovian,6,
s3,local,3,
s3,matricial,3,
s3,markovian,9,
s4,local,2,
s4,markovian,7,
s4,matricial,3,
";

fn write(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn json_output_has_the_hand_computed_numbers() {
    let dir = tempfile::tempdir().unwrap();
    let file = write(dir.path(), "one_way.csv", ONE_WAY);
    let out = kftune_anova(&file, &["--json"]);
    assert_eq!(out.status.code(), Some(0), "stderr: {}", String::from_utf8_lossy(&out.stderr));
    let json: Value = serde_json::from_slice(&out.stdout).expect("stdout is JSON");
    let effect = &json["effects"][0];
    assert_eq!(effect["effect"], "filter");
    let close = |v: &Value, x: f64| (v.as_f64().unwrap() - x).abs() <= 1e-12 * x.abs().max(1.0);
    assert!(close(&effect["ss"], 56.0), "{effect}");
    assert!(close(&effect["ss_error"], 4.0), "{effect}");
    assert!(close(&effect["f"], 42.0), "{effect}");
    assert_eq!(effect["df1"], 2);
    assert_eq!(effect["df2"], 6);
    assert!(close(&effect["partial_eta_squared"], 56.0 / 60.0));
    // The residuals (y − subject mean − level mean + grand mean) are 0 for s1 and s4 and
    // ±(0, 1, −1) for s2 and s3: rank 1, so the contrast covariance is singular, W = 0 and
    // no χ² exists.
    assert_eq!(effect["mauchly"]["w"], 0.0);
    assert!(effect["mauchly"]["chi_square"].is_null() && effect["mauchly"]["p"].is_null());
    // Levels in order of first appearance.
    let levels: Vec<&str> =
        json["factors"][0]["levels"].as_array().unwrap().iter().map(|l| l.as_str().unwrap()).collect();
    assert_eq!(levels, ["local", "matricial", "markovian"]);
    let means: Vec<f64> =
        json["marginal_means"][0]["cells"].as_array().unwrap().iter().map(|c| c["mean"].as_f64().unwrap()).collect();
    assert_eq!(means, [2.0, 3.0, 7.0]);
    assert_eq!(json["pairwise"][0]["family"], "pairwise comparisons of levels of `filter`, 3 comparisons, Bonferroni");
}

/// Field's "I'm a celebrity" data (8 subjects × 4 levels, ../shared/testdata/rm-anova), where
/// the two Mauchly approximations differ in the third decimal.
#[test]
fn mauchly_flag_picks_the_approximation() {
    let wide = [
        [8, 7, 1, 6],
        [9, 5, 2, 5],
        [6, 2, 3, 8],
        [5, 3, 1, 9],
        [8, 4, 5, 8],
        [7, 5, 6, 7],
        [10, 2, 7, 2],
        [12, 6, 8, 1],
    ];
    let mut csv = String::from("subject,filter,rmse\n");
    for (s, row) in wide.iter().enumerate() {
        for (level, value) in row.iter().enumerate() {
            csv.push_str(&format!("p{s},f{level},{value}\n"));
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let file = write(dir.path(), "field.csv", &csv);
    let run = |flag: &[&str]| -> Value {
        let out = kftune_anova(&file, &[&["--json"], flag].concat());
        assert_eq!(out.status.code(), Some(0));
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let close = |v: &Value, x: f64| (v.as_f64().unwrap() - x).abs() <= 1e-9 * x;
    let second = run(&[]);
    let m = &second["effects"][0]["mauchly"];
    assert_eq!(m["approximation"], "second-order");
    assert!(close(&m["w"], 0.13624802937253452), "{m}");
    assert!(close(&m["chi_square"], 11.405981434056404), "{m}");
    assert_eq!(m["df"], 5);
    assert!(close(&m["p"], 0.046845812306789435), "{m}");
    assert!(close(&m["p_first_order"], 0.04389895308985), "{m}");
    let gg = &second["effects"][0]["greenhouse_geisser"];
    assert!(close(&gg["epsilon"], 0.5328455527984736) && close(&gg["p"], 0.06258412068696322), "{gg}");

    let first = run(&["--mauchly", "first-order"]);
    let m = &first["effects"][0]["mauchly"];
    assert_eq!(m["approximation"], "first-order");
    assert!(close(&m["p"], 0.04389895308985), "{m}");
}

#[test]
fn text_output_has_the_spss_tables() {
    let dir = tempfile::tempdir().unwrap();
    let file = write(dir.path(), "one_way.csv", ONE_WAY);
    let out = kftune_anova(&file, &[]);
    assert_eq!(out.status.code(), Some(0));
    let text = String::from_utf8(out.stdout).unwrap();
    for needle in [
        "Mauchly's test of sphericity",
        "Tests of within-subjects effects",
        "Greenhouse-Geisser",
        "Error(filter)",
        "Estimated marginal means: filter",
        "Pairwise comparisons: filter",
    ] {
        assert!(text.contains(needle), "missing {needle:?} in\n{text}");
    }
}

#[test]
fn an_unbalanced_table_exits_1_and_names_the_missing_cell() {
    let dir = tempfile::tempdir().unwrap();
    let unbalanced: String =
        ONE_WAY.lines().filter(|l| !l.starts_with("s3,matricial")).map(|l| format!("{l}\n")).collect();
    let file = write(dir.path(), "unbalanced.csv", &unbalanced);
    let out = kftune_anova(&file, &["--json"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(out.stdout.is_empty());
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert!(stderr.contains("subject \"s3\" lacks 1 of 3 cells: (filter=matricial)"), "{stderr}");
}

#[test]
fn every_problem_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let bad =
        ONE_WAY.replace("s2,local,2,", "s2,local,two,").replace("s4,local,2,", "s4,local,NaN,") + "s4,local,2.5,\n";
    let file = write(dir.path(), "bad.csv", &bad);
    let out = kftune_anova(&file, &[]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert!(stderr.contains("3 problem(s)"), "{stderr}");
    assert!(stderr.contains("column \"rmse\": value is not a number: row 5 \"two\""), "{stderr}");
    assert!(stderr.contains("column \"rmse\": value is not finite: row 11 \"NaN\""), "{stderr}");
    assert!(stderr.contains("subject \"s4\" has cell (filter=local) twice, in rows 11 and 14"), "{stderr}");

    let out = Command::new(env!("CARGO_BIN_EXE_kftune"))
        .arg("anova")
        .arg(&file)
        .args(["--subject", "participant", "--factor", "filter", "--value", "rmse"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert!(stderr.contains("column \"participant\" (the subject column) is not in the header"), "{stderr}");

    let missing = dir.path().join("absent.csv");
    let out = kftune_anova(&missing, &[]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8(out.stderr).unwrap().contains("cannot open"));
}
