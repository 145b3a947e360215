//! Which of the `soft` filter's ideas buys what? On the bundled trial, under every calibration,
//! cold and warm, tune (the default GA, the paper's protocol) and validate:
//!
//! * `local`: the paper's hard gate, ρ ≤ ζ;
//! * `soft` with neither term (ρ₀ = ω₀ = ∞): every accelerometer sample taken with variance σ²a
//!   — the ungated Local filter;
//! * `soft`, ρ term only (ω₀ = ∞); `soft`, rate term only (ρ₀ = ∞); `soft` with both;
//!
//! and print the mean validation RMSE over segments, windows and calibrations beside the
//! untuned `vqf` baseline. A term is switched off by pinning its scale's bounds far beyond any
//! ρ (m/s²) or rate (deg/s) of gait, where it changes R by less than 1e-12.
//!
//! Run: `cargo run --release -p kftune-optimizer --example soft_ablation`

use optimizer::filters::FilterKind;
use optimizer::ga::space::Bounds;
use optimizer::study::{Initialisation, Study, StudyConfig};
use optimizer::trial::import::{ImportOptions, import_dir};

const OFF: (f64, f64) = (1e9, 1e10);

fn main() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets/bundled-walk");
    let trial = import_dir(&dir, &ImportOptions::default()).expect("the bundled trial imports");
    let variants: [(&str, FilterKind, Bounds); 5] = [
        ("local (hard gate ρ ≤ ζ)", FilterKind::Local, Bounds::default()),
        ("soft, no term (ungated)", FilterKind::Soft, Bounds { rho0: OFF, omega0: OFF, ..Bounds::default() }),
        ("soft, ρ term only", FilterKind::Soft, Bounds { omega0: OFF, ..Bounds::default() }),
        ("soft, rate term only", FilterKind::Soft, Bounds { rho0: OFF, ..Bounds::default() }),
        ("soft, ρ and rate terms", FilterKind::Soft, Bounds::default()),
    ];
    println!("mean validation RMSE (deg) over segments, 36 tuned × validation pairs and 4 calibrations");
    println!("{:<26} {:>8} {:>8}", "variant", "cold", "warm");
    let mut vqf = [0.0; 2];
    for (name, kind, bounds) in variants {
        let mut row = [0.0; 2];
        for (slot, init) in [Initialisation::Cold, Initialisation::Warm].into_iter().enumerate() {
            let config = StudyConfig { filters: vec![kind], initialisation: init, bounds, ..StudyConfig::default() };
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
        println!("{name:<26} {:>8.3} {:>8.3}", row[0], row[1]);
    }
    println!("{:<26} {:>8.3} {:>8.3}", "vqf (untuned baseline)", vqf[0], vqf[1]);
}
