//! The problem side: a cost over genes in `[0, 1]^d`, evaluated a batch at a time.

use super::space::FilterSpace;
use crate::filters::{Conventions, LANES, PreparedInputs, Run, evaluate_many};

/// A cost function on `[0, 1]^dimension` (lower is better).
pub trait Problem: Sync {
    fn dimension(&self) -> usize;

    /// The cost of each candidate. Must be a pure function of the genes (it is called from
    /// several threads, in batches whose grouping must not change the result). Non-finite
    /// costs are treated as the worst possible.
    fn cost_batch(&self, candidates: &[Vec<f64>]) -> Vec<f64>;

    /// How many candidates [`Problem::cost_batch`] prefers to see at once.
    fn batch_size(&self) -> usize {
        1
    }
}

/// Tuning one filter on one window: cost = mean over segments of the RMSE against the
/// reference (SPEC §7).
pub struct FilterProblem<'a> {
    pub data: &'a PreparedInputs,
    pub space: &'a FilterSpace,
    pub conventions: Conventions,
    pub run: Run,
}

impl Problem for FilterProblem<'_> {
    fn dimension(&self) -> usize {
        self.space.dimension()
    }

    fn cost_batch(&self, candidates: &[Vec<f64>]) -> Vec<f64> {
        let params: Vec<_> = candidates.iter().map(|g| self.space.params(g)).collect();
        evaluate_many(self.data, &params, &self.conventions, self.run).into_iter().map(|e| e.mean_rmse_deg).collect()
    }

    fn batch_size(&self) -> usize {
        LANES
    }
}
