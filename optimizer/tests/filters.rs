//! The filters against independent checks: the dense textbook reference, the Matricial =
//! Local equivalence, the DARE, the Markovian coupling, covariance health, and bit-identical
//! batching across lanes and instruction sets.

#![allow(clippy::needless_range_loop)]

mod common;
#[path = "common/studies.rs"]
mod studies;

use nalgebra::{DMatrix, DVector};
use optimizer::filters::dense::{self, DenseKalman};
use optimizer::filters::{
    Baseline, ComplementaryPiSegment, ComplementarySegment, Conventions, FilterKind, FilterParams, GatedSegmentModel,
    Isa, LpSegmentModel, PreparedInputs, Run, SegmentModel, SoftSegmentModel, Unreliable, evaluate, evaluate_baseline,
    evaluate_many, evaluate_many_with, trace,
};
use optimizer::inputs::FilterInputs;
use optimizer::numeric::SeededRng;

fn log_uniform(rng: &mut SeededRng, lo: f64, hi: f64) -> f64 {
    10f64.powf(rng.uniform_in(lo.log10(), hi.log10()))
}

fn random_model(rng: &mut SeededRng) -> SegmentModel {
    SegmentModel {
        sigma2_g: log_uniform(rng, 1e-3, 10.0),
        sigma2_bg: log_uniform(rng, 1e-5, 1.0),
        tau_g: log_uniform(rng, 0.5, 500.0),
        sigma2_a: log_uniform(rng, 0.01, 100.0),
    }
}

/// Random parameters of `kind`, with ζ spread so that gating is sometimes on, sometimes off.
fn random_params(kind: FilterKind, rng: &mut SeededRng, inputs: &FilterInputs) -> FilterParams {
    let n = inputs.segments.len();
    let gated = |rng: &mut SeededRng| GatedSegmentModel { model: random_model(rng), zeta: log_uniform(rng, 0.01, 3.0) };
    match kind {
        FilterKind::Local => FilterParams::Local { segments: (0..n).map(|_| gated(rng)).collect(), p_theta: None },
        FilterKind::Matricial => {
            FilterParams::Matricial { segments: (0..n).map(|_| gated(rng)).collect(), p_theta: None }
        }
        FilterKind::Markovian | FilterKind::MarkovianRts => {
            let segments = (0..n).map(|_| random_model(rng)).collect();
            let sigma2_e = (0..inputs.joints.len()).map(|_| log_uniform(rng, 0.01, 10.0)).collect();
            let zeta = log_uniform(rng, 0.01, 3.0);
            if kind == FilterKind::Markovian {
                FilterParams::Markovian { segments, sigma2_e, zeta, p_theta: None }
            } else {
                FilterParams::MarkovianRts { segments, sigma2_e, zeta, p_theta: None }
            }
        }
        FilterKind::Complementary => FilterParams::Complementary {
            segments: (0..n)
                .map(|_| ComplementarySegment { kappa: rng.uniform_in(0.001, 1.0), zeta: log_uniform(rng, 0.01, 3.0) })
                .collect(),
        },
        FilterKind::LocalRts => {
            FilterParams::LocalRts { segments: (0..n).map(|_| gated(rng)).collect(), p_theta: None }
        }
        FilterKind::MatricialRts => {
            FilterParams::MatricialRts { segments: (0..n).map(|_| gated(rng)).collect(), p_theta: None }
        }
        FilterKind::Soft | FilterKind::SoftRts => {
            let segments = (0..n)
                .map(|_| SoftSegmentModel {
                    model: random_model(rng),
                    rho0: log_uniform(rng, 0.01, 10.0),
                    omega0: log_uniform(rng, 1.0, 1000.0),
                })
                .collect();
            if kind == FilterKind::Soft {
                FilterParams::Soft { segments, p_theta: None }
            } else {
                FilterParams::SoftRts { segments, p_theta: None }
            }
        }
        FilterKind::LpLocal | FilterKind::LpLocalRts => {
            let segments = (0..n)
                .map(|_| LpSegmentModel {
                    model: random_model(rng),
                    zeta: log_uniform(rng, 0.01, 3.0),
                    tau_lp: log_uniform(rng, 0.1, 10.0),
                    sigma2_lp: log_uniform(rng, 0.01, 100.0),
                })
                .collect();
            if kind == FilterKind::LpLocal {
                FilterParams::LpLocal { segments, p_theta: None }
            } else {
                FilterParams::LpLocalRts { segments, p_theta: None }
            }
        }
        FilterKind::ComplementaryPi => FilterParams::ComplementaryPi {
            segments: (0..n)
                .map(|_| ComplementaryPiSegment {
                    kappa: rng.uniform_in(0.001, 1.0),
                    ki: log_uniform(rng, 1e-4, 10.0),
                    zeta: log_uniform(rng, 0.01, 3.0),
                })
                .collect(),
        },
    }
}

fn max_abs_diff(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    a.iter().zip(b).flat_map(|(x, y)| x.iter().zip(y).map(|(p, q)| (p - q).abs())).fold(0.0, f64::max)
}

#[test]
fn fast_kernels_match_the_dense_reference_on_random_parameters() {
    let inputs = common::synthetic_inputs(11, 4, 1300);
    let data = PreparedInputs::new(inputs.clone());
    let mut rng = SeededRng::new(5, 0);
    for unreliable in [Unreliable::Skip, Unreliable::Zero] {
        let conv = Conventions { unreliable, ..Conventions::default() };
        for kind in FilterKind::KALMAN {
            for trial in 0..12 {
                let params = random_params(kind, &mut rng, &inputs);
                let (init, end) = (50 + 37 * trial, 50 + 37 * trial + 750);
                let fast = trace(&data, &params, &conv, Run::cold(init, end));
                let slow = dense::run(&inputs, &params, &conv, init, end, false);
                let diff = max_abs_diff(&fast.estimate_deg, &slow.estimate_deg);
                assert!(diff < 1e-9, "{kind} {unreliable:?} trial {trial}: max |fast − dense| = {diff:e}");
                assert_eq!(
                    fast.accel_mask, slow.accel_mask,
                    "{kind} {unreliable:?} trial {trial}: update flags differ"
                );
            }
        }
    }
}

#[test]
fn matricial_is_four_local_filters_under_the_joint_gating_rule() {
    let inputs = common::synthetic_inputs(3, 4, 900);
    let mut rng = SeededRng::new(8, 0);
    let conv = Conventions::default();
    for _ in 0..5 {
        let FilterParams::Matricial { segments, .. } = random_params(FilterKind::Matricial, &mut rng, &inputs) else {
            unreachable!()
        };
        let matricial = dense::run(
            &inputs,
            &FilterParams::Matricial { segments: segments.clone(), p_theta: None },
            &conv,
            10,
            900,
            true,
        );
        // Four independent 2-state dense filters fed the Matricial filter's gating decisions.
        let models: Vec<SegmentModel> = segments.iter().map(|s| s.model).collect();
        for i in 0..4 {
            let mut kf = DenseKalman::for_segments(&[models[i]], inputs.dt, conv.p0.p_theta, conv.p0.p_b);
            let theta_g = inputs.gyro_angle_deg(i, 10, 900);
            for (step, k) in (10..900).enumerate() {
                if k > 10 {
                    kf.predict();
                    if matricial.accel_mask[step] & (1 << i) != 0 {
                        let z = inputs.segments[i].accel_angle_deg[k] - theta_g[step];
                        kf.update(
                            &DMatrix::from_row_slice(1, 2, &[1.0, 0.0]),
                            &DVector::from_element(1, z),
                            &DVector::from_element(1, models[i].sigma2_a),
                        );
                    }
                }
                let est = theta_g[step] + kf.x[0];
                assert!((est - matricial.estimate_deg[i][step]).abs() < 1e-9, "segment {i} step {step}");
            }
        }
        // Its covariance stays block-diagonal.
        for p in &matricial.covariances {
            for r in 0..8 {
                for c in 0..8 {
                    if r / 2 != c / 2 {
                        assert_eq!(p[(r, c)], 0.0);
                    }
                }
            }
        }
        // And an update happens only with at least two reliable IMUs.
        assert!(matricial.accel_mask.iter().all(|m| *m == 0 || m.count_ones() >= 2));
    }
}

/// The stabilising solution of the filtering DARE P = F P Fᵀ − F P Hᵀ (H P Hᵀ + R)⁻¹ H P Fᵀ + Q
/// by the structure-preserving doubling algorithm (independent of the filter's recursion).
fn dare_doubling(f: &DMatrix<f64>, h: &DMatrix<f64>, q: &DMatrix<f64>, r: f64) -> DMatrix<f64> {
    let m = f.nrows();
    let mut a = f.transpose();
    let mut g = h.transpose() * h / r;
    let mut x = q.clone();
    for _ in 0..60 {
        let w = (DMatrix::identity(m, m) + &g * &x).try_inverse().unwrap();
        let a_next = &a * &w * &a;
        let g_next = &g + &a * &w * &g * a.transpose();
        let x_next = &x + a.transpose() * &x * &w * &a;
        a = a_next;
        g = g_next;
        x = x_next;
    }
    x
}

#[test]
fn local_gain_converges_to_the_dare_solution_when_every_step_updates() {
    let inputs = common::synthetic_inputs(2, 1, 30000);
    let model = SegmentModel { sigma2_g: 0.05, sigma2_bg: 0.002, tau_g: 40.0, sigma2_a: 2.0 };
    let params = FilterParams::Local { segments: vec![GatedSegmentModel { model, zeta: 1e9 }], p_theta: None };
    let conv = Conventions::default();
    let run = dense::run(&inputs, &params, &conv, 0, 30000, true);
    assert!(run.accel_mask[1..].iter().all(|&m| m == 1));
    let dt = inputs.dt;
    let kf = DenseKalman::for_segments(&[model], dt, conv.p0.p_theta, conv.p0.p_b);
    let h = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
    let p_prior = dare_doubling(&kf.f, &h, &kf.gqg, model.sigma2_a);
    let s = p_prior[(0, 0)] + model.sigma2_a;
    let gain = [p_prior[(0, 0)] / s, p_prior[(1, 0)] / s];
    // The filter's a-posteriori P after the last update, predicted once, is the a-priori
    // P of the DARE.
    let last = run.covariances.last().unwrap();
    let prior = &kf.f * last * kf.f.transpose() + &kf.gqg;
    let s_f = prior[(0, 0)] + model.sigma2_a;
    let gain_f = [prior[(0, 0)] / s_f, prior[(1, 0)] / s_f];
    for i in 0..2 {
        assert!(
            (gain[i] - gain_f[i]).abs() < 1e-10 * gain[i].abs().max(1e-12),
            "gain {i}: DARE {} vs filter {}",
            gain[i],
            gain_f[i]
        );
    }
    // The fast kernel reaches the same steady state (its estimates equal the dense ones).
    let data = PreparedInputs::new(inputs.clone());
    let fast = trace(&data, &params, &conv, Run::cold(0, 30000));
    assert!(max_abs_diff(&fast.estimate_deg, &run.estimate_deg) < 1e-9);
}

#[test]
fn markovian_one_reliable_imu_plus_joints_corrects_every_segment() {
    // Every gyro has a 1.5 deg/s bias; only segment 2's accelerometer is ever reliable.
    let mut inputs = common::synthetic_inputs(21, 4, 1500);
    for (i, s) in inputs.segments.iter_mut().enumerate() {
        let truth: Vec<f64> = s.reference_deg.clone();
        let rate: Vec<f64> = s.rate_deg_s.iter().map(|w| w + 1.5).collect();
        s.integrated_deg = optimizer::inputs::integrate_trapezoidal(&rate, inputs.dt);
        s.rate_deg_s = rate;
        s.reliability = vec![if i == 2 { 0.01 } else { 5.0 }; truth.len()];
        if i == 2 {
            s.accel_angle_deg = truth;
        }
    }
    let data = PreparedInputs::new(inputs.clone());
    let model = SegmentModel { sigma2_g: 0.05, sigma2_bg: 0.01, tau_g: 100.0, sigma2_a: 0.5 };
    let markovian =
        FilterParams::Markovian { segments: vec![model; 4], sigma2_e: vec![0.1; 3], zeta: 0.5, p_theta: None };
    let local = FilterParams::Local { segments: vec![GatedSegmentModel { model, zeta: 0.5 }; 4], p_theta: None };
    let conv = Conventions::default();
    let run = Run { init: 0, score_start: 500, end: 1500 };
    let gyro = evaluate_baseline(&data, Baseline::GyroOnly, run);
    let mk = evaluate(&data, &markovian, &conv, run);
    let lo = evaluate(&data, &local, &conv, run);
    for i in 0..4 {
        assert!(gyro.segments[i].rmse_deg > 10.0, "the bias drifts every gyro angle");
        assert!(mk.segments[i].rmse_deg < 1.0, "segment {i}: Markovian {} deg", mk.segments[i].rmse_deg);
        if i != 2 {
            assert!(lo.segments[i].rmse_deg > 10.0, "Local cannot correct segment {i} without its accelerometer");
        }
    }
    // The accelerometer used is always segment 2's.
    assert!((mk.segments[2].accel_fraction - 1.0).abs() < 1e-12);
}

#[test]
fn covariance_stays_symmetric_positive_definite_over_long_runs() {
    let inputs = common::synthetic_inputs(4, 4, 20000);
    let mut rng = SeededRng::new(13, 0);
    let conv = Conventions::default();
    for kind in FilterKind::KALMAN {
        let params = random_params(kind, &mut rng, &inputs);
        let run = dense::run(&inputs, &params, &conv, 0, 20000, true);
        for (k, p) in run.covariances.iter().enumerate().step_by(97) {
            let asym = (p - p.transpose()).abs().max();
            assert!(asym <= 1e-12 * p.abs().max(), "{kind} step {k}: asymmetry {asym:e}");
            assert!(p.clone().cholesky().is_some(), "{kind} step {k}: P not positive definite");
        }
        // The fast kernel follows the reference over the whole run.
        let data = PreparedInputs::new(inputs.clone());
        let fast = trace(&data, &params, &conv, Run::cold(0, 20000));
        assert!(max_abs_diff(&fast.estimate_deg, &run.estimate_deg) < 1e-8, "{kind}");
    }
}

/// The Markovian filter at the corners of its default search space (σ²g at 1e-7 or 1e6 per
/// segment, σ²e at 1e-5 or 1e2 per joint, the other variances at their extremes too): the
/// fast kernel still follows the dense reference and P stays positive definite, so the wide
/// σ²g range is safe to search.
#[test]
fn markovian_at_the_corners_of_its_bounds_follows_the_dense_reference() {
    let bounds = optimizer::ga::space::Bounds::default();
    let inputs = common::synthetic_inputs(21, 4, 3000);
    let data = PreparedInputs::new(inputs.clone());
    let conv = Conventions::default();
    let pick = |(lo, hi): (f64, f64), bit: bool| if bit { hi } else { lo };
    for corner in 0u32..16 {
        let bit = |k: u32| (corner >> (k % 4)) & 1 == 1;
        let segments = (0..4)
            .map(|i| SegmentModel {
                sigma2_g: pick(bounds.markovian_sigma2_g, bit(i)),
                sigma2_bg: pick(bounds.sigma2_bg, bit(i + 1)),
                tau_g: pick((0.05, bounds.tau_g.1), bit(i + 2)),
                sigma2_a: pick(bounds.sigma2_a, bit(i + 3)),
            })
            .collect();
        let sigma2_e = (0..inputs.joints.len()).map(|j| pick(bounds.sigma2_e, bit(j as u32 + 1))).collect();
        let params = FilterParams::Markovian { segments, sigma2_e, zeta: 2.0, p_theta: None };
        let reference = dense::run(&inputs, &params, &conv, 0, 3000, true);
        for (k, p) in reference.covariances.iter().enumerate().step_by(53) {
            assert!(p.clone().cholesky().is_some(), "corner {corner:04b} step {k}: P not positive definite");
        }
        let fast = trace(&data, &params, &conv, Run::cold(0, 3000));
        let diff = max_abs_diff(&fast.estimate_deg, &reference.estimate_deg);
        // In the interior the two agree to 1e-9 (above). Here P spans about fourteen decades
        // (σ²g·T ≈ 2e4 deg² beside 1e-9), so the two orders of floating-point operations
        // part by up to ~2e-5° (measured); an error in the algebra would show in degrees.
        assert!(diff < 1e-4, "corner {corner:04b}: max |fast − dense| = {diff:e}");
        assert!(fast.evaluation.segments.iter().all(|s| s.rmse_deg.is_finite()), "corner {corner:04b}");
    }
}

#[test]
fn batches_are_bit_identical_to_single_runs_on_every_instruction_set() {
    let inputs = common::synthetic_inputs(9, 4, 1000);
    let data = PreparedInputs::new(inputs.clone());
    let mut rng = SeededRng::new(17, 0);
    for unreliable in [Unreliable::Skip, Unreliable::Zero] {
        let conv = Conventions { unreliable, ..Conventions::default() };
        for kind in FilterKind::ALL {
            let params: Vec<FilterParams> = (0..19).map(|_| random_params(kind, &mut rng, &inputs)).collect();
            let run = Run { init: 100, score_start: 150, end: 900 };
            let single: Vec<_> = params.iter().map(|p| evaluate(&data, p, &conv, run)).collect();
            assert_eq!(evaluate_many(&data, &params, &conv, run), single, "{kind}");
            for isa in [Isa::Baseline, Isa::Avx2, Isa::Avx512] {
                if let Some(batch) = evaluate_many_with(isa, &data, &params, &conv, run) {
                    assert_eq!(batch, single, "{kind} on {isa:?}");
                }
            }
        }
    }
}

#[test]
fn complementary_filter_matches_its_definition() {
    let inputs = common::synthetic_inputs(6, 3, 800);
    let data = PreparedInputs::new(inputs.clone());
    let segs = vec![
        ComplementarySegment { kappa: 0.05, zeta: 0.3 },
        ComplementarySegment { kappa: 0.2, zeta: 1.0 },
        ComplementarySegment { kappa: 1.0, zeta: 0.1 },
    ];
    let params = FilterParams::Complementary { segments: segs.clone() };
    let tr = trace(&data, &params, &Conventions::default(), Run::cold(20, 800));
    for (i, s) in segs.iter().enumerate() {
        // θ̂ follows the gyro increments and moves κ of the way to θa at reliable steps.
        let seg = &inputs.segments[i];
        let mut est = seg.accel_angle_deg[20];
        for (step, k) in (20..800).enumerate() {
            if k > 20 {
                est += seg.integrated_deg[k] - seg.integrated_deg[k - 1];
                if seg.reliability[k] <= s.zeta {
                    est += s.kappa * (seg.accel_angle_deg[k] - est);
                }
            }
            assert!((est - tr.estimate_deg[i][step]).abs() < 1e-9);
        }
    }
}

#[test]
fn pi_complementary_filter_matches_its_definition() {
    let inputs = common::synthetic_inputs(6, 3, 800);
    let data = PreparedInputs::new(inputs.clone());
    let segs = vec![
        ComplementaryPiSegment { kappa: 0.05, ki: 0.5, zeta: 0.3 },
        ComplementaryPiSegment { kappa: 0.2, ki: 5.0, zeta: 1.0 },
        ComplementaryPiSegment { kappa: 1.0, ki: 0.01, zeta: 0.1 },
    ];
    let params = FilterParams::ComplementaryPi { segments: segs.clone() };
    let tr = trace(&data, &params, &Conventions::default(), Run::cold(20, 800));
    let t = inputs.dt;
    for (i, s) in segs.iter().enumerate() {
        // θ̂ follows the bias-corrected gyro increments; a reliable step moves it κ of the way
        // to θa and the bias estimate by −kᵢ·T times the same difference.
        let seg = &inputs.segments[i];
        let (mut est, mut bias) = (seg.accel_angle_deg[20], 0.0);
        for (step, k) in (20..800).enumerate() {
            if k > 20 {
                est += seg.integrated_deg[k] - seg.integrated_deg[k - 1] - t * bias;
                if seg.reliability[k] <= s.zeta {
                    let e = seg.accel_angle_deg[k] - est;
                    est += s.kappa * e;
                    bias -= s.ki * t * e;
                }
            }
            assert!((est - tr.estimate_deg[i][step]).abs() < 1e-9, "segment {i} step {step}");
        }
    }
}

#[test]
fn pi_complementary_filter_without_integral_gain_is_the_kappa_only_filter() {
    let inputs = common::synthetic_inputs(8, 3, 700);
    let data = PreparedInputs::new(inputs);
    let mut rng = SeededRng::new(5, 0);
    for _ in 0..5 {
        let segs: Vec<ComplementarySegment> = (0..3)
            .map(|_| ComplementarySegment { kappa: rng.uniform_in(0.001, 1.0), zeta: log_uniform(&mut rng, 0.01, 3.0) })
            .collect();
        // kᵢ so small that T·b̂ vanishes against Δ in f64.
        let pi = FilterParams::ComplementaryPi {
            segments: segs
                .iter()
                .map(|s| ComplementaryPiSegment { kappa: s.kappa, ki: 1e-300, zeta: s.zeta })
                .collect(),
        };
        let run = Run { init: 30, score_start: 100, end: 700 };
        let conv = Conventions::default();
        assert_eq!(
            evaluate(&data, &pi, &conv, run),
            evaluate(&data, &FilterParams::Complementary { segments: segs }, &conv, run)
        );
    }
}

/// The κ-only filter runs in the PI kernel with kᵢ = 0; this is the κ-only recursion written
/// out on the prepared arrays (`Δ ← Δ + m·κ·(z − Δ)`, the arithmetic of the kernel it
/// replaced), which must give the same RMSE and ME to the last bit.
#[test]
fn kappa_only_filter_is_the_pi_kernel_at_zero_integral_gain_bit_for_bit() {
    let inputs = common::synthetic_inputs(19, 4, 900);
    let data = PreparedInputs::new(inputs);
    let mut rng = SeededRng::new(41, 0);
    let n = data.segments;
    for _ in 0..6 {
        let segs: Vec<ComplementarySegment> = (0..n)
            .map(|_| ComplementarySegment { kappa: rng.uniform_in(0.001, 1.0), zeta: log_uniform(&mut rng, 0.01, 3.0) })
            .collect();
        let run = Run { init: 40, score_start: 90, end: 900 };
        let got =
            evaluate(&data, &FilterParams::Complementary { segments: segs.clone() }, &Conventions::default(), run);
        let c = data.gyro_offsets(run.init);
        for (i, s) in segs.iter().enumerate() {
            let (mut delta, mut sq, mut abs) = (0.0f64, 0.0f64, 0.0f64);
            for k in run.init..run.end {
                let m = if k > run.init && data.rho[k * n + i] <= s.zeta { 1.0 } else { 0.0 };
                delta += m * s.kappa * (data.d[k * n + i] - c[i] - delta);
                if k >= run.score_start {
                    let err = data.e[k * n + i] + c[i] + delta;
                    sq += err * err;
                    abs += err.abs();
                }
            }
            let scored = run.scored_len() as f64;
            assert_eq!(got.segments[i].rmse_deg.to_bits(), (sq / scored).sqrt().to_bits(), "segment {i}");
            assert_eq!(got.segments[i].me_deg.to_bits(), (abs / scored).to_bits(), "segment {i}");
        }
    }
}

#[test]
fn pi_complementary_filter_learns_a_gyro_bias_the_kappa_only_filter_cannot() {
    let mut inputs = common::synthetic_inputs(12, 2, 6000);
    // A constant 1 °/s bias on every gyro: Ω drifts by T per sample.
    let dt = inputs.dt;
    for seg in &mut inputs.segments {
        for (k, w) in seg.integrated_deg.iter_mut().enumerate() {
            *w += 1.0 * dt * k as f64;
        }
    }
    let data = PreparedInputs::new(inputs);
    let run = Run { init: 0, score_start: 3000, end: 6000 };
    let conv = Conventions::default();
    let kappa = 0.01;
    let p = evaluate(
        &data,
        &FilterParams::ComplementaryPi { segments: vec![ComplementaryPiSegment { kappa, ki: 0.2, zeta: 100.0 }; 2] },
        &conv,
        run,
    );
    let k = evaluate(
        &data,
        &FilterParams::Complementary { segments: vec![ComplementarySegment { kappa, zeta: 100.0 }; 2] },
        &conv,
        run,
    );
    // The κ-only filter lags the drift by about bias·T/κ = 1 °/s · T / 0.01.
    assert!(p.mean_rmse_deg < 0.8 * k.mean_rmse_deg, "PI {} vs κ-only {}", p.mean_rmse_deg, k.mean_rmse_deg);
}

#[test]
fn soft_filter_matches_the_dense_reference_with_its_time_varying_r() {
    let inputs = common::synthetic_inputs(13, 3, 900);
    let data = PreparedInputs::new(inputs.clone());
    let mut rng = SeededRng::new(21, 0);
    let conv = Conventions::default();
    let h = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
    for _ in 0..4 {
        let params = random_params(FilterKind::Soft, &mut rng, &inputs);
        let FilterParams::Soft { segments, .. } = &params else { unreachable!("random Soft parameters") };
        let (init, end) = (40, 900);
        let tr = trace(&data, &params, &conv, Run::cold(init, end));
        for (i, s) in segments.iter().enumerate() {
            // The textbook filter, one segment, R = σ²a(1 + (ρ/ρ₀)² + (ω/ω₀)²) at every step.
            let mut kf = DenseKalman::for_segments(&[s.model], inputs.dt, conv.p0.p_theta, conv.p0.p_b);
            let theta_g = inputs.gyro_angle_deg(i, init, end);
            let seg = &inputs.segments[i];
            for k in init..end {
                if k > init {
                    kf.predict();
                    let r = s.model.sigma2_a
                        * (1.0 + (seg.reliability[k] / s.rho0).powi(2) + (seg.rate_deg_s[k] / s.omega0).powi(2));
                    let z = DVector::from_element(1, seg.accel_angle_deg[k] - theta_g[k - init]);
                    kf.update(&h, &z, &DVector::from_element(1, r));
                }
                let dense = theta_g[k - init] + kf.x[0];
                let fast = tr.estimate_deg[i][k - init];
                assert!((dense - fast).abs() < 1e-9, "segment {i} sample {k}: dense {dense}, kernel {fast}");
            }
        }
        // Every step after the first (a cold run scores its first sample, which has no update).
        let expected = (end - init - 1) as f64 / (end - init) as f64;
        assert!((tr.evaluation.accel_fraction - expected).abs() < 1e-12, "soft uses every accelerometer sample");
    }
}

#[test]
fn soft_filter_without_its_terms_is_the_ungated_local_filter() {
    let inputs = common::synthetic_inputs(14, 4, 800);
    let data = PreparedInputs::new(inputs);
    let mut rng = SeededRng::new(3, 0);
    let conv = Conventions::default();
    for _ in 0..4 {
        let models: Vec<SegmentModel> = (0..4).map(|_| random_model(&mut rng)).collect();
        let soft = FilterParams::Soft {
            segments: models.iter().map(|&model| SoftSegmentModel { model, rho0: 1e200, omega0: 1e200 }).collect(),
            p_theta: None,
        };
        let local = FilterParams::Local {
            segments: models.iter().map(|&model| GatedSegmentModel { model, zeta: f64::MAX }).collect(),
            p_theta: None,
        };
        let run = Run { init: 20, score_start: 100, end: 800 };
        let (a, b) = (evaluate(&data, &soft, &conv, run), evaluate(&data, &local, &conv, run));
        assert_eq!(
            a.segments.iter().map(|s| s.rmse_deg).collect::<Vec<_>>(),
            b.segments.iter().map(|s| s.rmse_deg).collect::<Vec<_>>()
        );
    }
}

/// The dense forward–backward reference of `local-rts` / `matricial-rts`: one textbook filter
/// on all 2n states (rows of the IMUs that pass the gate, for Matricial only when at least two
/// do), smoothed by [`dense::forward_backward`]'s RTS pass on full matrices. Returns θ̂ per
/// segment over `init..end`.
fn dense_rts(
    inputs: &FilterInputs,
    params: &FilterParams,
    conv: &Conventions,
    init: usize,
    end: usize,
) -> Vec<Vec<f64>> {
    let (segments, joint_rule) = match params {
        FilterParams::LocalRts { segments, .. } => (segments, false),
        FilterParams::MatricialRts { segments, .. } => (segments, true),
        _ => unreachable!("an RTS filter"),
    };
    let n = segments.len();
    let models: Vec<SegmentModel> = segments.iter().map(|s| s.model).collect();
    let kf = DenseKalman::for_segments(&models, inputs.dt, conv.p0.p_theta, conv.p0.p_b);
    let theta_g: Vec<Vec<f64>> = (0..n).map(|i| inputs.gyro_angle_deg(i, init, end)).collect();
    let xs = dense::forward_backward(kf, init, end, true, |k, kf| {
        let reliable: Vec<usize> = (0..n).filter(|&i| inputs.segments[i].reliability[k] <= segments[i].zeta).collect();
        let rows: Vec<usize> = if joint_rule && reliable.len() < 2 { vec![] } else { reliable };
        let mut h = DMatrix::zeros(rows.len(), 2 * n);
        let mut z = DVector::zeros(rows.len());
        let mut r = DVector::zeros(rows.len());
        for (row, &i) in rows.iter().enumerate() {
            h[(row, 2 * i)] = 1.0;
            z[row] = inputs.segments[i].accel_angle_deg[k] - theta_g[i][k - init];
            r[row] = models[i].sigma2_a;
        }
        kf.update(&h, &z, &r);
    });
    let len = end - init;
    (0..n).map(|i| (0..len).map(|j| theta_g[i][j] + xs[j][2 * i]).collect()).collect()
}

#[test]
fn rts_smoothers_match_the_dense_forward_backward_reference() {
    let inputs = common::synthetic_inputs(15, 4, 700);
    let data = PreparedInputs::new(inputs.clone());
    let mut rng = SeededRng::new(23, 0);
    let conv = Conventions::default();
    for kind in [FilterKind::LocalRts, FilterKind::MatricialRts] {
        for _ in 0..3 {
            let params = random_params(kind, &mut rng, &inputs);
            let (init, end) = (30, 700);
            let tr = trace(&data, &params, &conv, Run::cold(init, end));
            let reference = dense_rts(&inputs, &params, &conv, init, end);
            let diff = max_abs_diff(&tr.estimate_deg, &reference);
            assert!(diff < 1e-9, "{kind}: kernel and dense smoother differ by {diff:e}°");
        }
    }
}

/// The smoother of `causal`'s filter with the same parameter values (`local` → `local-rts`, …).
fn smoother_of(causal: FilterParams) -> FilterParams {
    match causal {
        FilterParams::Local { segments, p_theta } => FilterParams::LocalRts { segments, p_theta },
        FilterParams::Matricial { segments, p_theta } => FilterParams::MatricialRts { segments, p_theta },
        FilterParams::Markovian { segments, sigma2_e, zeta, p_theta } => {
            FilterParams::MarkovianRts { segments, sigma2_e, zeta, p_theta }
        }
        FilterParams::Soft { segments, p_theta } => FilterParams::SoftRts { segments, p_theta },
        FilterParams::LpLocal { segments, p_theta } => FilterParams::LpLocalRts { segments, p_theta },
        other => unreachable!("{} has no smoother", other.kind()),
    }
}

/// The causal filter of `smoother` with the same parameter values (the inverse of
/// [`smoother_of`]).
fn causal_of(smoother: FilterParams) -> FilterParams {
    match smoother {
        FilterParams::LocalRts { segments, p_theta } => FilterParams::Local { segments, p_theta },
        FilterParams::MatricialRts { segments, p_theta } => FilterParams::Matricial { segments, p_theta },
        FilterParams::MarkovianRts { segments, sigma2_e, zeta, p_theta } => {
            FilterParams::Markovian { segments, sigma2_e, zeta, p_theta }
        }
        FilterParams::SoftRts { segments, p_theta } => FilterParams::Soft { segments, p_theta },
        FilterParams::LpLocalRts { segments, p_theta } => FilterParams::LpLocal { segments, p_theta },
        other => unreachable!("{} is not a smoother", other.kind()),
    }
}

/// Smoothing also uses the accelerometer updates after each sample, so with the causal
/// filter's own parameters every smoother scores below it (random parameters on a long
/// synthetic run, scored after a warm-up), with the same accelerometer use (the forward pass
/// is the causal filter's).
#[test]
fn every_smoother_improves_on_the_causal_filter_it_smooths() {
    let conv = Conventions::default();
    let run = Run { init: 0, score_start: 500, end: 3000 };
    let mut covered = Vec::new();
    // (inputs seed, parameter seed, draws per filter, causal filters).
    for (inputs_seed, rng_seed, draws, kinds) in [
        (16, 29, 5, &[FilterKind::Local, FilterKind::Matricial][..]),
        (73, 79, 5, &[FilterKind::Markovian][..]),
        (43, 47, 4, &[FilterKind::Soft, FilterKind::LpLocal][..]),
    ] {
        let inputs = common::synthetic_inputs(inputs_seed, 4, 3000);
        let data = PreparedInputs::new(inputs.clone());
        let mut rng = SeededRng::new(rng_seed, 0);
        for &kind in kinds {
            for _ in 0..draws {
                let causal = random_params(kind, &mut rng, &inputs);
                let smoother = smoother_of(causal.clone());
                let (c, s) = (evaluate(&data, &causal, &conv, run), evaluate(&data, &smoother, &conv, run));
                assert!(
                    s.mean_rmse_deg < c.mean_rmse_deg,
                    "{}: smoothed {} ≥ causal {}",
                    smoother.kind(),
                    s.mean_rmse_deg,
                    c.mean_rmse_deg
                );
                assert_eq!(s.accel_fraction, c.accel_fraction, "{}", smoother.kind());
            }
            covered.push(kind);
        }
    }
    let with_smoothers: Vec<FilterKind> =
        FilterKind::ALL.into_iter().filter(|k| k.is_kalman() && !k.is_smoother()).collect();
    assert_eq!(covered, with_smoothers, "every Kalman filter's smoother is checked");
}

/// The full-matrix smoother against the textbook one (`dense::markovian_rts`: the dense
/// Markovian filter's rows, Joseph-form updates, then `C = P Fᵀ (P⁻)⁻¹` by nalgebra's
/// inverse), in both `unreliable` modes, with 2 to 4 segments (M = 4, 6, 8: every compiled
/// state dimension up to the bundled trial's that has a joint).
#[test]
fn markovian_rts_matches_the_dense_forward_backward_reference() {
    let mut rng = SeededRng::new(59, 0);
    let mut worst = 0.0f64;
    for segments in [2, 3, 4] {
        let inputs = common::synthetic_inputs(61 + segments as u64, segments, 800);
        assert_eq!(inputs.joints.len(), segments - 1);
        let data = PreparedInputs::new(inputs.clone());
        for unreliable in [Unreliable::Skip, Unreliable::Zero] {
            let conv = Conventions { unreliable, ..Conventions::default() };
            for trial in 0..3 {
                let params = random_params(FilterKind::MarkovianRts, &mut rng, &inputs);
                let (init, end) = (25 + 31 * trial, 25 + 31 * trial + 700);
                let tr = trace(&data, &params, &conv, Run::cold(init, end));
                let reference = dense::markovian_rts(&inputs, &params, &conv, init, end);
                let diff = max_abs_diff(&tr.estimate_deg, &reference);
                worst = worst.max(diff);
                assert!(diff < 1e-9, "{segments} segments {unreliable:?} trial {trial}: differ by {diff:e}°");
                // The forward pass's update flags: those of the causal filter.
                let causal = dense::run(&inputs, &causal_of(params.clone()), &conv, init, end, false);
                assert_eq!(tr.accel_mask, causal.accel_mask, "{segments} segments {unreliable:?} trial {trial}");
            }
        }
    }
    eprintln!("markovian-rts: worst |kernel − dense| = {worst:e}°");
    assert!(worst > 0.0, "the reference is computed independently, so it differs in the last bits");
}

/// The backward pass starts from the filtered estimate: at the run's last sample the smoothed
/// estimate is the causal filter's, bit for bit (the same forward pass, no backward step),
/// while earlier samples differ.
#[test]
fn markovian_rts_ends_on_the_causal_estimate() {
    let inputs = common::synthetic_inputs(67, 4, 900);
    let data = PreparedInputs::new(inputs.clone());
    let mut rng = SeededRng::new(71, 0);
    let conv = Conventions::default();
    for _ in 0..4 {
        let causal = random_params(FilterKind::Markovian, &mut rng, &inputs);
        let run = Run::cold(40, 880);
        let (c, s) = (trace(&data, &causal, &conv, run), trace(&data, &smoother_of(causal.clone()), &conv, run));
        for i in 0..4 {
            let (ce, se) = (&c.estimate_deg[i], &s.estimate_deg[i]);
            assert_eq!(ce.last().unwrap().to_bits(), se.last().unwrap().to_bits(), "segment {i}");
            assert!(ce.iter().zip(se).any(|(a, b)| (a - b).abs() > 1e-6), "segment {i}: nothing smoothed");
        }
        assert_eq!(c.accel_mask, s.accel_mask);
    }
}

/// On the bundled trial, one quickly tuned Markovian parameter set (pooled objective, one GA
/// run of 12 × 4 on cal1) validates lower smoothed than causal, cold and warm, in the mean
/// over the validation windows.
#[test]
fn markovian_rts_validates_below_the_causal_filter_on_the_bundled_trial() {
    use optimizer::ga::Cancellation;
    use optimizer::study::{Initialisation, Objective, Study, StudyConfig};
    let config = StudyConfig { objective: Objective::Pooled, ..studies::small(&[FilterKind::Markovian], &["cal1"]) };
    let study = Study::new(vec![studies::bundled()], config).unwrap();
    let result = study.run_all(&|_| {}, &Cancellation::new()).unwrap();
    let causal = &result.parameters.iter().find(|p| p.kept).expect("a kept parameter set").values;
    let smoother = smoother_of(causal.clone());
    let data = study.prepared(0, "cal1");
    let conv = study.config.conventions;
    for init in [Initialisation::Cold, Initialisation::Warm] {
        let mean = |params: &FilterParams| {
            let windows = &study.layout(0).validation;
            let sum: f64 = windows
                .iter()
                .map(|w| {
                    let run = match init {
                        Initialisation::Cold => Run::cold(w.start, w.end),
                        Initialisation::Warm => Run { init: w.half_start, score_start: w.start, end: w.end },
                    };
                    evaluate(data, params, &conv, run).mean_rmse_deg
                })
                .sum();
            sum / windows.len() as f64
        };
        let (c, s) = (mean(causal), mean(&smoother));
        eprintln!("{init:?}: markovian {c:.3}°, markovian-rts {s:.3}° (validation mean)");
        assert!(s < c, "{init:?}: markovian-rts validates at {s:.3}°, markovian at {c:.3}°");
    }
}

#[test]
fn baselines_are_the_raw_angles() {
    let inputs = common::synthetic_inputs(6, 2, 500);
    let data = PreparedInputs::new(inputs.clone());
    let run = Run::cold(100, 400);
    let gyro = evaluate_baseline(&data, Baseline::GyroOnly, run);
    let accel = evaluate_baseline(&data, Baseline::AccelOnly, run);
    for i in 0..2 {
        let s = &inputs.segments[i];
        let g = inputs.gyro_angle_deg(i, 100, 400);
        assert!((gyro.segments[i].rmse_deg - optimizer::metrics::rmse(&g, &s.reference_deg[100..400])).abs() < 1e-9);
        assert!(
            (accel.segments[i].rmse_deg
                - optimizer::metrics::rmse(&s.accel_angle_deg[100..400], &s.reference_deg[100..400]))
            .abs()
                < 1e-9
        );
        assert!(
            (accel.segments[i].me_deg
                - optimizer::metrics::mean_abs_error(&s.accel_angle_deg[100..400], &s.reference_deg[100..400]))
            .abs()
                < 1e-9
        );
    }
}

#[test]
fn metrics_of_a_trace_agree_with_its_estimates() {
    let inputs = common::synthetic_inputs(7, 4, 900);
    let data = PreparedInputs::new(inputs.clone());
    let mut rng = SeededRng::new(1, 0);
    for kind in FilterKind::ALL {
        let p = random_params(kind, &mut rng, &inputs);
        let run = Run { init: 50, score_start: 150, end: 850 };
        let tr = trace(&data, &p, &Conventions::default(), run);
        for i in 0..4 {
            let est = &tr.estimate_deg[i][100..];
            let r = optimizer::metrics::rmse(est, &inputs.segments[i].reference_deg[150..850]);
            assert!((r - tr.evaluation.segments[i].rmse_deg).abs() < 1e-9, "{kind} segment {i}");
            let used = tr.accel_mask[100..].iter().filter(|m| **m & (1 << i) != 0).count() as f64 / 700.0;
            assert!((used - tr.evaluation.segments[i].accel_fraction).abs() < 1e-12);
        }
    }
}

/// θ̂ of the dense `soft` filter (or its RTS smoother), segment by segment.
fn dense_soft(
    inputs: &FilterInputs,
    params: &FilterParams,
    conv: &Conventions,
    init: usize,
    end: usize,
) -> Vec<Vec<f64>> {
    let (FilterParams::Soft { segments, .. } | FilterParams::SoftRts { segments, .. }) = params else {
        unreachable!("soft parameters")
    };
    let smooth = params.kind() == FilterKind::SoftRts;
    let h = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
    segments
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let seg = &inputs.segments[i];
            let theta_g = inputs.gyro_angle_deg(i, init, end);
            let kf = DenseKalman::for_segments(&[s.model], inputs.dt, conv.p0.p_theta, conv.p0.p_b);
            let xs = dense::forward_backward(kf, init, end, smooth, |k, kf| {
                let r = s.model.sigma2_a
                    * (1.0 + (seg.reliability[k] / s.rho0).powi(2) + (seg.rate_deg_s[k] / s.omega0).powi(2));
                let z = DVector::from_element(1, seg.accel_angle_deg[k] - theta_g[k - init]);
                kf.update(&h, &z, &DVector::from_element(1, r));
            });
            (0..end - init).map(|j| theta_g[j] + xs[j][0]).collect()
        })
        .collect()
}

#[test]
fn lp_local_and_the_new_smoothers_match_their_dense_references() {
    let inputs = common::synthetic_inputs(31, 4, 900);
    let data = PreparedInputs::new(inputs.clone());
    // Without 6-D signals the prepared low-pass input has magnitude g.
    let norm = vec![vec![inputs.config.gravity; inputs.len()]; 4];
    let mut rng = SeededRng::new(37, 0);
    let conv = Conventions::default();
    for kind in [FilterKind::LpLocal, FilterKind::LpLocalRts, FilterKind::SoftRts] {
        for trial in 0..4 {
            let params = random_params(kind, &mut rng, &inputs);
            let (init, end) = (20 + 41 * trial, 20 + 41 * trial + 700);
            let tr = trace(&data, &params, &conv, Run::cold(init, end));
            let reference = match kind {
                FilterKind::SoftRts => dense_soft(&inputs, &params, &conv, init, end),
                _ => dense::lp_local(&inputs, &norm, &params, &conv, init, end, kind == FilterKind::LpLocalRts),
            };
            let diff = max_abs_diff(&tr.estimate_deg, &reference);
            assert!(diff < 1e-9, "{kind} trial {trial}: kernel and dense reference differ by {diff:e}°");
            // The low-passed row uses the accelerometer at every step after the first.
            let expected = (end - init - 1) as f64 / (end - init) as f64;
            assert!((tr.evaluation.accel_fraction - expected).abs() < 1e-12, "{kind}");
        }
    }
}

/// The low-passed row is what lets `lp-local` recover from a cold start in swing: started
/// with its gyro angle 20° off (the accelerometer angle of a bad first sample), with the raw
/// row gated off, it is within a degree after a few low-pass time constants, where the
/// gyro alone keeps the 20°.
#[test]
fn lp_local_recovers_from_a_bad_initial_angle_through_the_low_passed_row() {
    let mut inputs = common::synthetic_inputs(53, 1, 3000);
    let seg = &mut inputs.segments[0];
    // θg starts at θa[init]: make that sample 20° off.
    seg.accel_angle_deg[0] += 20.0;
    let data = PreparedInputs::new(inputs);
    let run = Run { init: 0, score_start: 1000, end: 3000 };
    let model = SegmentModel { sigma2_g: 1e-4, sigma2_bg: 1e-8, tau_g: 1e3, sigma2_a: 1.0 };
    let lp = FilterParams::LpLocal {
        segments: vec![LpSegmentModel { model, zeta: 1e-12, tau_lp: 2.0, sigma2_lp: 1.0 }],
        p_theta: None,
    };
    let gyro = evaluate_baseline(&data, Baseline::GyroOnly, run);
    let e = evaluate(&data, &lp, &Conventions::default(), run);
    assert!(gyro.mean_rmse_deg > 15.0, "the gyro keeps the bad start: {}", gyro.mean_rmse_deg);
    assert!(e.mean_rmse_deg < 1.0, "lp-local recovers: {}", e.mean_rmse_deg);
}
