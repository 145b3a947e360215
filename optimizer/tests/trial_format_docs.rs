//! Every example manifest in docs/trial-format.md imports: the test reads the document,
//! writes data files that honour each manifest (with the faults it says it accepts) and
//! imports them; the imported angles and rates are the closed form the files were made from,
//! and each imported example tunes with the default filters and finite validation scores.

#[path = "common/export.rs"]
mod export;

use std::path::Path;

use export::{Faults, theta, theta_rate, write_export};
use optimizer::ga::Cancellation;
use optimizer::protocol::Protocol;
use optimizer::study::{Study, StudyConfig};
use optimizer::trial::import::{ImportOptions, import_dir};

/// `(name, manifest)` of every `<!-- example: NAME -->` followed by a ```toml block.
fn documented_examples() -> Vec<(String, String)> {
    let doc = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/trial-format.md")).unwrap();
    let mut out = Vec::new();
    let mut lines = doc.lines();
    while let Some(line) = lines.next() {
        let Some(name) = line.strip_prefix("<!-- example: ").and_then(|r| r.strip_suffix(" -->")) else {
            continue;
        };
        assert_eq!(lines.next(), Some("```toml"), "example {name}: a ```toml block must follow its marker");
        let body: Vec<&str> = lines.by_ref().take_while(|l| *l != "```").collect();
        out.push((name.to_string(), body.join("\n") + "\n"));
    }
    out
}

const DURATION_S: f64 = 40.0;

#[test]
fn every_documented_example_imports_and_gives_back_the_closed_form() {
    let examples = documented_examples();
    let names: Vec<&str> = examples.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["xsens", "decimal-comma", "physical", "no-joints", "c3d"]);
    for (name, manifest) in &examples {
        let tmp = tempfile::tempdir().unwrap();
        let m: optimizer::trial::Manifest = toml::from_str(manifest).unwrap();
        let faults = Faults::accepted_by(&m);
        write_export(tmp.path(), manifest, DURATION_S, &faults);
        let trial = import_dir(tmp.path(), &ImportOptions::default())
            .unwrap_or_else(|e| panic!("example {name}: {:#?}", e.problems));
        let fs = trial.sample_rate_hz;
        assert_eq!(trial.len(), (DURATION_S * fs) as usize, "{name}: every nominal tick, the dropped one filled");

        // Each accepted fault is one repair, reported.
        let expected_repairs = usize::from(m.imu.clock_repair.is_some())
            + usize::from(m.reference.allow_gaps) * m.segments.len()
            + usize::from(faults.joint_gap.is_some()) * m.joints.as_ref().map_or(0, |j| j.sensors.len());
        assert_eq!(trial.repairs.len(), expected_repairs, "{name}: {:#?}", trial.repairs);

        for (i, seg) in trial.segments.iter().enumerate() {
            let g = seg.mapping.gyro_axis;
            let (c, s) = (seg.mapping.accel_cos_axis, seg.mapping.accel_sin_axis);
            let mut gaps = 0;
            for (k, &t) in trial.time_s.iter().enumerate() {
                // The accelerometer angle and the sagittal rate, as the manifest maps them.
                let acc = [seg.acc[0][k], seg.acc[1][k], seg.acc[2][k]];
                let angle = s.pick(acc).atan2(c.pick(acc)).to_degrees();
                let rate = g.pick([seg.gyr[0][k], seg.gyr[1][k], seg.gyr[2][k]]);
                // Tolerances: spline resampling of a clock repaired from 5% jitter, and of
                // 120 Hz optical data; both far below the filters' tenths of a degree.
                assert!(
                    (angle - theta(i, t)).abs() < 0.02,
                    "{name} {} t={t}: angle {angle} vs {}",
                    seg.name,
                    theta(i, t)
                );
                assert!((rate - theta_rate(i, t)).abs() < 0.2, "{name} {} t={t}: rate {rate}", seg.name);
                let r = seg.reference_deg[k];
                if r.is_nan() {
                    gaps += 1;
                } else {
                    assert!((r - theta(i, t)).abs() < 1e-3, "{name} {} t={t}: reference {r}", seg.name);
                }
            }
            // 120 reference samples at 120 Hz are 1 s: about fs IMU samples not scored.
            if m.reference.allow_gaps {
                let expected = fs as i64;
                assert!((gaps - expected).abs() <= 3, "{name}: {gaps} unscored samples, expected about {expected}");
            } else {
                assert_eq!(gaps, 0);
            }
        }
        for j in &trial.joints {
            for (k, &t) in trial.time_s.iter().enumerate() {
                let want = j.sign * (theta(j.proximal, t) - theta(j.distal, t)) + j.offset_deg;
                assert!((j.angle_deg[k] - want).abs() < 1e-3, "{name} {} t={t}", j.name);
            }
        }
    }
}

#[test]
fn every_documented_example_tunes_with_the_default_filters() {
    for (name, manifest) in documented_examples() {
        let tmp = tempfile::tempdir().unwrap();
        let m: optimizer::trial::Manifest = toml::from_str(&manifest).unwrap();
        write_export(tmp.path(), &manifest, DURATION_S, &Faults::accepted_by(&m));
        let trial = import_dir(tmp.path(), &ImportOptions::default())
            .unwrap_or_else(|e| panic!("example {name}: {:#?}", e.problems));
        let mut config = StudyConfig {
            protocol: Protocol { trim_s: 2.0, start_count: 2, ..Protocol::default() },
            ..StudyConfig::default()
        };
        config.ga.population = 8;
        config.ga.generations = 2;
        let study = Study::new(vec![trial], config).unwrap_or_else(|e| panic!("example {name}: {e}"));
        let result =
            study.run_all(&|_| {}, &Cancellation::new()).unwrap_or_else(|_| panic!("example {name}: cancelled"));
        assert!(!result.evaluations.is_empty(), "{name}: no validations");
        for e in &result.evaluations {
            assert!(
                e.rmse_deg.is_finite() && e.rmse_deg >= 0.0,
                "{name}: {} {} rmse {}",
                e.filter,
                e.segment,
                e.rmse_deg
            );
        }
        if m.joints.is_none() {
            assert!(result.evaluations.iter().all(|e| e.filter != optimizer::filters::FilterKind::Markovian), "{name}");
        }
        if m.segments.len() < 2 {
            assert!(result.evaluations.iter().all(|e| e.filter != optimizer::filters::FilterKind::Matricial), "{name}");
        }
    }
}
