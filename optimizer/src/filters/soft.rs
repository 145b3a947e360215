//! The `soft` filter (SPEC §17): the Local filter's per-segment two-state Kalman filter with
//! *soft* accelerometer gating. Where the paper's filters take an accelerometer row in full
//! (ρ ≤ ζ) or not at all, `soft` takes it at every step with a measurement variance that grows
//! with how far the accelerometer is from measuring gravity alone:
//!
//! `R = σ²a · (1 + (ρ/ρ₀)² + (ω/ω₀)²)`,
//!
//! with ρ = |‖a‖ − g| (m/s²) and ω the sagittal rate (deg/s). Both terms model the same error:
//! the accelerometer angle is off by the linear and centripetal accelerations of the segment,
//! which show in ρ only in part (an acceleration perpendicular to gravity changes ‖a‖ little)
//! and grow with the angular rate (centripetal ω²r, tangential ω̇r). A huge ρ₀ or ω₀ switches
//! its term off, which the ablation (`examples/ablation.rs soft`) uses to show what each buys.
//!
//! Per segment: σ²g, σ²bg, τg, σ²a as in Local, ρ₀ (m/s²) and ω₀ (deg/s). Every step after
//! the first predicts and updates, so the accelerometer-use fraction is 1. The arithmetic is
//! lane-wise like the other kernels (bit-identical batches, tested) and checked against the
//! dense textbook filter with the same time-varying R (`tests/filters.rs`).

use super::kernels::{Forward, GatedSegmentLanes, LaneScores, Scorer, TraceBuffer, covariance, initial_states};
use super::prepared::{PreparedInputs, Run};

/// `soft` parameters of `L` lanes.
#[derive(Clone, Debug)]
pub(crate) struct SoftLanes<const L: usize> {
    /// The discretised model per segment (its ζ is unused).
    pub segments: Vec<GatedSegmentLanes<L>>,
    /// 1/ρ₀² per segment, s⁴/m².
    pub inv_rho0_sq: Vec<[f64; L]>,
    /// 1/ω₀² per segment, s²/deg².
    pub inv_omega0_sq: Vec<[f64; L]>,
    pub p_theta: [f64; L],
    pub p_b: [f64; L],
}

/// Run the `soft` filter.
#[inline(always)]
pub(crate) fn soft<const L: usize>(
    data: &PreparedInputs,
    lanes: &SoftLanes<L>,
    run: Run,
    trace: Option<&mut TraceBuffer>,
) -> LaneScores<L> {
    let mut scorer = Scorer::new(data, run, trace);
    let c = scorer.offsets();
    soft_forward(data, lanes, run, &c, &mut scorer);
    scorer.finish()
}

/// The forward pass of the `soft` filter, reported to `sink` (also `soft-rts`'s).
#[inline(always)]
pub(super) fn soft_forward<const L: usize, S: Forward<L>>(
    data: &PreparedInputs,
    lanes: &SoftLanes<L>,
    run: Run,
    c: &[f64],
    sink: &mut S,
) {
    let n = data.segments;
    let t = data.dt;
    let mut state = initial_states(n, lanes.p_theta, lanes.p_b);
    let mut predicted = vec![[[0.0f64; L]; 3]; n];
    let mut mask = vec![[0.0f64; L]; n];
    assert!(
        run.end * n <= data.d.len()
            && lanes.segments.len() == n
            && lanes.inv_rho0_sq.len() == n
            && lanes.inv_omega0_sq.len() == n
            && c.len() == n
    );
    for k in run.init..run.end {
        let row = k * n;
        let predicting = k > run.init;
        let used = if predicting { 1.0 } else { 0.0 };
        for i in 0..n {
            let st = &mut state[i];
            mask[i] = [used; L];
            let pr = &lanes.segments[i];
            if predicting {
                st.predict(pr, t);
            }
            if S::PREDICTED {
                predicted[i] = covariance(st);
            }
            if predicting {
                let rho = data.rho[row + i];
                let rate = data.inputs.segments[i].rate_deg_s[k];
                let (rho2, rate2) = (rho * rho, rate * rate);
                let r: [f64; L] = std::array::from_fn(|l| {
                    pr.r[l] * (1.0 + rho2 * lanes.inv_rho0_sq[i][l] + rate2 * lanes.inv_omega0_sq[i][l])
                });
                st.update(&r, data.d[row + i] - c[i], &[1.0; L], &[1.0; L]);
            }
        }
        sink.step(k, &state, &predicted, &mask);
    }
}
