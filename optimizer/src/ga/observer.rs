//! Observers and stopping: progress reporting, convergence history and cancellation.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use serde::{Deserialize, Serialize};

use super::solver::GaState;

/// What an observer asks for after a generation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Control {
    Continue,
    Stop,
}

/// Why a run stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// The generation budget is spent.
    Generations,
    /// The best cost reached the target.
    Target,
    /// The best cost did not improve for the configured number of generations.
    Stagnation,
    /// The time limit passed (the only condition that depends on the machine's speed).
    Time,
    /// Cancelled (by the cancellation token or an observer).
    Cancelled,
}

/// Called after the initial population and after every generation, with the state that
/// would be saved at that point.
pub trait Observer {
    fn observe(&mut self, state: &GaState) -> Control;
}

/// An observer that watches nothing.
pub struct NoObserver;

impl Observer for NoObserver {
    fn observe(&mut self, _: &GaState) -> Control {
        Control::Continue
    }
}

impl<F: FnMut(&GaState) -> Control> Observer for F {
    fn observe(&mut self, state: &GaState) -> Control {
        self(state)
    }
}

/// A shared flag that stops a run at the end of the generation in flight.
#[derive(Clone, Debug, Default)]
pub struct Cancellation(Arc<AtomicBool>);

impl Cancellation {
    pub fn new() -> Self {
        Self::default()
    }
    pub fn cancel(&self) {
        self.0.store(true, Ordering::SeqCst);
    }
    pub fn is_cancelled(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}
