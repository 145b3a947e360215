//! Rauch–Tung–Striebel smoothing of the Markovian filter (`markovian-rts`; SPEC §17), for
//! offline gait analysis. The forward pass is the causal kernel's own
//! (`kernels::markovian_forward`, reporting each step to a [`Recorder`] instead of scoring
//! it); the backward pass turns each filtered state into the estimate given the whole run,
//!
//! `x̂ₛ[k] = x̂[k] + P[k] Fᵀ P⁻[k+1]⁻¹ (x̂ₛ[k+1] − F x̂[k])`,
//!
//! on the full M×M covariance (M = 2 × segments), because the joint rows couple the segments
//! — the per-segment pass of `rts.rs` does not apply. Only the smoothed mean is scored, so
//! the gain `C[k]` is never formed: `P⁻[k+1] y = x̂ₛ[k+1] − F x̂[k]` is solved (P⁻ is
//! symmetric positive definite: P⁻ = F P Fᵀ + T·Q with Q positive diagonal) by a square-root
//! free Cholesky factorisation LDLᵀ, lane-wise in eight lanes of `V`, and then
//! `x̂ₛ[k] = x̂[k] + P[k] (Fᵀ y)` with F block-diagonal.
//!
//! The forward pass keeps x̂ and the upper triangle of P for every step of the run
//! (M + M(M+1)/2 numbers per lane and step, allocated once per run); P⁻[k+1] is recomputed
//! from P[k] by the forward pass's own prediction code, so it is bit for bit the matrix the
//! filter used. Scores and accelerometer use go through the per-segment kernels' `Scorer`,
//! like the other smoothers'. Checked against a dense forward–backward reference
//! (`tests/filters.rs`).

use super::kernels::{
    LaneScores, MarkovianForward, Scorer, TraceBuffer, WideMarkovian, markovian_forward, markovian_predict_covariance,
    markovian_predict_state,
};
use super::params::Unreliable;
use super::prepared::{PreparedInputs, Run};
use super::simd::Lanes8;

/// The forward pass of a run, per step j = k − init: x̂ (M lanes-vectors at `j·M`), the upper
/// triangle of P row by row (at `j·M(M+1)/2`), Θ's row use per segment (at `j·n`).
struct Recorder<const M: usize> {
    x: Vec<[f64; 8]>,
    p: Vec<[f64; 8]>,
    used: Vec<[f64; 8]>,
}

// The hot loops below are written with explicit indices, not closures or iterator adaptors:
// a closure handed to a generic std function (`from_fn`, `extend`) is compiled without the
// caller's AVX features, so the lane types' intrinsics stop being inlined (measured: the
// first version ran at a sixteenth of the causal filter's speed).
impl<V: Lanes8, const M: usize> MarkovianForward<V, M> for Recorder<M> {
    #[inline(always)]
    fn step(&mut self, _: usize, x: &[V; M], p: &[[V; M]; M], theta: usize, mask_theta: &[f64; 8]) {
        for r in 0..M {
            self.x.push(x[r].to_array());
        }
        for row in 0..M {
            for col in row..M {
                self.p.push(p[row][col].to_array());
            }
        }
        for i in 0..M / 2 {
            self.used.push(if i == theta { *mask_theta } else { [0.0; 8] });
        }
    }
}

/// Solve `a y = b` in place (`b` becomes y) for symmetric positive definite `a`, lane-wise:
/// a = L D Lᵀ with L unit lower triangular, then L z = b, D w = z, Lᵀ y = w. `a` is the
/// scratch: L overwrites its strict lower triangle and L·D its strict upper one
/// (`a[k][i]` = L[i][k]·D[k], so each inner product is one multiply per term); only its lower
/// triangle is read as input.
#[inline(always)]
fn ldlt_solve_in_place<V: Lanes8, const M: usize>(a: &mut [[V; M]; M], b: &mut [V; M]) {
    let mut inv_d = [V::splat(0.0); M];
    for j in 0..M {
        let mut d = a[j][j];
        for k in 0..j {
            d = d.sub(a[j][k].mul(a[k][j]));
        }
        inv_d[j] = V::splat(1.0).div(d);
        for i in j + 1..M {
            let mut s = a[i][j];
            for k in 0..j {
                s = s.sub(a[i][k].mul(a[k][j]));
            }
            a[j][i] = s;
            a[i][j] = s.mul(inv_d[j]);
        }
    }
    for i in 0..M {
        for k in 0..i {
            b[i] = b[i].sub(a[i][k].mul(b[k]));
        }
    }
    for i in 0..M {
        b[i] = b[i].mul(inv_d[i]);
    }
    for i in (0..M).rev() {
        for k in i + 1..M {
            b[i] = b[i].sub(a[k][i].mul(b[k]));
        }
    }
}

/// Run the Markovian smoother over `run` in eight lanes (the caller narrows them).
#[inline(always)]
pub(super) fn smoothed<V: Lanes8, const M: usize>(
    data: &PreparedInputs,
    lanes: &WideMarkovian<V>,
    unreliable: Unreliable,
    run: Run,
    trace: Option<&mut TraceBuffer>,
) -> LaneScores<8> {
    let n = M / 2;
    let tri = M * (M + 1) / 2;
    let len = run.end - run.init;
    let mut scorer = Scorer::<8>::new(data, run, trace);
    let c = scorer.offsets();
    let mut rec = Recorder::<M> {
        x: Vec::with_capacity(len * M),
        p: Vec::with_capacity(len * tri),
        used: Vec::with_capacity(len * n),
    };
    markovian_forward::<V, M, _>(data, lanes, unreliable, run, &c, &mut rec);
    let Recorder { x, p, used } = rec;
    assert!(x.len() == len * M && p.len() == len * tri && used.len() == len * n);

    let zero = V::splat(0.0);
    let (tv, t2) = (V::splat(data.dt), V::splat(data.dt * data.dt));
    // Backward pass: the smoothed Δθ of every step and segment (the last step's is filtered).
    let mut smooth_theta = vec![[0.0f64; 8]; len * n];
    let mut xs = [zero; M];
    for r in 0..M {
        xs[r] = V::from_array(x[(len - 1) * M + r]);
    }
    for i in 0..n {
        smooth_theta[(len - 1) * n + i] = xs[2 * i].to_array();
    }
    let (mut xf, mut y, mut pf) = ([zero; M], [zero; M], [[zero; M]; M]);
    for j in (0..len - 1).rev() {
        for r in 0..M {
            xf[r] = V::from_array(x[j * M + r]);
        }
        let mut at = j * tri;
        for row in 0..M {
            for col in row..M {
                let v = V::from_array(p[at]);
                pf[row][col] = v;
                pf[col][row] = v;
                at += 1;
            }
        }
        // P⁻[j+1] and x̂⁻[j+1] = F x̂[j], by the forward pass's own prediction.
        let mut pp = pf;
        markovian_predict_covariance(&mut pp, lanes, tv, t2);
        let mut xp = xf;
        markovian_predict_state(&mut xp, &lanes.a, tv);
        for r in 0..M {
            y[r] = xs[r].sub(xp[r]);
        }
        ldlt_solve_in_place(&mut pp, &mut y);
        // Fᵀ y with F's blocks [[1, T], [0, a]]: (Fᵀy)_θ = y_θ, (Fᵀy)_b = T y_θ + a y_b.
        for i in 0..n {
            y[2 * i + 1] = tv.mul(y[2 * i]).add(lanes.a[i].mul(y[2 * i + 1]));
        }
        // x̂ₛ[j] = x̂[j] + P[j] Fᵀ y.
        for r in 0..M {
            let mut acc = xf[r];
            for col in 0..M {
                acc = acc.add(pf[r][col].mul(y[col]));
            }
            xs[r] = acc;
        }
        for i in 0..n {
            smooth_theta[j * n + i] = xs[2 * i].to_array();
        }
    }
    for k in run.init..run.end {
        let j = k - run.init;
        scorer.step(k, |i| smooth_theta[j * n + i], &used[j * n..(j + 1) * n]);
    }
    scorer.finish()
}
