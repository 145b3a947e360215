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
use super::simd::Lanes8;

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
    /// Per segment: how many of them have a reference (the rest are reference gaps).
    pub referenced: Vec<usize>,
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

impl TraceBuffer {
    /// Make room for `run` over `segments` segments.
    pub(super) fn start(&mut self, segments: usize, run: &Run) {
        self.estimate_deg = vec![Vec::with_capacity(run.end - run.init); segments];
        self.accel_mask = Vec::with_capacity(run.end - run.init);
    }

    /// Record sample `k`: θ̂ = Ω + c + Δθ̂ for each segment (lane 0), and the update flags.
    pub(super) fn record(
        &mut self,
        data: &PreparedInputs,
        k: usize,
        c: &[f64],
        delta: impl Fn(usize) -> f64,
        accel_mask: u32,
    ) {
        for (i, est) in self.estimate_deg.iter_mut().enumerate() {
            est.push(data.inputs.segments[i].integrated_deg[k] + c[i] + delta(i));
        }
        self.accel_mask.push(accel_mask);
    }
}

/// Bit i set where lane 0 of `mask[i]` is 1.0.
pub(super) fn lane0_bits<const L: usize>(mask: &[[f64; L]]) -> u32 {
    mask.iter().enumerate().fold(0, |bits, (i, m)| bits | (u32::from(m[0] == 1.0) << i))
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
pub(super) struct TwoState<const L: usize> {
    pub(super) xt: [f64; L],
    pub(super) xb: [f64; L],
    pub(super) p00: [f64; L],
    pub(super) p01: [f64; L],
    pub(super) p11: [f64; L],
}

impl<const L: usize> TwoState<L> {
    /// x = F x, P = F P Fᵀ + T·Q with F = [[1, T], [0, a]].
    #[inline(always)]
    pub(super) fn predict(&mut self, pr: &GatedSegmentLanes<L>, t: f64) {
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
    pub(super) fn update(&mut self, r: &[f64; L], z_base: f64, measured: &[f64; L], apply: &[f64; L]) {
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

impl<const L: usize> TwoState<L> {
    /// The scalar update with H = [1, h] at every lane: measurement `z`, variance `r`.
    /// With v = P Hᵀ and S = H v + r: x += v (z − H x)/S, P −= v vᵀ/S (each pair once).
    #[inline(always)]
    pub(super) fn update_row(&mut self, h: &[f64; L], r: &[f64; L], z: &[f64; L]) {
        for l in 0..L {
            let v0 = self.p00[l] + h[l] * self.p01[l];
            let v1 = self.p01[l] + h[l] * self.p11[l];
            let inv = 1.0 / (v0 + h[l] * v1 + r[l]);
            let (k0, k1) = (v0 * inv, v1 * inv);
            let nu = z[l] - (self.xt[l] + h[l] * self.xb[l]);
            self.xt[l] += k0 * nu;
            self.xb[l] += k1 * nu;
            self.p00[l] -= k0 * v0;
            self.p01[l] -= k0 * v1;
            self.p11[l] -= k1 * v1;
        }
    }
}

/// One segment's scores in `L` lanes.
#[derive(Clone, Copy, Debug)]
pub(super) struct SegmentAcc<const L: usize> {
    sq: [f64; L],
    abs: [f64; L],
    used: [f64; L],
}

impl<const L: usize> SegmentAcc<L> {
    pub(super) const ZERO: Self = Self { sq: [0.0; L], abs: [0.0; L], used: [0.0; L] };

    /// Score one step; `base` is NaN where the reference has a gap, and then only the
    /// accelerometer use counts (each accumulator sees the same additions in the same order
    /// as without gaps, so a gap-free trial's numbers are unchanged).
    #[inline(always)]
    pub(super) fn add(&mut self, base: f64, delta: &[f64; L], used: &[f64; L]) {
        for l in 0..L {
            self.used[l] += used[l];
        }
        if base.is_nan() {
            return;
        }
        for l in 0..L {
            let err = base + delta[l];
            self.sq[l] += err * err;
            self.abs[l] += err.abs();
        }
    }
}

pub(super) fn into_scores<const L: usize>(
    data: &PreparedInputs,
    acc: &[SegmentAcc<L>],
    any: [f64; L],
    run: &Run,
) -> LaneScores<L> {
    LaneScores {
        sum_sq: acc.iter().map(|a| a.sq).collect(),
        sum_abs: acc.iter().map(|a| a.abs).collect(),
        accel_used: acc.iter().map(|a| a.used).collect(),
        any_used: any,
        scored: run.scored_len(),
        referenced: referenced_counts(data, run),
    }
}

/// Scores a run step by step: per segment Σ error², Σ |error| and accelerometer use, the
/// steps with any accelerometer, and the optional trace. Every kernel but the causal
/// Markovian one reports its steps here, so each accumulator sees the same additions in the same order
/// whichever filter produced them.
pub(super) struct Scorer<'a, const L: usize> {
    data: &'a PreparedInputs,
    run: Run,
    c: Vec<f64>,
    acc: Vec<SegmentAcc<L>>,
    any_used: [f64; L],
    trace: Option<&'a mut TraceBuffer>,
}

impl<'a, const L: usize> Scorer<'a, L> {
    pub(super) fn new(data: &'a PreparedInputs, run: Run, mut trace: Option<&'a mut TraceBuffer>) -> Self {
        if let Some(tr) = trace.as_deref_mut() {
            tr.start(data.segments, &run);
        }
        Self {
            data,
            run,
            c: data.gyro_offsets(run.init),
            acc: vec![SegmentAcc::ZERO; data.segments],
            any_used: [0.0; L],
            trace,
        }
    }

    /// The run's gyro offsets c = θ₀ − Ω[init] per segment.
    pub(super) fn offsets(&self) -> Vec<f64> {
        self.c.clone()
    }

    /// Step `k`: Δθ̂ of each segment in `L` lanes, and where its accelerometer was used.
    #[inline(always)]
    pub(super) fn step(&mut self, k: usize, delta: impl Fn(usize) -> [f64; L], mask: &[[f64; L]]) {
        let n = self.data.segments;
        let row = k * n;
        if k >= self.run.score_start {
            let mut any = [0.0f64; L];
            for i in 0..n {
                self.acc[i].add(self.data.e[row + i] + self.c[i], &delta(i), &mask[i]);
                for l in 0..L {
                    any[l] += mask[i][l];
                }
            }
            for l in 0..L {
                self.any_used[l] += if any[l] > 0.0 { 1.0 } else { 0.0 };
            }
        }
        if let Some(tr) = self.trace.as_deref_mut() {
            tr.record(self.data, k, &self.c, |i| delta(i)[0], lane0_bits(mask));
        }
    }

    pub(super) fn finish(self) -> LaneScores<L> {
        into_scores(self.data, &self.acc, self.any_used, &self.run)
    }
}

/// Where a forward pass of per-segment two-state filters reports each step: the states after
/// the step's update, the covariances predicted for the step (before its update; filled only
/// when [`Forward::PREDICTED`]) and the accelerometer masks. The causal filters score it
/// ([`Scorer`]); the smoothers keep it for their backward pass (`rts::Recorder`).
pub(super) trait Forward<const L: usize> {
    /// Whether the pass must hand over the predicted covariances.
    const PREDICTED: bool;
    fn step(&mut self, k: usize, states: &[TwoState<L>], predicted: &[[[f64; L]; 3]], mask: &[[f64; L]]);
}

impl<const L: usize> Forward<L> for Scorer<'_, L> {
    const PREDICTED: bool = false;
    #[inline(always)]
    fn step(&mut self, k: usize, states: &[TwoState<L>], _: &[[[f64; L]; 3]], mask: &[[f64; L]]) {
        Scorer::step(self, k, |i| states[i].xt, mask);
    }
}

/// x = 0, P = P₀ for every segment.
pub(super) fn initial_states<const L: usize>(n: usize, p_theta: [f64; L], p_b: [f64; L]) -> Vec<TwoState<L>> {
    vec![TwoState { xt: [0.0; L], xb: [0.0; L], p00: p_theta, p01: [0.0; L], p11: p_b }; n]
}

/// A state's covariance as [`Forward`] hands it over: p00, p01, p11.
#[inline(always)]
pub(super) fn covariance<const L: usize>(st: &TwoState<L>) -> [[f64; L]; 3] {
    [st.p00, st.p01, st.p11]
}

/// Run the Local (`JOINT = false`) or Matricial (`JOINT = true`) filter.
#[inline(always)]
pub fn gated<const L: usize, const JOINT: bool>(
    data: &PreparedInputs,
    lanes: &GatedLanes<L>,
    unreliable: Unreliable,
    run: Run,
    trace: Option<&mut TraceBuffer>,
) -> LaneScores<L> {
    let mut scorer = Scorer::new(data, run, trace);
    let c = scorer.offsets();
    gated_forward::<L, JOINT, _>(data, lanes, unreliable, run, &c, &mut scorer);
    scorer.finish()
}

/// The forward pass of the Local or Matricial filter, reported to `sink`.
#[inline(always)]
pub(super) fn gated_forward<const L: usize, const JOINT: bool, S: Forward<L>>(
    data: &PreparedInputs,
    lanes: &GatedLanes<L>,
    unreliable: Unreliable,
    run: Run,
    c: &[f64],
    sink: &mut S,
) {
    let n = data.segments;
    let t = data.dt;
    let zero_mode = unreliable == Unreliable::Zero;
    let mut state = initial_states(n, lanes.p_theta, lanes.p_b);
    let mut predicted = vec![[[0.0f64; L]; 3]; n];
    // 1.0 where the segment's accelerometer row is in this step's update, else 0.0.
    let mut mask = vec![[0.0f64; L]; n];
    assert!(run.end * n <= data.d.len() && lanes.segments.len() == n && c.len() == n);

    for k in run.init..run.end {
        let row = k * n;
        let (d_row, rho_row) = (&data.d[row..row + n], &data.rho[row..row + n]);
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
        for i in 0..n {
            let (st, pr, m) = (&mut state[i], &lanes.segments[i], &mask[i]);
            if predicting {
                st.predict(pr, t);
            }
            if S::PREDICTED {
                predicted[i] = covariance(st);
            }
            if predicting {
                // Skip: update where measured. Zero: update always, z = 0 where unreliable.
                if zero_mode {
                    st.update(&pr.r, d_row[i] - c[i], m, &[1.0; L]);
                } else {
                    st.update(&pr.r, d_row[i] - c[i], m, m);
                }
            }
        }
        sink.step(k, &state, &predicted, &mask);
    }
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
/// (`ib` may equal `ia` with `hb = 0`) to the state `x` and the symmetric covariance `P`,
/// weighted per lane by `apply` (1.0: update, 0.0: leave unchanged; exact 0/1 weights make
/// the arithmetic equal to a branch while all lanes run the same instructions).
///
/// P is stored in full and kept exactly symmetric: each unordered pair is computed once and
/// written to both places, so `P hᵀ` reads rows `ia` and `ib`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn scalar_update<V: Lanes8, const M: usize>(
    x: &mut [V; M],
    p: &mut [[V; M]; M],
    ia: usize,
    ha: f64,
    ib: usize,
    hb: f64,
    z: V,
    r: V,
    apply: V,
) {
    let (ha, hb) = (V::splat(ha), V::splat(hb));
    // v = P hᵀ = ha·P[ia, :] + hb·P[ib, :] (P symmetric).
    let mut v = [V::splat(0.0); M];
    for row in 0..M {
        v[row] = ha.mul(p[ia][row]).add(hb.mul(p[ib][row]));
    }
    // g = apply / S, so the gain K = v·g is zero where the row is not applied.
    let s = ha.mul(v[ia]).add(hb.mul(v[ib])).add(r);
    let g = apply.div(s);
    let g_nu = g.mul(z.sub(ha.mul(x[ia]).add(hb.mul(x[ib]))));
    // x⁺ = x + K ν, with K = w = v·g; P⁺ = P − v wᵀ (upper triangle, mirrored).
    let mut w = [V::splat(0.0); M];
    for row in 0..M {
        x[row] = x[row].add(v[row].mul(g_nu));
        w[row] = v[row].mul(g);
    }
    for row in 0..M {
        for col in row..M {
            let value = p[row][col].sub(v[row].mul(w[col]));
            p[row][col] = value;
            p[col][row] = value;
        }
    }
}

/// Run the Markovian filter (any number of segments up to [`MARKOVIAN_MAX_SEGMENTS`]) in
/// eight lanes of type `V`, or with `SMOOTH` its Rauch–Tung–Striebel smoother
/// (`markovian_rts`); `L` ≤ 8 parameter vectors are padded to eight by repeating the last,
/// and the first `L` lanes returned.
#[inline(always)]
pub fn markovian<V: Lanes8, const L: usize, const SMOOTH: bool>(
    data: &PreparedInputs,
    lanes: &MarkovianLanes<L>,
    unreliable: Unreliable,
    run: Run,
    trace: Option<&mut TraceBuffer>,
) -> LaneScores<L> {
    assert!((1..=8).contains(&L), "the Markovian kernel runs 1..=8 lanes");
    let widen = |x: &[f64; L]| V::from_array(std::array::from_fn(|l| x[l.min(L - 1)]));
    let wide = WideMarkovian {
        qg: lanes.qg.iter().map(widen).collect(),
        qb: lanes.qb.iter().map(widen).collect(),
        a: lanes.a.iter().map(widen).collect(),
        r: lanes.r.iter().map(widen).collect(),
        re: lanes.re.iter().map(widen).collect(),
        zeta: std::array::from_fn(|l| lanes.zeta[l.min(L - 1)]),
        p_theta: widen(&lanes.p_theta),
        p_b: widen(&lanes.p_b),
    };
    let s = match data.segments {
        1 => markovian_run::<V, 2, SMOOTH>(data, &wide, unreliable, run, trace),
        2 => markovian_run::<V, 4, SMOOTH>(data, &wide, unreliable, run, trace),
        3 => markovian_run::<V, 6, SMOOTH>(data, &wide, unreliable, run, trace),
        4 => markovian_run::<V, 8, SMOOTH>(data, &wide, unreliable, run, trace),
        5 => markovian_run::<V, 10, SMOOTH>(data, &wide, unreliable, run, trace),
        6 => markovian_run::<V, 12, SMOOTH>(data, &wide, unreliable, run, trace),
        7 => markovian_run::<V, 14, SMOOTH>(data, &wide, unreliable, run, trace),
        8 => markovian_run::<V, 16, SMOOTH>(data, &wide, unreliable, run, trace),
        n => panic!(
            "the Markovian filter supports 1..={MARKOVIAN_MAX_SEGMENTS} segments, not {n} (checked with the parameters)"
        ),
    };
    let narrow = |x: &[f64; 8]| -> [f64; L] { std::array::from_fn(|l| x[l]) };
    LaneScores {
        sum_sq: s.sum_sq.iter().map(narrow).collect(),
        sum_abs: s.sum_abs.iter().map(narrow).collect(),
        accel_used: s.accel_used.iter().map(narrow).collect(),
        any_used: narrow(&s.any_used),
        scored: s.scored,
        referenced: s.referenced,
    }
}

/// The causal filter or its smoother, with the state dimension `M` known at compile time.
#[inline(always)]
fn markovian_run<V: Lanes8, const M: usize, const SMOOTH: bool>(
    data: &PreparedInputs,
    lanes: &WideMarkovian<V>,
    unreliable: Unreliable,
    run: Run,
    trace: Option<&mut TraceBuffer>,
) -> LaneScores<8> {
    if SMOOTH {
        super::markovian_rts::smoothed::<V, M>(data, lanes, unreliable, run, trace)
    } else {
        let mut scorer = MarkovianScorer::<V>::new(data, run, trace);
        let c = scorer.c.clone();
        markovian_forward::<V, M, _>(data, lanes, unreliable, run, &c, &mut scorer);
        scorer.finish()
    }
}

/// Markovian parameters widened to eight lanes of `V`.
pub(super) struct WideMarkovian<V> {
    pub(super) qg: Vec<V>,
    pub(super) qb: Vec<V>,
    pub(super) a: Vec<V>,
    r: Vec<V>,
    re: Vec<V>,
    zeta: [f64; 8],
    p_theta: V,
    p_b: V,
}

/// Where the Markovian forward pass reports each step: x and P after the step's update, the
/// most reliable IMU Θ and, per lane, 1.0 where Θ's row was in the update. The causal filter
/// scores it ([`MarkovianScorer`]); the smoother keeps it (`markovian_rts::Recorder`).
pub(super) trait MarkovianForward<V: Lanes8, const M: usize> {
    fn step(&mut self, k: usize, x: &[V; M], p: &[[V; M]; M], theta: usize, mask_theta: &[f64; 8]);
}

/// The causal Markovian filter's scores: its own accumulators (not [`Scorer`]'s), in eight
/// lanes of `V`, so that the kernel's numbers are those it had before it reported through a
/// sink.
struct MarkovianScorer<'a, V> {
    data: &'a PreparedInputs,
    run: Run,
    c: Vec<f64>,
    sq: Vec<V>,
    ab: Vec<V>,
    used: Vec<V>,
    any_used: V,
    trace: Option<&'a mut TraceBuffer>,
}

impl<'a, V: Lanes8> MarkovianScorer<'a, V> {
    #[inline(always)]
    fn new(data: &'a PreparedInputs, run: Run, mut trace: Option<&'a mut TraceBuffer>) -> Self {
        let n = data.segments;
        if let Some(tr) = trace.as_deref_mut() {
            tr.start(n, &run);
        }
        let zero = V::splat(0.0);
        Self {
            data,
            run,
            c: data.gyro_offsets(run.init),
            sq: vec![zero; n],
            ab: vec![zero; n],
            used: vec![zero; n],
            any_used: zero,
            trace,
        }
    }

    #[inline(always)]
    fn finish(self) -> LaneScores<8> {
        LaneScores {
            sum_sq: self.sq.iter().map(|v| v.to_array()).collect(),
            sum_abs: self.ab.iter().map(|v| v.to_array()).collect(),
            accel_used: self.used.iter().map(|v| v.to_array()).collect(),
            any_used: self.any_used.to_array(),
            scored: self.run.scored_len(),
            referenced: referenced_counts(self.data, &self.run),
        }
    }
}

impl<V: Lanes8, const M: usize> MarkovianForward<V, M> for MarkovianScorer<'_, V> {
    #[inline(always)]
    fn step(&mut self, k: usize, x: &[V; M], _: &[[V; M]; M], theta: usize, mask_theta: &[f64; 8]) {
        let (data, n) = (self.data, M / 2);
        let row = k * n;
        if k >= self.run.score_start {
            let mask = V::from_array(*mask_theta);
            for i in 0..n {
                let base = data.e[row + i] + self.c[i];
                // NaN: the reference has a gap here, the step is not scored.
                if !base.is_nan() {
                    let err = V::splat(base).add(x[2 * i]);
                    self.sq[i] = self.sq[i].add(err.mul(err));
                    self.ab[i] = self.ab[i].add(err.abs());
                }
                if i == theta {
                    self.used[i] = self.used[i].add(mask);
                }
            }
            self.any_used = self.any_used.add(mask);
        }
        if let Some(tr) = self.trace.as_deref_mut() {
            tr.record(data, k, &self.c, |i| x[2 * i].to_array()[0], u32::from(mask_theta[0] == 1.0) << theta);
        }
    }
}

/// x = F x with the block-diagonal F of the segments: Δθ += T Δb, Δb *= a.
#[inline(always)]
pub(super) fn markovian_predict_state<V: Lanes8, const M: usize>(x: &mut [V; M], a: &[V], tv: V) {
    for i in 0..M / 2 {
        x[2 * i] = x[2 * i].add(tv.mul(x[2 * i + 1]));
        x[2 * i + 1] = x[2 * i + 1].mul(a[i]);
    }
}

/// P = F P Fᵀ + T Q with block-diagonal F; for blocks i ≤ j:
/// θθ' = θθ + T(bθ + θb) + T² bb, θb' = a_j(θb + T bb), bθ' = a_i(bθ + T bb),
/// bb' = a_i a_j bb; written to the upper triangle and mirrored. In a diagonal block bθ is θb
/// (P is symmetric), so θb' is kept for both. `tv` = T, `t2` = T².
#[inline(always)]
pub(super) fn markovian_predict_covariance<V: Lanes8, const M: usize>(
    p: &mut [[V; M]; M],
    lanes: &WideMarkovian<V>,
    tv: V,
    t2: V,
) {
    let n = M / 2;
    for i in 0..n {
        let (ti, bi) = (2 * i, 2 * i + 1);
        for j in i..n {
            let (tj, bj) = (2 * j, 2 * j + 1);
            let (tt, tb, bt, bb) = (p[ti][tj], p[ti][bj], p[bi][tj], p[bi][bj]);
            let (ai, aj) = (lanes.a[i], lanes.a[j]);
            let mut ntt = tt.add(tv.mul(bt.add(tb))).add(t2.mul(bb));
            let ntb = aj.mul(tb.add(tv.mul(bb)));
            let mut nbt = ai.mul(bt.add(tv.mul(bb)));
            let mut nbb = ai.mul(aj).mul(bb);
            if i == j {
                ntt = ntt.add(lanes.qg[i]);
                nbb = nbb.add(lanes.qb[i]);
                nbt = ntb;
            }
            p[ti][tj] = ntt;
            p[tj][ti] = ntt;
            p[ti][bj] = ntb;
            p[bj][ti] = ntb;
            p[bi][tj] = nbt;
            p[tj][bi] = nbt;
            p[bi][bj] = nbb;
            p[bj][bi] = nbb;
        }
    }
}

/// The forward pass of the Markovian filter with state dimension `M` = 2 × segments known at
/// compile time (x and P live in fixed arrays), reported to `sink`; `c` are the run's gyro
/// offsets.
#[inline(always)]
pub(super) fn markovian_forward<V: Lanes8, const M: usize, S: MarkovianForward<V, M>>(
    data: &PreparedInputs,
    lanes: &WideMarkovian<V>,
    unreliable: Unreliable,
    run: Run,
    c: &[f64],
    sink: &mut S,
) {
    let n = M / 2;
    assert_eq!(data.segments, n);
    let nj = data.joints;
    let t = data.dt;
    let zero_mode = unreliable == Unreliable::Zero;
    let zero = V::splat(0.0);
    let ones = V::splat(1.0);
    let mut x = [zero; M];
    let mut p = [[zero; M]; M];
    for i in 0..n {
        p[2 * i][2 * i] = lanes.p_theta;
        p[2 * i + 1][2 * i + 1] = lanes.p_b;
    }
    // 1.0 where the most reliable IMU's row is in this step's update.
    let mut mask_theta = [0.0f64; 8];
    let joint_offsets: Vec<f64> = data.joint_links.iter().map(|&(pr, di, s)| s * (c[pr] - c[di])).collect();
    assert!(lanes.a.len() == n && lanes.qg.len() == n && lanes.qb.len() == n && lanes.r.len() == n);
    assert!(lanes.re.len() == nj && data.joint_links.len() == nj && run.end * n <= data.d.len() && c.len() == n);
    let (tv, t2) = (V::splat(t), V::splat(t * t));

    for k in run.init..run.end {
        let row = k * n;
        let theta = data.most_reliable[k] as usize;
        if k > run.init {
            markovian_predict_state(&mut x, &lanes.a, tv);
            markovian_predict_covariance(&mut p, lanes, tv, t2);
            // Joint rows, always: ze = je − s(c_p − c_d), h = s(e_p − e_d) on the Δθ states.
            for (j, &(pr, di, s)) in data.joint_links.iter().enumerate() {
                let z = V::splat(data.je[k * nj + j] - joint_offsets[j]);
                scalar_update(&mut x, &mut p, 2 * pr, s, 2 * di, -s, z, lanes.re[j], ones);
            }
            // The most reliable IMU's row when ρ_min ≤ ζ (or with z = 0 in the literal variant).
            let z_theta = data.d[row + theta] - c[theta];
            for l in 0..8 {
                mask_theta[l] = if data.rho_min[k] <= lanes.zeta[l] { 1.0 } else { 0.0 };
            }
            let mask = V::from_array(mask_theta);
            let z = mask.mul(V::splat(z_theta));
            let apply = if zero_mode { ones } else { mask };
            scalar_update(&mut x, &mut p, 2 * theta, 1.0, 2 * theta, 0.0, z, lanes.r[theta], apply);
        } else {
            mask_theta = [0.0; 8];
        }
        sink.step(k, &x, &p, theta, &mask_theta);
    }
}

fn referenced_counts(data: &PreparedInputs, run: &Run) -> Vec<usize> {
    (0..data.segments).map(|i| data.referenced_samples(i, run)).collect()
}
