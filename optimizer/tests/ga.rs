//! The GA's contract: bit-identical results for a seed at any thread count, and a run
//! interrupted, saved, restored and resumed ends exactly where an uninterrupted run does.

mod common;

use optimizer::filters::{Conventions, FilterKind, PreparedInputs, Run};
use optimizer::ga::space::Bounds;
use optimizer::ga::{
    Cancellation, Control, FilterProblem, FilterSpace, GaConfig, GaState, GeneticAlgorithm, NoObserver, StopReason,
};
use optimizer::numeric::SeededRng;

fn setup(kind: FilterKind) -> (PreparedInputs, FilterSpace) {
    let inputs = common::synthetic_inputs(31, 4, 1200);
    let segments: Vec<String> = inputs.segments.iter().map(|s| s.name.clone()).collect();
    let joints: Vec<String> = inputs.joints.iter().map(|j| j.name.clone()).collect();
    let space = FilterSpace::new(kind, &segments, &joints, &Bounds::default(), false);
    (PreparedInputs::new(inputs), space)
}

fn run_with_threads(threads: usize, kind: FilterKind, config: &GaConfig) -> GaState {
    let (data, space) = setup(kind);
    let problem =
        FilterProblem { data: &data, space: &space, conventions: Conventions::default(), run: Run::cold(100, 850) };
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| {
        let ga = GeneticAlgorithm::new(config.clone());
        ga.run(&problem, ga.init(&problem, SeededRng::new(77, 3), &[]), &mut NoObserver, &Cancellation::new()).state
    })
}

#[test]
fn same_seed_same_numbers_at_1_2_and_4_threads() {
    let config = GaConfig { population: 30, generations: 12, ..GaConfig::default() };
    for kind in [FilterKind::Local, FilterKind::Markovian] {
        let one = run_with_threads(1, kind, &config);
        let json_one = serde_json::to_string(&one).unwrap();
        for threads in [2, 4] {
            let other = run_with_threads(threads, kind, &config);
            assert_eq!(serde_json::to_string(&other).unwrap(), json_one, "{kind} at {threads} threads");
        }
        assert!(one.best_cost.is_finite());
        assert!(one.history.last().unwrap().best_cost < one.history[0].best_cost, "{kind}: the GA improved nothing");
    }
}

#[test]
fn interrupted_saved_and_resumed_run_equals_the_uninterrupted_run() {
    let config = GaConfig { population: 24, generations: 20, ..GaConfig::default() };
    let (data, space) = setup(FilterKind::Matricial);
    let problem =
        FilterProblem { data: &data, space: &space, conventions: Conventions::default(), run: Run::cold(100, 850) };
    let ga = GeneticAlgorithm::new(config);
    let whole = ga.run(&problem, ga.init(&problem, SeededRng::new(5, 0), &[]), &mut NoObserver, &Cancellation::new());
    assert_eq!(whole.stop, StopReason::Generations);

    // Stop after generation 7, as a crash would (the last saved state is generation 7).
    let cancel = Cancellation::new();
    let mut saved = String::new();
    let mut stop_at_7 = |s: &GaState| {
        saved = serde_json::to_string(s).unwrap();
        if s.generation == 7 {
            cancel.cancel();
        }
        Control::Continue
    };
    let first = ga.run(&problem, ga.init(&problem, SeededRng::new(5, 0), &[]), &mut stop_at_7, &cancel);
    assert_eq!(first.stop, StopReason::Cancelled);
    assert_eq!(first.state.generation, 7);
    let restored: GaState = serde_json::from_str(&saved).unwrap();
    assert_eq!(restored, first.state);
    let resumed = ga.run(&problem, restored, &mut NoObserver, &Cancellation::new());
    assert_eq!(resumed.stop, StopReason::Generations);
    assert_eq!(serde_json::to_string(&resumed.state).unwrap(), serde_json::to_string(&whole.state).unwrap());
}

#[test]
fn infinite_costs_survive_serialisation() {
    let mut state =
        run_with_threads(1, FilterKind::Local, &GaConfig { population: 8, generations: 1, ..GaConfig::default() });
    state.cost[3] = f64::INFINITY;
    let back: GaState = serde_json::from_str(&serde_json::to_string(&state).unwrap()).unwrap();
    assert_eq!(back.cost[3], f64::INFINITY);
    assert_eq!(back, state);
}
