//! Tuning: a real-coded genetic algorithm (SPEC §8.1), split the way argmin splits an
//! optimisation — the *problem* ([`Problem`]: a cost function over a bounded space), the
//! *solver* ([`GeneticAlgorithm`], whose whole state [`GaState`] serialises), and
//! *observers* ([`Observer`]: progress, convergence history, cancellation) — plus the
//! [`space`] that maps genes to filter parameters and the [`alternatives`] (random search,
//! differential evolution) it is compared with.
//!
//! Genes live in `[0, 1]`; [`space::ParameterSpace`] maps each to its parameter on a log₁₀ or
//! linear scale between documented bounds. Offspring are drawn sequentially from the run's
//! [`crate::numeric::SeededRng`]; only fitness evaluation is parallel (rayon, order
//! preserving), so a seed gives bit-identical results at any thread count.

pub mod alternatives;
pub mod observer;
pub mod problem;
pub mod solver;
pub mod space;

pub use observer::{Cancellation, Control, NoObserver, Observer, StopReason};
pub use problem::{FilterProblem, PooledProblem, Problem};
pub use solver::{GaConfig, GaOutcome, GaState, GenerationRecord, GeneticAlgorithm};
pub use space::{FilterSpace, ParameterDef, ParameterSpace, Scale};
