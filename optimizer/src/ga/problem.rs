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

/// Tuning one filter on several windows at once (the pooled objective, SPEC §16): cost = the
/// mean over windows of each window's mean-over-segments RMSE. Windows may come from
/// different trials (each with its own prepared inputs).
pub struct PooledProblem<'a> {
    pub windows: Vec<(&'a PreparedInputs, Run)>,
    pub space: &'a FilterSpace,
    pub conventions: Conventions,
}

impl Problem for PooledProblem<'_> {
    fn dimension(&self) -> usize {
        self.space.dimension()
    }

    fn cost_batch(&self, candidates: &[Vec<f64>]) -> Vec<f64> {
        let params: Vec<_> = candidates.iter().map(|g| self.space.params(g)).collect();
        let mut total = vec![0.0; candidates.len()];
        // Windows are summed in their fixed order, so the cost does not depend on batching.
        for (data, run) in &self.windows {
            for (t, e) in total.iter_mut().zip(evaluate_many(data, &params, &self.conventions, *run)) {
                *t += e.mean_rmse_deg;
            }
        }
        total.into_iter().map(|t| t / self.windows.len() as f64).collect()
    }

    fn batch_size(&self) -> usize {
        LANES
    }
}
