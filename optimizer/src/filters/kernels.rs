//! The fast filter kernels.
//!
//! Each kernel runs `L` parameter vectors ("lanes") over the same run at once: the data of a
//! step are shared, the state is `[f64; L]` per scalar, and every lane performs exactly the
//! operations a single run would, so a lane's numbers are bit-identical whether it runs
//! alone (`L = 1`) or beside others (tested). Evaluating GA candidates together lets the
//! compiler use SIMD across lanes; that is what gets past the division in each step's
//! dependency chain (SPEC §14).
//!
//! Structure exploited (SPEC §6):
//! * Local: four independent 2-state filters; P is stored as its three distinct entries,
//!   the scalar update needs one division per segment.
//! * Matricial: with block-diagonal F, Q, diagonal R and selection rows, its covariance stays
//!   block-diagonal and the update splits into per-segment scalar updates — it *is* the
//!   Local kernel with the joint gating rule (update only if at least two IMUs are reliable).
//! * Markovian: the joint rows couple the segments, so P is the full 2n×2n matrix; rows
//!   (joints, then the most reliable IMU) are applied one at a time, which equals the batch
//!   update because R is diagonal. P is kept exactly symmetric by updating each pair once.
//!
//! Nothing is allocated per step: state and accumulators are allocated once per run.

use super::params::Unreliable;
use super::prepared::{PreparedInputs, Run};

/// Per-lane accumulators of one run.
#[derive(Clone, Debug)]
pub struct LaneScores<const L: usize> {
    /// Σ(θ̂ − θ_ref)² per segment.
    pub sum_sq: Vec<[f64; L]>,
    /// Σ|θ̂ − θ_ref| per segment.
    pub sum_abs: Vec<[f64; L]>,
    /// Scored steps whose update used the segment's accelerometer.
    pub accel_used: Vec<[f64; L]>,
    /// Scored steps whose update used at least one accelerometer.
    pub any_used: [f64; L],
    /// Number of scored steps.
    pub scored: usize,
}

/// Per-step output of a single run, for plots: estimates and which accelerometers were used.
#[derive(Clone, Debug, Default)]
pub struct TraceBuffer {
    /// θ̂ per segment, one value per sample of `init..end`.
    pub estimate_deg: Vec<Vec<f64>>,
    /// Bit i set when segment i's accelerometer row was in the update (joint rows of the
    /// Markovian filter are in every update and not flagged).
    pub accel_mask: Vec<u32>,
}

/// One segment's Local/Matricial parameters in `L` lanes, already discretised.
#[derive(Clone, Copy, Debug)]
pub struct GatedSegmentLanes<const L: usize> {
    /// T·σ²g.
    pub qg: [f64; L],
    /// T·σ²bg.
    pub qb: [f64; L],
    /// 1 − T/τg.
    pub a: [f64; L],
    /// σ²a.
    pub r: [f64; L],
    /// ζ.
    pub zeta: [f64; L],
}

/// Local/Matricial parameters of `L` lanes.
#[derive(Clone, Debug)]
pub struct GatedLanes<const L: usize> {
    pub segments: Vec<GatedSegmentLanes<L>>,
    /// p_θ, p_b per lane.
    pub p_theta: [f64; L],
    pub p_b: [f64; L],
}

/// One segment's 2-state filter in `L` lanes: x = [Δθ, Δb], P as its three distinct entries.
#[derive(Clone, Copy, Debug)]
struct TwoState<const L: usize> {
    xt: [f64; L],
    xb: [f64; L],
    p00: [f64; L],
    p01: [f64; L],
    p11: [f64; L],
}

impl<const L: usize> TwoState<L> {
    /// x = F x, P = F P Fᵀ + T·Q with F = [[1, T], [0, a]].
    #[inline(always)]
    fn predict(&mut self, pr: &GatedSegmentLanes<L>, t: f64) {
        for l in 0..L {
            self.xt[l] += t * self.xb[l];
            self.xb[l] *= pr.a[l];
            self.p00[l] = self.p00[l] + t * (2.0 * self.p01[l] + t * self.p11[l]) + pr.qg[l];
            self.p01[l] = pr.a[l] * (self.p01[l] + t * self.p11[l]);
            self.p11[l] = pr.a[l] * pr.a[l] * self.p11[l] + pr.qb[l];
        }
    }

    /// The scalar update with H = [1 0], weighted per lane: `apply[l]` is 1.0 where the
    /// update happens and 0.0 where it does not, `measured[l]` 1.0 where z = `z_base` and
    /// 0.0 where z = 0 (the literal variant). Weights of exactly 0 or 1 make the arithmetic
    /// below equal to a branch, while letting the compiler vectorise across lanes.
    /// P⁺ = P − P Hᵀ H P / S, written p00·(r/S), p01·(r/S), p11 − p01²/S so the diagonal
    /// stays positive.
    #[inline(always)]
    fn update(&mut self, r: &[f64; L], z_base: f64, measured: &[f64; L], apply: &[f64; L]) {
        for l in 0..L {
            let inv = 1.0 / (self.p00[l] + r[l]);
            let g = apply[l] * inv;
            let k0 = self.p00[l] * g;
            let k1 = self.p01[l] * g;
            let nu = measured[l] * z_base - self.xt[l];
            self.xt[l] += k0 * nu;
            self.xb[l] += k1 * nu;
            self.p11[l] -= k1 * self.p01[l];
            let shrink = apply[l] * (r[l] * inv) + (1.0 - apply[l]);
            self.p00[l] *= shrink;
            self.p01[l] *= shrink;
        }
    }
}

/// One segment's scores in `L` lanes.
#[derive(Clone, Copy, Debug)]
struct SegmentAcc<const L: usize> {
    sq: [f64; L],
    abs: [f64; L],
    used: [f64; L],
}

impl<const L: usize> SegmentAcc<L> {
    const ZERO: Self = Self { sq: [0.0; L], abs: [0.0; L], used: [0.0; L] };

    #[inline(always)]
    fn add(&mut self, base: f64, delta: &[f64; L], used: &[f64; L]) {
        for l in 0..L {
            let err = base + delta[l];
            self.sq[l] += err * err;
            self.abs[l] += err.abs();
            self.used[l] += used[l];
        }
    }
}

fn into_scores<const L: usize>(acc: &[SegmentAcc<L>], any: [f64; L], scored: usize) -> LaneScores<L> {
    LaneScores {
        sum_sq: acc.iter().map(|a| a.sq).collect(),
        sum_abs: acc.iter().map(|a| a.abs).collect(),
        accel_used: acc.iter().map(|a| a.used).collect(),
        any_used: any,
        scored,
    }
}

/// Run the Local (`JOINT = false`) or Matricial (`JOINT = true`) filter.
#[inline(always)]
pub fn gated<const L: usize, const JOINT: bool>(
    data: &PreparedInputs,
    lanes: &GatedLanes<L>,
    unreliable: Unreliable,
    run: Run,
    mut trace: Option<&mut TraceBuffer>,
) -> LaneScores<L> {
    let n = data.segments;
    let t = data.dt;
    let c = data.gyro_offsets(run.init);
    let zero_mode = unreliable == Unreliable::Zero;
    let initial = TwoState { xt: [0.0; L], xb: [0.0; L], p00: lanes.p_theta, p01: [0.0; L], p11: lanes.p_b };
    let mut state = vec![initial; n];
    let mut acc = vec![SegmentAcc::<L>::ZERO; n];
    let mut any_used = [0.0f64; L];
    // 1.0 where the segment's accelerometer row is in this step's update, else 0.0.
    let mut mask = vec![[0.0f64; L]; n];
    if let Some(tr) = trace.as_deref_mut() {
        tr.estimate_deg = vec![Vec::with_capacity(run.end - run.init); n];
        tr.accel_mask = Vec::with_capacity(run.end - run.init);
    }
    assert!(run.end * n <= data.d.len() && lanes.segments.len() == n && c.len() == n);

    for k in run.init..run.end {
        let row = k * n;
        let (d_row, e_row, rho_row) = (&data.d[row..row + n], &data.e[row..row + n], &data.rho[row..row + n]);
        let predicting = k > run.init;
        // Gating: ρ ≤ ζ, and for the Matricial filter at least two reliable IMUs.
        for ((m, pr), &rho) in mask.iter_mut().zip(&lanes.segments).zip(rho_row) {
            for l in 0..L {
                m[l] = if predicting && rho <= pr.zeta[l] { 1.0 } else { 0.0 };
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
        let scoring = k >= run.score_start;
        let mut any = [0.0f64; L];
        for i in 0..n {
            let (st, pr, m) = (&mut state[i], &lanes.segments[i], &mask[i]);
            if predicting {
                st.predict(pr, t);
                // Skip: update where measured. Zero: update always, z = 0 where unreliable.
                if zero_mode {
                    st.update(&pr.r, d_row[i] - c[i], m, &[1.0; L]);
                } else {
                    st.update(&pr.r, d_row[i] - c[i], m, m);
                }
            }
            if scoring {
                acc[i].add(e_row[i] + c[i], &st.xt, m);
                for l in 0..L {
                    any[l] += m[l];
                }
            }
        }
        if scoring {
            for l in 0..L {
                any_used[l] += if any[l] > 0.0 { 1.0 } else { 0.0 };
            }
        }
        if let Some(tr) = trace.as_deref_mut() {
            let mut bits = 0u32;
            for i in 0..n {
                tr.estimate_deg[i].push(data.inputs.segments[i].integrated_deg[k] + c[i] + state[i].xt[0]);
                bits |= u32::from(mask[i][0] == 1.0) << i;
            }
            tr.accel_mask.push(bits);
        }
    }
    into_scores(&acc, any_used, run.scored_len())
}

/// Complementary-filter parameters of `L` lanes.
#[derive(Clone, Debug)]
pub struct ComplementaryLanes<const L: usize> {
    pub kappa: Vec<[f64; L]>,
    pub zeta: Vec<[f64; L]>,
}

/// The 1-D complementary filter in error-state form: the gyro carries the estimate and a
/// reliable step moves it a fraction κ of the way to the accelerometer angle:
/// θ̂ = θg + Δ, Δ ← Δ + κ(z − Δ) when ρ ≤ ζ, z = θa − θg.
#[inline(always)]
pub fn complementary<const L: usize>(
    data: &PreparedInputs,
    lanes: &ComplementaryLanes<L>,
    run: Run,
    mut trace: Option<&mut TraceBuffer>,
) -> LaneScores<L> {
    let n = data.segments;
    let c = data.gyro_offsets(run.init);
    let mut delta = vec![[0.0f64; L]; n];
    let mut mask = vec![[0.0f64; L]; n];
    let mut acc = vec![SegmentAcc::<L>::ZERO; n];
    let mut any_used = [0.0f64; L];
    if let Some(tr) = trace.as_deref_mut() {
        tr.estimate_deg = vec![Vec::with_capacity(run.end - run.init); n];
        tr.accel_mask = Vec::with_capacity(run.end - run.init);
    }
    assert!(run.end * n <= data.d.len() && lanes.kappa.len() == n && lanes.zeta.len() == n);
    for k in run.init..run.end {
        let row = k * n;
        let predicting = k > run.init;
        let scoring = k >= run.score_start;
        let mut any = [0.0f64; L];
        for i in 0..n {
            let rho = data.rho[row + i];
            let z = data.d[row + i] - c[i];
            let (kappa, zeta) = (&lanes.kappa[i], &lanes.zeta[i]);
            for l in 0..L {
                let m = if predicting && rho <= zeta[l] { 1.0 } else { 0.0 };
                mask[i][l] = m;
                delta[i][l] += m * kappa[l] * (z - delta[i][l]);
            }
            if scoring {
                acc[i].add(data.e[row + i] + c[i], &delta[i], &mask[i]);
                for l in 0..L {
                    any[l] += mask[i][l];
                }
            }
        }
        if scoring {
            for l in 0..L {
                any_used[l] += if any[l] > 0.0 { 1.0 } else { 0.0 };
            }
        }
        if let Some(tr) = trace.as_deref_mut() {
            let mut bits = 0u32;
            for i in 0..n {
                tr.estimate_deg[i].push(data.inputs.segments[i].integrated_deg[k] + c[i] + delta[i][0]);
                bits |= u32::from(mask[i][0] == 1.0) << i;
            }
            tr.accel_mask.push(bits);
        }
    }
    into_scores(&acc, any_used, run.scored_len())
}

/// Markovian parameters of `L` lanes.
#[derive(Clone, Debug)]
pub struct MarkovianLanes<const L: usize> {
    pub qg: Vec<[f64; L]>,
    pub qb: Vec<[f64; L]>,
    pub a: Vec<[f64; L]>,
    /// σ²a per segment.
    pub r: Vec<[f64; L]>,
    /// σ²e per joint.
    pub re: Vec<[f64; L]>,
    pub zeta: [f64; L],
    pub p_theta: [f64; L],
    pub p_b: [f64; L],
}

/// The most segments the Markovian kernel is compiled for (state dimension 16).
pub const MARKOVIAN_MAX_SEGMENTS: usize = 8;

/// Apply one scalar measurement row with two non-zero entries `h[ia] = ha`, `h[ib] = hb`
/// (`ib` may equal `ia` with `hb = 0`) to the state `x` and the covariance `P`, weighted per
/// lane by `apply` (1.0: update, 0.0: leave unchanged; exact 0/1 weights make the arithmetic
/// equal to a branch while vectorising across lanes).
///
/// Only the upper triangle of `P` (`p[r][c]` with r ≤ c) is read or written: P is symmetric
/// by construction, and half the memory traffic is saved.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn scalar_update<const L: usize, const M: usize>(
    x: &mut [[f64; L]; M],
    p: &mut [[[f64; L]; M]; M],
    ia: usize,
    ha: f64,
    ib: usize,
    hb: f64,
    z: &[f64; L],
    r: &[f64; L],
    apply: &[f64; L],
) {
    // v = P hᵀ, reading P(row, c) from the upper triangle.
    let upper = |p: &[[[f64; L]; M]; M], row: usize, col: usize| if row <= col { p[row][col] } else { p[col][row] };
    let mut v = [[0.0f64; L]; M];
    for row in 0..M {
        let (pa, pb) = (upper(p, row, ia), upper(p, row, ib));
        for l in 0..L {
            v[row][l] = ha * pa[l] + hb * pb[l];
        }
    }
    // g = apply / S, so the gain K = v·g is zero where the row is not applied.
    let mut g = [0.0; L];
    let mut g_nu = [0.0; L];
    for l in 0..L {
        let s = ha * v[ia][l] + hb * v[ib][l] + r[l];
        g[l] = apply[l] / s;
        g_nu[l] = g[l] * (z[l] - (ha * x[ia][l] + hb * x[ib][l]));
    }
    // x⁺ = x + K ν; w = K = v·g.
    let mut w = [[0.0f64; L]; M];
    for row in 0..M {
        for l in 0..L {
            x[row][l] += v[row][l] * g_nu[l];
            w[row][l] = v[row][l] * g[l];
        }
    }
    // P⁺ = P − v wᵀ on the upper triangle.
    for row in 0..M {
        for col in row..M {
            for l in 0..L {
                p[row][col][l] -= v[row][l] * w[col][l];
            }
        }
    }
}

/// Run the Markovian filter (any number of segments up to [`MARKOVIAN_MAX_SEGMENTS`]).
#[inline(always)]
pub fn markovian<const L: usize>(
    data: &PreparedInputs,
    lanes: &MarkovianLanes<L>,
    unreliable: Unreliable,
    run: Run,
    trace: Option<&mut TraceBuffer>,
) -> LaneScores<L> {
    match data.segments {
        1 => markovian_fixed::<L, 2>(data, lanes, unreliable, run, trace),
        2 => markovian_fixed::<L, 4>(data, lanes, unreliable, run, trace),
        3 => markovian_fixed::<L, 6>(data, lanes, unreliable, run, trace),
        4 => markovian_fixed::<L, 8>(data, lanes, unreliable, run, trace),
        5 => markovian_fixed::<L, 10>(data, lanes, unreliable, run, trace),
        6 => markovian_fixed::<L, 12>(data, lanes, unreliable, run, trace),
        7 => markovian_fixed::<L, 14>(data, lanes, unreliable, run, trace),
        8 => markovian_fixed::<L, 16>(data, lanes, unreliable, run, trace),
        n => panic!(
            "the Markovian filter supports 1..={MARKOVIAN_MAX_SEGMENTS} segments, not {n} (checked with the parameters)"
        ),
    }
}

/// The Markovian filter with state dimension `M` = 2 × segments known at compile time, so
/// that x and P live in fixed arrays.
#[inline(always)]
fn markovian_fixed<const L: usize, const M: usize>(
    data: &PreparedInputs,
    lanes: &MarkovianLanes<L>,
    unreliable: Unreliable,
    run: Run,
    mut trace: Option<&mut TraceBuffer>,
) -> LaneScores<L> {
    let n = M / 2;
    assert_eq!(data.segments, n);
    let nj = data.joints;
    let t = data.dt;
    let c = data.gyro_offsets(run.init);
    let zero_mode = unreliable == Unreliable::Zero;
    let mut x = [[0.0f64; L]; M];
    let mut p = [[[0.0f64; L]; M]; M];
    for i in 0..n {
        p[2 * i][2 * i] = lanes.p_theta;
        p[2 * i + 1][2 * i + 1] = lanes.p_b;
    }
    // 1.0 where the most reliable IMU's row is in this step's update.
    let mut mask_theta = [0.0f64; L];
    let mut acc = vec![SegmentAcc::<L>::ZERO; n];
    let mut any_used = [0.0f64; L];
    if let Some(tr) = trace.as_deref_mut() {
        tr.estimate_deg = vec![Vec::with_capacity(run.end - run.init); n];
        tr.accel_mask = Vec::with_capacity(run.end - run.init);
    }
    let joint_offsets: Vec<f64> = data.joint_links.iter().map(|&(pr, di, s)| s * (c[pr] - c[di])).collect();
    assert!(lanes.a.len() == n && lanes.qg.len() == n && lanes.qb.len() == n && lanes.r.len() == n);
    assert!(lanes.re.len() == nj && data.joint_links.len() == nj && run.end * n <= data.d.len());
    let ones = [1.0; L];
    let none = [0.0; L];

    for k in run.init..run.end {
        let row = k * n;
        let theta = data.most_reliable[k] as usize;
        if k > run.init {
            // Prediction. x: Δθ += T Δb, Δb *= a.
            for i in 0..n {
                for l in 0..L {
                    x[2 * i][l] += t * x[2 * i + 1][l];
                    x[2 * i + 1][l] *= lanes.a[i][l];
                }
            }
            // P = F P Fᵀ + T Q with block-diagonal F; for blocks i ≤ j (upper triangle only):
            // θθ' = θθ + T(bθ + θb) + T² bb, θb' = a_j(θb + T bb), bθ' = a_i(bθ + T bb),
            // bb' = a_i a_j bb. In a diagonal block bθ is θb (P is symmetric).
            for i in 0..n {
                let (ti, bi) = (2 * i, 2 * i + 1);
                for j in i..n {
                    let (tj, bj) = (2 * j, 2 * j + 1);
                    let (tt, tb, bb) = (p[ti][tj], p[ti][bj], p[bi][bj]);
                    let bt = if i == j { tb } else { p[bi][tj] };
                    let (ai, aj) = (&lanes.a[i], &lanes.a[j]);
                    let mut ntt = [0.0; L];
                    let mut ntb = [0.0; L];
                    let mut nbt = [0.0; L];
                    let mut nbb = [0.0; L];
                    for l in 0..L {
                        ntt[l] = tt[l] + t * (bt[l] + tb[l]) + t * t * bb[l];
                        ntb[l] = aj[l] * (tb[l] + t * bb[l]);
                        nbt[l] = ai[l] * (bt[l] + t * bb[l]);
                        nbb[l] = ai[l] * aj[l] * bb[l];
                    }
                    if i == j {
                        for l in 0..L {
                            ntt[l] += lanes.qg[i][l];
                            nbb[l] += lanes.qb[i][l];
                        }
                    } else {
                        p[bi][tj] = nbt;
                    }
                    p[ti][tj] = ntt;
                    p[ti][bj] = ntb;
                    p[bi][bj] = nbb;
                }
            }
            // Joint rows, always: ze = je − s(c_p − c_d), h = s(e_p − e_d) on the Δθ states.
            for (j, &(pr, di, s)) in data.joint_links.iter().enumerate() {
                let z = [data.je[k * nj + j] - joint_offsets[j]; L];
                scalar_update(&mut x, &mut p, 2 * pr, s, 2 * di, -s, &z, &lanes.re[j], &ones);
            }
            // The most reliable IMU's row when ρ_min ≤ ζ (or with z = 0 in the literal variant).
            let z_theta = data.d[row + theta] - c[theta];
            let mut z = [0.0; L];
            for l in 0..L {
                mask_theta[l] = if data.rho_min[k] <= lanes.zeta[l] { 1.0 } else { 0.0 };
                z[l] = mask_theta[l] * z_theta;
            }
            let apply = if zero_mode { &ones } else { &mask_theta };
            scalar_update(&mut x, &mut p, 2 * theta, 1.0, 2 * theta, 0.0, &z, &lanes.r[theta], apply);
        } else {
            mask_theta = none;
        }
        if k >= run.score_start {
            for i in 0..n {
                let used = if i == theta { &mask_theta } else { &none };
                acc[i].add(data.e[row + i] + c[i], &x[2 * i], used);
            }
            for l in 0..L {
                any_used[l] += mask_theta[l];
            }
        }
        if let Some(tr) = trace.as_deref_mut() {
            for i in 0..n {
                tr.estimate_deg[i].push(data.inputs.segments[i].integrated_deg[k] + c[i] + x[2 * i][0]);
            }
            tr.accel_mask.push(u32::from(mask_theta[0] == 1.0) << theta);
        }
    }
    into_scores(&acc, any_used, run.scored_len())
}
