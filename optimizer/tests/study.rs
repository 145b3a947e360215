//! The study protocol end to end on small budgets: the durable-job path (GA runs one by one,
//! interrupted and resumed, then assembled) gives exactly what `run_all` gives; several trials
//! make trials the ANOVA's subjects; configuration problems name their field.

use optimizer::filters::FilterKind;
use optimizer::filters::{Run, evaluate};
use optimizer::ga::{Cancellation, Control, GaConfig, GaState, NoObserver};
use optimizer::simulate::{SimulationConfig, simulate};
use optimizer::study::{Initialisation, Study, StudyConfig, StudyError, TuneInit};
use optimizer::trial::Trial;
use optimizer::trial::import::{ImportOptions, import_dir};

#[path = "common/studies.rs"]
mod studies;

use studies::{bundled, small};

#[test]
fn job_path_with_interruptions_equals_run_all() {
    let study =
        Study::new(vec![bundled()], small(&[FilterKind::Local, FilterKind::Markovian], &["cal2", "cal3"])).unwrap();
    let all = study.run_all(&|_| {}, &Cancellation::new()).unwrap();

    // Run each GA run separately, interrupting every other one after generation 2 and
    // resuming it from its JSON-saved state, in reverse order.
    let mut results = Vec::new();
    for spec in study.ga_runs().iter().rev() {
        let r = if spec.index % 2 == 0 {
            let cancel = Cancellation::new();
            let mut saved = String::new();
            let mut observer = |s: &GaState| {
                saved = serde_json::to_string(s).unwrap();
                if s.generation == 2 {
                    cancel.cancel();
                }
                Control::Continue
            };
            let state = *study.run_ga(spec, None, &mut observer, &cancel).unwrap_err();
            assert_eq!(state.generation, 2);
            let restored: GaState = serde_json::from_str(&saved).unwrap();
            study.run_ga(spec, Some(restored), &mut NoObserver, &Cancellation::new()).unwrap()
        } else {
            study.run_ga(spec, None, &mut NoObserver, &Cancellation::new()).unwrap()
        };
        results.push(r);
    }
    let assembled = study.assemble(results);
    assert_eq!(serde_json::to_value(&assembled).unwrap(), serde_json::to_value(&all).unwrap());
    assert_eq!(all.parameters.len(), 2 * 2 * 6);
    assert_eq!(all.evaluations.len(), 2 * 2 * 36 * 4);
}

#[test]
fn table_1_cells_are_the_means_of_the_evaluations() {
    let study = Study::new(vec![bundled()], small(&[FilterKind::Matricial], &["cal1"])).unwrap();
    let r = study.run_all(&|_| {}, &Cancellation::new()).unwrap();
    let col = r.table1.columns.iter().position(|c| c.method == "matricial" && c.calibration == "cal1").unwrap();
    for (row, seg) in r.table1.rows.iter().zip(["trunk", "thigh", "shank", "foot"]) {
        let v: Vec<f64> = r.evaluations.iter().filter(|e| e.segment == seg).map(|e| e.rmse_deg).collect();
        assert_eq!(v.len(), 36);
        let mean = v.iter().sum::<f64>() / 36.0;
        let sd = (v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / 35.0).sqrt();
        assert!((row.cells[col].mean - mean).abs() < 1e-12 && (row.cells[col].sd - sd).abs() < 1e-12, "{seg}");
    }
    // Baseline columns hold the 6 validation windows.
    let gyro = r.results.iter().find(|x| x.filter == "gyro-only" && x.segment == "mean").unwrap();
    assert_eq!(gyro.n, 6);
    // The statistics leave out the calibration factor (one level) and say so.
    assert_eq!(r.statistics.factors, ["segment"]);
    assert!(r.statistics.notes.iter().any(|n| n.contains("calibration has 1 level")));
}

#[test]
fn warm_runs_start_at_the_half_and_score_the_window() {
    let study = Study::new(
        vec![bundled()],
        StudyConfig { initialisation: Initialisation::Warm, ..small(&[FilterKind::Local], &["cal1"]) },
    )
    .unwrap();
    let w = study.layout(0).validation[3];
    let run = study.run_of(&w);
    assert_eq!((run.init, run.score_start, run.end), (w.half_start, w.start, w.end));
    assert!(run.init < run.score_start);
}

/// `tune_init = cold` on a warm study: the GA tunes exactly as the cold study does (same
/// parameter sets, same training costs), and each tuned set is validated warm — checked by
/// running the filter from the half's start directly.
#[test]
fn a_warm_study_tuned_cold_tunes_like_the_cold_study_and_validates_warm() {
    let base = small(&[FilterKind::Local, FilterKind::Markovian], &["cal1"]);
    let run = |config: StudyConfig| {
        let study = Study::new(vec![bundled()], config).unwrap();
        let result = study.run_all(&|_| {}, &Cancellation::new()).unwrap();
        (study, result)
    };
    let (_, cold) = run(StudyConfig { initialisation: Initialisation::Cold, ..base.clone() });
    let (study, crossed) =
        run(StudyConfig { initialisation: Initialisation::Warm, tune_init: TuneInit::Cold, ..base.clone() });
    let (_, warm) = run(StudyConfig { initialisation: Initialisation::Warm, tune_init: TuneInit::Same, ..base });
    assert_eq!(crossed.parameters.len(), cold.parameters.len());
    for (a, b) in crossed.parameters.iter().zip(&cold.parameters) {
        assert_eq!(
            (a.filter, a.start, &a.values, a.training_rmse_deg),
            (b.filter, b.start, &b.values, b.training_rmse_deg)
        );
    }
    // Tuned warm (`same`), the study finds other parameters (the switch does something).
    assert!(crossed.parameters.iter().zip(&warm.parameters).any(|(a, b)| a.values != b.values));
    // Validated warm: the run starts at the validation half's start, scored from the window.
    let data = study.prepared(0, "cal1");
    let layout = study.layout(0);
    let mut checked = 0;
    for p in &crossed.parameters {
        for (v, w) in layout.validation.iter().enumerate() {
            let warm_run = Run { init: w.half_start, score_start: w.start, end: w.end };
            assert!(warm_run.init < warm_run.score_start || v == 0, "warm: run before scoring");
            let direct = evaluate(data, &p.values, &study.config.conventions, warm_run);
            for (s, score) in direct.segments.iter().enumerate() {
                let record = crossed
                    .evaluations
                    .iter()
                    .find(|e| {
                        e.filter == p.filter
                            && e.opt_start == p.start
                            && e.val_start == v
                            && e.segment == layout_segment(&study, s)
                    })
                    .expect("an evaluation per parameter set, validation start and segment");
                assert!((record.rmse_deg - score.rmse_deg).abs() < 1e-12, "{} {} {v}", p.filter.name(), p.start);
                checked += 1;
            }
        }
    }
    assert_eq!(checked, 2 * 6 * 6 * 4);
    assert!(crossed.notes[0].contains("tuned on cold-started windows"), "{}", crossed.notes[0]);
}

fn layout_segment(study: &Study, s: usize) -> String {
    study.trial_summary(0).segments[s].clone()
}

#[test]
fn several_trials_make_trials_the_subjects() {
    let tmp = tempfile::tempdir().unwrap();
    let trials: Vec<Trial> = (0..3)
        .map(|i| {
            let dir = tmp.path().join(format!("t{i}"));
            simulate(&SimulationConfig::new(100 + i)).write(&dir).unwrap();
            import_dir(&dir, &ImportOptions::default()).unwrap()
        })
        .collect();
    let study = Study::new(
        trials,
        small(&[FilterKind::Local, FilterKind::Complementary, FilterKind::Markovian], &["cal1", "cal3"]),
    )
    .unwrap();
    let r = study.run_all(&|_| {}, &Cancellation::new()).unwrap();
    assert_eq!(r.trials.len(), 3);
    assert_eq!(r.parameters.len(), 3 * 3 * 2 * 6);
    let s = &r.statistics;
    assert_eq!(s.subjects, "trials");
    let anova = s.anova.as_ref().expect("an ANOVA with trials as subjects");
    assert_eq!(anova.n_subjects, 3);
    // The ANOVA's filters are the Kalman ones only (the complementary peer is excluded).
    assert_eq!(anova.factors.iter().find(|f| f.name == "filter").unwrap().levels, ["local", "markovian"]);
}

#[test]
fn configuration_problems_name_their_fields() {
    let bad = StudyConfig {
        filters: vec![FilterKind::Local, FilterKind::Local],
        calibrations: vec!["cal7".into()],
        ga: GaConfig { population: 2, elites: 5, ..GaConfig::default() },
        protocol: optimizer::protocol::Protocol { trim_s: 25.0, ..Default::default() },
        ..StudyConfig::default()
    };
    let Err(StudyError::Config(problems)) = Study::new(vec![bundled()], bad) else { panic!("accepted") };
    let fields: Vec<&str> = problems.iter().map(|p| p.field.as_str()).collect();
    for f in ["filters", "ga.population", "ga.elites", "calibrations"] {
        assert!(fields.contains(&f), "{f} not reported: {problems:?}");
    }
    assert!(fields.iter().any(|f| f.starts_with("protocol")), "{problems:?}");
    let low_tau = StudyConfig {
        bounds: optimizer::ga::space::Bounds { tau_g: (0.005, 10.0), ..Default::default() },
        ..StudyConfig::default()
    };
    let Err(StudyError::Config(problems)) = Study::new(vec![bundled()], low_tau) else { panic!("accepted") };
    assert!(problems.iter().any(|p| p.field == "bounds.tau_g" && p.message.contains("sample period")), "{problems:?}");
}

#[test]
fn a_one_segment_trial_leaves_the_matricial_filter_out_and_refuses_it_by_name() {
    let mut trial = bundled();
    trial.segments.truncate(1);
    trial.joints.clear();
    let kept = trial.segments[0].name.clone();
    for c in &mut trial.calibrations {
        c.file.imus.retain(|imu, _| *imu == kept);
    }
    let (filters, note) = optimizer::study::default_filters(std::slice::from_ref(&trial));
    assert_eq!(filters, [FilterKind::Local, FilterKind::Complementary]);
    let note = note.expect("a note saying what was left out");
    assert!(note.contains("The Markovian filter is not in this study: it needs joint sensors"), "{note}");
    assert!(note.contains("The Matricial filter is not in this study: it needs at least two segments"), "{note}");
    let study = Study::new(vec![trial.clone()], small(&[FilterKind::Local], &["cal1"])).unwrap();
    // The reason holds: on one segment the Matricial filter never reads the accelerometer,
    // while the Local filter with the same parameters does.
    let model = optimizer::filters::GatedSegmentModel {
        model: optimizer::filters::SegmentModel { sigma2_g: 1.0, sigma2_bg: 0.01, tau_g: 10.0, sigma2_a: 10.0 },
        zeta: 5.0,
    };
    let data = study.prepared(0, "cal1");
    let run = Run::cold(0, data.inputs.segments[0].rate_deg_s.len());
    let conv = optimizer::filters::Conventions::default();
    let matricial = optimizer::filters::FilterParams::Matricial { segments: vec![model], p_theta: None };
    let local = optimizer::filters::FilterParams::Local { segments: vec![model], p_theta: None };
    assert_eq!(evaluate(data, &matricial, &conv, run).accel_fraction, 0.0);
    assert!(evaluate(data, &local, &conv, run).accel_fraction > 0.1);
    // Asked for by name, it is a problem naming the field, once for the filter and its smoother.
    let config = small(&[FilterKind::Local, FilterKind::Matricial, FilterKind::MatricialRts], &["cal1"]);
    let Err(StudyError::Config(problems)) = Study::new(vec![trial], config) else { panic!("accepted") };
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert_eq!(problems[0].field, "filters");
    assert!(problems[0].message.contains("the Matricial filter needs at least two segments"), "{problems:?}");
}
