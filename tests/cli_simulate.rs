//! `kftune simulate` end to end: writes a trial that `kftune validate` accepts, refuses to
//! overwrite a non-empty directory without `--force`, and depends on the seed.

use std::path::Path;
use std::process::Command;

fn kftune() -> Command {
    Command::new(env!("CARGO_BIN_EXE_kftune"))
}

fn bundled() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/datasets/bundled-walk"))
}

#[test]
fn simulate_then_validate() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("seed7");
    let run = kftune().args(["simulate", "--seed", "7", "--out"]).arg(&out).output().unwrap();
    assert!(run.status.success(), "simulate failed: {}", String::from_utf8_lossy(&run.stderr));
    let summary = String::from_utf8_lossy(&run.stdout);
    assert_eq!(summary.lines().count(), 1, "one summary line: {summary}");
    assert!(summary.contains("3000 IMU samples") && summary.contains("4 calibrations"), "{summary}");

    let check = kftune().arg("validate").arg(&out).output().unwrap();
    assert_eq!(
        check.status.code(),
        Some(0),
        "validate: {}{}",
        String::from_utf8_lossy(&check.stdout),
        String::from_utf8_lossy(&check.stderr)
    );
    assert!(String::from_utf8_lossy(&check.stdout).contains("valid"));

    // Another seed, another trial: the data differ from the bundled seed-2016 trial.
    for file in ["imu.csv", "joints.csv", "reference.csv", "truth.csv", "calibrations/cal1.json"] {
        let a = std::fs::read(out.join(file)).unwrap();
        let b = std::fs::read(bundled().join(file)).unwrap();
        assert_ne!(a, b, "{file} is the same for seeds 7 and 2016");
    }

    // A non-empty directory is left alone without --force, and rewritten with it.
    let again = kftune().args(["simulate", "--seed", "8", "--out"]).arg(&out).output().unwrap();
    assert_eq!(again.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&again.stderr).contains("--force"));
    let before = std::fs::read(out.join("imu.csv")).unwrap();
    let forced = kftune().args(["simulate", "--seed", "8", "--force", "--out"]).arg(&out).output().unwrap();
    assert!(forced.status.success());
    assert_ne!(std::fs::read(out.join("imu.csv")).unwrap(), before);
}

#[test]
fn a_trial_too_short_for_the_default_protocol_is_written_and_then_rejected_by_validate_with_that_protocol() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("short");
    let run = kftune().args(["simulate", "--seed", "3", "--duration", "20", "--out"]).arg(&out).output().unwrap();
    assert!(run.status.success());
    assert!(String::from_utf8_lossy(&run.stderr).contains("--trim 2 --starts 3"));
    // It holds data, so it is a valid trial; the paper's protocol (trim 10 s) does not fit it.
    let check = kftune().arg("validate").arg(&out).output().unwrap();
    assert_eq!(check.status.code(), Some(0));
    let check = kftune().args(["validate", "--trim", "10", "--starts", "6"]).arg(&out).output().unwrap();
    assert_eq!(check.status.code(), Some(1));
}

#[test]
fn invalid_settings_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let run = kftune()
        .args(["simulate", "--seed", "1", "--imu-rate", "30", "--out"])
        .arg(dir.path().join("x"))
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&run.stderr).contains("integer multiple"));
    assert!(!dir.path().join("x").exists());
}
