//! Tuning whose verdicts hold (SPEC §16): the paper's objective with one restart is exactly
//! the single GA run per window it always was; restarts keep the best training fitness; the
//! pooled objective's fitness is the mean over every optimisation window; every mode gives the
//! same numbers at any thread count and resumes exactly; the verdict's intervals hold their
//! means and say which differences are resolved.

use optimizer::filters::{FilterKind, evaluate};
use optimizer::ga::{Cancellation, Control, FilterProblem, GaState, GeneticAlgorithm, NoObserver};
use optimizer::numeric::SeededRng;
use optimizer::study::{Objective, Study, StudyConfig, StudyOverrides};

#[path = "common/studies.rs"]
mod studies;

use studies::{bundled, small};

#[test]
fn window_objective_with_one_restart_is_the_single_ga_run_per_window_of_the_paper() {
    let trial = bundled();
    let config = small(&[FilterKind::Local], &["cal2"]);
    assert_eq!((config.objective, config.restarts, config.seed_from_data), (Objective::Window, 1, false));
    assert_eq!(StudyConfig::default().objective, Objective::Pooled, "the measured default");
    assert_eq!(
        StudyOverrides { objective: Some(Objective::Window), ..StudyOverrides::default() }.applied_to(None).restarts,
        1,
        "`--objective window` alone is the paper's study"
    );
    let study = Study::new(vec![trial.clone()], config.clone()).unwrap();
    let r = study.run_all(&|_| {}, &Cancellation::new()).unwrap();
    assert_eq!(r.parameters.len(), 6);
    // Rebuilt by hand the way every study ran before objectives and restarts existed: one GA
    // run per optimisation window, its stream derived from (seed, trial, filter, calibration, start).
    for (start, p) in r.parameters.iter().enumerate() {
        let window = study.layout(0).optimisation[start];
        let problem = FilterProblem {
            data: study.prepared(0, "cal2"),
            space: study.space(FilterKind::Local),
            conventions: config.conventions,
            run: study.run_of(&window),
        };
        let ga = GeneticAlgorithm::new(config.ga.clone());
        let s = start.to_string();
        let rng = SeededRng::derived(config.seed, &["ga", &trial.name, "local", "cal2", &s]);
        let out = ga.run(&problem, ga.init(&problem, rng, &[]), &mut NoObserver, &Cancellation::new());
        assert_eq!((p.start, p.restart, p.kept), (start, 0, true));
        assert_eq!(p.training_rmse_deg.to_bits(), out.state.best_cost.to_bits(), "start {start}");
        assert_eq!(p.values, study.space(FilterKind::Local).params(&out.state.best_genes));
    }
}

#[test]
fn restarts_keep_the_best_training_fitness_and_restart_zero_is_the_single_run() {
    let one = Study::new(vec![bundled()], small(&[FilterKind::Local], &["cal1"])).unwrap();
    let one = one.run_all(&|_| {}, &Cancellation::new()).unwrap();
    let three = Study::new(vec![bundled()], StudyConfig { restarts: 3, ..small(&[FilterKind::Local], &["cal1"]) })
        .unwrap()
        .run_all(&|_| {}, &Cancellation::new())
        .unwrap();
    assert_eq!(three.parameters.len(), 18);
    for (start, single) in one.parameters.iter().enumerate() {
        let unit: Vec<_> = three.parameters.iter().filter(|p| p.start == start).collect();
        assert_eq!(unit.iter().map(|p| p.restart).collect::<Vec<_>>(), [0, 1, 2]);
        assert_eq!(unit[0].training_rmse_deg, single.training_rmse_deg, "restart 0 draws the single run's stream");
        assert_ne!(unit[1].training_rmse_deg, unit[0].training_rmse_deg, "restarts draw their own streams");
        let best = unit.iter().map(|p| p.training_rmse_deg).fold(f64::INFINITY, f64::min);
        let kept: Vec<_> = unit.iter().filter(|p| p.kept).collect();
        assert_eq!(kept.len(), 1);
        assert_eq!(kept[0].training_rmse_deg, best);
    }
    // Only the kept runs are validated into Table 1: still 36 evaluations per filter × calibration.
    assert_eq!(three.evaluations.len(), 36 * 4);
    let row = &three.verdict.rows[0];
    assert_eq!(row.restarts, 3);
    assert!(row.restart_training_spread_deg > 0.0 && row.restart_validation_spread_deg > 0.0, "{row:?}");
    assert!(row.training_rmse_deg <= one.verdict.rows[0].training_rmse_deg + 1e-12);
}

#[test]
fn pooled_fitness_is_the_mean_over_every_optimisation_window_and_validates_everywhere() {
    let config = StudyConfig { objective: Objective::Pooled, ..small(&[FilterKind::Local], &["cal3"]) };
    let study = Study::new(vec![bundled()], config.clone()).unwrap();
    assert_eq!(study.ga_runs().len(), 1);
    let r = study.run_all(&|_| {}, &Cancellation::new()).unwrap();
    let p = &r.parameters[0];
    let data = study.prepared(0, "cal3");
    let windows = &study.layout(0).optimisation;
    let by_hand = windows
        .iter()
        .map(|w| evaluate(data, &p.values, &config.conventions, study.run_of(w)).mean_rmse_deg)
        .sum::<f64>()
        / windows.len() as f64;
    assert!((p.training_rmse_deg - by_hand).abs() < 1e-9, "{} vs {by_hand}", p.training_rmse_deg);
    // One parameter set, validated on the six validation windows.
    assert_eq!(r.evaluations.len(), 6 * 4);
    assert!(r.evaluations.iter().all(|e| e.opt_start == 0));
}

/// The whole result of `config` on `threads` threads, as JSON.
fn result_on(threads: usize, config: &StudyConfig) -> serde_json::Value {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| {
        let study = Study::new(vec![bundled()], config.clone()).unwrap();
        serde_json::to_value(study.run_all(&|_| {}, &Cancellation::new()).unwrap()).unwrap()
    })
}

#[test]
fn pooled_restarts_give_the_same_numbers_at_any_thread_count_and_resume_exactly() {
    let config =
        StudyConfig { objective: Objective::Pooled, restarts: 2, ..small(&[FilterKind::Local], &["cal1", "cal4"]) };
    let one = result_on(1, &config);
    assert_eq!(one, result_on(3, &config));
    // The durable-job path: each run interrupted after generation 2, saved as JSON, resumed.
    let study = Study::new(vec![bundled()], config).unwrap();
    assert_eq!(study.ga_runs().len(), 4);
    let mut results = Vec::new();
    for spec in study.ga_runs().iter().rev() {
        let cancel = Cancellation::new();
        let mut saved = String::new();
        let mut observer = |s: &GaState| {
            saved = serde_json::to_string(s).unwrap();
            if s.generation == 2 {
                cancel.cancel();
            }
            Control::Continue
        };
        let stopped = *study.run_ga(spec, None, &mut observer, &cancel).unwrap_err();
        assert_eq!(stopped.generation, 2);
        let restored: GaState = serde_json::from_str(&saved).unwrap();
        results.push(study.run_ga(spec, Some(restored), &mut NoObserver, &Cancellation::new()).unwrap());
    }
    assert_eq!(serde_json::to_value(study.assemble(results)).unwrap(), one);
}

#[test]
fn verdict_intervals_hold_their_means_and_resolved_means_the_interval_excludes_zero() {
    let study =
        Study::new(vec![bundled()], small(&[FilterKind::Local, FilterKind::Markovian], &["cal1", "cal3"])).unwrap();
    let r = study.run_all(&|_| {}, &Cancellation::new()).unwrap();
    let v = &r.verdict;
    assert_eq!((v.bootstrap_unit.as_str(), v.rows.len(), v.differences.len()), ("window", 4, 4));
    for row in &v.rows {
        // The validation mean is Table 1's mean row.
        let table = r
            .results
            .iter()
            .find(|x| x.filter == row.filter && x.calibration == row.calibration && x.segment == "mean")
            .unwrap();
        assert!((row.validation_rmse_deg - table.rmse_deg_mean).abs() < 1e-9);
        let training: Vec<f64> = r
            .parameters
            .iter()
            .filter(|p| p.filter.name() == row.filter && p.calibration == row.calibration)
            .map(|p| p.training_rmse_deg)
            .collect();
        assert!((row.training_rmse_deg - training.iter().sum::<f64>() / training.len() as f64).abs() < 1e-12);
        assert!(row.ci_low_deg < row.validation_rmse_deg && row.validation_rmse_deg < row.ci_high_deg, "{row:?}");
        assert_eq!((row.restarts, row.restart_training_spread_deg), (1, 0.0));
    }
    for d in &v.differences {
        assert!(d.ci_low_deg <= d.ci_high_deg);
        assert_eq!(d.resolved, d.ci_low_deg > 0.0 || d.ci_high_deg < 0.0);
    }
    // Seeded from the study seed: the same study gives the same intervals.
    let again = study.run_all(&|_| {}, &Cancellation::new()).unwrap();
    assert_eq!(again.verdict, r.verdict);
}

#[test]
fn objective_and_restarts_come_through_the_one_override_path_and_are_checked() {
    let o: StudyOverrides = serde_json::from_str(r#"{"objective": "pooled", "restarts": 4}"#).unwrap();
    let c = o.applied_to(None);
    assert_eq!((c.objective, c.restarts), (Objective::Pooled, 4));
    assert!(serde_json::from_str::<StudyOverrides>(r#"{"objective": "best"}"#).is_err());
    let bad = StudyConfig { restarts: 0, ..StudyConfig::default() };
    let fields: Vec<String> = bad.check().into_iter().map(|p| p.field).collect();
    assert_eq!(fields, ["restarts"]);
    assert_eq!(StudyOverrides::flag_for("restarts"), Some("--restarts"));
}

/// A simulated trial of a subject standing still for `seconds`, imported as a study reads it.
fn standing_trial(seconds: f64) -> (optimizer::trial::Trial, optimizer::simulate::SimulationConfig) {
    let mut config = optimizer::simulate::SimulationConfig::new(77);
    config.duration_s = seconds;
    config.static_pose_deg = Some([-3.0, 5.0, 2.0, 1.0]);
    let dir = tempfile::tempdir().unwrap();
    optimizer::simulate::simulate(&config).write(dir.path()).unwrap();
    let trial = optimizer::trial::import::import_dir(dir.path(), &Default::default()).unwrap();
    (trial, config)
}

#[test]
fn the_rests_of_a_standing_trial_give_the_simulated_sensor_noise() {
    let (trial, sim) = standing_trial(60.0);
    let study = Study::new(vec![trial], small(&[FilterKind::Local], &["cal1"])).unwrap();
    let fs = sim.imu_rate_hz;
    // The simulator's white noise at the output is density·√(fs/2) (its sensor model), plus
    // the output register's rounding, LSB²/12; σ²g = σ²_ω·T.
    let lsb_g = 1.0 / sim.sensor.gyro_counts_per_deg_s;
    let sigma2_g = (sim.gyro_noise.density.powi(2) * fs / 2.0 + lsb_g * lsb_g / 12.0) / fs;
    let g = optimizer::STANDARD_GRAVITY;
    let lsb_a = g / sim.sensor.accel_counts_per_g;
    let sigma2_a = (sim.accel_noise.density.powi(2) * fs / 2.0 + lsb_a * lsb_a / 12.0) / (g * g)
        * (180.0 / std::f64::consts::PI).powi(2);
    let physics = study.physics();
    assert_eq!(physics.len(), 4);
    for p in &physics {
        assert_eq!(p.rest_stretches, 1, "{p:?}");
        assert!(p.longest_rest_s > 59.0, "{p:?}");
        // Four standard errors, plus 6 % for the calibration's gain errors (≤ 2–3 % per
        // axis, squared in a variance).
        let (g_est, g_se) = (p.sigma2_g.unwrap(), p.sigma2_g_rel_se.unwrap());
        assert!(
            (g_est / sigma2_g - 1.0).abs() < 4.0 * g_se + 0.06,
            "{}: σ²g {g_est:e} against {sigma2_g:e}",
            p.segment
        );
        let (a_est, a_se) = (p.sigma2_a.unwrap(), p.sigma2_a_rel_se.unwrap());
        assert!(
            (a_est / sigma2_a - 1.0).abs() < 4.0 * a_se + 0.06,
            "{}: σ²a {a_est:e} against {sigma2_a:e}",
            p.segment
        );
        assert!(p.zeta.unwrap() < optimizer::study::physics::REST_MAX_RHO);
        // The Allan deviation of white noise falls as 1/√τ at short τ.
        let (a1, a4) = (&p.allan[0], &p.allan[2]);
        assert!((a4.adev_deg_s / a1.adev_deg_s - 0.5).abs() < 0.05, "{:?}", p.allan);
    }
}

/// The initial population (generation 0) of a study's first GA run.
fn initial_population(study: &Study) -> Vec<Vec<f64>> {
    let mut first = None;
    let mut observer = |s: &GaState| {
        first.get_or_insert_with(|| s.population.clone());
        Control::Stop
    };
    let _ = study.run_ga(&study.ga_runs()[0], None, &mut observer, &Cancellation::new());
    first.unwrap()
}

#[test]
fn data_seeding_starts_a_quarter_of_the_population_at_the_estimates_and_leaves_the_rest_random() {
    let (trial, _) = standing_trial(60.0);
    let config = small(&[FilterKind::Local], &["cal2"]);
    let seeded_config = StudyConfig { seed_from_data: true, ..config.clone() };
    let plain = Study::new(vec![trial.clone()], config).unwrap();
    let seeded = Study::new(vec![trial], seeded_config).unwrap();
    let seeds = seeded.data_seeds(&seeded.ga_runs()[0]);
    assert_eq!(seeds.len(), 3, "a quarter of 12");
    assert!(plain.data_seeds(&plain.ga_runs()[0]).is_empty());
    let space = seeded.space(FilterKind::Local);
    let physics = seeded.physics();
    for (i, def) in space.space.parameters.iter().enumerate() {
        let (segment, kind) = def.name.split_once('.').unwrap();
        let p = physics.iter().find(|p| p.segment == segment).unwrap();
        let estimate = match kind {
            "sigma2_g" => p.sigma2_g,
            "sigma2_a" => p.sigma2_a,
            "zeta" => p.zeta,
            _ => None,
        };
        if let Some(v) = estimate {
            let centre = def.encode(v);
            for s in &seeds {
                // Jittered by 0.1 in gene space: five of those is far out of reach by chance.
                assert!((s[i] - centre).abs() < 0.5, "{}: {} against {centre}", def.name, s[i]);
            }
        }
    }
    // The run's population: the seeds, then the random individuals its own stream always drew.
    let with = initial_population(&seeded);
    let without = initial_population(&plain);
    assert_eq!(with[..3], seeds[..]);
    assert_eq!(with[3..], without[..9]);
}

#[test]
fn a_seeded_study_gives_the_same_numbers_at_any_thread_count() {
    let (trial, _) = standing_trial(60.0);
    let config = StudyConfig { seed_from_data: true, ..small(&[FilterKind::Local, FilterKind::Markovian], &["cal1"]) };
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let study = Study::new(vec![trial.clone()], config.clone()).unwrap();
            serde_json::to_value(study.run_all(&|_| {}, &Cancellation::new()).unwrap()).unwrap()
        })
    };
    assert_eq!(run(1), run(3));
}

#[test]
fn on_a_trial_without_rests_data_seeding_changes_nothing_and_the_result_says_why() {
    let config = small(&[FilterKind::Local], &["cal1"]);
    let plain = Study::new(vec![bundled()], config.clone()).unwrap().run_all(&|_| {}, &Cancellation::new()).unwrap();
    let seeded = Study::new(vec![bundled()], StudyConfig { seed_from_data: true, ..config })
        .unwrap()
        .run_all(&|_| {}, &Cancellation::new())
        .unwrap();
    assert_eq!(plain.parameters, seeded.parameters);
    assert_eq!(seeded.physics.len(), 4);
    for p in &seeded.physics {
        assert_eq!((p.rest_stretches, p.sigma2_g), (0, None));
        assert!(p.notes.iter().any(|n| n.contains("no rest")), "{p:?}");
    }
    let o: StudyOverrides = serde_json::from_str(r#"{"seed_from_data": true}"#).unwrap();
    assert!(o.applied_to(None).seed_from_data);
}
