//! Gait kinematics: the true sagittal segment angles of slow treadmill walking over time.
//!
//! One gait cycle (stride) runs from right heel strike (phase 0) to the next. The shapes of
//! the curves are [`GaitCurves`]: periodic splines through key points for the trunk/pelvis
//! angle, the thigh angle, knee flexion and ankle dorsiflexion, chosen after normative gait
//! data and scaled to the bands of SPEC §12 (thigh about +25/−15°, knee flexion up to about
//! 55° with a loading-response bump, ankle about ±15°, trunk a few degrees with forward lean).
//! Absolute angles of the chain follow from the joint definitions:
//! θ_shank = θ_thigh − knee flexion, θ_foot = θ_shank + ankle dorsiflexion.
//!
//! Stride-to-stride variability ([`GaitTrajectory`]): every stride gets its own period and
//! amplitude factors, drawn once from the seed. Per-stride values are joined by natural cubic
//! splines — the stride frequency over time, the amplitudes over phase — so that angle,
//! rate and angular acceleration stay continuous; phase is the exact integral of frequency.

use super::curves::{Jet, PeriodicCurve, UniformSpline};
use crate::numeric::SeededRng;

/// Segments simulated, proximal to distal (right leg and pelvis/trunk).
pub const SEGMENTS: [&str; 4] = ["trunk", "thigh", "shank", "foot"];

/// Index of each segment in [`SEGMENTS`].
pub const TRUNK: usize = 0;
pub const THIGH: usize = 1;
pub const SHANK: usize = 2;
pub const FOOT: usize = 3;

/// The joints between them (name, proximal, distal) — hip flexion, knee flexion, ankle
/// dorsiflexion.
pub const JOINTS: [(&str, usize, usize); 3] = [("hip", TRUNK, THIGH), ("knee", THIGH, SHANK), ("ankle", SHANK, FOOT)];

/// The right leg's toe-off, as a fraction of the stride (stance is a little longer than the
/// usual 60% at this slow speed).
pub const TOE_OFF_PHASE: f64 = 0.63;

/// The periodic shapes of one stride, in degrees over phase 0…1 (0 = right heel strike).
#[derive(Clone, Debug)]
pub struct GaitCurves {
    /// Trunk/pelvis absolute angle (negative = forward lean).
    pub trunk: PeriodicCurve,
    /// Thigh absolute angle (positive = knee ahead of the hip).
    pub thigh: PeriodicCurve,
    /// Knee flexion, θ_thigh − θ_shank.
    pub knee: PeriodicCurve,
    /// Ankle dorsiflexion, θ_foot − θ_shank.
    pub ankle: PeriodicCurve,
}

impl GaitCurves {
    /// The default shapes. Key points follow the textbook pattern of each joint; the ankle's
    /// stance values are set so that the foot is flat (θ_foot ≈ 0) from about 12% to 40% of
    /// the stride, as on a treadmill belt.
    pub fn slow_treadmill_walking() -> Self {
        Self {
            // About 5° of forward lean with a twice-per-stride pitch oscillation of ±1.5°.
            trunk: PeriodicCurve::new(
                &(0..12)
                    .map(|k| {
                        let u = k as f64 / 12.0;
                        let tau = std::f64::consts::TAU;
                        (u, -5.0 + 1.5 * (2.0 * tau * u + 0.5).sin() + 0.5 * (tau * u).sin())
                    })
                    .collect::<Vec<_>>(),
            ),
            // Flexed at heel strike, extending through stance to about −15° just before
            // toe-off, flexing through swing to a peak of about +25° in terminal swing.
            thigh: PeriodicCurve::new(&[
                (0.00, 22.0),
                (0.10, 20.0),
                (0.20, 13.0),
                (0.30, 5.0),
                (0.40, -4.5),
                (0.50, -12.5),
                (0.56, -14.8),
                (0.63, -12.0),
                (0.70, -4.0),
                (0.80, 12.0),
                (0.88, 23.5),
                (0.94, 25.0),
            ]),
            // Loading-response bump (about 17° at 13%), near extension in mid-stance, the swing
            // peak of about 55° at 74%, extension again before heel strike.
            knee: PeriodicCurve::new(&[
                (0.00, 4.0),
                (0.05, 10.0),
                (0.13, 17.0),
                (0.22, 12.0),
                (0.32, 6.0),
                (0.42, 4.5),
                (0.50, 8.0),
                (0.56, 17.0),
                (0.63, 35.0),
                (0.69, 50.0),
                (0.745, 55.0),
                (0.82, 44.0),
                (0.90, 18.0),
                (0.96, 5.0),
            ]),
            // Plantarflexion after heel strike, dorsiflexion as the shank rotates over the
            // flat foot, push-off plantarflexion to about −15° at toe-off, neutral in swing.
            ankle: PeriodicCurve::new(&[
                (0.00, 1.0),
                (0.06, -3.0),
                (0.12, -2.0),
                (0.20, 0.0),
                (0.30, 1.5),
                (0.38, 6.5),
                (0.46, 10.0),
                (0.52, 9.0),
                (0.58, 1.0),
                (0.63, -13.5),
                (0.68, -10.0),
                (0.76, -3.0),
                (0.86, 1.0),
                (0.94, 1.0),
            ]),
        }
    }
}

/// Settings of the gait model.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GaitConfig {
    /// Mean stride period, s (1.8 s: slow exoskeleton gait at 1.5 km/h).
    pub stride_period_s: f64,
    /// Stride-to-stride coefficient of variation of the period (2%, healthy gait).
    pub stride_period_cv: f64,
    /// Periods are kept within these bounds, s.
    pub stride_period_limits_s: (f64, f64),
    /// Stride-to-stride coefficient of variation of the thigh, knee and ankle excursions.
    pub amplitude_cv: f64,
    /// Stride-to-stride coefficient of variation of the trunk oscillation.
    pub trunk_amplitude_cv: f64,
}

impl Default for GaitConfig {
    fn default() -> Self {
        Self {
            stride_period_s: 1.8,
            stride_period_cv: 0.02,
            stride_period_limits_s: (1.65, 1.95),
            amplitude_cv: 0.03,
            trunk_amplitude_cv: 0.08,
        }
    }
}

/// The state of the gait at one instant.
#[derive(Clone, Copy, Debug, Default)]
pub struct GaitState {
    /// Stride phase (integer = right heel strike); d1 is the stride frequency (1/s), d2 its rate.
    pub phase: Jet,
    /// Absolute angle of each segment, with rate (deg/s) and angular acceleration (deg/s²).
    pub segments: [Jet; 4],
}

impl GaitState {
    /// A joint angle (hip/knee/ankle as in [`JOINTS`]), degrees.
    pub fn joint_deg(&self, joint: usize) -> f64 {
        let s = &self.segments;
        match joint {
            0 => s[THIGH].value - s[TRUNK].value,
            1 => s[THIGH].value - s[SHANK].value,
            _ => s[FOOT].value - s[SHANK].value,
        }
    }
}

/// How the angles evolve: walking, or a fixed pose (for tests of static sensor behaviour).
#[derive(Clone, Debug)]
pub enum GaitTrajectory {
    Walking(Box<Walking>),
    /// Constant segment angles, degrees.
    Static([f64; 4]),
}

/// Walking with stride-to-stride variability.
#[derive(Clone, Debug)]
pub struct Walking {
    curves: GaitCurves,
    /// Stride frequency over time (1/s), one knot per mean stride period.
    frequency: UniformSpline,
    /// Phase at the frequency spline's first knot.
    phase_start: f64,
    /// Amplitude factors over phase (one knot per stride): trunk, thigh, knee, ankle.
    amplitude: [UniformSpline; 4],
    /// Stride periods as drawn (for documentation and tests).
    pub drawn_periods_s: Vec<f64>,
}

impl GaitTrajectory {
    /// Walking over `0..duration_s` (with margins), random parts from `seed`.
    pub fn walking(config: &GaitConfig, duration_s: f64, seed: u64) -> Self {
        let period = config.stride_period_s;
        let margin = 3;
        let knots = (duration_s / period).ceil() as usize + 2 * margin + 1;
        let mut rng = SeededRng::derived(seed, &["sim", "gait", "stride_period"]);
        let (lo, hi) = config.stride_period_limits_s;
        let periods: Vec<f64> =
            (0..knots).map(|_| (period * (1.0 + config.stride_period_cv * rng.normal())).clamp(lo, hi)).collect();
        let start = -(margin as f64) * period;
        let frequency = UniformSpline::new(start, period, periods.iter().map(|p| 1.0 / p).collect());
        // Start the trial at a random point of the cycle, as a recording cut from steady walking.
        let phase_at_zero = SeededRng::derived(seed, &["sim", "gait", "initial_phase"]).uniform();
        let phase_start = phase_at_zero - frequency.integral(0.0);
        // Amplitude knots over phase cover the phases the trial can reach (frequency ≤ 1/lo).
        let phase_lo = (phase_start - 1.0).floor();
        let strides = (knots as f64 * hi / lo).ceil() as usize + 4;
        let amplitude = std::array::from_fn(|c| {
            let (label, cv) = match c {
                0 => ("trunk", config.trunk_amplitude_cv),
                1 => ("thigh", config.amplitude_cv),
                2 => ("knee", config.amplitude_cv),
                _ => ("ankle", config.amplitude_cv),
            };
            let mut rng = SeededRng::derived(seed, &["sim", "gait", "amplitude", label]);
            UniformSpline::new(phase_lo, 1.0, (0..strides).map(|_| 1.0 + cv * rng.normal()).collect())
        });
        GaitTrajectory::Walking(Box::new(Walking {
            curves: GaitCurves::slow_treadmill_walking(),
            frequency,
            phase_start,
            amplitude,
            drawn_periods_s: periods,
        }))
    }

    /// The gait at time `t` (s).
    pub fn at(&self, t: f64) -> GaitState {
        match self {
            GaitTrajectory::Static(angles) => {
                GaitState { phase: Jet::default(), segments: angles.map(|a| Jet { value: a, d1: 0.0, d2: 0.0 }) }
            }
            GaitTrajectory::Walking(w) => w.at(t),
        }
    }

    /// Times of right (phase integer) and left (phase half-integer) heel strikes in
    /// `t0..t1`, found on a grid of step `dt` and refined by bisection.
    pub fn heel_strikes(&self, t0: f64, t1: f64, dt: f64) -> Vec<HeelStrike> {
        let GaitTrajectory::Walking(w) = self else { return Vec::new() };
        let half_steps = |t: f64| (2.0 * w.phase(t)).floor();
        let mut out = Vec::new();
        let mut t = t0;
        let mut prev = half_steps(t);
        while t < t1 {
            let next_t = (t + dt).min(t1);
            let now = half_steps(next_t);
            if now > prev {
                let target = now / 2.0;
                let (mut lo, mut hi) = (t, next_t);
                for _ in 0..60 {
                    let mid = 0.5 * (lo + hi);
                    if w.phase(mid) < target { lo = mid } else { hi = mid }
                }
                out.push(HeelStrike { time_s: 0.5 * (lo + hi), right: (now as i64).rem_euclid(2) == 0 });
            }
            prev = now;
            t = next_t;
        }
        out
    }
}

/// One heel strike.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeelStrike {
    pub time_s: f64,
    /// The right (instrumented) leg; otherwise the left one.
    pub right: bool,
}

impl Walking {
    fn phase(&self, t: f64) -> f64 {
        self.phase_start + self.frequency.integral(t)
    }

    fn at(&self, t: f64) -> GaitState {
        let f = self.frequency.eval(t);
        let phase = Jet { value: self.phase(t), d1: f.value, d2: f.d1 };
        // A curve c scaled about its mean by the amplitude factor A(phase):
        // θ = m + A·(c − m); derivatives in time by the chain rule through the phase.
        let modulated = |curve: &PeriodicCurve, amp: &UniformSpline| {
            let c = curve.eval(phase.value);
            let a = amp.eval(phase.value);
            let m = curve.mean();
            let dev = c.value - m;
            let d_phase = a.d1 * dev + a.value * c.d1;
            let d2_phase = a.d2 * dev + 2.0 * a.d1 * c.d1 + a.value * c.d2;
            Jet {
                value: m + a.value * dev,
                d1: phase.d1 * d_phase,
                d2: phase.d2 * d_phase + phase.d1 * phase.d1 * d2_phase,
            }
        };
        let trunk = modulated(&self.curves.trunk, &self.amplitude[0]);
        let thigh = modulated(&self.curves.thigh, &self.amplitude[1]);
        let knee = modulated(&self.curves.knee, &self.amplitude[2]);
        let ankle = modulated(&self.curves.ankle, &self.amplitude[3]);
        let sub = |a: Jet, b: Jet| Jet { value: a.value - b.value, d1: a.d1 - b.d1, d2: a.d2 - b.d2 };
        let add = |a: Jet, b: Jet| Jet { value: a.value + b.value, d1: a.d1 + b.d1, d2: a.d2 + b.d2 };
        let shank = sub(thigh, knee);
        let foot = add(shank, ankle);
        GaitState { phase, segments: [trunk, thigh, shank, foot] }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_and_accelerations_are_the_derivatives_of_the_angles() {
        let g = GaitTrajectory::walking(&GaitConfig::default(), 60.0, 5);
        let eps = 1e-5;
        for t in [0.0, 3.3, 17.77, 42.1, 59.9] {
            let (a, b, c) = (g.at(t - eps), g.at(t), g.at(t + eps));
            for s in 0..4 {
                let rate = (c.segments[s].value - a.segments[s].value) / (2.0 * eps);
                let acc = (c.segments[s].d1 - a.segments[s].d1) / (2.0 * eps);
                assert!((rate - b.segments[s].d1).abs() < 1e-4, "segment {s} at {t}: {rate} vs {}", b.segments[s].d1);
                assert!(
                    (acc - b.segments[s].d2).abs() < 1e-2 * (1.0 + acc.abs() * 1e-3),
                    "{acc} vs {}",
                    b.segments[s].d2
                );
            }
        }
    }

    #[test]
    fn heel_strikes_alternate_and_are_a_stride_apart() {
        let g = GaitTrajectory::walking(&GaitConfig::default(), 60.0, 11);
        let hs = g.heel_strikes(0.0, 60.0, 0.01);
        assert!(hs.len() >= 60);
        assert!(hs.windows(2).all(|w| w[0].right != w[1].right));
        let right: Vec<f64> = hs.iter().filter(|h| h.right).map(|h| h.time_s).collect();
        for w in right.windows(2) {
            assert!((1.6..=2.0).contains(&(w[1] - w[0])), "{}", w[1] - w[0]);
        }
    }
}
