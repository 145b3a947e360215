//! The complementary filters: the κ-only peer of the paper's study (`complementary`) and the
//! one with a gyro-bias integrator (`complementary-pi`, SPEC §17), whose integral term learns
//! the gyro bias from the same accelerometer corrections, so that between reliable steps the
//! estimate no longer drifts at the uncorrected bias rate. One kernel serves both: the κ-only
//! filter is this one with kᵢ = 0, which performs the κ-only recursion's arithmetic exactly
//! (the bias stays 0, and with 0/1 weights `κ·(m·e)` equals `m·κ·e` bit for bit; tested
//! against that recursion in `tests/filters.rs`).
//!
//! Error-state form, per segment, with θ̂ = θg + Δ, z = θa − θg and b̂ the bias estimate:
//! * every step after the first: Δ ← Δ − T·b̂ (the gyro angle integrates the raw rate);
//! * at a reliable step (ρ ≤ ζ): e = z − Δ, Δ ← Δ + κ·e, b̂ ← b̂ − kᵢ·T·e.
//!
//! With every step reliable the error dynamics are linear with characteristic polynomial
//! λ² − (2 − κ − kᵢT²)λ + (1 − κ): stable (Jury) for 0 < κ ≤ 1 and 0 < kᵢT² < 4 − 2κ, which the
//! GA's bound kᵢ ≤ 100 s⁻² keeps at every sample rate of 10 Hz or more (kᵢT² ≤ 1 < 2). Gated
//! steps only integrate. At kᵢ → 0 it is the κ-only filter (tested).
//!
//! Like the other kernels it runs `L` parameter vectors at once with exact 0/1 weights, so a
//! lane's numbers do not depend on its neighbours (tested bit for bit).

use super::kernels::{LaneScores, Scorer, TraceBuffer};
use super::prepared::{PreparedInputs, Run};

/// Parameters of `L` lanes, per segment (kᵢ = 0 for the κ-only filter).
#[derive(Clone, Debug)]
pub(crate) struct ComplementaryPiLanes<const L: usize> {
    pub kappa: Vec<[f64; L]>,
    /// kᵢ·T, 1/s.
    pub ki_t: Vec<[f64; L]>,
    pub zeta: Vec<[f64; L]>,
}

/// Run the PI complementary filter.
#[inline(always)]
pub(crate) fn complementary_pi<const L: usize>(
    data: &PreparedInputs,
    lanes: &ComplementaryPiLanes<L>,
    run: Run,
    trace: Option<&mut TraceBuffer>,
) -> LaneScores<L> {
    let n = data.segments;
    let t = data.dt;
    let mut scorer = Scorer::new(data, run, trace);
    let c = scorer.offsets();
    let mut delta = vec![[0.0f64; L]; n];
    let mut bias = vec![[0.0f64; L]; n];
    let mut mask = vec![[0.0f64; L]; n];
    assert!(run.end * n <= data.d.len() && lanes.kappa.len() == n && lanes.ki_t.len() == n && lanes.zeta.len() == n);
    for k in run.init..run.end {
        let row = k * n;
        let predicting = k > run.init;
        for i in 0..n {
            let rho = data.rho[row + i];
            let z = data.d[row + i] - c[i];
            let (kappa, ki_t, zeta) = (&lanes.kappa[i], &lanes.ki_t[i], &lanes.zeta[i]);
            let step = if predicting { t } else { 0.0 };
            for l in 0..L {
                delta[i][l] -= step * bias[i][l];
                let m = if predicting && rho <= zeta[l] { 1.0 } else { 0.0 };
                mask[i][l] = m;
                let e = m * (z - delta[i][l]);
                delta[i][l] += kappa[l] * e;
                bias[i][l] -= ki_t[l] * e;
            }
        }
        scorer.step(k, |i| delta[i], &mask);
    }
    scorer.finish()
}
