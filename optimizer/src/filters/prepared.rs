//! Filter inputs rearranged for the kernels: everything that does not depend on the
//! parameters is computed once per (trial, calibration), laid out sample-major so a step
//! reads one contiguous row.
//!
//! With Ω the integrated rate and c = θ₀ − Ω[init] the window's gyro offset
//! (see [`crate::inputs`]), the error-state filters need per step only
//!
//! * the innovation base `d = θa − Ω`, so that `z = θa − θg = d − c`;
//! * the error base `e = Ω − θ_ref`, so that `θ̂ − θ_ref = e + c + Δθ̂`;
//! * ρ, and for the Markovian filter the most reliable IMU Θ and ρ_min;
//! * the joint base `je = θe − s(Ω_p − Ω_d) − offset`, so that
//!   `ze = θe − (s(θg_p − θg_d) + offset) = je − s(c_p − c_d)`.

use crate::inputs::FilterInputs;

/// Precomputed, parameter-independent kernel inputs.
#[derive(Clone, Debug)]
pub struct PreparedInputs {
    pub inputs: FilterInputs,
    pub segments: usize,
    pub joints: usize,
    pub len: usize,
    pub dt: f64,
    /// `d[k * segments + i]`.
    pub d: Vec<f64>,
    /// `e[k * segments + i]`.
    pub e: Vec<f64>,
    /// `rho[k * segments + i]`.
    pub rho: Vec<f64>,
    /// Θ[k]: the segment with the smallest ρ (lowest index on ties).
    pub most_reliable: Vec<u16>,
    /// ρ_min[k].
    pub rho_min: Vec<f64>,
    /// `je[k * joints + j]`.
    pub je: Vec<f64>,
    /// Per joint: (proximal, distal, sign).
    pub joint_links: Vec<(usize, usize, f64)>,
    /// `referenced[k * segments + i]`: how many of samples `0..k` have a reference for
    /// segment i (NaN reference = a gap, not scored); `len + 1` rows.
    pub referenced: Vec<u32>,
    /// `lp_in[k * segments + i]`: the sagittal accelerometer vector in the frame of Ω,
    /// ‖f‖(cos d, sin d) with d = θa − Ω, for the `lp-local` filter's low-pass. ‖f‖ is the
    /// magnitude of the two sagittal axes when the 6-D signals are attached, else g.
    pub lp_in: Vec<[f64; 2]>,
    /// Every segment's 6-D signals, for the `vqf` baseline (absent for inputs built from
    /// sagittal signals only).
    pub imu6: Option<Vec<super::vqf::SegmentImu6>>,
}

/// Which samples a filter run covers: it starts at `init` (x = 0, P = P₀, gyro angle
/// initialised there), runs to `end` (exclusive) and is scored on `score_start..end`.
/// A `cold` run has `init == score_start`; a `warm` run starts earlier.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Run {
    pub init: usize,
    pub score_start: usize,
    pub end: usize,
}

impl Run {
    pub fn cold(start: usize, end: usize) -> Self {
        Self { init: start, score_start: start, end }
    }

    pub fn scored_len(&self) -> usize {
        self.end - self.score_start
    }

    pub fn check(&self, len: usize) -> Result<(), String> {
        if self.init <= self.score_start && self.score_start < self.end && self.end <= len {
            Ok(())
        } else {
            Err(format!(
                "invalid run: need init ≤ score_start < end ≤ {len}, found init {}, score_start {}, end {}",
                self.init, self.score_start, self.end
            ))
        }
    }
}

impl PreparedInputs {
    pub fn new(inputs: FilterInputs) -> Self {
        let n = inputs.segments.len();
        let nj = inputs.joints.len();
        let len = inputs.len();
        let mut d = Vec::with_capacity(len * n);
        let mut e = Vec::with_capacity(len * n);
        let mut rho = Vec::with_capacity(len * n);
        let mut most_reliable = Vec::with_capacity(len);
        let mut rho_min = Vec::with_capacity(len);
        let mut je = Vec::with_capacity(len * nj);
        for k in 0..len {
            let mut best = (0u16, f64::INFINITY);
            for (i, s) in inputs.segments.iter().enumerate() {
                d.push(s.accel_angle_deg[k] - s.integrated_deg[k]);
                e.push(s.integrated_deg[k] - s.reference_deg[k]);
                rho.push(s.reliability[k]);
                if s.reliability[k] < best.1 {
                    best = (i as u16, s.reliability[k]);
                }
            }
            most_reliable.push(best.0);
            rho_min.push(best.1);
            for j in &inputs.joints {
                let omega = |i: usize| inputs.segments[i].integrated_deg[k];
                je.push(j.angle_deg[k] - j.sign * (omega(j.proximal) - omega(j.distal)) - j.offset_deg);
            }
        }
        let joint_links = inputs.joints.iter().map(|j| (j.proximal, j.distal, j.sign)).collect();
        let mut referenced = vec![0u32; (len + 1) * n];
        for k in 0..len {
            for i in 0..n {
                let has = u32::from(!inputs.segments[i].reference_deg[k].is_nan());
                referenced[(k + 1) * n + i] = referenced[k * n + i] + has;
            }
        }
        let g = inputs.config.gravity;
        let lp_in = d.iter().map(|&d| gyro_frame(g, d)).collect();
        Self {
            lp_in,
            segments: n,
            joints: nj,
            len,
            dt: inputs.dt,
            d,
            e,
            rho,
            most_reliable,
            rho_min,
            je,
            joint_links,
            referenced,
            inputs,
            imu6: None,
        }
    }

    /// How many of `run`'s scored samples have a reference for segment `i`.
    pub fn referenced_samples(&self, i: usize, run: &Run) -> usize {
        let n = self.segments;
        (self.referenced[run.end * n + i] - self.referenced[run.score_start * n + i]) as usize
    }

    /// Attach the 6-D signals (one entry per segment) the `vqf` baseline needs.
    pub fn with_imu6(mut self, imu6: Vec<super::vqf::SegmentImu6>) -> Self {
        assert_eq!(imu6.len(), self.segments, "one 6-D signal set per segment");
        assert!(imu6.iter().all(|s| s.acc.iter().chain(&s.gyr_deg_s).all(|v| v.len() == self.len)));
        for (i, s) in imu6.iter().enumerate() {
            for k in 0..self.len {
                let f = [s.acc[0][k], s.acc[1][k], s.acc[2][k]];
                let norm = s.mapping.accel_sin_axis.pick(f).hypot(s.mapping.accel_cos_axis.pick(f));
                self.lp_in[k * self.segments + i] = gyro_frame(norm, self.d[k * self.segments + i]);
            }
        }
        self.imu6 = Some(imu6);
        self
    }

    /// The gyro offsets c = θ₀ − Ω[init] of every segment for a run initialised at `init`.
    pub fn gyro_offsets(&self, init: usize) -> Vec<f64> {
        (0..self.segments).map(|i| self.inputs.gyro_offset_deg(i, init)).collect()
    }
}

/// The vector of magnitude `norm` at angle `d_deg`.
fn gyro_frame(norm: f64, d_deg: f64) -> [f64; 2] {
    let (sin, cos) = d_deg.to_radians().sin_cos();
    [norm * cos, norm * sin]
}
