//! Rauch–Tung–Striebel smoothing of the per-segment Kalman filters (`local-rts`,
//! `matricial-rts`, `soft-rts`, `lp-local-rts`; SPEC §17), for offline gait analysis: the
//! forward pass is the causal filter's own (the same code, reporting each step to a
//! [`Recorder`] instead of scoring it), and a backward pass turns each filtered state into the
//! estimate given the whole run,
//!
//! `x̂ₛ[k] = x̂[k] + C[k](x̂ₛ[k+1] − F x̂[k])`, `C[k] = P[k] Fᵀ P⁻[k+1]⁻¹`,
//!
//! with x̂, P after the update at k and P⁻ the predicted covariance at k+1. The backward pass
//! needs only F (the same model in all of these filters) and the forward moments, not how
//! the updates were made, so one backward pass serves every one of them. Only the smoothed
//! mean is scored, so the smoothed covariance is not computed. Because the Matricial
//! filter's covariance stays block-diagonal, its smoother is the per-segment smoother too.
//! Scores, accelerometer use and lane-wise arithmetic are those of the other kernels; the
//! forward pass's states are kept for the run (allocated once per run, not per step).
//! Checked against a dense forward–backward reference (`tests/filters.rs`).

use super::kernels::{Forward, GatedSegmentLanes, LaneScores, Scorer, TraceBuffer, TwoState};
use super::prepared::{PreparedInputs, Run};

/// The forward pass of a run, kept for the backward pass: per step j = k − init and
/// segment i (index j·n + i) the filtered state, the predicted covariance of that step and
/// the accelerometer mask.
pub(super) struct Recorder<const L: usize> {
    filtered: Vec<TwoState<L>>,
    predicted: Vec<[[f64; L]; 3]>,
    used: Vec<[f64; L]>,
}

impl<const L: usize> Forward<L> for Recorder<L> {
    const PREDICTED: bool = true;
    #[inline(always)]
    fn step(&mut self, _: usize, states: &[TwoState<L>], predicted: &[[[f64; L]; 3]], mask: &[[f64; L]]) {
        self.filtered.extend_from_slice(states);
        self.predicted.extend_from_slice(predicted);
        self.used.extend_from_slice(mask);
    }
}

/// Smooth a per-segment two-state filter over `run`: `forward` runs its forward pass (with
/// the gyro offsets it is given) into the recorder; `model` holds each segment's F (its `a`).
/// Inlined into the caller so that it, the forward pass and the backward loop are compiled
/// with the caller's instruction set (`run_lanes`'s AVX variants): a target feature does not
/// reach a function that is not inlined.
#[inline(always)]
pub(super) fn smoothed<const L: usize>(
    data: &PreparedInputs,
    model: &[GatedSegmentLanes<L>],
    run: Run,
    trace: Option<&mut TraceBuffer>,
    forward: impl FnOnce(&[f64], &mut Recorder<L>),
) -> LaneScores<L> {
    let n = data.segments;
    let t = data.dt;
    let len = run.end - run.init;
    assert_eq!(model.len(), n);
    let mut scorer = Scorer::new(data, run, trace);
    let c = scorer.offsets();
    let mut rec = Recorder {
        filtered: Vec::with_capacity(len * n),
        predicted: Vec::with_capacity(len * n),
        used: Vec::with_capacity(len * n),
    };
    forward(&c, &mut rec);
    let Recorder { filtered, predicted, used } = rec;
    assert!(filtered.len() == len * n && predicted.len() == len * n && used.len() == len * n);

    // Backward pass: smoothed Δθ, Δb per step and segment.
    let mut smooth_t = vec![[0.0f64; L]; len * n];
    let mut smooth_b = vec![[0.0f64; L]; len * n];
    for i in 0..n {
        let last = (len - 1) * n + i;
        smooth_t[last] = filtered[last].xt;
        smooth_b[last] = filtered[last].xb;
        let a = &model[i].a;
        for j in (0..len - 1).rev() {
            let (now, next) = (j * n + i, (j + 1) * n + i);
            let f = &filtered[now];
            let [q00, q01, q11] = predicted[next];
            // The next step's smoothed state is copied out and this step's written back
            // whole, so the lane loop reads and writes distinct arrays and vectorises (indexed
            // in place, the two rows of one Vec kept it scalar: seen with `perf annotate`).
            let (next_t, next_b) = (smooth_t[next], smooth_b[next]);
            let (mut now_t, mut now_b) = ([0.0f64; L], [0.0f64; L]);
            for l in 0..L {
                // P Fᵀ with F = [[1, T], [0, a]], and P⁻⁻¹ of the next step.
                let (pf00, pf01) = (f.p00[l] + t * f.p01[l], a[l] * f.p01[l]);
                let (pf10, pf11) = (f.p01[l] + t * f.p11[l], a[l] * f.p11[l]);
                let inv_det = 1.0 / (q00[l] * q11[l] - q01[l] * q01[l]);
                let (i00, i01, i11) = (q11[l] * inv_det, -q01[l] * inv_det, q00[l] * inv_det);
                let (c00, c01) = (pf00 * i00 + pf01 * i01, pf00 * i01 + pf01 * i11);
                let (c10, c11) = (pf10 * i00 + pf11 * i01, pf10 * i01 + pf11 * i11);
                let dt_ = next_t[l] - (f.xt[l] + t * f.xb[l]);
                let db = next_b[l] - a[l] * f.xb[l];
                now_t[l] = f.xt[l] + c00 * dt_ + c01 * db;
                now_b[l] = f.xb[l] + c10 * dt_ + c11 * db;
            }
            smooth_t[now] = now_t;
            smooth_b[now] = now_b;
        }
    }
    for k in run.init..run.end {
        let j = k - run.init;
        scorer.step(k, |i| smooth_t[j * n + i], &used[j * n..(j + 1) * n]);
    }
    scorer.finish()
}
