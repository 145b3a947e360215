//! A plain dense reference implementation of the three Kalman filters: textbook equations
//! on dynamically sized nalgebra matrices, no structure exploited, no shortcuts. It works
//! from [`FilterInputs`] directly (θa, θg, ρ, θe), not from the kernels' prepared arrays,
//! so the fast kernels are checked against an independent path (tests require agreement to
//! 1e-9 degrees).
//!
//! Prediction `x = F x`, `P = F P Fᵀ + G Q Gᵀ` with `F = I + A·T`, `G = √T·I`; update
//! `K = P Hᵀ (H P Hᵀ + R)⁻¹`, `x = x + K (z − H x)`, Joseph form
//! `P = (I − K H) P (I − K H)ᵀ + K R Kᵀ`. At the first sample x = 0 and P = P₀ and no
//! update is made; from the next sample on every step predicts, then updates when it has rows.

use nalgebra::{DMatrix, DVector};

use super::params::{Conventions, FilterParams, SegmentModel, Unreliable};
use crate::inputs::FilterInputs;

/// A linear Kalman filter on dense matrices.
#[derive(Clone, Debug)]
pub struct DenseKalman {
    pub x: DVector<f64>,
    pub p: DMatrix<f64>,
    pub f: DMatrix<f64>,
    /// G Q Gᵀ.
    pub gqg: DMatrix<f64>,
}

impl DenseKalman {
    /// The error-state model of `segments` (state order Δθ₀, Δb₀, Δθ₁, Δb₁, …).
    pub fn for_segments(segments: &[SegmentModel], dt: f64, p_theta: f64, p_b: f64) -> Self {
        let m = 2 * segments.len();
        let mut a = DMatrix::zeros(m, m);
        let mut q = DMatrix::zeros(m, m);
        let mut p = DMatrix::zeros(m, m);
        for (i, s) in segments.iter().enumerate() {
            a[(2 * i, 2 * i + 1)] = 1.0;
            a[(2 * i + 1, 2 * i + 1)] = -1.0 / s.tau_g;
            q[(2 * i, 2 * i)] = s.sigma2_g;
            q[(2 * i + 1, 2 * i + 1)] = s.sigma2_bg;
            p[(2 * i, 2 * i)] = p_theta;
            p[(2 * i + 1, 2 * i + 1)] = p_b;
        }
        let f = DMatrix::identity(m, m) + a * dt;
        let g = DMatrix::identity(m, m) * dt.sqrt();
        let gqg = &g * q * g.transpose();
        Self { x: DVector::zeros(m), p, f, gqg }
    }

    pub fn predict(&mut self) {
        self.x = &self.f * &self.x;
        self.p = &self.f * &self.p * self.f.transpose() + &self.gqg;
    }

    /// Update with measurement rows `h` (k × m), values `z` (k) and variances `r` (k).
    pub fn update(&mut self, h: &DMatrix<f64>, z: &DVector<f64>, r: &DVector<f64>) {
        if h.nrows() == 0 {
            return;
        }
        let rm = DMatrix::from_diagonal(r);
        let s = h * &self.p * h.transpose() + &rm;
        let s_inv = s.try_inverse().expect("innovation covariance is invertible");
        let k = &self.p * h.transpose() * s_inv;
        self.x = &self.x + &k * (z - h * &self.x);
        let m = self.x.len();
        let i_kh = DMatrix::identity(m, m) - &k * h;
        self.p = &i_kh * &self.p * i_kh.transpose() + &k * rm * k.transpose();
    }
}

/// The reference run's output.
#[derive(Clone, Debug)]
pub struct DenseRun {
    /// θ̂ per segment over `init..end`.
    pub estimate_deg: Vec<Vec<f64>>,
    /// Accelerometer rows used per step (bit per segment).
    pub accel_mask: Vec<u32>,
    /// P after each step (kept only when asked for).
    pub covariances: Vec<DMatrix<f64>>,
}

/// Run a Kalman filter (not the complementary filter) from `init` to `end` (exclusive).
pub fn run(
    inputs: &FilterInputs,
    params: &FilterParams,
    conv: &Conventions,
    init: usize,
    end: usize,
    keep_covariances: bool,
) -> DenseRun {
    let n = inputs.segments.len();
    let dt = inputs.dt;
    let p_theta = params.p_theta().unwrap_or(conv.p0.p_theta);
    let p_b = conv.p0.p_b;
    let theta_g: Vec<Vec<f64>> = (0..n).map(|i| inputs.gyro_angle_deg(i, init, end)).collect();
    let zero = conv.unreliable == Unreliable::Zero;
    let mut out = DenseRun { estimate_deg: vec![Vec::new(); n], accel_mask: Vec::new(), covariances: Vec::new() };

    match params {
        FilterParams::Local { segments, .. } | FilterParams::Matricial { segments, .. } => {
            let models: Vec<SegmentModel> = segments.iter().map(|s| s.model).collect();
            let joint_rule = matches!(params, FilterParams::Matricial { .. });
            // Local is n independent filters; run it as n dense 2-state filters so that the
            // equivalence "Matricial = Local with a joint gating rule" is a tested property,
            // not an assumption of the reference.
            let mut local: Vec<DenseKalman> =
                models.iter().map(|m| DenseKalman::for_segments(&[*m], dt, p_theta, p_b)).collect();
            let mut joint = DenseKalman::for_segments(&models, dt, p_theta, p_b);
            for k in init..end {
                let mut mask = 0u32;
                if k > init {
                    let reliable: Vec<bool> =
                        (0..n).map(|i| inputs.segments[i].reliability[k] <= segments[i].zeta).collect();
                    let enough = reliable.iter().filter(|&&r| r).count() >= 2;
                    let used: Vec<bool> = (0..n).map(|i| reliable[i] && (!joint_rule || enough)).collect();
                    let z_of = |i: usize| inputs.segments[i].accel_angle_deg[k] - theta_g[i][k - init];
                    if joint_rule {
                        joint.predict();
                        let rows: Vec<usize> = (0..n).filter(|&i| used[i] || zero).collect();
                        let mut h = DMatrix::zeros(rows.len(), 2 * n);
                        let mut z = DVector::zeros(rows.len());
                        let mut r = DVector::zeros(rows.len());
                        for (row, &i) in rows.iter().enumerate() {
                            h[(row, 2 * i)] = 1.0;
                            z[row] = if used[i] { z_of(i) } else { 0.0 };
                            r[row] = models[i].sigma2_a;
                        }
                        joint.update(&h, &z, &r);
                    } else {
                        for i in 0..n {
                            local[i].predict();
                            if used[i] || zero {
                                let h = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
                                let z = DVector::from_element(1, if used[i] { z_of(i) } else { 0.0 });
                                let r = DVector::from_element(1, models[i].sigma2_a);
                                local[i].update(&h, &z, &r);
                            }
                        }
                    }
                    for (i, &u) in used.iter().enumerate() {
                        mask |= u32::from(u) << i;
                    }
                }
                for i in 0..n {
                    let dtheta = if joint_rule { joint.x[2 * i] } else { local[i].x[0] };
                    out.estimate_deg[i].push(theta_g[i][k - init] + dtheta);
                }
                out.accel_mask.push(mask);
                if keep_covariances {
                    out.covariances.push(if joint_rule { joint.p.clone() } else { block_diag(&local) });
                }
            }
        }
        FilterParams::Markovian { segments, sigma2_e, zeta, .. } => {
            let mut kf = DenseKalman::for_segments(segments, dt, p_theta, p_b);
            let rows = MarkovianRows { inputs, theta_g: &theta_g, init, segments, sigma2_e, zeta: *zeta, zero };
            for k in init..end {
                let mut mask = 0u32;
                if k > init {
                    kf.predict();
                    mask = rows.update(k, &mut kf);
                }
                for i in 0..n {
                    out.estimate_deg[i].push(theta_g[i][k - init] + kf.x[2 * i]);
                }
                out.accel_mask.push(mask);
                if keep_covariances {
                    out.covariances.push(kf.p.clone());
                }
            }
        }
        FilterParams::Complementary { .. }
        | FilterParams::ComplementaryPi { .. }
        | FilterParams::Soft { .. }
        | FilterParams::SoftRts { .. }
        | FilterParams::LpLocal { .. }
        | FilterParams::LpLocalRts { .. }
        | FilterParams::LocalRts { .. }
        | FilterParams::MatricialRts { .. }
        | FilterParams::MarkovianRts { .. } => {
            panic!("the dense reference covers the Kalman filters only")
        }
    }
    out
}

/// The Markovian filter's measurement at one step, shared by [`run`] and [`markovian_rts`].
struct MarkovianRows<'a> {
    inputs: &'a FilterInputs,
    /// θg per segment over the run.
    theta_g: &'a [Vec<f64>],
    init: usize,
    segments: &'a [SegmentModel],
    sigma2_e: &'a [f64],
    zeta: f64,
    /// The literal variant (`unreliable: zero`).
    zero: bool,
}

impl MarkovianRows<'_> {
    /// Update `kf` at step `k` with the joint rows and, when `ρ_min ≤ ζ` (or always with z = 0
    /// in the literal variant), the row of Θ = argmin ρ; returns the accelerometer mask.
    fn update(&self, k: usize, kf: &mut DenseKalman) -> u32 {
        let (inputs, theta_g, init) = (self.inputs, self.theta_g, self.init);
        let n = inputs.segments.len();
        let nj = inputs.joints.len();
        // Θ = argmin ρ (lowest index on ties), ρ = min ρ.
        let (theta, rho) = (0..n).fold((0usize, f64::INFINITY), |best, i| {
            let r = inputs.segments[i].reliability[k];
            if r < best.1 { (i, r) } else { best }
        });
        let reliable = rho <= self.zeta;
        let with_imu = reliable || self.zero;
        let rows = nj + usize::from(with_imu);
        let mut h = DMatrix::zeros(rows, 2 * n);
        let mut z = DVector::zeros(rows);
        let mut r = DVector::zeros(rows);
        for (j, joint) in inputs.joints.iter().enumerate() {
            h[(j, 2 * joint.proximal)] = joint.sign;
            h[(j, 2 * joint.distal)] = -joint.sign;
            let model =
                joint.sign * (theta_g[joint.proximal][k - init] - theta_g[joint.distal][k - init]) + joint.offset_deg;
            z[j] = joint.angle_deg[k] - model;
            r[j] = self.sigma2_e[j];
        }
        if with_imu {
            h[(nj, 2 * theta)] = 1.0;
            z[nj] = if reliable { inputs.segments[theta].accel_angle_deg[k] - theta_g[theta][k - init] } else { 0.0 };
            r[nj] = self.segments[theta].sigma2_a;
        }
        kf.update(&h, &z, &r);
        u32::from(reliable) << theta
    }
}

/// The Markovian filter (`markovian-rts` parameters) smoothed with the textbook
/// Rauch–Tung–Striebel pass of [`forward_backward`] on full matrices; returns θ̂ per segment
/// over `init..end`.
pub fn markovian_rts(
    inputs: &FilterInputs,
    params: &FilterParams,
    conv: &Conventions,
    init: usize,
    end: usize,
) -> Vec<Vec<f64>> {
    let FilterParams::MarkovianRts { segments, sigma2_e, zeta, .. } = params else {
        panic!("markovian-rts parameters expected")
    };
    let n = segments.len();
    let p_theta = params.p_theta().unwrap_or(conv.p0.p_theta);
    let theta_g: Vec<Vec<f64>> = (0..n).map(|i| inputs.gyro_angle_deg(i, init, end)).collect();
    let rows = MarkovianRows {
        inputs,
        theta_g: &theta_g,
        init,
        segments,
        sigma2_e,
        zeta: *zeta,
        zero: conv.unreliable == Unreliable::Zero,
    };
    let kf = DenseKalman::for_segments(segments, inputs.dt, p_theta, conv.p0.p_b);
    let xs = forward_backward(kf, init, end, true, |k, kf| {
        rows.update(k, kf);
    });
    (0..n).map(|i| (0..end - init).map(|j| theta_g[i][j] + xs[j][2 * i]).collect()).collect()
}

fn block_diag(filters: &[DenseKalman]) -> DMatrix<f64> {
    let m: usize = filters.iter().map(|f| f.p.nrows()).sum();
    let mut out = DMatrix::zeros(m, m);
    let mut at = 0;
    for f in filters {
        let k = f.p.nrows();
        out.view_mut((at, at), (k, k)).copy_from(&f.p);
        at += k;
    }
    out
}

/// Run `kf` over `init..end` — at the first sample nothing, at every later one
/// [`DenseKalman::predict`] then `update(k, kf)` — and return the filtered state after each
/// step, and with `smooth` the Rauch–Tung–Striebel smoothed states instead (full matrices:
/// `C = P Fᵀ (P⁻)⁻¹`, `x̂ₛ[k] = x̂[k] + C (x̂ₛ[k+1] − F x̂[k])`).
pub fn forward_backward(
    mut kf: DenseKalman,
    init: usize,
    end: usize,
    smooth: bool,
    mut update: impl FnMut(usize, &mut DenseKalman),
) -> Vec<DVector<f64>> {
    let (mut xf, mut pf, mut pp) = (Vec::new(), Vec::new(), Vec::new());
    for k in init..end {
        if k > init {
            kf.predict();
        }
        pp.push(kf.p.clone());
        if k > init {
            update(k, &mut kf);
        }
        xf.push(kf.x.clone());
        pf.push(kf.p.clone());
    }
    if !smooth {
        return xf;
    }
    let len = end - init;
    let mut xs = xf.clone();
    for j in (0..len - 1).rev() {
        let c = &pf[j] * kf.f.transpose() * pp[j + 1].clone().try_inverse().expect("P⁻ is invertible");
        xs[j] = &xf[j] + c * (&xs[j + 1] - &kf.f * &xf[j]);
    }
    xs
}

/// The `lp-local` filter (or, with `smooth`, `lp-local-rts`) written out: per segment a
/// dense two-state filter; at each step after the first, the raw accelerometer row when
/// ρ ≤ ζ, then the row of VQF's own low-pass (`vqf::LowPass`, checked against the authors'
/// implementation) of `‖f‖(cos z, sin z)`, z = θa − θg, as a measurement of Δθ − λΔb with
/// λ the low-pass's lag. `norm[i][k]` is ‖f‖ of segment i. Returns θ̂ per segment.
pub fn lp_local(
    inputs: &FilterInputs,
    norm: &[Vec<f64>],
    params: &FilterParams,
    conv: &Conventions,
    init: usize,
    end: usize,
    smooth: bool,
) -> Vec<Vec<f64>> {
    let (FilterParams::LpLocal { segments, .. } | FilterParams::LpLocalRts { segments, .. }) = params else {
        panic!("lp-local parameters expected")
    };
    let dt = inputs.dt;
    let p_theta = params.p_theta().unwrap_or(conv.p0.p_theta);
    segments
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let seg = &inputs.segments[i];
            let theta_g = inputs.gyro_angle_deg(i, init, end);
            let tau = s.tau_lp.max(dt);
            let mut lp = super::vqf::LowPass::<2>::new(tau, dt);
            let lp_out: Vec<[f64; 2]> = (init..end)
                .map(|k| {
                    let z = (seg.accel_angle_deg[k] - theta_g[k - init]).to_radians();
                    lp.step([norm[i][k] * z.cos(), norm[i][k] * z.sin()])
                })
                .collect();
            let kf = DenseKalman::for_segments(&[s.model], dt, p_theta, conv.p0.p_b);
            let xs = forward_backward(kf, init, end, smooth, |k, kf| {
                if seg.reliability[k] <= s.zeta {
                    let h = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
                    let z = seg.accel_angle_deg[k] - theta_g[k - init];
                    kf.update(&h, &DVector::from_element(1, z), &DVector::from_element(1, s.model.sigma2_a));
                }
                // Sample n of the run (from 1): the low-pass returned the running mean while
                // the n − 1 samples before had not yet filled τ.
                let n = (k - init + 1) as f64;
                let warming = (n - 1.0) * dt < tau;
                let lag = if warming { (n - 1.0) * dt / 2.0 } else { tau };
                let inflation = if warming { (tau / (n * dt)).max(1.0).powi(2) } else { 1.0 };
                let m = lp_out[k - init];
                let y = m[1].atan2(m[0]).to_degrees();
                let h = DMatrix::from_row_slice(1, 2, &[1.0, -lag]);
                kf.update(&h, &DVector::from_element(1, y), &DVector::from_element(1, s.sigma2_lp * inflation));
            });
            (0..end - init).map(|j| theta_g[j] + xs[j][0]).collect()
        })
        .collect()
}
