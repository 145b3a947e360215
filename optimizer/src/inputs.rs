//! Filter inputs (SPEC §5): what every filter and baseline reads, computed once per
//! (trial, calibration).
//!
//! * accelerometer angle θaᵢ = atan2(a_sin, a_cos), where `a_cos` and `a_sin` are the
//!   manifest's signed axes reading `g·cos θ` and `g·sin θ` on a static segment — so θaᵢ = θᵢ
//!   when the segment is static;
//! * integrated gyro angle: the sagittal rate integrated with the **trapezoidal rule**
//!   (`Ω[k] = Ω[k−1] + T·(ω[k−1] + ω[k])/2`, `Ω[0] = 0`, `T = 1/fs`), so the gyro angle of a
//!   window starting at sample `s` is `θgᵢ[k] = θ₀ + Ω[k] − Ω[s]` with θ₀ the initial angle
//!   ([`InitialAngle`]);
//! * reliability ρᵢ = | ‖aᵢ‖ − g | in m/s², ‖aᵢ‖ over all three axes;
//! * joint model: measured θeⱼ, and the gyro-based estimate sⱼ(θg_prox − θg_dist) + offsetⱼ.

use serde::{Deserialize, Serialize};

use crate::trial::{PhysicalImu, SagittalMapping, Trial};

/// How the gyro angle is initialised at a window start (a pinned convention, SPEC §6).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum InitialAngle {
    /// The accelerometer angle at the start sample (the paper's choice).
    #[default]
    AtStart,
    /// The mean accelerometer angle over `samples` samples starting at the start sample.
    MeanOver { samples: usize },
}

/// Settings of the input computation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct InputConfig {
    /// g in the reliability test, m/s² (default 9.81).
    #[serde(default = "default_gravity")]
    pub gravity: f64,
    #[serde(default)]
    pub initial_angle: InitialAngle,
}

fn default_gravity() -> f64 {
    9.81
}

impl Default for InputConfig {
    fn default() -> Self {
        Self { gravity: default_gravity(), initial_angle: InitialAngle::default() }
    }
}

/// The per-sample inputs of one segment.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct SegmentInputs {
    pub name: String,
    /// θa, degrees.
    pub accel_angle_deg: Vec<f64>,
    /// Sagittal rate dθ/dt, deg/s.
    pub rate_deg_s: Vec<f64>,
    /// Ω: the rate integrated from the trial's first sample (trapezoidal), degrees.
    pub integrated_deg: Vec<f64>,
    /// ρ = | ‖a‖ − g |, m/s².
    pub reliability: Vec<f64>,
    /// Optical reference angle, degrees.
    pub reference_deg: Vec<f64>,
}

/// The per-sample inputs of one joint sensor.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct JointInputs {
    pub name: String,
    pub proximal: usize,
    pub distal: usize,
    pub sign: f64,
    pub offset_deg: f64,
    /// Measured θe, degrees.
    pub angle_deg: Vec<f64>,
}

/// All inputs of a trial under one calibration.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct FilterInputs {
    /// T = 1/fs, seconds.
    pub dt: f64,
    pub config: InputConfig,
    pub segments: Vec<SegmentInputs>,
    pub joints: Vec<JointInputs>,
}

/// θa from one accelerometer sample (m/s²), degrees.
pub fn accel_angle_deg(acc: [f64; 3], mapping: &SagittalMapping) -> f64 {
    mapping.accel_sin_axis.pick(acc).atan2(mapping.accel_cos_axis.pick(acc)).to_degrees()
}

/// ρ from one accelerometer sample (m/s²).
pub fn reliability(acc: [f64; 3], gravity: f64) -> f64 {
    ((acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2]).sqrt() - gravity).abs()
}

/// Ω: trapezoidal integral of `rate` with step `dt`, starting at 0.
pub fn integrate_trapezoidal(rate: &[f64], dt: f64) -> Vec<f64> {
    let mut out = Vec::with_capacity(rate.len());
    let mut acc = 0.0;
    for (k, &w) in rate.iter().enumerate() {
        if k > 0 {
            acc += 0.5 * dt * (rate[k - 1] + w);
        }
        out.push(acc);
    }
    out
}

impl FilterInputs {
    /// Compute the inputs of `trial` from its physical signals (one entry per segment).
    pub fn new(trial: &Trial, physical: &[PhysicalImu], config: InputConfig) -> Self {
        assert_eq!(physical.len(), trial.segments.len(), "one physical signal set per segment");
        let dt = trial.dt();
        let segments = trial
            .segments
            .iter()
            .zip(physical)
            .map(|(seg, p)| {
                let n = p.acc[0].len();
                let sample = |k: usize| [p.acc[0][k], p.acc[1][k], p.acc[2][k]];
                let gyro = seg.mapping.gyro_axis;
                let rate: Vec<f64> = (0..n).map(|k| gyro.sign() * p.gyr[gyro.axis][k]).collect();
                SegmentInputs {
                    name: seg.name.clone(),
                    accel_angle_deg: (0..n).map(|k| accel_angle_deg(sample(k), &seg.mapping)).collect(),
                    integrated_deg: integrate_trapezoidal(&rate, dt),
                    rate_deg_s: rate,
                    reliability: (0..n).map(|k| reliability(sample(k), config.gravity)).collect(),
                    reference_deg: seg.reference_deg.clone(),
                }
            })
            .collect();
        let joints = trial
            .joints
            .iter()
            .map(|j| JointInputs {
                name: j.name.clone(),
                proximal: j.proximal,
                distal: j.distal,
                sign: j.sign,
                offset_deg: j.offset_deg,
                angle_deg: j.angle_deg.clone(),
            })
            .collect();
        Self { dt, config, segments, joints }
    }

    pub fn len(&self) -> usize {
        self.segments.first().map_or(0, |s| s.accel_angle_deg.len())
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// θ₀ of segment `i` for a window starting at sample `start`.
    pub fn initial_angle_deg(&self, i: usize, start: usize) -> f64 {
        let a = &self.segments[i].accel_angle_deg;
        match self.config.initial_angle {
            InitialAngle::AtStart => a[start],
            InitialAngle::MeanOver { samples } => {
                let end = (start + samples.max(1)).min(a.len());
                a[start..end].iter().sum::<f64>() / (end - start) as f64
            }
        }
    }

    /// The constant `c = θ₀ − Ω[start]` such that θg[k] = Ω[k] + c for the window at `start`.
    pub fn gyro_offset_deg(&self, i: usize, start: usize) -> f64 {
        self.initial_angle_deg(i, start) - self.segments[i].integrated_deg[start]
    }

    /// θg of segment `i` over `start..end` for a window initialised at `start`.
    pub fn gyro_angle_deg(&self, i: usize, start: usize, end: usize) -> Vec<f64> {
        let c = self.gyro_offset_deg(i, start);
        self.segments[i].integrated_deg[start..end].iter().map(|w| w + c).collect()
    }

    /// The joint model's gyro-based estimate of joint `j` at sample `k` for gyro angles
    /// initialised at `start`: sⱼ(θg_prox − θg_dist) + offsetⱼ.
    pub fn joint_estimate_deg(&self, j: usize, start: usize, k: usize) -> f64 {
        let joint = &self.joints[j];
        let gp = self.segments[joint.proximal].integrated_deg[k] + self.gyro_offset_deg(joint.proximal, start);
        let gd = self.segments[joint.distal].integrated_deg[k] + self.gyro_offset_deg(joint.distal, start);
        joint.sign * (gp - gd) + joint.offset_deg
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trial::SignedAxis;

    #[test]
    fn trapezoid_integrates_a_line_exactly() {
        let dt = 0.02;
        let rate: Vec<f64> = (0..100).map(|k| 3.0 + 2.0 * k as f64 * dt).collect();
        let omega = integrate_trapezoidal(&rate, dt);
        for (k, w) in omega.iter().enumerate() {
            let t = k as f64 * dt;
            assert!((w - (3.0 * t + t * t)).abs() < 1e-12);
        }
    }

    #[test]
    fn accel_angle_of_a_static_segment_is_its_angle_under_any_mapping() {
        let g = 9.81;
        for (cos, sin) in [(1usize, 0usize), (0, 1), (2, 0), (1, 2)] {
            for neg_cos in [false, true] {
                for neg_sin in [false, true] {
                    let m = SagittalMapping {
                        gyro_axis: SignedAxis::new(2, false),
                        accel_cos_axis: SignedAxis::new(cos, neg_cos),
                        accel_sin_axis: SignedAxis::new(sin, neg_sin),
                    };
                    for deg in [-80.0f64, -20.0, 0.0, 13.0, 65.0] {
                        let th = deg.to_radians();
                        let mut a = [0.0; 3];
                        a[cos] = m.accel_cos_axis.sign() * g * th.cos();
                        a[sin] = m.accel_sin_axis.sign() * g * th.sin();
                        assert!((accel_angle_deg(a, &m) - deg).abs() < 1e-12);
                        assert!(reliability(a, g) < 1e-12);
                    }
                }
            }
        }
    }
}
