//! Derivative-free alternatives to the GA, on the same [`Problem`] and evaluation budget,
//! to measure how well the GA tunes against them: pure random search and differential evolution
//! (DE/rand/1/bin, Storn & Price).

use super::problem::Problem;
use super::solver::evaluate_parallel;
use crate::numeric::SeededRng;

/// The best genes and cost found, and the evaluations spent.
#[derive(Clone, Debug, PartialEq)]
pub struct SearchResult {
    pub best_genes: Vec<f64>,
    pub best_cost: f64,
    pub evaluations: usize,
}

/// Uniform random search with `budget` evaluations.
pub fn random_search<P: Problem + ?Sized>(problem: &P, budget: usize, mut rng: SeededRng) -> SearchResult {
    let d = problem.dimension();
    let candidates: Vec<Vec<f64>> = (0..budget).map(|_| (0..d).map(|_| rng.uniform()).collect()).collect();
    let cost = evaluate_parallel(problem, &candidates);
    let (i, best_cost) =
        cost.iter().enumerate().fold((0, f64::INFINITY), |b, (i, &c)| if c < b.1 { (i, c) } else { b });
    SearchResult { best_genes: candidates[i].clone(), best_cost, evaluations: budget }
}

/// DE/rand/1/bin with differential weight `f` and crossover rate `cr`, population
/// `population`, until `budget` evaluations are spent (trial vectors are clamped to [0, 1]).
pub fn differential_evolution<P: Problem + ?Sized>(
    problem: &P,
    population: usize,
    budget: usize,
    f: f64,
    cr: f64,
    mut rng: SeededRng,
) -> SearchResult {
    assert!(population >= 4, "DE/rand/1 needs at least four individuals");
    let d = problem.dimension();
    let mut pop: Vec<Vec<f64>> = (0..population).map(|_| (0..d).map(|_| rng.uniform()).collect()).collect();
    let mut cost = evaluate_parallel(problem, &pop);
    let mut evaluations = population;
    while evaluations + population <= budget {
        let trials: Vec<Vec<f64>> = (0..population)
            .map(|i| {
                let pick = |rng: &mut SeededRng, avoid: &[usize]| loop {
                    let r = rng.below(population);
                    if !avoid.contains(&r) {
                        return r;
                    }
                };
                let a = pick(&mut rng, &[i]);
                let b = pick(&mut rng, &[i, a]);
                let c = pick(&mut rng, &[i, a, b]);
                let forced = rng.below(d);
                (0..d)
                    .map(|j| {
                        if j == forced || rng.chance(cr) {
                            (pop[a][j] + f * (pop[b][j] - pop[c][j])).clamp(0.0, 1.0)
                        } else {
                            pop[i][j]
                        }
                    })
                    .collect()
            })
            .collect();
        let trial_cost = evaluate_parallel(problem, &trials);
        evaluations += population;
        for (i, (t, c)) in trials.into_iter().zip(trial_cost).enumerate() {
            if c <= cost[i] {
                pop[i] = t;
                cost[i] = c;
            }
        }
    }
    let (i, best_cost) =
        cost.iter().enumerate().fold((0, f64::INFINITY), |b, (i, &c)| if c < b.1 { (i, c) } else { b });
    SearchResult { best_genes: pop[i].clone(), best_cost, evaluations }
}
