//! Which of a new filter's ideas buys what? On the bundled trial (or the trial directory given
//! after the set's name), under every calibration, cold and warm, tune (the default study)
//! and validate each variant of one set, and print the mean validation RMSE over segments,
//! validations and calibrations beside the untuned `vqf` baseline, with the ratio to vqf's.
//!
//! `soft` — the soft accelerometer gate (docs/filters.md):
//! * `local`: the paper's hard gate, ρ ≤ ζ;
//! * `soft` with neither term (ρ₀ = ω₀ = ∞): every accelerometer sample taken with variance σ²a
//!   — the ungated Local filter;
//! * `soft`, ρ term only (ω₀ = ∞); `soft`, rate term only (ρ₀ = ∞); `soft` with both.
//!
//! A term is switched off by pinning its scale's bounds far beyond any ρ (m/s²) or rate
//! (deg/s) of gait, where it changes R by less than 1e-12.
//!
//! `lp` — the low-pass in the gyro frame (`lp-local`):
//! * `local`: the paper's hard gate alone, one raw accelerometer sample at a time;
//! * `lp-local`, low-passed row only: the raw row switched off (ζ pinned below every ρ), so
//!   the accelerometer enters only low-passed in the gyro frame;
//! * `lp-local` with τ_lp pinned at VQF's 3 s: both rows, the low-pass not tuned;
//! * `lp-local`: both rows, everything tuned;
//! * `lp-local` with p_θ tuned too (`--tune-p-theta`): how much the cold start's prior costs.
//!
//! Run: `cargo run --release -p kftune-optimizer --example ablation -- soft|lp [TRIAL_DIR]`

use optimizer::filters::FilterKind;
use optimizer::ga::Cancellation;
use optimizer::ga::space::Bounds;
use optimizer::study::{Initialisation, Study, StudyConfig};
use optimizer::trial::import::{ImportOptions, import_dir};

/// Bounds that put a soft-gate scale beyond any ρ or rate of gait.
const OFF: (f64, f64) = (1e9, 1e10);

struct Variant {
    name: &'static str,
    kind: FilterKind,
    bounds: Bounds,
    tune_p_theta: bool,
}

fn variant(name: &'static str, kind: FilterKind, bounds: Bounds) -> Variant {
    Variant { name, kind, bounds, tune_p_theta: false }
}

fn set(name: &str) -> Option<Vec<Variant>> {
    let d = Bounds::default;
    match name {
        "soft" => Some(vec![
            variant("local (hard gate ρ ≤ ζ)", FilterKind::Local, d()),
            variant("soft, no term (ungated)", FilterKind::Soft, Bounds { rho0: OFF, omega0: OFF, ..d() }),
            variant("soft, ρ term only", FilterKind::Soft, Bounds { omega0: OFF, ..d() }),
            variant("soft, rate term only", FilterKind::Soft, Bounds { rho0: OFF, ..d() }),
            variant("soft, ρ and rate terms", FilterKind::Soft, d()),
        ]),
        "lp" => Some(vec![
            variant("local (hard gate only)", FilterKind::Local, d()),
            variant("lp-local, low-passed row only", FilterKind::LpLocal, Bounds { zeta: (1e-9, 2e-9), ..d() }),
            variant("lp-local, τ_lp = 3 s (VQF's)", FilterKind::LpLocal, Bounds { tau_lp: (3.0, 3.0 + 1e-9), ..d() }),
            variant("lp-local, all tuned", FilterKind::LpLocal, d()),
            Variant { tune_p_theta: true, ..variant("lp-local, all tuned, p_θ too", FilterKind::LpLocal, d()) },
        ]),
        _ => None,
    }
}

fn main() {
    let mut args = std::env::args().skip(1);
    let which = args.next().unwrap_or_default();
    let Some(variants) = set(&which) else {
        eprintln!("usage: ablation soft|lp [TRIAL_DIR]");
        std::process::exit(2);
    };
    let dir = args
        .next()
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets/bundled-walk"));
    let trial = import_dir(&dir, &ImportOptions::default()).expect("the trial imports");
    println!("{}: mean validation RMSE (deg) over segments, validations and calibrations; ratio to vqf", dir.display());
    println!("{:<32} {:>8} {:>7} {:>8} {:>7}", "variant", "cold", "÷ vqf", "warm", "÷ vqf");
    let mut rows = Vec::new();
    let mut vqf = [0.0; 2];
    for v in variants {
        let mut row = [0.0; 2];
        for (slot, init) in [Initialisation::Cold, Initialisation::Warm].into_iter().enumerate() {
            let config = StudyConfig {
                filters: vec![v.kind],
                initialisation: init,
                bounds: v.bounds,
                tune_p_theta: v.tune_p_theta,
                ..StudyConfig::default()
            };
            let study = Study::new(vec![trial.clone()], config).expect("a valid study");
            let result = study.run_all(&|_| {}, &Cancellation::new()).expect("not cancelled");
            row[slot] = result.mean_validation_rmse(v.kind.name()).expect("the filter was tuned");
            vqf[slot] = result.mean_validation_rmse("vqf").expect("vqf is a baseline of every study");
        }
        rows.push((v.name, row));
    }
    for (name, row) in rows {
        println!("{name:<32} {:>8.3} {:>7.2} {:>8.3} {:>7.2}", row[0], row[0] / vqf[0], row[1], row[1] / vqf[1]);
    }
    println!("{:<32} {:>8.3} {:>7.2} {:>8.3} {:>7.2}", "vqf (untuned baseline)", vqf[0], 1.0, vqf[1], 1.0);
}
