//! Does tuning cold transfer to a warm filter better than tuning warm? A warm study's six
//! optimisation windows are one filter run from the start of the half, scored over
//! overlapping stretches, so the GA sees one 20 s stretch and one start transient; six cold
//! windows are six independent starts. This runs the default study's GA runs cold, validates
//! the tuned parameters warm (the warm study's validation windows, assembled by the warm study
//! itself), and prints beside it the warm study's own result, per filter and seed: mean
//! validation RMSE (deg) over segments, validations and calibrations.
//!
//! Run: `cargo build --release -p kftune-optimizer --example cross_init &&
//!   target/release/examples/cross_init [--seeds 1-3] [--filters all|local,…] [TRIAL_DIR]`

use optimizer::filters::FilterKind;
use optimizer::ga::{Cancellation, Control, GaState};
use optimizer::study::{Initialisation, Study, StudyConfig};
use optimizer::trial::import::{ImportOptions, import_dir};
use rayon::prelude::*;

mod common;

fn fail<T>(message: String) -> T {
    eprintln!("{message}");
    std::process::exit(2)
}

fn main() {
    let mut seeds: Vec<u64> = (1..=3).collect();
    let mut filters: Option<Vec<FilterKind>> = None;
    let mut dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets/bundled-walk");
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--seeds" => {
                seeds = common::seeds(&args.next().expect("--seeds needs a value like 1-3")).unwrap_or_else(fail)
            }
            "--filters" => {
                filters = Some(common::filters(&args.next().expect("--filters needs a value")).unwrap_or_else(fail))
            }
            other => dir = other.into(),
        }
    }
    let trial = import_dir(&dir, &ImportOptions::default()).expect("the trial imports");
    let base = StudyConfig::default();
    let filters = filters.unwrap_or_else(|| base.filters.clone());
    println!("{}: warm validation RMSE (deg), tuned warm (the warm study) against tuned cold", dir.display());
    println!("{:<16} {:>5} {:>12} {:>12}", "filter", "seed", "tuned warm", "tuned cold");
    let mut sums = vec![[0.0; 2]; filters.len()];
    let mut vqf = 0.0;
    for &seed in &seeds {
        let config =
            |initialisation| StudyConfig { filters: filters.clone(), initialisation, seed, ..StudyConfig::default() };
        let cold = Study::new(vec![trial.clone()], config(Initialisation::Cold)).expect("a valid study");
        let warm = Study::new(vec![trial.clone()], config(Initialisation::Warm)).expect("a valid study");
        let cancel = Cancellation::new();
        let own = warm.run_all(&|_| {}, &cancel).expect("not cancelled");
        // The two studies lay out the same GA runs (only the initialisation differs), so the
        // cold runs' results stand in for the warm study's own.
        let cold_runs: Vec<_> = cold
            .ga_runs()
            .par_iter()
            .map(|spec| {
                let mut observer = |_: &GaState| Control::Continue;
                cold.run_ga(spec, None, &mut observer, &cancel).expect("not cancelled")
            })
            .collect();
        let crossed = warm.assemble(cold_runs);
        vqf += own.mean_validation_rmse("vqf").expect("vqf is a baseline of every study");
        for (f, kind) in filters.iter().enumerate() {
            let a = own.mean_validation_rmse(kind.name()).expect("tuned");
            let b = crossed.mean_validation_rmse(kind.name()).expect("tuned");
            sums[f][0] += a;
            sums[f][1] += b;
            println!("{:<16} {:>5} {:>12.3} {:>12.3}", kind.name(), seed, a, b);
        }
    }
    let n = seeds.len() as f64;
    println!("mean over seeds");
    for (kind, s) in filters.iter().zip(&sums) {
        println!("{:<16} {:>5} {:>12.3} {:>12.3}", kind.name(), "", s[0] / n, s[1] / n);
    }
    println!("{:<16} {:>5} {:>12.3} {:>12}", "vqf (untuned)", "", vqf / n, "");
}
