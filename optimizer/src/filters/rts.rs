//! Rauch–Tung–Striebel smoothing of the Local and Matricial filters (`local-rts`,
//! `matricial-rts`, SPEC §17), for offline gait analysis: the forward pass is the causal
//! filter's (the same gating, the same two-state filter per segment), and a backward pass
//! turns each filtered state into the estimate given the whole run,
//!
//! `x̂ₛ[k] = x̂[k] + C[k](x̂ₛ[k+1] − F x̂[k])`, `C[k] = P[k] Fᵀ P⁻[k+1]⁻¹`,
//!
//! with x̂, P after the update at k and P⁻ the predicted covariance at k+1. Only the smoothed
//! mean is scored, so the smoothed covariance is not computed. Because the Matricial filter's
//! covariance stays block-diagonal, its smoother is the per-segment smoother too. Scores,
//! accelerometer use and lane-wise arithmetic are those of the other kernels; the forward
//! pass's states are kept for the run (allocated once per run, not per step). Checked against
//! a dense forward–backward reference (`tests/filters.rs`).

use super::kernels::{GatedLanes, LaneScores, SegmentAcc, TraceBuffer, TwoState, into_scores, lane0_bits};
use super::params::Unreliable;
use super::prepared::{PreparedInputs, Run};

/// Smooth the Local (`JOINT = false`) or Matricial (`JOINT = true`) filter over `run`.
pub(crate) fn gated_rts<const L: usize, const JOINT: bool>(
    data: &PreparedInputs,
    lanes: &GatedLanes<L>,
    unreliable: Unreliable,
    run: Run,
    mut trace: Option<&mut TraceBuffer>,
) -> LaneScores<L> {
    let n = data.segments;
    let t = data.dt;
    let len = run.end - run.init;
    let c = data.gyro_offsets(run.init);
    let zero_mode = unreliable == Unreliable::Zero;
    assert!(run.end * n <= data.d.len() && lanes.segments.len() == n && c.len() == n);
    let initial = TwoState { xt: [0.0; L], xb: [0.0; L], p00: lanes.p_theta, p01: [0.0; L], p11: lanes.p_b };
    let mut state = vec![initial; n];
    // Per step j = k − init and segment i (index j·n + i): the filtered state, the predicted
    // covariance of that step, and the accelerometer mask.
    let mut filtered = Vec::with_capacity(len * n);
    let mut predicted = Vec::with_capacity(len * n);
    let mut used = Vec::with_capacity(len * n);
    let mut mask = vec![[0.0f64; L]; n];
    for k in run.init..run.end {
        let row = k * n;
        let predicting = k > run.init;
        for (i, m) in mask.iter_mut().enumerate() {
            let zeta = &lanes.segments[i].zeta;
            for l in 0..L {
                m[l] = if predicting && data.rho[row + i] <= zeta[l] { 1.0 } else { 0.0 };
            }
        }
        if JOINT {
            let mut count = [0.0f64; L];
            for m in mask.iter() {
                for l in 0..L {
                    count[l] += m[l];
                }
            }
            for m in mask.iter_mut() {
                for l in 0..L {
                    m[l] = if count[l] >= 2.0 { m[l] } else { 0.0 };
                }
            }
        }
        for i in 0..n {
            let (st, pr, m) = (&mut state[i], &lanes.segments[i], &mask[i]);
            if predicting {
                st.predict(pr, t);
            }
            predicted.push((st.p00, st.p01, st.p11));
            if predicting {
                if zero_mode {
                    st.update(&pr.r, data.d[row + i] - c[i], m, &[1.0; L]);
                } else {
                    st.update(&pr.r, data.d[row + i] - c[i], m, m);
                }
            }
            filtered.push(*st);
            used.push(*m);
        }
    }

    // Backward pass: smoothed Δθ, Δb per step and segment.
    let mut smooth_t = vec![[0.0f64; L]; len * n];
    let mut smooth_b = vec![[0.0f64; L]; len * n];
    for i in 0..n {
        let last = (len - 1) * n + i;
        smooth_t[last] = filtered[last].xt;
        smooth_b[last] = filtered[last].xb;
        let a = &lanes.segments[i].a;
        for j in (0..len - 1).rev() {
            let (now, next) = (j * n + i, (j + 1) * n + i);
            let f = &filtered[now];
            let (q00, q01, q11) = predicted[next];
            for l in 0..L {
                // P Fᵀ with F = [[1, T], [0, a]], and P⁻⁻¹ of the next step.
                let (pf00, pf01) = (f.p00[l] + t * f.p01[l], a[l] * f.p01[l]);
                let (pf10, pf11) = (f.p01[l] + t * f.p11[l], a[l] * f.p11[l]);
                let inv_det = 1.0 / (q00[l] * q11[l] - q01[l] * q01[l]);
                let (i00, i01, i11) = (q11[l] * inv_det, -q01[l] * inv_det, q00[l] * inv_det);
                let (c00, c01) = (pf00 * i00 + pf01 * i01, pf00 * i01 + pf01 * i11);
                let (c10, c11) = (pf10 * i00 + pf11 * i01, pf10 * i01 + pf11 * i11);
                let dt_ = smooth_t[next][l] - (f.xt[l] + t * f.xb[l]);
                let db = smooth_b[next][l] - a[l] * f.xb[l];
                smooth_t[now][l] = f.xt[l] + c00 * dt_ + c01 * db;
                smooth_b[now][l] = f.xb[l] + c10 * dt_ + c11 * db;
            }
        }
    }

    let mut acc = vec![SegmentAcc::<L>::ZERO; n];
    let mut any_used = [0.0f64; L];
    if let Some(tr) = trace.as_deref_mut() {
        tr.start(n, &run);
    }
    for k in run.init..run.end {
        let j = k - run.init;
        let row = k * n;
        if k >= run.score_start {
            let mut any = [0.0f64; L];
            for i in 0..n {
                acc[i].add(data.e[row + i] + c[i], &smooth_t[j * n + i], &used[j * n + i]);
                for l in 0..L {
                    any[l] += used[j * n + i][l];
                }
            }
            for l in 0..L {
                any_used[l] += if any[l] > 0.0 { 1.0 } else { 0.0 };
            }
        }
        if let Some(tr) = trace.as_deref_mut() {
            tr.record(data, k, &c, |i| smooth_t[j * n + i][0], lane0_bits(&used[j * n..(j + 1) * n]));
        }
    }
    into_scores(data, &acc, any_used, &run)
}
