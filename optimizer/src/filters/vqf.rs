//! The `vqf` baseline (SPEC §17): VQF, the versatile quaternion-based filter of Laidig & Seel
//! ("VQF: Highly accurate IMU orientation estimation with bias estimation and magnetic
//! disturbance rejection", Information Fusion 91, 2023), 6-D (no magnetometer), with the
//! paper's default parameters, untuned — and its orientation projected to each segment's
//! sagittal angle through the manifest's axes.
//!
//! The algorithm, as the paper describes it:
//! * **strapdown integration** of the bias-corrected gyroscope into `q_gyr`;
//! * **accelerometer low-pass in an almost-inertial frame**: the accelerometer is rotated by
//!   `q_gyr` and low-pass filtered there (second-order Butterworth, time constant τ_acc = 3 s;
//!   the filter's first τ_acc seconds are a running mean that then sets its steady state), so
//!   the filtered vector is gravity plus little of the motion; it is rotated by the
//!   inclination correction `q_acc`, and `q_acc` is moved the whole way to make it vertical;
//!   the 6-D orientation is `q_acc ⊗ q_gyr`;
//! * **gyro-bias estimation** by a 3-state Kalman filter: at rest (gyro and accelerometer both
//!   close to their 0.5 s low-pass for 1.5 s) it measures the low-passed gyro; in motion it
//!   measures the bias the inclination correction implies, through the low-passed rotation
//!   matrix, with a tiny weight on the vertical axis. Innovations and the estimate are clipped
//!   to ±2 °/s.
//!
//! Checked against the authors' reference implementation (PyPI `vqf`) on simulated 6-D
//! signals: `optimizer/tests/fixtures/vqf/gen.py` writes the inputs and the reference's
//! quaternions, biases and rest flags, and the tests below compare to 1e-9.
//!
//! **Sagittal projection.** With q the sensor-to-earth orientation and earth z up, the
//! vertical in the sensor frame is `u = q* ⊗ e_z ⊗ q`, which is what a static accelerometer
//! reads divided by g. The sagittal angle is then the accelerometer angle's formula applied
//! to u, `atan2(u_sin, u_cos)` with the manifest's signed axes — so it equals θa on a
//! static segment, and does not depend on the heading 6-D VQF cannot observe. It is unwrapped
//! sample to sample so that it is continuous like θg.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

use super::prepared::{PreparedInputs, Run};
use crate::trial::{PhysicalImu, SagittalMapping, Trial};

/// A segment's full 6-D signals and sagittal mapping, for VQF.
#[derive(Clone, Debug)]
pub struct SegmentImu6 {
    /// Specific force x, y, z, m/s².
    pub acc: [Vec<f64>; 3],
    /// Angular rate x, y, z, deg/s.
    pub gyr_deg_s: [Vec<f64>; 3],
    pub mapping: SagittalMapping,
}

impl SegmentImu6 {
    /// The 6-D signals of every segment of `trial` under one calibration.
    pub fn of_trial(trial: &Trial, physical: &[PhysicalImu]) -> Vec<SegmentImu6> {
        trial
            .segments
            .iter()
            .zip(physical)
            .map(|(s, p)| SegmentImu6 { acc: p.acc.clone(), gyr_deg_s: p.gyr.clone(), mapping: s.mapping })
            .collect()
    }
}

/// VQF's parameters (the 6-D subset); [`Default`] is the paper's defaults.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct VqfParams {
    /// τ_acc, s: the accelerometer low-pass time constant.
    pub tau_acc: f64,
    /// Initial bias standard deviation, °/s.
    pub bias_sigma_init: f64,
    /// Time in which the bias variance grows by (0.1 °/s)², s.
    pub bias_forgetting_time: f64,
    /// Clip of the bias estimate and its innovations, °/s.
    pub bias_clip: f64,
    /// Standard deviation of the motion bias measurement, °/s.
    pub bias_sigma_motion: f64,
    /// How much weaker the vertical-axis motion measurement is (a factor).
    pub bias_vertical_forgetting_factor: f64,
    /// Standard deviation of the rest bias measurement, °/s.
    pub bias_sigma_rest: f64,
    /// Time the rest conditions must hold before rest is detected, s.
    pub rest_min_t: f64,
    /// Time constant of the rest-detection low-passes, s.
    pub rest_filter_tau: f64,
    /// Rest threshold on the gyro's deviation from its low-pass, °/s.
    pub rest_th_gyr: f64,
    /// Rest threshold on the accelerometer's deviation from its low-pass, m/s².
    pub rest_th_acc: f64,
}

impl Default for VqfParams {
    fn default() -> Self {
        Self {
            tau_acc: 3.0,
            bias_sigma_init: 0.5,
            bias_forgetting_time: 100.0,
            bias_clip: 2.0,
            bias_sigma_motion: 0.1,
            bias_vertical_forgetting_factor: 0.0001,
            bias_sigma_rest: 0.03,
            rest_min_t: 1.5,
            rest_filter_tau: 0.5,
            rest_th_gyr: 2.0,
            rest_th_acc: 0.5,
        }
    }
}

/// The coefficients (b₀, b₁, b₂; a₁, a₂) of the second-order Butterworth low-pass with time
/// constant τ at sample period `ts` (cut-off f_c = √2 / (2π τ), bilinear transform with
/// pre-warping), as VQF computes them (tested against the reference implementation).
pub(super) fn butterworth(tau: f64, ts: f64) -> ([f64; 3], [f64; 2]) {
    let fc = (std::f64::consts::SQRT_2 / (2.0 * std::f64::consts::PI)) / tau;
    let c = (std::f64::consts::PI * fc * ts).tan();
    let d = c * c + std::f64::consts::SQRT_2 * c + 1.0;
    let b0 = c * c / d;
    ([b0, 2.0 * b0, b0], [2.0 * (c * c - 1.0) / d, (1.0 - std::f64::consts::SQRT_2 * c + c * c) / d])
}

/// A second-order Butterworth low-pass of `N` channels whose cut-off is set by a time
/// constant τ (f_c = √2 / (2π τ)), in direct form II transposed. Its first τ seconds output
/// the running mean of the input, which then becomes the filter's steady state — so the
/// output does not hinge on the first sample.
#[derive(Clone, Debug)]
pub(crate) struct LowPass<const N: usize> {
    b: [f64; 3],
    /// a₁, a₂ (a₀ = 1).
    a: [f64; 2],
    tau: f64,
    ts: f64,
    state: [[f64; 2]; N],
    /// While warming up: samples seen and their sum.
    warmup: Option<(f64, [f64; N])>,
}

impl<const N: usize> LowPass<N> {
    pub(super) fn new(tau: f64, ts: f64) -> Self {
        let (b, a) = butterworth(tau, ts);
        Self { b, a, tau, ts, state: [[0.0; 2]; N], warmup: Some((0.0, [0.0; N])) }
    }

    pub(super) fn step(&mut self, x: [f64; N]) -> [f64; N] {
        if let Some((count, sum)) = &mut self.warmup {
            *count += 1.0;
            let mut mean = [0.0; N];
            for i in 0..N {
                sum[i] += x[i];
                mean[i] = sum[i] / *count;
            }
            if *count * self.ts >= self.tau {
                // The steady state for a constant input equal to the mean (y = x = mean).
                for (s, &m) in self.state.iter_mut().zip(&mean) {
                    *s = [m * (1.0 - self.b[0]), m * (self.b[2] - self.a[1])];
                }
                self.warmup = None;
            }
            return mean;
        }
        std::array::from_fn(|i| {
            let s = &mut self.state[i];
            let y = self.b[0] * x[i] + s[0];
            s[0] = self.b[1] * x[i] - self.a[0] * y + s[1];
            s[1] = self.b[2] * x[i] - self.a[1] * y;
            y
        })
    }
}

/// One VQF instance (6-D).
#[derive(Clone, Debug)]
pub(crate) struct Vqf {
    ts: f64,
    params: VqfParams,
    /// Strapdown orientation from the bias-corrected gyro.
    gyr_quat: Quaternion<f64>,
    /// Inclination correction, applied on the earth side.
    acc_quat: Quaternion<f64>,
    acc_lp: LowPass<3>,
    rest_gyr_lp: LowPass<3>,
    rest_acc_lp: LowPass<3>,
    rest_last_gyr_lp: Vector3<f64>,
    rest_t: f64,
    rest_detected: bool,
    /// Gyro bias, rad/s.
    bias: Vector3<f64>,
    /// Bias covariance, in (0.01 °/s)² (only its ratios to the measurement weights matter).
    bias_p: Matrix3<f64>,
    r_lp: LowPass<9>,
    bias_lp: LowPass<2>,
    bias_p0: f64,
    bias_v: f64,
    bias_motion_w: f64,
    bias_vertical_w: f64,
    bias_rest_w: f64,
}

impl Vqf {
    pub(crate) fn new(ts: f64, params: VqfParams) -> Self {
        let bias_p0 = (params.bias_sigma_init * 100.0).powi(2);
        // The system noise grows the variance by (0.1 °/s)² in bias_forgetting_time.
        let bias_v = (0.1f64 * 100.0).powi(2) * ts / params.bias_forgetting_time;
        // Measurement weights chosen so that the steady-state variance is the stated one.
        let p_motion = (params.bias_sigma_motion * 100.0).powi(2);
        let bias_motion_w = p_motion * p_motion / bias_v + p_motion;
        let p_rest = (params.bias_sigma_rest * 100.0).powi(2);
        Self {
            ts,
            params,
            gyr_quat: Quaternion::identity(),
            acc_quat: Quaternion::identity(),
            acc_lp: LowPass::new(params.tau_acc, ts),
            rest_gyr_lp: LowPass::new(params.rest_filter_tau, ts),
            rest_acc_lp: LowPass::new(params.rest_filter_tau, ts),
            rest_last_gyr_lp: Vector3::zeros(),
            rest_t: 0.0,
            rest_detected: false,
            bias: Vector3::zeros(),
            bias_p: Matrix3::identity() * bias_p0,
            r_lp: LowPass::new(params.tau_acc, ts),
            bias_lp: LowPass::new(params.tau_acc, ts),
            bias_p0,
            bias_v,
            bias_motion_w,
            bias_vertical_w: bias_motion_w / params.bias_vertical_forgetting_factor.max(1e-10),
            bias_rest_w: p_rest * p_rest / bias_v + p_rest,
        }
    }

    /// One sample: gyro in rad/s, accelerometer in m/s².
    pub(crate) fn update(&mut self, gyr: [f64; 3], acc: [f64; 3]) {
        self.update_gyr(Vector3::from(gyr));
        self.update_acc(Vector3::from(acc));
    }

    fn update_gyr(&mut self, gyr: Vector3<f64>) {
        let clip = self.params.bias_clip.to_radians();
        self.rest_last_gyr_lp = Vector3::from(self.rest_gyr_lp.step(gyr.into()));
        let deviation = (gyr - self.rest_last_gyr_lp).norm_squared();
        if deviation >= self.params.rest_th_gyr.to_radians().powi(2) || self.rest_last_gyr_lp.amax() > clip {
            self.rest_t = 0.0;
            self.rest_detected = false;
        }
        let rate = gyr - self.bias;
        let norm = rate.norm();
        if norm > f64::EPSILON {
            let half = norm * self.ts / 2.0;
            let s = half.sin() / norm;
            let step = Quaternion::new(half.cos(), s * rate.x, s * rate.y, s * rate.z);
            self.gyr_quat = (self.gyr_quat * step).normalize();
        }
    }

    fn update_acc(&mut self, acc: Vector3<f64>) {
        if acc == Vector3::zeros() {
            return;
        }
        let rest_acc_lp = Vector3::from(self.rest_acc_lp.step(acc.into()));
        if (acc - rest_acc_lp).norm_squared() >= self.params.rest_th_acc.powi(2) {
            self.rest_t = 0.0;
            self.rest_detected = false;
        } else {
            self.rest_t += self.ts;
            if self.rest_t >= self.params.rest_min_t {
                self.rest_detected = true;
            }
        }

        // Low-pass in the almost-inertial frame, then into the 6-D earth frame.
        let acc_inertial = rotate(&self.gyr_quat, &acc);
        let acc_lp = Vector3::from(self.acc_lp.step(acc_inertial.into()));
        let acc_earth = rotate(&self.acc_quat, &acc_lp).normalize();

        // The inclination correction that makes the filtered vector vertical.
        let qw = ((acc_earth.z + 1.0) / 2.0).sqrt();
        let correction = if qw > 1e-6 {
            Quaternion::new(qw, 0.5 * acc_earth.y / qw, -0.5 * acc_earth.x / qw, 0.0)
        } else {
            // Within 1e-4° of a 180° correction: pick the x axis.
            Quaternion::new(0.0, 1.0, 0.0, 0.0)
        };
        self.acc_quat = (correction * self.acc_quat).normalize();

        self.update_bias(&acc_earth);
    }

    /// The bias Kalman filter: predict, then one update from rest or from motion.
    fn update_bias(&mut self, acc_earth: &Vector3<f64>) {
        let clip = self.params.bias_clip.to_radians();
        let r = UnitQuaternion::new_unchecked(self.quat6d()).to_rotation_matrix().into_inner();
        let rb = r * self.bias;
        let r_lp = Matrix3::from_row_slice(&self.r_lp.step(std::array::from_fn(|i| r[(i / 3, i % 3)])));
        let rb_lp = self.bias_lp.step([rb.x, rb.y]);

        let (h, e, w) = if self.rest_detected {
            (Matrix3::identity(), self.rest_last_gyr_lp - self.bias, Vector3::repeat(self.bias_rest_w))
        } else {
            let rb_now = r_lp * self.bias;
            let e = Vector3::new(
                -acc_earth.y / self.ts + rb_lp[0] - rb_now.x,
                acc_earth.x / self.ts + rb_lp[1] - rb_now.y,
                -rb_now.z,
            );
            (r_lp, e, Vector3::new(self.bias_motion_w, self.bias_motion_w, self.bias_vertical_w))
        };

        // P = P + V on each variance still below its initial value (also without update).
        for i in 0..3 {
            if self.bias_p[(i, i)] < self.bias_p0 {
                self.bias_p[(i, i)] += self.bias_v;
            }
        }
        let e = e.map(|v| v.clamp(-clip, clip));
        let s = h * self.bias_p * h.transpose() + Matrix3::from_diagonal(&w);
        let s_inv = s.try_inverse().expect("W is positive, so W + H P Hᵀ is invertible");
        let k = self.bias_p * h.transpose() * s_inv;
        self.bias += k * e;
        self.bias_p -= k * h * self.bias_p;
        self.bias = self.bias.map(|v| v.clamp(-clip, clip));
    }

    /// The 6-D orientation, sensor to earth (z up; heading arbitrary).
    pub(crate) fn quat6d(&self) -> Quaternion<f64> {
        self.acc_quat * self.gyr_quat
    }

    #[cfg(test)]
    fn bias(&self) -> Vector3<f64> {
        self.bias
    }

    #[cfg(test)]
    fn rest_detected(&self) -> bool {
        self.rest_detected
    }
}

/// v rotated by the unit quaternion q: q ⊗ v ⊗ q*.
fn rotate(q: &Quaternion<f64>, v: &Vector3<f64>) -> Vector3<f64> {
    UnitQuaternion::new_unchecked(*q).transform_vector(v)
}

/// The sagittal angle of orientation `q` through `mapping`, degrees (see the module doc).
fn sagittal_deg(q: &Quaternion<f64>, mapping: &SagittalMapping) -> f64 {
    let up = UnitQuaternion::new_unchecked(*q).inverse_transform_vector(&Vector3::z());
    let up = [up.x, up.y, up.z];
    mapping.accel_sin_axis.pick(up).atan2(mapping.accel_cos_axis.pick(up)).to_degrees()
}

/// VQF's sagittal angle of every segment over `init..end`, started fresh at `init`; `None`
/// when the inputs carry no 6-D signals.
pub(crate) fn sagittal_angles(data: &PreparedInputs, run: Run) -> Option<Vec<Vec<f64>>> {
    let imus = data.imu6.as_ref()?;
    Some(
        imus.iter()
            .map(|imu| {
                let mut vqf = Vqf::new(data.dt, VqfParams::default());
                let mut out = Vec::with_capacity(run.end - run.init);
                let mut previous: Option<f64> = None;
                for k in run.init..run.end {
                    let gyr = std::array::from_fn(|a| imu.gyr_deg_s[a][k].to_radians());
                    let acc = std::array::from_fn(|a| imu.acc[a][k]);
                    vqf.update(gyr, acc);
                    let mut angle = sagittal_deg(&vqf.quat6d(), &imu.mapping);
                    if let Some(p) = previous {
                        angle -= 360.0 * ((angle - p) / 360.0).round();
                    }
                    previous = Some(angle);
                    out.push(angle);
                }
                out
            })
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trial::SignedAxis;

    /// One row of a fixture written by `tests/fixtures/vqf/gen.py`.
    struct Row {
        gyr: [f64; 3],
        acc: [f64; 3],
        quat: [f64; 4],
        bias: [f64; 3],
        rest: bool,
    }

    fn fixture(name: &str) -> (f64, Vec<Row>) {
        let path = format!("{}/tests/fixtures/vqf/{name}.csv", env!("CARGO_MANIFEST_DIR"));
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        let header = text.lines().next().expect("a comment line");
        let ts: f64 = header
            .trim_start_matches("# ts=")
            .split(';')
            .next()
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("{path}: first line names ts"));
        let rows = csv::ReaderBuilder::new()
            .comment(Some(b'#'))
            .from_reader(text.as_bytes())
            .into_records()
            .map(|r| r.expect("a CSV record").iter().map(|v| v.parse::<f64>().expect("a number")).collect::<Vec<_>>())
            .map(|v| Row {
                gyr: [v[0], v[1], v[2]],
                acc: [v[3], v[4], v[5]],
                quat: [v[6], v[7], v[8], v[9]],
                bias: [v[10], v[11], v[12]],
                rest: v[13] == 1.0,
            })
            .collect();
        (ts, rows)
    }

    /// Our VQF against the authors' implementation, sample by sample: quaternion (up to
    /// sign), bias and rest flag.
    fn check_against_reference(name: &str) {
        let (ts, rows) = fixture(name);
        assert!(rows.len() > 500, "{name}: fixture too short");
        let mut vqf = Vqf::new(ts, VqfParams::default());
        let (mut worst_q, mut worst_b) = (0.0f64, 0.0f64);
        for (k, row) in rows.iter().enumerate() {
            vqf.update(row.gyr, row.acc);
            let q = vqf.quat6d();
            let ours = [q.w, q.i, q.j, q.k];
            let sign = if ours.iter().zip(&row.quat).map(|(a, b)| a * b).sum::<f64>() < 0.0 { -1.0 } else { 1.0 };
            for c in 0..4 {
                worst_q = worst_q.max((sign * ours[c] - row.quat[c]).abs());
            }
            for c in 0..3 {
                worst_b = worst_b.max((vqf.bias()[c] - row.bias[c]).abs());
            }
            assert_eq!(vqf.rest_detected(), row.rest, "{name}: rest flag at sample {k}");
        }
        assert!(worst_q < 1e-9, "{name}: quaternion differs from the reference by {worst_q:e}");
        assert!(worst_b < 1e-9, "{name}: bias differs from the reference by {worst_b:e} rad/s");
    }

    #[test]
    fn matches_the_reference_implementation_at_rest_and_in_motion() {
        check_against_reference("walk50");
    }

    #[test]
    fn matches_the_reference_implementation_with_a_clipped_bias() {
        check_against_reference("fast100");
    }

    #[test]
    fn fixtures_exercise_rest_and_bias_estimation() {
        // Guards the fixtures themselves. walk50: rest is detected, and the bias estimate ends
        // near the simulated bias (0.4, −0.8, 1.2) °/s. fast100: a 3 °/s bias exceeds the clip,
        // which keeps rest detection off, so only motion bias estimation runs.
        let (_, walk) = fixture("walk50");
        assert!(walk.iter().filter(|r| r.rest).count() > 50);
        let last = walk.last().unwrap();
        for (b, truth) in last.bias.iter().zip([0.4, -0.8, 1.2]) {
            assert!((b.to_degrees() - truth).abs() < 0.15, "bias {} °/s vs {truth}", b.to_degrees());
        }
        let (_, fast) = fixture("fast100");
        assert!(fast.iter().all(|r| !r.rest));
    }

    #[test]
    fn low_pass_coefficients_are_the_butterworth_ones() {
        // The reference implementation's coefficients for τ = 3 s at 50 Hz.
        let lp = LowPass::<2>::new(3.0, 0.02);
        let b = [2.2074893834983313e-05, 4.4149787669966625e-05, 2.2074893834983313e-05];
        let a = [-1.986666862234455, 0.9867551618097946];
        for i in 0..3 {
            assert!((lp.b[i] - b[i]).abs() < 1e-15 * b[i].abs().max(1.0));
        }
        for i in 0..2 {
            assert!((lp.a[i] - a[i]).abs() < 1e-14);
        }
        // Unit DC gain: a constant input passes unchanged after the warm-up.
        let mut lp = LowPass::<2>::new(3.0, 0.02);
        let mut y = [0.0; 2];
        for _ in 0..2000 {
            y = lp.step([1.5, -2.0]);
        }
        assert!((y[0] - 1.5).abs() < 1e-9 && (y[1] + 2.0).abs() < 1e-9, "{y:?}");
    }

    #[test]
    fn sagittal_projection_of_a_static_segment_is_the_accelerometer_angle() {
        let mapping = SagittalMapping {
            gyro_axis: SignedAxis::new(2, false),
            accel_cos_axis: SignedAxis::new(1, false),
            accel_sin_axis: SignedAxis::new(0, true),
        };
        for theta in [-170.0f64, -60.0, -5.0, 0.0, 30.0, 95.0, 179.0] {
            // A static segment at θ: specific force g·(−sin θ, cos θ, 0) reads θa = θ.
            let (s, c) = theta.to_radians().sin_cos();
            let acc = [-9.81 * s, 9.81 * c, 0.0];
            let theta_a = crate::inputs::accel_angle_deg(acc, &mapping);
            assert!((theta_a - theta).abs() < 1e-9);
            // The first sample snaps the inclination to the accelerometer.
            let mut vqf = Vqf::new(0.01, VqfParams::default());
            vqf.update([0.0; 3], acc);
            let theta_vqf = sagittal_deg(&vqf.quat6d(), &mapping);
            assert!((theta_vqf - theta).abs() < 1e-9, "θ {theta}: VQF says {theta_vqf} after one sample");
            // Later the clipped first innovations leave a transient bias estimate that rest
            // detection removes again; after 20 s the angle is back on θa.
            for _ in 0..2000 {
                vqf.update([0.0; 3], acc);
            }
            let theta_vqf = sagittal_deg(&vqf.quat6d(), &mapping);
            assert!((theta_vqf - theta).abs() < 1e-3, "θ {theta}: VQF says {theta_vqf} after 20 s");
        }
    }
}
