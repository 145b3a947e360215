//! `kftune bench`: evaluations per second per filter (SPEC §14), and optionally the wall
//! time of the default study.
//!
//! An evaluation is one filter over one 15 s window at 50 Hz (750 samples, 4 segments) with
//! one parameter vector. Parameter vectors are drawn uniformly in gene space (as the GA's
//! first generation is), so gating and divergence behave as they do during tuning.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use optimizer::filters::{
    Baseline, FilterKind, LANES, PreparedInputs, evaluate, evaluate_baseline, evaluate_many, isa,
};
use optimizer::ga::Cancellation;
use optimizer::numeric::SeededRng;
use optimizer::study::{Objective, Study, StudyConfig};
use optimizer::trial::import::{ImportOptions, import_dir};

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Trial directory to measure on (default: the bundled trial, embedded in the binary).
    #[arg(long)]
    pub trial: Option<PathBuf>,
    /// Seconds of measurement per filter and mode.
    #[arg(long, default_value_t = 2.0)]
    pub seconds: f64,
    /// Also time the default study (all filters, all calibrations) on all threads.
    #[arg(long)]
    pub study: bool,
}

/// SPEC §14 targets per core.
fn target(kind: FilterKind) -> Option<f64> {
    match kind {
        FilterKind::Local => Some(120_000.0),
        FilterKind::Matricial => Some(100_000.0),
        FilterKind::Markovian => Some(20_000.0),
        FilterKind::Complementary
        | FilterKind::ComplementaryPi
        | FilterKind::Soft
        | FilterKind::LpLocal
        | FilterKind::LocalRts
        | FilterKind::MatricialRts
        | FilterKind::MarkovianRts
        | FilterKind::SoftRts
        | FilterKind::LpLocalRts => None,
    }
}

/// Repeat `work` (which returns the evaluations it did) for at least `seconds`.
fn rate(seconds: f64, mut work: impl FnMut() -> usize) -> f64 {
    work(); // warm caches and the instruction-set dispatch
    let start = Instant::now();
    let mut n = 0;
    while start.elapsed().as_secs_f64() < seconds {
        n += work();
    }
    n as f64 / start.elapsed().as_secs_f64()
}

pub fn run(args: BenchArgs) -> anyhow::Result<ExitCode> {
    let trial = match &args.trial {
        Some(dir) => {
            import_dir(dir, &ImportOptions::default()).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?
        }
        None => api::bundled::trial(),
    };
    let config = StudyConfig::default();
    let calibration = trial.calibration_names().into_iter().next().context("the trial has no calibration")?;
    let study = Study::new(
        vec![trial],
        StudyConfig { calibrations: vec![calibration.clone()], filters: FilterKind::ALL.to_vec(), ..config.clone() },
    )
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    let window = study.layout(0).optimisation[0];
    let run = study.run_of(&window);
    let data: &PreparedInputs = study.prepared(0, &calibration);
    println!(
        "kftune bench: {} ({calibration}), window {} samples × {} segments, one thread, instruction set {:?}, batches of {LANES}",
        study.trials[0].name,
        window.len(),
        data.segments,
        isa()
    );
    for kind in FilterKind::ALL {
        let space = study.space(kind);
        let mut rng = SeededRng::new(2016, 0);
        let params: Vec<_> =
            (0..64).map(|_| space.params(&(0..space.dimension()).map(|_| rng.uniform()).collect::<Vec<_>>())).collect();
        let conv = study.config.conventions;
        let batched = rate(args.seconds, || {
            std::hint::black_box(evaluate_many(data, &params, &conv, run));
            params.len()
        });
        let single = rate(args.seconds / 2.0, || {
            for p in &params[..8] {
                std::hint::black_box(evaluate(data, p, &conv, run));
            }
            8
        });
        let verdict = match target(kind) {
            Some(t) => format!("target ≥ {t:.0}/s: {}", if batched >= t { "reached" } else { "below it" }),
            None => "no target".into(),
        };
        println!(
            "{:<16} {:>10.0} evaluations/s ({verdict}; one vector at a time: {single:.0}/s)",
            kind.name(),
            batched
        );
    }
    // The untuned vqf baseline: one run per window, no batching (nothing to tune).
    let vqf = rate(args.seconds / 2.0, || {
        std::hint::black_box(evaluate_baseline(data, Baseline::Vqf, run));
        1
    });
    println!("{:<16} {vqf:>10.0} evaluations/s (baseline, 6-D quaternion filter; no target)", Baseline::Vqf.name());
    if args.study {
        // The default study (SPEC §16: whatever objective is the default) and the paper's.
        let objectives = [config.objective, Objective::Window];
        for (i, objective) in objectives.into_iter().enumerate() {
            if i > 0 && objective == objectives[0] {
                continue;
            }
            let trial = study.trials[0].clone();
            let full = Study::new(
                vec![trial],
                StudyConfig { filters: FilterKind::KALMAN.to_vec(), objective, ..config.clone() },
            )
            .map_err(|e| anyhow::anyhow!("{e}"))?;
            let start = Instant::now();
            let result = full.run_all(&|_| {}, &Cancellation::new()).map_err(|_| anyhow::anyhow!("cancelled"))?;
            let secs = start.elapsed().as_secs_f64();
            // An evaluation is one filter over one window: a pooled candidate is one per
            // optimisation window; each kept parameter set is validated on every validation window.
            let windows = full.layout(0).optimisation.len();
            let per_candidate = if objective == Objective::Pooled { windows } else { 1 };
            let validations = result.evaluations.len() / result.trials[0].segments.len();
            let evaluations: usize =
                result.parameters.iter().map(|p| p.evaluations * per_candidate).sum::<usize>() + validations;
            println!(
                "study (objective {}{}): {} GA runs (3 filters × {} calibrations{}, population {}, {} generations) + {validations} validations, {evaluations} window evaluations in {secs:.2} s on {} threads ({:.0} evaluations/s; target under 10 s: {})",
                objective.name(),
                if i == 0 { ", the default" } else { ", the paper's" },
                result.parameters.len(),
                full.calibrations().len(),
                if objective == Objective::Pooled {
                    format!(", {windows} windows pooled")
                } else {
                    format!(" × {windows} starts")
                },
                full.config.ga.population,
                full.config.ga.generations,
                rayon::current_num_threads(),
                evaluations as f64 / secs,
                if secs < 10.0 { "reached" } else { "missed" }
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
