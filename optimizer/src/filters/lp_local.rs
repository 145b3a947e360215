//! The `lp-local` filter (SPEC §17): the Local filter with a second measurement row at every
//! step, the accelerometer low-passed in the gyro's almost-inertial frame — VQF's central
//! idea, in one dimension.
//!
//! **Why.** A single accelerometer sample's angle is off by the segment's own acceleration
//! (tens of degrees in swing), which the paper's gate can only refuse. Rotated into the frame
//! the gyro angle defines, the specific force is gravity plus the segment's acceleration in
//! that (almost inertial) frame; the acceleration integrates to a velocity change, which is
//! bounded, so over a few seconds the mean of the *vectors* is gravity, and its direction
//! measures the gyro angle's error whatever the gait does. Angles averaged instead of
//! vectors keep a bias wherever the acceleration's size correlates with its direction
//! (heel strike), so the vector is low-passed.
//!
//! **Row.** Per segment, with Ω the integrated rate, c the run's gyro offset and
//! `v[k] = ‖f‖ (cos z, sin z)`, z = θa − θg (the sagittal accelerometer vector rotated by
//! −θg; ‖f‖ from the two sagittal axes): `m = LP_τ(v)` (second-order Butterworth with time
//! constant τ_lp, VQF's; during its first τ_lp seconds the running mean of v, which then
//! becomes its steady state), `y = atan2(m_y, m_x)`. y measures Δθ = θ − θg as it was about a
//! filter delay ago: the Butterworth's group delay at low frequencies is τ_lp, a running mean
//! of n samples lags (n − 1)T/2. So the row is `y = Δθ − λ·Δb` (H = [1, −λ], the lag λ
//! turned into the bias state's drift), with variance σ²_lp, inflated during the warm-up by
//! (τ_lp / nT)² because the motion left in a mean over nT seconds falls as 1/(nT).
//!
//! **Model and other row.** Local's: x = [Δθ, Δb], the same F and Q, and the raw accelerometer
//! row `z = θa − θg`, R = σ²a when ρ ≤ ζ (unreliable rows are skipped). The bias state learns
//! the gyro bias from both rows, in motion as well as at rest. Per step after the first: predict,
//! the raw row if reliable, then the low-passed row. Every step after the first uses the
//! accelerometer (through the low-pass), so accelerometer use is 1 like `soft`'s.
//!
//! Parameters per segment: σ²g, σ²bg, τg, σ²a, ζ as in Local, τ_lp (s) and σ²_lp (deg²).
//! Lanes follow the kernels' conventions: each lane performs exactly a single run's IEEE
//! operations (bit-identical batches, tested); the low-pass's input is shared by the lanes,
//! its state and coefficients are per lane. Checked against a dense textbook filter driven
//! by VQF's own low-pass (`tests/filters.rs`).

use super::kernels::{Forward, GatedSegmentLanes, LaneScores, Scorer, TraceBuffer, covariance, initial_states};
use super::prepared::{PreparedInputs, Run};

/// `lp-local` parameters of `L` lanes.
#[derive(Clone, Debug)]
pub(crate) struct LpLanes<const L: usize> {
    /// The discretised Local model and gate per segment.
    pub segments: Vec<GatedSegmentLanes<L>>,
    /// The low-pass per segment.
    pub lp: Vec<LowPassLanes<L>>,
    /// σ²_lp per segment.
    pub r_lp: Vec<[f64; L]>,
    pub p_theta: [f64; L],
    pub p_b: [f64; L],
}

/// One segment's low-pass in `L` lanes: b₀ (b₁ = 2b₀, b₂ = b₀), a₁, a₂ and τ.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LowPassLanes<const L: usize> {
    pub b0: [f64; L],
    pub a1: [f64; L],
    pub a2: [f64; L],
    pub tau: [f64; L],
}

impl<const L: usize> LowPassLanes<L> {
    /// VQF's Butterworth for each lane's τ (at least one sample period, so the cut-off stays
    /// below the Nyquist frequency).
    pub(crate) fn new(tau: [f64; L], ts: f64) -> Self {
        let tau = tau.map(|t| t.max(ts));
        let coef = tau.map(|t| super::vqf::butterworth(t, ts));
        Self {
            b0: std::array::from_fn(|l| coef[l].0[0]),
            a1: std::array::from_fn(|l| coef[l].1[0]),
            a2: std::array::from_fn(|l| coef[l].1[1]),
            tau,
        }
    }
}

/// Run the `lp-local` filter.
#[inline(always)]
pub(crate) fn lp_local<const L: usize>(
    data: &PreparedInputs,
    lanes: &LpLanes<L>,
    run: Run,
    trace: Option<&mut TraceBuffer>,
) -> LaneScores<L> {
    let mut scorer = Scorer::new(data, run, trace);
    let c = scorer.offsets();
    lp_forward(data, lanes, run, &c, &mut scorer);
    scorer.finish()
}

/// The forward pass of `lp-local`, reported to `sink` (also `lp-local-rts`'s).
#[inline(always)]
pub(super) fn lp_forward<const L: usize, S: Forward<L>>(
    data: &PreparedInputs,
    lanes: &LpLanes<L>,
    run: Run,
    c: &[f64],
    sink: &mut S,
) {
    let n = data.segments;
    let t = data.dt;
    assert!(
        run.end * n <= data.d.len()
            && lanes.segments.len() == n
            && lanes.lp.len() == n
            && lanes.r_lp.len() == n
            && c.len() == n
    );
    let mut state = initial_states(n, lanes.p_theta, lanes.p_b);
    let mut predicted = vec![[[0.0f64; L]; 3]; n];
    let mut mask = vec![[0.0f64; L]; n];
    // The rotation by −c that takes the prepared vector from Ω's frame to θg's.
    let rot: Vec<(f64, f64)> = c.iter().map(|c| c.to_radians().sin_cos()).collect();
    // Per segment: the running sum of v (shared by the lanes) and, per lane, the low-pass
    // state of both channels and whether it is still warming up (1.0) or running (0.0).
    let mut sum = vec![[0.0f64; 2]; n];
    let mut lp_state = vec![[[0.0f64; L]; 4]; n];
    let mut warming = vec![[1.0f64; L]; n];
    for k in run.init..run.end {
        let row = k * n;
        let predicting = k > run.init;
        let count = (k - run.init + 1) as f64;
        for i in 0..n {
            let pr = &lanes.segments[i];
            let lp = &lanes.lp[i];
            let (sin_c, cos_c) = rot[i];
            let [px, py] = data.lp_in[row + i];
            let v = [px * cos_c + py * sin_c, py * cos_c - px * sin_c];
            sum[i][0] += v[0];
            sum[i][1] += v[1];
            let mean = [sum[i][0] / count, sum[i][1] / count];
            // The low-pass output y (deg), the lag λ (s) and the row's variance, per lane.
            let mut y = [0.0f64; L];
            let mut lag = [0.0f64; L];
            let mut r = [0.0f64; L];
            let s = &mut lp_state[i];
            for l in 0..L {
                let m = if warming[i][l] == 1.0 {
                    lag[l] = 0.5 * (count - 1.0) * t;
                    let ratio = lp.tau[l] / (count * t);
                    r[l] = lanes.r_lp[i][l] * if ratio > 1.0 { ratio * ratio } else { 1.0 };
                    if count * t >= lp.tau[l] {
                        // The steady state for a constant input equal to the mean.
                        let (b0, a2) = (lp.b0[l], lp.a2[l]);
                        for ch in 0..2 {
                            s[2 * ch][l] = mean[ch] * (1.0 - b0);
                            s[2 * ch + 1][l] = mean[ch] * (b0 - a2);
                        }
                        warming[i][l] = 0.0;
                    }
                    mean
                } else {
                    lag[l] = lp.tau[l];
                    r[l] = lanes.r_lp[i][l];
                    let (b0, b1, a1, a2) = (lp.b0[l], 2.0 * lp.b0[l], lp.a1[l], lp.a2[l]);
                    std::array::from_fn(|ch| {
                        let out = b0 * v[ch] + s[2 * ch][l];
                        s[2 * ch][l] = b1 * v[ch] - a1 * out + s[2 * ch + 1][l];
                        s[2 * ch + 1][l] = b0 * v[ch] - a2 * out;
                        out
                    })
                };
                y[l] = m[1].atan2(m[0]).to_degrees();
            }
            let st = &mut state[i];
            if predicting {
                st.predict(pr, t);
            }
            if S::PREDICTED {
                predicted[i] = covariance(st);
            }
            let m = &mut mask[i];
            for l in 0..L {
                m[l] = if predicting && data.rho[row + i] <= pr.zeta[l] { 1.0 } else { 0.0 };
            }
            if predicting {
                st.update(&pr.r, data.d[row + i] - c[i], m, m);
                let h = lag.map(|x| -x);
                st.update_row(&h, &r, &y);
            }
            *m = [if predicting { 1.0 } else { 0.0 }; L];
        }
        sink.step(k, &state, &predicted, &mask);
    }
}
