//! Do a study's verdicts hold (issue 12.1, SPEC §16)? Run the default study on a trial for
//! several seeds, cold and warm, under one objective and restart count, and report per
//! filter the mean training and validation RMSE (over calibrations), their gap, and the
//! spread (max − min) of the validation mean between seeds.
//!
//! Run: `cargo build --release -p kftune-optimizer --example tuning_stability &&
//!   target/release/examples/tuning_stability [--objective window|pooled] [--restarts K]
//!   [--seed-from-data true|false] [--tune-init cold|same] [--filters all|local,markovian,…]
//!   [--seeds 1-5] [--init cold,warm] [TRIAL_DIR]`
//! (default: the bundled trial, seeds 1–5, both initialisations, the configuration's
//! defaults). It also prints the GA evaluations each study spends and its wall time.

use std::time::Instant;

use optimizer::filters::FilterKind;
use optimizer::ga::Cancellation;
use optimizer::study::{Initialisation, Objective, Study, StudyConfig, TuneInit};
use optimizer::trial::import::{ImportOptions, import_dir};

mod common;

struct Args {
    dir: std::path::PathBuf,
    seeds: Vec<u64>,
    inits: Vec<Initialisation>,
    objective: Option<Objective>,
    restarts: Option<usize>,
    seed_from_data: Option<bool>,
    tune_init: Option<TuneInit>,
    filters: Option<Vec<FilterKind>>,
}

fn parse() -> Result<Args, String> {
    let mut a = Args {
        dir: std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets/bundled-walk"),
        seeds: (1..=5).collect(),
        inits: vec![Initialisation::Cold, Initialisation::Warm],
        objective: None,
        restarts: None,
        seed_from_data: None,
        tune_init: None,
        filters: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        let mut value = || it.next().ok_or(format!("{arg} needs a value"));
        match arg.as_str() {
            "--objective" => a.objective = Some(value()?.parse()?),
            "--restarts" => a.restarts = Some(value()?.parse().map_err(|e| format!("--restarts: {e}"))?),
            "--seed-from-data" => {
                a.seed_from_data = Some(value()?.parse().map_err(|e| format!("--seed-from-data: {e}"))?)
            }
            "--tune-init" => {
                a.tune_init = Some(match value()?.as_str() {
                    "cold" => TuneInit::Cold,
                    "same" => TuneInit::Same,
                    other => return Err(format!("--tune-init: expected cold or same, found {other:?}")),
                })
            }
            "--filters" => a.filters = Some(common::filters(&value()?)?),
            "--seeds" => a.seeds = common::seeds(&value()?)?,
            "--init" => {
                a.inits = value()?
                    .split(',')
                    .map(|s| match s {
                        "cold" => Ok(Initialisation::Cold),
                        "warm" => Ok(Initialisation::Warm),
                        _ => Err(format!("--init: expected cold or warm, found {s:?}")),
                    })
                    .collect::<Result<_, _>>()?
            }
            _ if !arg.starts_with("--") => a.dir = arg.into(),
            _ => return Err(format!("unknown flag {arg}")),
        }
    }
    Ok(a)
}

fn main() {
    let args = parse().unwrap_or_else(|e| {
        eprintln!("{e}");
        std::process::exit(2)
    });
    let trial = import_dir(&args.dir, &ImportOptions::default()).unwrap_or_else(|e| {
        eprintln!("{}: {e:?}", args.dir.display());
        std::process::exit(1)
    });
    let base = StudyConfig::default();
    let objective = args.objective.unwrap_or(base.objective);
    let restarts = args.restarts.unwrap_or(base.restarts);
    let seed_from_data = args.seed_from_data.unwrap_or(base.seed_from_data);
    let tune_init = args.tune_init.unwrap_or(base.tune_init);
    let filters = args.filters.clone().unwrap_or(base.filters.clone());
    println!(
        "trial {}, objective {}, {} restart(s), data seeding {}, tuned on {} windows, seeds {:?}, population {}, {} generations",
        trial.name,
        objective.name(),
        restarts,
        if seed_from_data { "on" } else { "off" },
        if tune_init == TuneInit::Cold { "cold" } else { "the study's own" },
        args.seeds,
        base.ga.population,
        base.ga.generations
    );
    let probe = Study::new(vec![trial.clone()], StudyConfig::default()).expect("valid study");
    print!("{}", optimizer::study::physics::to_text(&probe.physics()));
    for &init in &args.inits {
        // filter → per seed (training, validation), each the mean over calibrations.
        let mut per_filter: Vec<(FilterKind, Vec<(f64, f64)>)> = Vec::new();
        let mut wall = Vec::new();
        for &seed in &args.seeds {
            let config = StudyConfig {
                seed,
                initialisation: init,
                objective,
                restarts,
                seed_from_data,
                tune_init,
                filters: filters.clone(),
                ..StudyConfig::default()
            };
            let study = Study::new(vec![trial.clone()], config).expect("valid study");
            let started = Instant::now();
            let result = study.run_all(&|_| {}, &Cancellation::new()).expect("not cancelled");
            let elapsed = started.elapsed().as_secs_f64();
            // An evaluation is one filter over one window (SPEC §14): a pooled candidate is
            // one per optimisation window.
            let per_candidate = if objective == Objective::Pooled { study.layout(0).optimisation.len() } else { 1 };
            let evaluations: usize = result.parameters.iter().map(|p| p.evaluations * per_candidate).sum();
            wall.push((elapsed, evaluations as f64 / elapsed, evaluations as f64));
            for &filter in &study.config.filters {
                let rows: Vec<_> = result.verdict.rows.iter().filter(|r| r.filter == filter.name()).collect();
                let n = rows.len() as f64;
                let training = rows.iter().map(|r| r.training_rmse_deg).sum::<f64>() / n;
                let validation = rows.iter().map(|r| r.validation_rmse_deg).sum::<f64>() / n;
                match per_filter.iter_mut().find(|(f, _)| *f == filter) {
                    Some((_, v)) => v.push((training, validation)),
                    None => per_filter.push((filter, vec![(training, validation)])),
                }
            }
        }
        let init_name = match init {
            Initialisation::Cold => "cold",
            Initialisation::Warm => "warm",
        };
        println!(
            "\n{init_name}: validation RMSE (deg, mean over calibrations) per seed; train/gap are means over seeds"
        );
        println!(
            "{:<14} {:>40} {:>7} {:>7} {:>7} {:>8}",
            "filter", "validation per seed", "mean", "train", "gap", "spread"
        );
        for (filter, v) in &per_filter {
            let vals: Vec<f64> = v.iter().map(|x| x.1).collect();
            let mean = vals.iter().sum::<f64>() / vals.len() as f64;
            let train = v.iter().map(|x| x.0).sum::<f64>() / v.len() as f64;
            let spread = vals.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
                - vals.iter().cloned().fold(f64::INFINITY, f64::min);
            let per_seed: Vec<String> = vals.iter().map(|x| format!("{x:.2}")).collect();
            println!(
                "{:<14} {:>40} {:>7.3} {:>7.3} {:>7.3} {:>8.3}",
                filter.name(),
                per_seed.join(" "),
                mean,
                train,
                mean - train,
                spread
            );
        }
        let first3: Vec<String> = per_filter
            .iter()
            .map(|(f, v)| {
                let vals: Vec<f64> = v.iter().take(3).map(|x| x.1).collect();
                let s = vals.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
                    - vals.iter().cloned().fold(f64::INFINITY, f64::min);
                format!("{} {s:.3}", f.name())
            })
            .collect();
        println!("spread over the first three seeds: {}", first3.join(", "));
        let n = wall.len() as f64;
        println!(
            "GA window evaluations per study {:.0}, wall time per study {:.2} s (mean), GA evaluations/s {:.0} (mean), {} threads",
            wall.iter().map(|w| w.2).sum::<f64>() / n,
            wall.iter().map(|w| w.0).sum::<f64>() / n,
            wall.iter().map(|w| w.1).sum::<f64>() / n,
            rayon::current_num_threads()
        );
    }
}
