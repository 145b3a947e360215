//! Shared test fixtures: synthetic filter inputs with known truth, and the optional real
//! recordings under ../shared.
#![allow(dead_code)]

pub mod real;

use optimizer::inputs::{FilterInputs, InputConfig, JointInputs, SegmentInputs, integrate_trapezoidal};
use optimizer::numeric::SeededRng;

/// Gait-like filter inputs for `segments` segments (chained by joints) over `len` samples at
/// 50 Hz: true angles from periodic curves, gyro with bias and noise, an accelerometer angle
/// corrupted in proportion to the segment's angular acceleration (so gating matters), and
/// ρ following that corruption.
pub fn synthetic_inputs(seed: u64, segments: usize, len: usize) -> FilterInputs {
    let dt = 0.02;
    let mut rng = SeededRng::new(seed, 0);
    let mut segs = Vec::new();
    let mut truth = Vec::new();
    for i in 0..segments {
        let amp = 5.0 + 10.0 * i as f64;
        let phase = 0.7 * i as f64;
        let f = 1.0 / 1.8;
        let w = std::f64::consts::TAU * f;
        let theta: Vec<f64> = (0..len)
            .map(|k| {
                let t = k as f64 * dt;
                amp * (w * t + phase).sin() + 0.3 * amp * (2.0 * w * t).sin() + 2.0
            })
            .collect();
        let bias = 0.4 * rng.normal();
        let rate: Vec<f64> = (0..len)
            .map(|k| {
                let t = k as f64 * dt;
                amp * w * (w * t + phase).cos() + 0.6 * amp * w * (2.0 * w * t).cos() + bias + 0.2 * rng.normal()
            })
            .collect();
        let accel_noise: Vec<f64> = (0..len)
            .map(|k| {
                let t = k as f64 * dt;
                let alpha = (amp * w * w * (w * t + phase).sin()).abs() / 50.0;
                alpha * rng.normal()
            })
            .collect();
        let accel_angle_deg: Vec<f64> =
            theta.iter().zip(&accel_noise).map(|(t, e)| t + e + 0.3 * rng.normal()).collect();
        let reliability: Vec<f64> = accel_noise.iter().map(|e| (e.abs() * 0.3 + 0.05 * rng.normal()).abs()).collect();
        let reference_deg: Vec<f64> = theta.iter().map(|t| t + 0.1 * rng.normal()).collect();
        segs.push(SegmentInputs {
            name: format!("s{i}"),
            integrated_deg: integrate_trapezoidal(&rate, dt),
            accel_angle_deg,
            rate_deg_s: rate,
            reliability,
            reference_deg,
        });
        truth.push(theta);
    }
    let joints = (1..segments)
        .map(|i| {
            let sign = if i % 2 == 0 { -1.0 } else { 1.0 };
            JointInputs {
                name: format!("j{i}"),
                proximal: i - 1,
                distal: i,
                sign,
                offset_deg: 1.5,
                angle_deg: (0..len)
                    .map(|k| sign * (truth[i - 1][k] - truth[i][k]) + 1.5 + 0.2 * rng.normal())
                    .collect(),
            }
        })
        .collect();
    FilterInputs { dt, config: InputConfig::default(), segments: segs, joints }
}

/// The directory of the project's shared data, if present (a fresh clone has none).
pub fn shared_dir() -> Option<std::path::PathBuf> {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared");
    p.is_dir().then(|| p.canonicalize().unwrap())
}
