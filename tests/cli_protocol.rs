//! The study protocol from the command line (SPEC §3, §13, issue 11): a trial's length is
//! judged against the study's own protocol (`--trim`, `--starts`, `--spacing`, `--window`,
//! `--config`), never at import; a trial without joints tunes with the default filters; a
//! study of several short passes (trials as subjects).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

fn kftune() -> Command {
    Command::new(env!("CARGO_BIN_EXE_kftune"))
}

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// `kftune simulate --seed SEED --duration SECONDS [--no-joints]` into `dir/name`.
fn simulate(dir: &Path, name: &str, seed: u64, duration: f64, joints: bool) -> PathBuf {
    let out = dir.join(name);
    let mut c = kftune();
    c.args(["simulate", "--seed", &seed.to_string(), "--duration", &duration.to_string(), "--out"]).arg(&out);
    if !joints {
        c.arg("--no-joints");
    }
    let o = c.output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    out
}

/// A small GA so the tests stay quick; the protocol flags are the point.
// The paper's objective (one GA run per start), whose run and evaluation counts these tests check.
const SMALL: [&str; 8] = ["--population", "8", "--generations", "2", "--calibrations", "cal1", "--objective", "window"];

fn tune_json(dirs: &[&Path], extra: &[&str], json: &Path) -> (Output, Option<Value>) {
    let o = kftune().arg("tune").args(dirs).args(SMALL).args(extra).arg("--json").arg(json).output().unwrap();
    let result = o.status.success().then(|| serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap());
    (o, result)
}

#[test]
fn a_22_s_trial_validates_and_tunes_with_trim_2_starts_3_and_is_refused_by_the_default_protocol() {
    let tmp = tempfile::tempdir().unwrap();
    let trial = simulate(tmp.path(), "short", 5, 22.0, true);

    // Import alone accepts it (it holds data), and says the default protocol would not fit.
    let o = kftune().arg("validate").arg(&trial).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("not long enough for the default protocol"), "{}", text(&o));
    // Against the study's protocol: refused by the default numbers, accepted by the short one.
    let o = kftune().args(["validate", "--trim", "10"]).arg(&trial).output().unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("22.0 s long") && text(&o).contains("--trim/--starts"), "{}", text(&o));
    let o = kftune().args(["validate", "--trim", "2", "--starts", "3"]).arg(&trial).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("3 windows of 7.00 s"), "{}", text(&o));

    // tune without protocol flags: the study refuses it, naming the flags to change.
    let json = tmp.path().join("r.json");
    let (o, _) = tune_json(&[&trial], &[], &json);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("needs at least 34.0 s") && text(&o).contains("--trim"), "{}", text(&o));

    let (o, result) = tune_json(&[&trial], &["--trim", "2", "--starts", "3", "--filters", "local"], &json);
    let result = result.unwrap_or_else(|| panic!("{}", text(&o)));
    let p = &result["config"]["protocol"];
    assert_eq!((p["trim_s"].as_f64(), p["start_count"].as_u64()), (Some(2.0), Some(3)), "{p}");
    // 1 filter × 1 calibration × 3 starts; each validated at 3 starts on 4 segments.
    assert_eq!(result["parameters"].as_array().unwrap().len(), 3);
    assert_eq!(result["evaluations"].as_array().unwrap().len(), 3 * 3 * 4);
    let layout = &result["trials"][0]["layout"];
    assert_eq!(layout["optimisation"][0]["start"], 100, "trim 2 s at 50 Hz");
    assert_eq!(layout["window_samples"], 350, "halves of 9 s less 2 s of start spread");

    // A percentage trim: 10 % of 22 s = 2.2 s at each end.
    let (o, result) = tune_json(&[&trial], &["--trim", "10%", "--starts", "3", "--filters", "local"], &json);
    let result = result.unwrap_or_else(|| panic!("{}", text(&o)));
    assert_eq!(result["trials"][0]["layout"]["optimisation"][0]["start"], 110);
    assert_eq!(result["config"]["protocol"]["trim_percent"], 10.0);
}

#[test]
fn bad_protocol_flags_name_the_flag() {
    let tmp = tempfile::tempdir().unwrap();
    let trial = simulate(tmp.path(), "t", 6, 22.0, true);
    let json = tmp.path().join("r.json");
    for (flags, needle) in [
        (vec!["--starts", "1000000000"], "protocol.start_count (--starts)"),
        (vec!["--spacing", "1e300"], "protocol.start_spacing_s (--spacing)"),
        (vec!["--trim", "60%"], "protocol.trim_percent (--trim)"),
        (vec!["--window", "0"], "protocol.window_s (--window)"),
    ] {
        let (o, _) = tune_json(&[&trial], &flags, &json);
        assert_eq!(o.status.code(), Some(1), "{flags:?}: {}", text(&o));
        assert!(text(&o).contains(needle), "{flags:?}: {}", text(&o));
    }
    // A value clap cannot parse names the flag too (exit 2, clap's usage error).
    let o = kftune().args(["tune", "--trim", "ten"]).arg(&trial).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("--trim") && text(&o).contains("percentage"), "{}", text(&o));
}

#[test]
fn validate_config_checks_the_trial_against_the_studys_protocol() {
    let tmp = tempfile::tempdir().unwrap();
    let trial = simulate(tmp.path(), "t", 7, 22.0, true);
    let config = tmp.path().join("study.json");
    std::fs::write(&config, r#"{"protocol": {"trim_s": 2, "start_count": 3}}"#).unwrap();
    let o = kftune().arg("validate").arg("--config").arg(&config).arg(&trial).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    // A flag overrides the file.
    let o = kftune().arg("validate").arg("--config").arg(&config).args(["--starts", "9"]).arg(&trial).output().unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    std::fs::write(&config, r#"{"protocol": {"trim": 2}}"#).unwrap();
    let o = kftune().arg("validate").arg("--config").arg(&config).arg(&trial).output().unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("study.json (--config) is not a study configuration"), "{}", text(&o));
}

#[test]
fn a_trial_without_joints_tunes_with_the_default_filters_and_says_why_markovian_is_left_out() {
    let tmp = tempfile::tempdir().unwrap();
    let trial = simulate(tmp.path(), "nojoints", 8, 40.0, false);
    assert!(!trial.join("joints.csv").exists());
    let o = kftune().arg("validate").arg(&trial).output().unwrap();
    assert!(o.status.success() && text(&o).contains("joints none"), "{}", text(&o));
    let json = tmp.path().join("r.json");
    let (o, result) = tune_json(&[&trial], &[], &json);
    let result = result.unwrap_or_else(|| panic!("{}", text(&o)));
    assert_eq!(result["config"]["filters"], serde_json::json!(["local", "matricial", "complementary"]));
    let note = "The Markovian filter is not in this study: it needs joint sensors and the trial has none.";
    assert!(text(&o).contains(note), "{}", text(&o));
    assert!(result["notes"].as_array().unwrap().iter().any(|n| n == note), "{}", result["notes"]);
    // Asking for it explicitly is a problem naming the flag.
    let (o, _) = tune_json(&[&trial], &["--filters", "markovian"], &json);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o).contains("filters (--filters): the Markovian filter needs joint sensors"), "{}", text(&o));
}

#[test]
fn several_short_passes_tune_as_subjects_and_a_name_twice_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let passes: Vec<PathBuf> = (0..3).map(|i| simulate(tmp.path(), &format!("pass{i}"), 20 + i, 12.0, false)).collect();
    let dirs: Vec<&Path> = passes.iter().map(PathBuf::as_path).collect();
    let json = tmp.path().join("r.json");
    let protocol = ["--trim", "1", "--starts", "2", "--window", "3", "--filters", "local,matricial"];
    let (o, result) = tune_json(&dirs, &protocol, &json);
    let result = result.unwrap_or_else(|| panic!("{}", text(&o)));
    assert_eq!(result["trials"].as_array().unwrap().len(), 3);
    // 3 trials × 2 filters × 1 calibration × 2 starts.
    assert_eq!(result["parameters"].as_array().unwrap().len(), 12);
    assert!(text(&o).contains("× 3 trials"), "{}", text(&o));

    // The same pass twice: two subjects would share every GA stream.
    let (o, _) = tune_json(&[dirs[0], dirs[0]], &protocol, &json);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("trials[1]") && text(&o).contains("distinct names"), "{}", text(&o));
}
