//! Does the GA tune well? At equal evaluation budgets, compare it with uniform random search
//! and differential evolution (DE/rand/1/bin) on the bundled trial: for each filter and seed,
//! tune under the study's objective — by default `pooled`, the mean over every optimisation
//! window; `window` tunes on the first optimisation window, the paper's — and report the
//! training cost and the mean validation RMSE over the six validation windows (cold).
//!
//! Run: `cargo run --release -p kftune-optimizer --example compare_tuners [SEEDS] [window|pooled]`

use optimizer::filters::{FilterKind, evaluate};
use optimizer::ga::alternatives::{differential_evolution, random_search};
use optimizer::ga::{Cancellation, GaConfig, GeneticAlgorithm, NoObserver, PooledProblem};
use optimizer::numeric::SeededRng;
use optimizer::study::result::mean_sd;
use optimizer::study::{Initialisation, Objective, Study, StudyConfig};
use optimizer::trial::import::{ImportOptions, import_dir};
use statrs::statistics::{Data, Median};

fn main() {
    let seeds: u64 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(5);
    let objective: Objective =
        std::env::args().nth(2).map_or(Ok(StudyConfig::default().objective), |s| s.parse()).unwrap_or_else(|e| {
            eprintln!("{e}");
            std::process::exit(2)
        });
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets/bundled-walk");
    let trial = import_dir(&dir, &ImportOptions::default()).expect("the bundled trial imports");
    let ga_config = GaConfig::default();
    let budget = ga_config.population * (ga_config.generations + 1) - ga_config.elites * ga_config.generations;
    println!(
        "budget: {budget} evaluations per tuning run (the GA's default: population {}, {} generations, {} elites)",
        ga_config.population, ga_config.generations, ga_config.elites
    );
    println!("objective {}", objective.name());
    println!(
        "{:<10} {:<6} {:<13} {:>10} {:>14} {:>10} {:>10}",
        "filter", "cal", "method", "train", "validation", "± sd", "median"
    );
    for calibration in ["cal1", "cal3"] {
        for filter in FilterKind::DEFAULT {
            let config = StudyConfig {
                filters: vec![filter],
                calibrations: vec![calibration.into()],
                initialisation: Initialisation::Cold,
                objective,
                ga: ga_config.clone(),
                ..StudyConfig::default()
            };
            let study = Study::new(vec![trial.clone()], config).expect("valid study");
            let space = study.space(filter);
            let data = study.prepared(0, calibration);
            // The first GA run's training windows: the first optimisation window, or all of them.
            let windows = study.training_windows(&study.ga_runs()[0]);
            let problem = PooledProblem { windows, space, conventions: study.config.conventions };
            let validate = |genes: &[f64]| -> f64 {
                let p = space.params(genes);
                let v: Vec<f64> = study
                    .layout(0)
                    .validation
                    .iter()
                    .map(|w| evaluate(data, &p, &study.config.conventions, study.run_of(w)).mean_rmse_deg)
                    .collect();
                v.iter().sum::<f64>() / v.len() as f64
            };
            let mut rows: Vec<(&str, Vec<f64>, Vec<f64>)> =
                vec![("ga", vec![], vec![]), ("de", vec![], vec![]), ("random", vec![], vec![])];
            for seed in 1..=seeds {
                let ga = GeneticAlgorithm::new(ga_config.clone());
                let out = ga.run(
                    &problem,
                    ga.init(&problem, SeededRng::new(seed, 1), &[]),
                    &mut NoObserver,
                    &Cancellation::new(),
                );
                rows[0].1.push(out.state.best_cost);
                rows[0].2.push(validate(&out.state.best_genes));
                let de =
                    differential_evolution(&problem, ga_config.population, budget, 0.5, 0.9, SeededRng::new(seed, 2));
                rows[1].1.push(de.best_cost);
                rows[1].2.push(validate(&de.best_genes));
                let rs = random_search(&problem, budget, SeededRng::new(seed, 3));
                rows[2].1.push(rs.best_cost);
                rows[2].2.push(validate(&rs.best_genes));
            }
            for (name, train, val) in &rows {
                let (train_mean, _) = mean_sd(train);
                let (val_mean, val_sd) = mean_sd(val);
                // The median too: one seed's poor fit can move the mean a long way.
                let median = Data::new(val.clone()).median();
                println!(
                    "{:<10} {:<6} {:<13} {:>10.3} {:>14.3} {:>10.3} {:>10.3}",
                    filter.name(),
                    calibration,
                    name,
                    train_mean,
                    val_mean,
                    val_sd,
                    median
                );
            }
        }
    }
}
