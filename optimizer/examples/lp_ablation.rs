//! Which of `lp-local`'s ideas buys what? On the bundled trial (or the trial directory given
//! as the first argument), under every calibration, cold and warm, tune (the default GA, the
//! paper's protocol) and validate:
//!
//! * `local`: the paper's hard gate alone, one raw accelerometer sample at a time;
//! * `lp-local`, low-passed row only: the raw row switched off (ζ pinned below every ρ), so
//!   the accelerometer enters only low-passed in the gyro frame;
//! * `lp-local` with τ_lp pinned at VQF's 3 s: both rows, the low-pass not tuned;
//! * `lp-local`: both rows, everything tuned;
//! * `lp-local` with p_θ tuned too (`--tune-p-theta`): how much the cold start's prior costs;
//!
//! and print the mean validation RMSE over segments, windows and calibrations beside the
//! untuned `vqf` baseline and its ratio to vqf's.
//!
//! Run: `cargo run --release -p kftune-optimizer --example lp_ablation [TRIAL_DIR]`

use optimizer::filters::FilterKind;
use optimizer::ga::space::Bounds;
use optimizer::study::{Initialisation, Study, StudyConfig};
use optimizer::trial::import::{ImportOptions, import_dir};

fn main() {
    let dir = std::env::args()
        .nth(1)
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets/bundled-walk"));
    let trial = import_dir(&dir, &ImportOptions::default()).expect("the trial imports");
    let variants: [(&str, FilterKind, Bounds, bool); 5] = [
        ("local (hard gate only)", FilterKind::Local, Bounds::default(), false),
        (
            "lp-local, low-passed row only",
            FilterKind::LpLocal,
            Bounds { zeta: (1e-9, 2e-9), ..Bounds::default() },
            false,
        ),
        (
            "lp-local, τ_lp = 3 s (VQF's)",
            FilterKind::LpLocal,
            Bounds { tau_lp: (3.0, 3.0 + 1e-9), ..Bounds::default() },
            false,
        ),
        ("lp-local, all tuned", FilterKind::LpLocal, Bounds::default(), false),
        ("lp-local, all tuned, p_θ too", FilterKind::LpLocal, Bounds::default(), true),
    ];
    println!("{}: mean validation RMSE (deg) over segments, validations and calibrations; ratio to vqf", dir.display());
    println!("{:<32} {:>8} {:>7} {:>8} {:>7}", "variant", "cold", "÷ vqf", "warm", "÷ vqf");
    let mut rows = Vec::new();
    let mut vqf = [0.0; 2];
    for (name, kind, bounds, tune_p_theta) in variants {
        let mut row = [0.0; 2];
        for (slot, init) in [Initialisation::Cold, Initialisation::Warm].into_iter().enumerate() {
            let config = StudyConfig {
                filters: vec![kind],
                initialisation: init,
                bounds,
                tune_p_theta,
                ..StudyConfig::default()
            };
            let study = Study::new(vec![trial.clone()], config).expect("a valid study");
            let result = study.run_all(&|_| {}, &optimizer::ga::Cancellation::new()).expect("not cancelled");
            let mean_of = |method: &str| {
                let rows: Vec<f64> = result
                    .results
                    .iter()
                    .filter(|r| r.filter == method && r.segment == "mean")
                    .map(|r| r.rmse_deg_mean)
                    .collect();
                rows.iter().sum::<f64>() / rows.len() as f64
            };
            row[slot] = mean_of(kind.name());
            vqf[slot] = mean_of("vqf");
        }
        rows.push((name, row));
    }
    for (name, row) in rows {
        println!("{name:<32} {:>8.3} {:>7.2} {:>8.3} {:>7.2}", row[0], row[0] / vqf[0], row[1], row[1] / vqf[1]);
    }
    println!("{:<32} {:>8.3} {:>7.2} {:>8.3} {:>7.2}", "vqf (untuned baseline)", vqf[0], 1.0, vqf[1], 1.0);
}
