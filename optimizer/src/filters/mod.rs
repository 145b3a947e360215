//! The filters of SPEC §6 — Local, Matricial and Markovian Kalman filters — the simple peer
//! (a complementary filter) and the gyro-only and accelerometer-only baselines, with a
//! textbook dense implementation (`dense`, compiled only for tests and under the
//! `dense-reference` feature) the fast kernels are checked against.
//!
//! Use [`PreparedInputs`] once per (trial, calibration), then [`evaluate`] one parameter
//! vector, [`evaluate_many`] a batch (GA candidates; evaluated [`LANES`] at a time), or
//! [`trace`] a run for plots.

// The reference is test code: compiled for this crate's tests and, through the
// `dense-reference` feature (enabled by the dev-dependency on this crate itself), for the
// integration tests; never part of the API another crate builds against.
pub(crate) mod complementary_pi;
#[cfg(any(test, feature = "dense-reference"))]
pub mod dense;
pub(crate) mod lp_local;
pub(crate) mod markovian_rts;
pub(crate) mod rts;
pub(crate) mod soft;
// Crate-private: the lane types run AVX-512/AVX2 instructions from safe methods, which is
// sound only because `run_with_isa` instantiates them after detecting the CPU's support.
pub(crate) mod kernels;
pub mod params;
pub mod prepared;
pub(crate) mod simd;
pub(crate) mod vqf;

use std::sync::OnceLock;

use kernels::{GatedLanes, LaneScores, MarkovianLanes, TraceBuffer};
pub use params::{
    ComplementaryPiSegment, ComplementarySegment, Conventions, FilterKind, FilterParams, GatedSegmentModel,
    InitialCovariance, LpSegmentModel, SegmentModel, SoftSegmentModel, Unreliable,
};
pub use prepared::{PreparedInputs, Run};
pub use vqf::SegmentImu6;

pub use crate::metrics::{Evaluation, SegmentScore};

/// Parameter vectors evaluated together by [`evaluate_many`] (f64 lanes of one AVX-512
/// register; on narrower hardware the compiler splits them).
pub const LANES: usize = 8;

/// The baselines that need no tuning.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "kebab-case")]
pub enum Baseline {
    /// θ̂ = θg: the integrated gyroscope from the run's start.
    GyroOnly,
    /// θ̂ = θa: the accelerometer angle.
    AccelOnly,
    /// VQF (Laidig & Seel 2023), 6-D, default parameters, started at the run's start, its
    /// orientation projected to the sagittal angle (see `filters/vqf.rs`).
    Vqf,
}

impl Baseline {
    pub const ALL: [Baseline; 3] = [Baseline::GyroOnly, Baseline::AccelOnly, Baseline::Vqf];
    pub fn name(self) -> &'static str {
        match self {
            Baseline::GyroOnly => "gyro-only",
            Baseline::AccelOnly => "accel-only",
            Baseline::Vqf => "vqf",
        }
    }

    /// Whether `data` has what the baseline reads (`vqf` needs the 6-D signals).
    pub fn supported(self, data: &PreparedInputs) -> bool {
        self != Baseline::Vqf || data.imu6.is_some()
    }
}

/// Evaluate one parameter vector over `run`.
pub fn evaluate(data: &PreparedInputs, params: &FilterParams, conv: &Conventions, run: Run) -> Evaluation {
    let scores = run_lanes::<1>(data, &[params], conv, run, None);
    to_evaluation(data, params.kind(), &scores, 0)
}

/// Evaluate many parameter vectors of one filter over the same run, [`LANES`] at a time.
/// Each result is bit-identical to [`evaluate`] of the same vector.
pub fn evaluate_many(data: &PreparedInputs, params: &[FilterParams], conv: &Conventions, run: Run) -> Vec<Evaluation> {
    let mut out = Vec::with_capacity(params.len());
    for chunk in params.chunks(LANES) {
        let refs: Vec<&FilterParams> = chunk.iter().collect();
        let scores = run_lanes::<LANES>(data, &refs, conv, run, None);
        for (lane, p) in chunk.iter().enumerate() {
            out.push(to_evaluation(data, p.kind(), &scores, lane));
        }
    }
    out
}

/// The per-sample output of one run, for plots.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Trace {
    /// First sample of the run (`init`); sample `k` of the trial is index `k − first_sample`.
    pub first_sample: usize,
    /// θ̂ per segment, degrees.
    pub estimate_deg: Vec<Vec<f64>>,
    /// Bit i set when segment i's accelerometer was in that step's update.
    pub accel_mask: Vec<u32>,
    pub evaluation: Evaluation,
}

/// Run one parameter vector and keep every sample's estimate and update flags.
pub fn trace(data: &PreparedInputs, params: &FilterParams, conv: &Conventions, run: Run) -> Trace {
    let mut buf = TraceBuffer::default();
    let scores = run_lanes::<1>(data, &[params], conv, run, Some(&mut buf));
    Trace {
        first_sample: run.init,
        estimate_deg: buf.estimate_deg,
        accel_mask: buf.accel_mask,
        evaluation: to_evaluation(data, params.kind(), &scores, 0),
    }
}

/// A baseline's estimate over `run` (the gyro angle is initialised at `run.init`).
///
/// # Panics
/// When the baseline is not [`Baseline::supported`] by `data`.
pub fn baseline_trace(data: &PreparedInputs, baseline: Baseline, run: Run) -> Vec<Vec<f64>> {
    if baseline == Baseline::Vqf {
        return vqf::sagittal_angles(data, run).expect("vqf needs the 6-D signals (check Baseline::supported)");
    }
    let c = data.gyro_offsets(run.init);
    (0..data.segments)
        .map(|i| {
            let s = &data.inputs.segments[i];
            (run.init..run.end)
                .map(|k| match baseline {
                    Baseline::GyroOnly => s.integrated_deg[k] + c[i],
                    Baseline::AccelOnly => s.accel_angle_deg[k],
                    Baseline::Vqf => unreachable!("returned above"),
                })
                .collect()
        })
        .collect()
}

/// Score a baseline over `run`. `vqf` uses its accelerometer at every step (accelerometer
/// use 1).
///
/// # Panics
/// When the baseline is not [`Baseline::supported`] by `data`.
pub fn evaluate_baseline(data: &PreparedInputs, baseline: Baseline, run: Run) -> Evaluation {
    let vqf = (baseline == Baseline::Vqf)
        .then(|| vqf::sagittal_angles(data, run).expect("vqf needs the 6-D signals (check Baseline::supported)"));
    let c = data.gyro_offsets(run.init);
    let n = data.segments;
    let segments: Vec<SegmentScore> = (0..n)
        .map(|i| {
            let (mut sq, mut abs) = (0.0, 0.0);
            for k in run.score_start..run.end {
                let err = match baseline {
                    Baseline::GyroOnly => data.e[k * n + i] + c[i],
                    Baseline::AccelOnly => data.d[k * n + i] + data.e[k * n + i],
                    Baseline::Vqf => {
                        vqf.as_ref().expect("computed above")[i][k - run.init]
                            - data.inputs.segments[i].reference_deg[k]
                    }
                };
                if err.is_nan() {
                    continue; // a reference gap: not scored
                }
                sq += err * err;
                abs += err.abs();
            }
            let scored = data.referenced_samples(i, &run) as f64;
            SegmentScore {
                rmse_deg: (sq / scored).sqrt(),
                me_deg: abs / scored,
                accel_fraction: if baseline == Baseline::GyroOnly { 0.0 } else { 1.0 },
                scored_fraction: scored / run.scored_len() as f64,
            }
        })
        .collect();
    Evaluation::from_segments(segments, if baseline == Baseline::GyroOnly { 0.0 } else { 1.0 })
}

fn to_evaluation<const L: usize>(
    data: &PreparedInputs,
    kind: FilterKind,
    s: &LaneScores<L>,
    lane: usize,
) -> Evaluation {
    let n = s.scored as f64;
    let segments: Vec<SegmentScore> = (0..data.segments)
        .map(|i| {
            // RMSE and ME over the samples with a reference; accelerometer use over all steps.
            let scored = s.referenced[i] as f64;
            SegmentScore {
                rmse_deg: (s.sum_sq[i][lane] / scored).sqrt(),
                me_deg: s.sum_abs[i][lane] / scored,
                accel_fraction: s.accel_used[i][lane] / n,
                scored_fraction: scored / n,
            }
        })
        .collect();
    // Local and complementary filters are one filter per segment: their accelerometer use is
    // the mean over segments (as the paper reports it). The cooperative filters are one
    // filter: the fraction of steps whose update used any accelerometer.
    let accel = match kind {
        FilterKind::Local
        | FilterKind::LocalRts
        | FilterKind::Complementary
        | FilterKind::ComplementaryPi
        | FilterKind::Soft
        | FilterKind::SoftRts
        | FilterKind::LpLocal
        | FilterKind::LpLocalRts => segments.iter().map(|x| x.accel_fraction).sum::<f64>() / segments.len() as f64,
        FilterKind::Matricial | FilterKind::MatricialRts | FilterKind::Markovian | FilterKind::MarkovianRts => {
            s.any_used[lane] / n
        }
    };
    Evaluation::from_segments(segments, accel)
}

/// Kernel parameters of one batch.
enum BatchLanes<const L: usize> {
    /// Local or Matricial (`joint`), filtered or RTS-smoothed (`smooth`).
    Gated { joint: bool, smooth: bool, lanes: GatedLanes<L> },
    /// Markovian, filtered or RTS-smoothed (`smooth`).
    Markovian { smooth: bool, lanes: MarkovianLanes<L> },
    /// Both complementary filters (κ-only: kᵢ = 0).
    Complementary(complementary_pi::ComplementaryPiLanes<L>),
    /// `soft`, filtered or RTS-smoothed.
    Soft { smooth: bool, lanes: soft::SoftLanes<L> },
    /// `lp-local`, filtered or RTS-smoothed.
    Lp { smooth: bool, lanes: lp_local::LpLanes<L> },
}

fn build_lanes<const L: usize>(data: &PreparedInputs, params: &[&FilterParams], conv: &Conventions) -> BatchLanes<L> {
    assert!(!params.is_empty() && params.len() <= L, "a batch holds 1..={L} parameter vectors");
    let kind = params[0].kind();
    assert!(params.iter().all(|p| p.kind() == kind), "a batch holds one filter kind");
    let n = data.segments;
    let t = data.dt;
    // Pad the batch by repeating its last vector; padded lanes are computed and ignored.
    let lane = |l: usize| params[l.min(params.len() - 1)];
    let per_segment = |f: &dyn Fn(&FilterParams, usize) -> f64| -> Vec<[f64; L]> {
        (0..n).map(|i| std::array::from_fn(|l| f(lane(l), i))).collect()
    };
    let p_theta: [f64; L] = std::array::from_fn(|l| lane(l).p_theta().unwrap_or(conv.p0.p_theta));
    let p_b = [conv.p0.p_b; L];
    let gated_model = |p: &FilterParams, i: usize| -> (SegmentModel, f64) {
        match p {
            FilterParams::Local { segments, .. }
            | FilterParams::Matricial { segments, .. }
            | FilterParams::LocalRts { segments, .. }
            | FilterParams::MatricialRts { segments, .. } => (segments[i].model, segments[i].zeta),
            FilterParams::LpLocal { segments, .. } | FilterParams::LpLocalRts { segments, .. } => {
                (segments[i].model, segments[i].zeta)
            }
            FilterParams::Soft { segments, .. } | FilterParams::SoftRts { segments, .. } => {
                (segments[i].model, f64::INFINITY)
            }
            _ => unreachable!("checked: one kind per batch"),
        }
    };
    // The discretised two-state model (and gate) of every segment.
    let two_state = || -> Vec<kernels::GatedSegmentLanes<L>> {
        (0..n)
            .map(|i| {
                let lane_of = |f: &dyn Fn(SegmentModel, f64) -> f64| -> [f64; L] {
                    std::array::from_fn(|l| {
                        let (m, z) = gated_model(lane(l), i);
                        f(m, z)
                    })
                };
                kernels::GatedSegmentLanes {
                    qg: lane_of(&|m, _| t * m.sigma2_g),
                    qb: lane_of(&|m, _| t * m.sigma2_bg),
                    a: lane_of(&|m, _| 1.0 - t / m.tau_g),
                    r: lane_of(&|m, _| m.sigma2_a),
                    zeta: lane_of(&|_, z| z),
                }
            })
            .collect()
    };
    match kind {
        FilterKind::Local | FilterKind::Matricial | FilterKind::LocalRts | FilterKind::MatricialRts => {
            BatchLanes::Gated {
                joint: matches!(kind, FilterKind::Matricial | FilterKind::MatricialRts),
                smooth: matches!(kind, FilterKind::LocalRts | FilterKind::MatricialRts),
                lanes: GatedLanes { segments: two_state(), p_theta, p_b },
            }
        }
        FilterKind::Markovian | FilterKind::MarkovianRts => {
            fn parts(p: &FilterParams) -> (&[SegmentModel], &[f64], f64) {
                match p {
                    FilterParams::Markovian { segments, sigma2_e, zeta, .. }
                    | FilterParams::MarkovianRts { segments, sigma2_e, zeta, .. } => (segments, sigma2_e, *zeta),
                    _ => unreachable!("checked: one kind per batch"),
                }
            }
            let parts: Vec<_> = (0..L).map(|l| parts(lane(l))).collect();
            let model = |l: usize, i: usize| parts[l].0[i];
            let per_segment = |f: &dyn Fn(SegmentModel) -> f64| -> Vec<[f64; L]> {
                (0..n).map(|i| std::array::from_fn(|l| f(model(l, i)))).collect()
            };
            BatchLanes::Markovian {
                smooth: kind == FilterKind::MarkovianRts,
                lanes: MarkovianLanes {
                    qg: per_segment(&|m| t * m.sigma2_g),
                    qb: per_segment(&|m| t * m.sigma2_bg),
                    a: per_segment(&|m| 1.0 - t / m.tau_g),
                    r: per_segment(&|m| m.sigma2_a),
                    re: (0..data.joints).map(|j| std::array::from_fn(|l| parts[l].1[j])).collect(),
                    zeta: std::array::from_fn(|l| parts[l].2),
                    p_theta,
                    p_b,
                },
            }
        }
        FilterKind::Complementary => {
            let seg = |p: &FilterParams, i: usize| match p {
                FilterParams::Complementary { segments } => segments[i],
                _ => unreachable!("checked: one kind per batch"),
            };
            // The κ-only filter is the PI filter without its integral term.
            BatchLanes::Complementary(complementary_pi::ComplementaryPiLanes {
                kappa: per_segment(&|p, i| seg(p, i).kappa),
                ki_t: vec![[0.0; L]; n],
                zeta: per_segment(&|p, i| seg(p, i).zeta),
            })
        }
        FilterKind::ComplementaryPi => {
            let seg = |p: &FilterParams, i: usize| match p {
                FilterParams::ComplementaryPi { segments } => segments[i],
                _ => unreachable!("checked: one kind per batch"),
            };
            BatchLanes::Complementary(complementary_pi::ComplementaryPiLanes {
                kappa: per_segment(&|p, i| seg(p, i).kappa),
                ki_t: per_segment(&|p, i| seg(p, i).ki * t),
                zeta: per_segment(&|p, i| seg(p, i).zeta),
            })
        }
        FilterKind::Soft | FilterKind::SoftRts => {
            let seg = |p: &FilterParams, i: usize| match p {
                FilterParams::Soft { segments, .. } | FilterParams::SoftRts { segments, .. } => segments[i],
                _ => unreachable!("checked: one kind per batch"),
            };
            BatchLanes::Soft {
                smooth: kind == FilterKind::SoftRts,
                lanes: soft::SoftLanes {
                    segments: two_state(),
                    inv_rho0_sq: per_segment(&|p, i| 1.0 / (seg(p, i).rho0 * seg(p, i).rho0)),
                    inv_omega0_sq: per_segment(&|p, i| 1.0 / (seg(p, i).omega0 * seg(p, i).omega0)),
                    p_theta,
                    p_b,
                },
            }
        }
        FilterKind::LpLocal | FilterKind::LpLocalRts => {
            let seg = |p: &FilterParams, i: usize| match p {
                FilterParams::LpLocal { segments, .. } | FilterParams::LpLocalRts { segments, .. } => segments[i],
                _ => unreachable!("checked: one kind per batch"),
            };
            BatchLanes::Lp {
                smooth: kind == FilterKind::LpLocalRts,
                lanes: lp_local::LpLanes {
                    segments: two_state(),
                    lp: (0..n)
                        .map(|i| lp_local::LowPassLanes::new(std::array::from_fn(|l| seg(lane(l), i).tau_lp), t))
                        .collect(),
                    r_lp: per_segment(&|p, i| seg(p, i).sigma2_lp),
                    p_theta,
                    p_b,
                },
            }
        }
    }
}

/// Run a batch; `V` is the eight-lane vector type of the instruction set in use (the Local,
/// Matricial and complementary kernels vectorise on their own and ignore it).
#[inline(always)]
fn run_kernel<const L: usize, V: simd::Lanes8>(
    data: &PreparedInputs,
    lanes: &BatchLanes<L>,
    conv: &Conventions,
    run: Run,
    trace: Option<&mut TraceBuffer>,
) -> LaneScores<L> {
    match lanes {
        BatchLanes::Gated { joint: false, smooth: false, lanes } => {
            kernels::gated::<L, false>(data, lanes, conv.unreliable, run, trace)
        }
        BatchLanes::Gated { joint: true, smooth: false, lanes } => {
            kernels::gated::<L, true>(data, lanes, conv.unreliable, run, trace)
        }
        BatchLanes::Gated { joint: false, smooth: true, lanes } => {
            rts::smoothed(data, &lanes.segments, run, trace, |c, rec| {
                kernels::gated_forward::<L, false, _>(data, lanes, conv.unreliable, run, c, rec)
            })
        }
        BatchLanes::Gated { joint: true, smooth: true, lanes } => {
            rts::smoothed(data, &lanes.segments, run, trace, |c, rec| {
                kernels::gated_forward::<L, true, _>(data, lanes, conv.unreliable, run, c, rec)
            })
        }
        BatchLanes::Markovian { smooth: false, lanes } => {
            kernels::markovian::<V, L, false>(data, lanes, conv.unreliable, run, trace)
        }
        BatchLanes::Markovian { smooth: true, lanes } => {
            kernels::markovian::<V, L, true>(data, lanes, conv.unreliable, run, trace)
        }
        BatchLanes::Complementary(lanes) => complementary_pi::complementary_pi::<L>(data, lanes, run, trace),
        BatchLanes::Soft { smooth: false, lanes } => soft::soft::<L>(data, lanes, run, trace),
        BatchLanes::Soft { smooth: true, lanes } => {
            rts::smoothed(data, &lanes.segments, run, trace, |c, rec| soft::soft_forward(data, lanes, run, c, rec))
        }
        BatchLanes::Lp { smooth: false, lanes } => lp_local::lp_local::<L>(data, lanes, run, trace),
        BatchLanes::Lp { smooth: true, lanes } => {
            rts::smoothed(data, &lanes.segments, run, trace, |c, rec| lp_local::lp_forward(data, lanes, run, c, rec))
        }
    }
}

/// The instruction set the kernels are compiled for at run time. Results do not depend on
/// it: Rust never fuses multiply-adds or approximates divisions on its own, so every lane
/// performs the same IEEE operations on any of them (tested).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    Baseline,
    Avx2,
    Avx512,
}

/// The instruction set in use: the best the CPU has, unless `KFTUNE_SIMD=baseline|avx2`
/// asks for less.
pub fn isa() -> Isa {
    static ISA: OnceLock<Isa> = OnceLock::new();
    *ISA.get_or_init(|| {
        let wanted = std::env::var("KFTUNE_SIMD").unwrap_or_default();
        #[cfg(target_arch = "x86_64")]
        {
            let avx512 = std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx512dq")
                && std::arch::is_x86_feature_detected!("avx512vl");
            let avx2 = std::arch::is_x86_feature_detected!("avx2");
            match wanted.as_str() {
                "baseline" => Isa::Baseline,
                "avx2" if avx2 => Isa::Avx2,
                _ if avx512 => Isa::Avx512,
                _ if avx2 => Isa::Avx2,
                _ => Isa::Baseline,
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let _ = wanted;
            Isa::Baseline
        }
    })
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,avx2")]
fn run_avx512<const L: usize>(
    data: &PreparedInputs,
    lanes: &BatchLanes<L>,
    conv: &Conventions,
    run: Run,
    trace: Option<&mut TraceBuffer>,
) -> LaneScores<L> {
    run_kernel::<L, simd::Avx512x8>(data, lanes, conv, run, trace)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn run_avx2<const L: usize>(
    data: &PreparedInputs,
    lanes: &BatchLanes<L>,
    conv: &Conventions,
    run: Run,
    trace: Option<&mut TraceBuffer>,
) -> LaneScores<L> {
    run_kernel::<L, simd::Avx2x8>(data, lanes, conv, run, trace)
}

fn run_with_isa<const L: usize>(
    isa: Isa,
    data: &PreparedInputs,
    lanes: &BatchLanes<L>,
    conv: &Conventions,
    run: Run,
    trace: Option<&mut TraceBuffer>,
) -> LaneScores<L> {
    match isa {
        // SAFETY: `isa()` only reports an instruction set the CPU was detected to support.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { run_avx512(data, lanes, conv, run, trace) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { run_avx2(data, lanes, conv, run, trace) },
        _ => run_kernel::<L, simd::Portable8>(data, lanes, conv, run, trace),
    }
}

/// Runs on the widest instruction set the CPU has (results do not depend on it).
fn run_lanes<const L: usize>(
    data: &PreparedInputs,
    params: &[&FilterParams],
    conv: &Conventions,
    run: Run,
    trace: Option<&mut TraceBuffer>,
) -> LaneScores<L> {
    let lanes = build_lanes::<L>(data, params, conv);
    run_with_isa(isa(), data, &lanes, conv, run, trace)
}

/// [`evaluate_many`] on a chosen instruction set (for tests and benchmarks); `None` when the
/// CPU lacks it.
pub fn evaluate_many_with(
    isa: Isa,
    data: &PreparedInputs,
    params: &[FilterParams],
    conv: &Conventions,
    run: Run,
) -> Option<Vec<Evaluation>> {
    #[cfg(target_arch = "x86_64")]
    {
        let ok = match isa {
            Isa::Baseline => true,
            Isa::Avx2 => std::arch::is_x86_feature_detected!("avx2"),
            Isa::Avx512 => {
                std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("avx512dq")
                    && std::arch::is_x86_feature_detected!("avx512vl")
            }
        };
        if !ok {
            return None;
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    if isa != Isa::Baseline {
        return None;
    }
    let mut out = Vec::with_capacity(params.len());
    for chunk in params.chunks(LANES) {
        let refs: Vec<&FilterParams> = chunk.iter().collect();
        let lanes = build_lanes::<LANES>(data, &refs, conv);
        let scores = run_with_isa(isa, data, &lanes, conv, run, None);
        for (lane, p) in chunk.iter().enumerate() {
            out.push(to_evaluation(data, p.kind(), &scores, lane));
        }
    }
    Some(out)
}
