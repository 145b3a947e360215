//! The comparison of issue 13 on the bundled trial: every filter kftune has (`--filters all`),
//! tuned by the default study (cold and warm), against the untuned `vqf` baseline. Prints each
//! method's mean validation RMSE over segments, windows and calibrations, and its ratio to
//! vqf's. The same numbers as `kftune tune datasets/bundled-walk --filters all --init cold|warm`
//! (the CLI calls the same `Study::run_all`).
//!
//! Run: `cargo run --release -p kftune-optimizer --example filters_vs_vqf`

use optimizer::filters::{Baseline, FilterKind};
use optimizer::ga::Cancellation;
use optimizer::study::{Initialisation, Study, StudyConfig};
use optimizer::trial::import::{ImportOptions, import_dir};

fn main() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets/bundled-walk");
    let trial = import_dir(&dir, &ImportOptions::default()).expect("the bundled trial imports");
    let methods: Vec<String> = FilterKind::ALL
        .iter()
        .map(|k| k.name().to_string())
        .chain(Baseline::ALL.iter().map(|b| b.name().to_string()))
        .collect();
    let mut table = vec![[0.0f64; 2]; methods.len()];
    for (slot, init) in [Initialisation::Cold, Initialisation::Warm].into_iter().enumerate() {
        let config = StudyConfig { filters: FilterKind::ALL.to_vec(), initialisation: init, ..StudyConfig::default() };
        let study = Study::new(vec![trial.clone()], config).expect("a valid study");
        let result = study.run_all(&|_| {}, &Cancellation::new()).expect("not cancelled");
        for (m, method) in methods.iter().enumerate() {
            table[m][slot] = result.mean_validation_rmse(method).expect("every filter and baseline is in the study");
        }
    }
    let vqf = table[methods.iter().position(|m| m == "vqf").expect("vqf is a baseline")];
    println!("mean validation RMSE (deg) over segments, validations and the 4 calibrations; ratio to vqf");
    println!("{:<18} {:>8} {:>7} {:>8} {:>7}", "method", "cold", "÷ vqf", "warm", "÷ vqf");
    for (method, v) in methods.iter().zip(&table) {
        println!("{method:<18} {:>8.3} {:>7.2} {:>8.3} {:>7.2}", v[0], v[0] / vqf[0], v[1], v[1] / vqf[1]);
    }
}
