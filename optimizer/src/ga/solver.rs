//! The genetic algorithm: real-coded, bounded in gene space `[0, 1]`, with binary
//! tournament selection, simulated binary crossover (SBX), polynomial mutation and elitism
//! — the standard operators of Deb's real-coded GA.
//!
//! # Defaults
//! population 60, generations 60 (SPEC §14 asks ≥ 50 and ≥ 60), tournament size 2,
//! crossover probability 0.9 with SBX distribution index 15 (each gene crossed with
//! probability 0.5), mutation probability 1/d per gene with distribution index 20, 2 elites.
//! No target, stagnation or time limit unless configured.
//!
//! # Determinism
//! All random draws happen in one thread, in a fixed order, from the run's
//! [`SeededRng`]; fitness evaluation is parallel over batches but each cost is a pure
//! function of its genes and results are collected in order. Ties are broken by index.

use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::observer::{Cancellation, Control, Observer, StopReason};
use super::problem::Problem;
use crate::numeric::SeededRng;
use crate::numeric::rng::RngState;

/// GA settings (see the module documentation for the defaults and why).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields, default)]
pub struct GaConfig {
    pub population: usize,
    pub generations: usize,
    pub tournament_size: usize,
    pub crossover_probability: f64,
    pub crossover_eta: f64,
    /// Per-gene mutation probability; `None` means 1/d.
    pub mutation_probability: Option<f64>,
    pub mutation_eta: f64,
    pub elites: usize,
    /// Stop when the best cost is at or below this.
    pub target: Option<f64>,
    /// Stop after this many generations without an improvement larger than
    /// `stagnation_tolerance` (relative).
    pub stagnation_generations: Option<usize>,
    pub stagnation_tolerance: f64,
    /// Stop after this many seconds (wall clock; makes results depend on speed).
    pub time_limit_s: Option<f64>,
}

impl Default for GaConfig {
    fn default() -> Self {
        Self {
            population: 60,
            generations: 60,
            tournament_size: 2,
            crossover_probability: 0.9,
            crossover_eta: 15.0,
            mutation_probability: None,
            mutation_eta: 20.0,
            elites: 2,
            target: None,
            stagnation_generations: None,
            stagnation_tolerance: 1e-6,
            time_limit_s: None,
        }
    }
}

impl GaConfig {
    /// Problems with the settings, each `(field, message)`.
    pub fn check(&self) -> Vec<(String, String)> {
        let mut out = Vec::new();
        let mut bad = |f: &str, m: String| out.push((format!("ga.{f}"), m));
        if self.population < 4 {
            bad("population", format!("expected at least 4, found {}", self.population));
        }
        if self.population > 100_000 {
            bad("population", format!("expected at most 100000, found {}", self.population));
        }
        if self.generations > 1_000_000 {
            bad("generations", format!("expected at most 1000000, found {}", self.generations));
        }
        if self.tournament_size < 1 || self.tournament_size > self.population.max(1) {
            bad("tournament_size", format!("expected 1..=population, found {}", self.tournament_size));
        }
        if !(0.0..=1.0).contains(&self.crossover_probability) {
            bad("crossover_probability", format!("expected a probability, found {}", self.crossover_probability));
        }
        if let Some(p) = self.mutation_probability
            && !(0.0..=1.0).contains(&p)
        {
            bad("mutation_probability", format!("expected a probability, found {p}"));
        }
        for (f, v) in [("crossover_eta", self.crossover_eta), ("mutation_eta", self.mutation_eta)] {
            if !(v.is_finite() && v >= 0.0) {
                bad(f, format!("expected a finite number ≥ 0, found {v}"));
            }
        }
        if self.elites >= self.population {
            bad(
                "elites",
                format!("expected fewer elites than the population ({}), found {}", self.population, self.elites),
            );
        }
        if let Some(t) = self.time_limit_s
            && !(t.is_finite() && t > 0.0)
        {
            bad("time_limit_s", format!("expected a positive number, found {t}"));
        }
        out
    }
}

/// Best and mean cost after one generation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct GenerationRecord {
    pub generation: usize,
    #[cfg_attr(feature = "openapi", schema(value_type = Option<f64>))]
    #[serde(with = "cost_json")]
    pub best_cost: f64,
    #[cfg_attr(feature = "openapi", schema(value_type = Option<f64>))]
    #[serde(with = "cost_json")]
    pub mean_cost: f64,
    pub evaluations: usize,
}

/// Everything needed to continue a run exactly: save it after any generation and resume.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct GaState {
    /// Generations completed (0 = the initial population).
    pub generation: usize,
    pub population: Vec<Vec<f64>>,
    /// Costs; a diverged candidate's infinite cost is stored as `null` in JSON.
    #[cfg_attr(feature = "openapi", schema(value_type = Vec<Option<f64>>))]
    #[serde(with = "costs_json")]
    pub cost: Vec<f64>,
    pub rng: RngState,
    pub best_genes: Vec<f64>,
    #[cfg_attr(feature = "openapi", schema(value_type = Option<f64>))]
    #[serde(with = "cost_json")]
    pub best_cost: f64,
    pub evaluations: usize,
    pub stagnant_generations: usize,
    pub history: Vec<GenerationRecord>,
}

/// The finished run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct GaOutcome {
    pub state: GaState,
    pub stop: StopReason,
}

/// The solver.
#[derive(Clone, Debug, Default)]
pub struct GeneticAlgorithm {
    pub config: GaConfig,
}

/// JSON has no infinity: store infinite costs as `null` (finite ones round-trip exactly).
mod cost_json {
    use serde::{Deserialize, Deserializer, Serializer};
    pub fn serialize<S: Serializer>(c: &f64, s: S) -> Result<S::Ok, S::Error> {
        if c.is_finite() { s.serialize_f64(*c) } else { s.serialize_none() }
    }
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::INFINITY))
    }
}

mod costs_json {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};
    pub fn serialize<S: Serializer>(c: &[f64], s: S) -> Result<S::Ok, S::Error> {
        c.iter().map(|x| x.is_finite().then_some(*x)).collect::<Vec<_>>().serialize(s)
    }
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        Ok(Vec::<Option<f64>>::deserialize(d)?.into_iter().map(|x| x.unwrap_or(f64::INFINITY)).collect())
    }
}

fn sanitize(c: f64) -> f64 {
    if c.is_finite() { c } else { f64::INFINITY }
}

/// Evaluate candidates in parallel batches, results in input order.
pub fn evaluate_parallel<P: Problem + ?Sized>(problem: &P, candidates: &[Vec<f64>]) -> Vec<f64> {
    let batch = problem.batch_size().max(1);
    let costs: Vec<Vec<f64>> = candidates.par_chunks(batch).map(|c| problem.cost_batch(c)).collect();
    costs.into_iter().flatten().map(sanitize).collect()
}

impl GeneticAlgorithm {
    pub fn new(config: GaConfig) -> Self {
        Self { config }
    }

    /// Generation 0: `seeds` (gene vectors, e.g. known good parameters; clamped to [0, 1])
    /// followed by uniform random individuals, all evaluated.
    pub fn init<P: Problem + ?Sized>(&self, problem: &P, mut rng: SeededRng, seeds: &[Vec<f64>]) -> GaState {
        let d = problem.dimension();
        let mut population: Vec<Vec<f64>> =
            seeds.iter().take(self.config.population).map(|s| s.iter().map(|g| g.clamp(0.0, 1.0)).collect()).collect();
        while population.len() < self.config.population {
            population.push((0..d).map(|_| rng.uniform()).collect());
        }
        let cost = evaluate_parallel(problem, &population);
        let (best, best_cost) = argmin(&cost);
        let mut state = GaState {
            generation: 0,
            best_genes: population[best].clone(),
            best_cost,
            evaluations: population.len(),
            population,
            cost,
            rng: rng.state(),
            stagnant_generations: 0,
            history: Vec::new(),
        };
        state.history.push(record(&state));
        state
    }

    /// One generation: elites survive, the rest are offspring of tournament-selected parents.
    pub fn step<P: Problem + ?Sized>(&self, problem: &P, state: &mut GaState) {
        let cfg = &self.config;
        let mut rng = SeededRng::from_state(&state.rng).expect("the GA state holds a valid rng state");
        let n = state.population.len();
        let d = problem.dimension();
        let pm = cfg.mutation_probability.unwrap_or(1.0 / d.max(1) as f64);
        let order = ranking(&state.cost);
        let elites: Vec<usize> = order.iter().copied().take(cfg.elites).collect();
        let mut offspring: Vec<Vec<f64>> = Vec::with_capacity(n);
        while offspring.len() < n - elites.len() {
            let a = tournament(&state.cost, cfg.tournament_size, &mut rng);
            let b = tournament(&state.cost, cfg.tournament_size, &mut rng);
            let (mut c1, mut c2) = (state.population[a].clone(), state.population[b].clone());
            if rng.chance(cfg.crossover_probability) {
                sbx(&mut c1, &mut c2, cfg.crossover_eta, &mut rng);
            }
            polynomial_mutation(&mut c1, pm, cfg.mutation_eta, &mut rng);
            polynomial_mutation(&mut c2, pm, cfg.mutation_eta, &mut rng);
            offspring.push(c1);
            if offspring.len() < n - elites.len() {
                offspring.push(c2);
            }
        }
        let offspring_cost = evaluate_parallel(problem, &offspring);
        let mut population: Vec<Vec<f64>> = elites.iter().map(|&i| state.population[i].clone()).collect();
        let mut cost: Vec<f64> = elites.iter().map(|&i| state.cost[i]).collect();
        population.extend(offspring);
        cost.extend(offspring_cost);
        let (best, best_cost) = argmin(&cost);
        let improved = best_cost < state.best_cost - cfg.stagnation_tolerance * state.best_cost.abs().max(1e-300);
        if best_cost < state.best_cost {
            state.best_cost = best_cost;
            state.best_genes = population[best].clone();
        }
        state.stagnant_generations = if improved { 0 } else { state.stagnant_generations + 1 };
        state.evaluations += n - elites.len();
        state.population = population;
        state.cost = cost;
        state.generation += 1;
        state.rng = rng.state();
        state.history.push(record(state));
    }

    /// Which stopping condition holds now, if any (cancellation is checked by the caller).
    pub fn stop_reason(&self, state: &GaState, started: Instant) -> Option<StopReason> {
        let cfg = &self.config;
        if cfg.target.is_some_and(|t| state.best_cost <= t) {
            return Some(StopReason::Target);
        }
        if cfg.stagnation_generations.is_some_and(|g| state.stagnant_generations >= g) {
            return Some(StopReason::Stagnation);
        }
        if state.generation >= cfg.generations {
            return Some(StopReason::Generations);
        }
        if cfg.time_limit_s.is_some_and(|t| started.elapsed().as_secs_f64() >= t) {
            return Some(StopReason::Time);
        }
        None
    }

    /// Run from `state` (fresh from [`GeneticAlgorithm::init`] or resumed) until a stopping
    /// condition holds. The observer sees the state after every generation (and once before
    /// the first, so a saved initial population is reported too).
    pub fn run<P: Problem + ?Sized>(
        &self,
        problem: &P,
        mut state: GaState,
        observer: &mut dyn Observer,
        cancel: &Cancellation,
    ) -> GaOutcome {
        let started = Instant::now();
        if observer.observe(&state) == Control::Stop || cancel.is_cancelled() {
            return GaOutcome { state, stop: StopReason::Cancelled };
        }
        loop {
            if let Some(stop) = self.stop_reason(&state, started) {
                return GaOutcome { state, stop };
            }
            self.step(problem, &mut state);
            if observer.observe(&state) == Control::Stop || cancel.is_cancelled() {
                return GaOutcome { state, stop: StopReason::Cancelled };
            }
        }
    }
}

fn record(state: &GaState) -> GenerationRecord {
    let finite: Vec<f64> = state.cost.iter().copied().filter(|c| c.is_finite()).collect();
    let mean = if finite.is_empty() { f64::INFINITY } else { finite.iter().sum::<f64>() / finite.len() as f64 };
    GenerationRecord {
        generation: state.generation,
        best_cost: state.best_cost,
        mean_cost: mean,
        evaluations: state.evaluations,
    }
}

/// Index and value of the smallest cost (first on ties).
fn argmin(cost: &[f64]) -> (usize, f64) {
    cost.iter().enumerate().fold((0, f64::INFINITY), |best, (i, &c)| if c < best.1 { (i, c) } else { best })
}

/// Indices sorted by cost, ties by index.
fn ranking(cost: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..cost.len()).collect();
    order.sort_by(|&a, &b| cost[a].total_cmp(&cost[b]).then(a.cmp(&b)));
    order
}

/// Tournament selection: the best of `size` uniformly drawn individuals.
fn tournament(cost: &[f64], size: usize, rng: &mut SeededRng) -> usize {
    let mut best = rng.below(cost.len());
    for _ in 1..size {
        let c = rng.below(cost.len());
        if cost[c] < cost[best] || (cost[c] == cost[best] && c < best) {
            best = c;
        }
    }
    best
}

/// Bounded simulated binary crossover on [0, 1] (Deb & Agrawal), each gene with probability 0.5.
fn sbx(a: &mut [f64], b: &mut [f64], eta: f64, rng: &mut SeededRng) {
    for i in 0..a.len() {
        if !rng.chance(0.5) {
            continue;
        }
        let (x1, x2) = (a[i], b[i]);
        if (x1 - x2).abs() < 1e-14 {
            continue;
        }
        let (y1, y2) = if x1 < x2 { (x1, x2) } else { (x2, x1) };
        let u = rng.uniform();
        let spread = |beta: f64| {
            let alpha = 2.0 - beta.powf(-(eta + 1.0));
            if u <= 1.0 / alpha {
                (u * alpha).powf(1.0 / (eta + 1.0))
            } else {
                (1.0 / (2.0 - u * alpha)).powf(1.0 / (eta + 1.0))
            }
        };
        let beta_lo = 1.0 + 2.0 * y1 / (y2 - y1);
        let beta_hi = 1.0 + 2.0 * (1.0 - y2) / (y2 - y1);
        let c1 = (0.5 * ((y1 + y2) - spread(beta_lo) * (y2 - y1))).clamp(0.0, 1.0);
        let c2 = (0.5 * ((y1 + y2) + spread(beta_hi) * (y2 - y1))).clamp(0.0, 1.0);
        if rng.chance(0.5) {
            a[i] = c2;
            b[i] = c1;
        } else {
            a[i] = c1;
            b[i] = c2;
        }
    }
}

/// Bounded polynomial mutation on [0, 1] (Deb), each gene with probability `pm`.
fn polynomial_mutation(x: &mut [f64], pm: f64, eta: f64, rng: &mut SeededRng) {
    let power = 1.0 / (eta + 1.0);
    for g in x.iter_mut() {
        if !rng.chance(pm) {
            continue;
        }
        let y = *g;
        let u = rng.uniform();
        let dq = if u < 0.5 {
            let val = 2.0 * u + (1.0 - 2.0 * u) * (1.0 - y).powf(eta + 1.0);
            val.powf(power) - 1.0
        } else {
            let val = 2.0 * (1.0 - u) + 2.0 * (u - 0.5) * y.powf(eta + 1.0);
            1.0 - val.powf(power)
        };
        *g = (y + dq).clamp(0.0, 1.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ga::observer::NoObserver;

    /// A shifted sphere: minimum 0 at 0.3 in every coordinate.
    struct Sphere(usize);
    impl Problem for Sphere {
        fn dimension(&self) -> usize {
            self.0
        }
        fn cost_batch(&self, c: &[Vec<f64>]) -> Vec<f64> {
            c.iter().map(|x| x.iter().map(|v| (v - 0.3) * (v - 0.3)).sum()).collect()
        }
        fn batch_size(&self) -> usize {
            3
        }
    }

    #[test]
    fn minimises_a_sphere() {
        let ga = GeneticAlgorithm::new(GaConfig { generations: 150, ..GaConfig::default() });
        let p = Sphere(6);
        let out = ga.run(&p, ga.init(&p, SeededRng::new(1, 0), &[]), &mut NoObserver, &Cancellation::new());
        assert_eq!(out.stop, StopReason::Generations);
        assert!(out.state.best_cost < 1e-4, "{}", out.state.best_cost);
        // The best cost never gets worse (elitism).
        assert!(out.state.history.windows(2).all(|w| w[1].best_cost <= w[0].best_cost));
    }

    #[test]
    fn stops_on_target_stagnation_and_cancellation() {
        let p = Sphere(3);
        let ga = GeneticAlgorithm::new(GaConfig { generations: 1000, target: Some(1e-3), ..GaConfig::default() });
        let out = ga.run(&p, ga.init(&p, SeededRng::new(2, 0), &[]), &mut NoObserver, &Cancellation::new());
        assert_eq!(out.stop, StopReason::Target);
        assert!(out.state.best_cost <= 1e-3);
        let ga = GeneticAlgorithm::new(GaConfig {
            generations: 100_000,
            stagnation_generations: Some(5),
            stagnation_tolerance: 0.5,
            ..GaConfig::default()
        });
        let out = ga.run(&p, ga.init(&p, SeededRng::new(2, 0), &[]), &mut NoObserver, &Cancellation::new());
        assert_eq!(out.stop, StopReason::Stagnation);
        let cancel = Cancellation::new();
        let mut stop_at_3 = |s: &GaState| {
            if s.generation == 3 {
                cancel.cancel();
            }
            Control::Continue
        };
        let ga = GeneticAlgorithm::default();
        let out = ga.run(&p, ga.init(&p, SeededRng::new(2, 0), &[]), &mut stop_at_3, &cancel);
        assert_eq!(out.stop, StopReason::Cancelled);
        assert_eq!(out.state.generation, 3);
    }

    #[test]
    fn operators_stay_in_bounds() {
        let mut rng = SeededRng::new(4, 0);
        for _ in 0..2000 {
            let mut a: Vec<f64> = (0..5).map(|_| rng.uniform()).collect();
            let mut b: Vec<f64> = (0..5).map(|_| rng.uniform()).collect();
            sbx(&mut a, &mut b, 15.0, &mut rng);
            polynomial_mutation(&mut a, 0.5, 20.0, &mut rng);
            assert!(a.iter().chain(&b).all(|g| (0.0..=1.0).contains(g)));
        }
    }
}
