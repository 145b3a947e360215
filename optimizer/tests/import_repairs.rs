//! Real export shapes and every repair import makes (SPEC §3): each repair is reported and
//! stored with the trial, each fault beyond its limit is a problem with its message, every
//! manifest schema problem comes at once, values that would be ignored are problems, the
//! problem list stays bounded, and reference gaps are left out of the scores exactly.

#[path = "common/export.rs"]
mod export;

use std::path::Path;

use export::{Faults, write_export};
use optimizer::filters::{
    Baseline, Conventions, FilterKind, GatedSegmentModel, PreparedInputs, Run, SegmentModel, evaluate_baseline, trace,
};
use optimizer::inputs::FilterInputs;
use optimizer::study::{Study, StudyConfig, StudyError};
use optimizer::trial::import::{ImportOptions, import_dir};
use optimizer::trial::{Problem, Trial};

/// A two-segment export with a CSV reference and a knee potentiometer.
static BASE: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| {
    format!(
        "{}{}{}",
        r#"format_version = 1
name = "shape"

"#,
        export::TWO_SEGMENTS_AT_100_HZ,
        r#"[reference]
file = "ref.csv"
time_column = "t"
columns = { thigh = "thigh", shank = "shank" }

[joints]
file = "knee.csv"
time_column = "t"
sensors = [{ name = "knee", column = "knee", proximal = "thigh", distal = "shank", sign = 1 }]
"#
    )
});

const DURATION_S: f64 = 40.0;

fn import(manifest: &str, faults: &Faults) -> (tempfile::TempDir, Result<Trial, Vec<Problem>>) {
    let tmp = tempfile::tempdir().unwrap();
    write_export(tmp.path(), manifest, DURATION_S, faults);
    let r = import_dir(tmp.path(), &ImportOptions::default()).map_err(|e| e.problems);
    (tmp, r)
}

fn problems(manifest: &str, faults: &Faults) -> Vec<Problem> {
    match import(manifest, faults).1 {
        Ok(t) => panic!("expected problems, imported {} samples from:\n{manifest}", t.len()),
        Err(p) => p,
    }
}

/// The problems of `manifest` over data written for BASE (for manifests the writer would
/// not accept, or whose point is a mismatch with the data).
fn problems_over_base(manifest: &str) -> Vec<Problem> {
    let tmp = tempfile::tempdir().unwrap();
    write_export(tmp.path(), &BASE, DURATION_S, &Faults::NONE);
    std::fs::write(tmp.path().join("trial.toml"), manifest).unwrap();
    match import_dir(tmp.path(), &ImportOptions::default()) {
        Ok(_) => panic!("expected problems from:\n{manifest}"),
        Err(e) => e.problems,
    }
}

fn assert_problem(problems: &[Problem], needles: &[&str]) {
    let found = problems.iter().any(|p| {
        let s = p.to_string();
        needles.iter().all(|n| s.contains(n))
    });
    let listing: Vec<String> = problems.iter().map(|p| p.to_string()).collect();
    assert!(found, "no problem mentions {needles:?}; problems:\n{}", listing.join("\n"));
}

/// BASE with `section`'s header followed by `lines`.
fn with(manifest: &str, section: &str, lines: &str) -> String {
    let header = format!("[{section}]\n");
    if manifest.contains(&header) {
        manifest.replacen(&header, &format!("{header}{lines}\n"), 1)
    } else {
        format!("{manifest}\n{header}{lines}\n")
    }
}

fn faults(f: impl FnOnce(&mut Faults)) -> Faults {
    let mut x = Faults::NONE;
    f(&mut x);
    x
}

#[test]
fn a_clean_export_imports_without_repairs() {
    let (_d, t) = import(&BASE, &Faults::NONE);
    let t = t.unwrap();
    assert_eq!(t.len(), 4000);
    assert!(t.repairs.is_empty());
}

#[test]
fn clock_faults_within_the_limits_are_repaired_and_beyond_them_are_problems() {
    let repairable = with(&BASE, "imu.clock_repair", "max_dropped_samples = 1\nmax_jitter_fraction = 0.2");
    let one_drop = faults(|f| {
        f.dropped = vec![2000];
        f.jitter_fraction = 0.15;
    });
    let (_d, t) = import(&repairable, &one_drop);
    let t = t.unwrap();
    assert_eq!(t.len(), 4000);
    assert_eq!(t.repairs.len(), 1);
    let r = t.repairs[0].to_string();
    assert!(r.starts_with("imu.csv, column \"t\": clock repaired onto the nominal 100 Hz clock"), "{r}");
    assert!(r.contains("1 dropped sample(s) filled") && r.contains("largest jitter 0.15"), "{r}");
    // The repair is part of the stored trial.
    let stored: Trial = serde_json::from_str(&serde_json::to_string(&t).unwrap()).unwrap();
    assert_eq!(stored.repairs, t.repairs);

    let two_drops = faults(|f| f.dropped = vec![1000, 2000]);
    assert_problem(
        &problems(&repairable, &two_drops),
        &["imu.csv", "2 samples are missing", "max_dropped_samples = 1"],
    );
    let jittery = faults(|f| f.jitter_fraction = 0.3);
    assert_problem(
        &problems(&repairable, &jittery),
        &["imu.csv", "column \"t\"", "beyond imu.clock_repair.max_jitter_fraction = 0.2"],
    );
    // Without clock_repair, a dropped sample is an irregular step, with the way out named.
    assert_problem(&problems(&BASE, &one_drop), &["irregular time step", "see imu.clock_repair"]);
    let bad_limit = with(&BASE, "imu.clock_repair", "max_jitter_fraction = 0.7");
    assert_problem(&problems_over_base(&bad_limit), &["imu.clock_repair.max_jitter_fraction", "[0, 0.5)"]);
}

#[test]
fn short_joint_gaps_are_interpolated_and_long_ones_are_problems() {
    let allowed = BASE.replacen("[joints]\n", "[joints]\nmax_gap_s = 0.05\n", 1);
    // 10 samples at 500 Hz: a gap spanning 22 ms.
    let short = faults(|f| f.joint_gap = Some(5000..5010));
    let (_d, t) = import(&allowed, &short);
    let t = t.unwrap();
    assert_eq!(t.repairs.len(), 1);
    assert!(t.repairs[0].to_string().contains("knee.csv, column \"knee\": 1 gap(s) interpolated"), "{:?}", t.repairs);
    let long = faults(|f| f.joint_gap = Some(5000..5100));
    assert_problem(&problems(&allowed, &long), &["knee.csv", "knee", "longer than joints.max_gap_s = 0.05"]);
    let at_start = faults(|f| f.joint_gap = Some(0..3));
    assert_problem(&problems(&allowed, &at_start), &["knee.csv", "gap at the start", "cannot be interpolated"]);
    assert_problem(&problems(&BASE, &short), &["knee.csv", "finite number", "set joints.max_gap_s"]);
}

#[test]
fn reference_gaps_are_accepted_when_allowed_and_reported() {
    let allowed = BASE.replacen("[reference]\n", "[reference]\nallow_gaps = true\n", 1);
    let gap = faults(|f| f.reference_gap = Some(1200..1320)); // 1 s at 120 Hz
    let (_d, t) = import(&allowed, &gap);
    let t = t.unwrap();
    assert_eq!(t.repairs.len(), 2, "{:#?}", t.repairs);
    let r = t.repairs[0].to_string();
    assert!(r.contains("120 empty or NaN cell(s) in 1 gap(s)") && r.contains("not scored"), "{r}");
    let unscored = t.segments[0].reference_deg.iter().filter(|v| v.is_nan()).count();
    assert!((99..=102).contains(&unscored), "{unscored}");
    // NaN survives storage as JSON (null).
    let stored: Trial = serde_json::from_str(&serde_json::to_string(&t).unwrap()).unwrap();
    assert_eq!(stored.segments[0].reference_deg.iter().filter(|v| v.is_nan()).count(), unscored);
    assert_problem(&problems(&BASE, &gap), &["ref.csv", "missing value", "reference.allow_gaps = true"]);
}

#[test]
fn dialect_and_offset_problems_name_the_key() {
    let comma_comma = with(&BASE, "imu.csv", "decimal = \",\"");
    assert_problem(&problems_over_base(&comma_comma), &["imu.csv.decimal", "also the delimiter"]);
    let names_with_header = with(&BASE, "imu.csv", "column_names = [\"t\"]");
    assert_problem(&problems_over_base(&names_with_header), &["imu.csv.column_names", "would be ignored"]);
    let skip_all = with(&BASE, "reference.csv", "skip_lines = 100000");
    assert_problem(&problems_over_base(&skip_all), &["ref.csv", "skips the whole file"]);
    // An offset that moves the reference off the IMU span says so.
    let late = BASE.replacen("[reference]\n", "[reference]\ntime_offset_s = 3.0\n", 1);
    let p = problems_over_base(&late);
    assert_problem(&p, &["every stream must cover the IMU time span", "after reference.time_offset_s = 3"]);
}

#[test]
fn every_schema_problem_of_the_manifest_is_reported_at_once() {
    let broken = BASE
        .replacen("sample_rate_hz = 100.0", "sample_rate_hz = \"fast\"", 1)
        .replacen("format = \"physical\"", "format = \"counts\"\nsmaple = 1", 1)
        .replacen("gyro_axis = \"+z\"", "gyro_axis = \"w\"", 1)
        .replacen("accel_sin_axis = \"-y\"\n\n[reference]", "\n[reference]", 1)
        .replacen("sign = 1 }", "sign = \"plus\" }", 1);
    let p = problems_over_base(&broken);
    for (field, what) in [
        ("imu.sample_rate_hz", "invalid type"),
        ("imu.format", "unknown variant"),
        ("imu.smaple", "unknown field"),
        ("segments[0].gyro_axis", "expected an axis"),
        ("segments[1].accel_sin_axis", "missing required field"),
        ("joints.sensors[0].sign", "invalid type"),
    ] {
        assert_problem(&p, &[field, what]);
    }
    assert_eq!(p.len(), 6, "{p:#?}");
}

#[test]
fn values_that_would_be_ignored_are_problems() {
    let bundled = Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets/bundled-walk");
    let tmp = tempfile::tempdir().unwrap();
    for f in ["trial.toml", "imu.csv", "reference.csv", "joints.csv", "truth.csv"] {
        std::fs::copy(bundled.join(f), tmp.path().join(f)).unwrap();
    }
    std::fs::create_dir(tmp.path().join("calibrations")).unwrap();
    for c in 1..=4 {
        let f = format!("calibrations/cal{c}.json");
        std::fs::copy(bundled.join(&f), tmp.path().join(&f)).unwrap();
    }
    let text = std::fs::read_to_string(tmp.path().join("trial.toml")).unwrap();
    std::fs::write(
        tmp.path().join("trial.toml"),
        text.replacen("format = \"raw\"", "format = \"raw\"\ngyr_unit = \"rad/s\"", 1),
    )
    .unwrap();
    let p = import_dir(tmp.path(), &ImportOptions::default()).unwrap_err().problems;
    assert_problem(&p, &["imu.gyr_unit", "raw counts", "would be ignored"]);
    assert_eq!(p.len(), 1, "{p:#?}");

    let temp_on_physical = BASE.replacen(
        "gyr_columns = [\"gx\", \"gy\", \"gz\"]",
        "gyr_columns = [\"gx\", \"gy\", \"gz\"]\ntemperature_column = \"gz\"",
        1,
    );
    assert_problem(&problems_over_base(&temp_on_physical), &["segments[0].temperature_column", "would be ignored"]);
    let ignored_missing =
        BASE.replacen("format = \"physical\"", "format = \"physical\"\nignored_columns = [\"mag_x\"]", 1);
    assert_problem(&problems_over_base(&ignored_missing), &["imu.ignored_columns[0]", "no column \"mag_x\""]);
}

#[test]
fn a_file_with_200000_columns_gives_a_short_answer() {
    let tmp = tempfile::tempdir().unwrap();
    write_export(tmp.path(), &BASE, DURATION_S, &Faults::NONE);
    // The issue's 11 MiB CSV: 200,000 columns.
    let header: Vec<String> = (0..200_000).map(|i| format!("column_number_{i}")).collect();
    let row = vec!["1"; 200_000].join(",");
    std::fs::write(tmp.path().join("ref.csv"), format!("{}\n{row}\n{row}\n", header.join(","))).unwrap();
    let p = import_dir(tmp.path(), &ImportOptions::default()).unwrap_err().problems;
    let bytes = serde_json::to_vec(&p).unwrap().len();
    assert!(bytes < 20_000, "{bytes} bytes: {p:#?}");
    assert_problem(&p, &["ref.csv", "200000 extra columns", "and 199995 more"]);
    assert_problem(&p, &["ref.csv", "missing column", "and 199980 more"]);
}

/// A trial with one segment's reference partly missing: RMSE over the samples with a
/// reference equals the RMSE computed from the trace by hand, for every filter.
#[test]
fn reference_gaps_are_left_out_of_every_score() {
    let allowed = BASE.replacen("[reference]\n", "[reference]\nallow_gaps = true\n", 1);
    let (_d, t) = import(&allowed, &faults(|f| f.reference_gap = Some(1200..1320)));
    let t = t.unwrap();
    let physical = t.physical_as_recorded().unwrap();
    let conv = Conventions::default();
    let data = PreparedInputs::new(FilterInputs::new(&t, &physical, conv.input_config()));
    let run = Run::cold(900, 1400); // holds the gap (about samples 1000–1100)
    let model = SegmentModel { sigma2_g: 0.1, sigma2_bg: 1e-3, tau_g: 50.0, sigma2_a: 1.0 };
    let gated = vec![GatedSegmentModel { model, zeta: 0.5 }; 2];
    use optimizer::filters::FilterParams as P;
    let all = [
        P::Local { segments: gated.clone(), p_theta: None },
        P::Matricial { segments: gated, p_theta: None },
        P::Markovian { segments: vec![model; 2], sigma2_e: vec![1.0], zeta: 0.5, p_theta: None },
    ];
    for params in &all {
        let tr = trace(&data, params, &conv, run);
        for i in 0..2 {
            let reference = &t.segments[i].reference_deg[run.score_start..run.end];
            let errors: Vec<f64> =
                tr.estimate_deg[i].iter().zip(reference).filter(|(_, r)| !r.is_nan()).map(|(e, r)| e - r).collect();
            let by_hand = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
            let s = &tr.evaluation.segments[i];
            assert!(
                (s.rmse_deg - by_hand).abs() < 1e-9 * by_hand.max(1.0),
                "{:?} {i}: {} vs {by_hand}",
                params.kind(),
                s.rmse_deg
            );
            assert!(s.rmse_deg.is_finite());
            assert_eq!(s.scored_fraction, errors.len() as f64 / 500.0);
            assert!(s.scored_fraction < 0.85 && s.scored_fraction > 0.75, "{}", s.scored_fraction);
        }
    }
    let g = evaluate_baseline(&data, Baseline::GyroOnly, run);
    assert!(g.segments.iter().all(|s| s.rmse_deg.is_finite() && s.scored_fraction < 1.0));

    // A study whose windows the gap thins below min_scored_fraction is refused, naming it.
    let mut config =
        StudyConfig { filters: vec![FilterKind::Local], min_scored_fraction: 0.99, ..StudyConfig::default() };
    config.ga.generations = 1;
    match Study::new(vec![t.clone()], config.clone()) {
        Err(StudyError::Config(p)) => {
            let text: Vec<String> = p.iter().map(|x| x.to_string()).collect();
            assert!(
                text.iter().any(|x| x.starts_with("min_scored_fraction (trials[0] shape)")
                    && x.contains("below min_scored_fraction = 0.99")),
                "{text:#?}"
            );
        }
        other => panic!("expected a configuration problem, got {:?}", other.map(|_| ())),
    }
    config.min_scored_fraction = 0.5;
    assert!(Study::new(vec![t], config).is_ok());
}
