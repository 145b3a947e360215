//! The exoskeleton's joint potentiometers and the optical motion-capture reference.
//!
//! * Potentiometers (1 kHz): a precision single-turn potentiometer with 340° electrical
//!   travel and ±0.25% independent linearity — the deviation from the ideal line is at most
//!   0.25% of the 340° full scale, 0.85°. The deviation is a smooth function of the wiper
//!   position (three low harmonics over the travel with random phases); the joint's range
//!   of motion occupies a part of the travel around its middle. The wiper voltage is read by
//!   a 12-bit ADC over the full travel (340°/4096 = 0.083° per step), which the exoskeleton's
//!   software reports in degrees; electrical noise of 0.03° RMS comes before the ADC.
//! * Optical reference (100 Hz): segment orientations from three-marker clusters, whose
//!   marker jitter (a few tenths of a millimetre on a cluster of about 10 cm) gives white
//!   angle noise of 0.15–0.3° RMS, largest for the small foot cluster. Both systems share
//!   the IMU's trigger, so their clocks are the IMU's.

use super::gait::GaitTrajectory;
use crate::numeric::SeededRng;

/// Potentiometer figures.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PotentiometerSpec {
    /// Electrical travel (the full scale of the linearity figure), degrees.
    pub full_scale_deg: f64,
    /// Independent linearity, fraction of full scale.
    pub linearity: f64,
    /// White electrical noise, degrees RMS.
    pub noise_deg: f64,
    /// ADC resolution, bits over the full travel.
    pub adc_bits: u32,
}

impl Default for PotentiometerSpec {
    fn default() -> Self {
        Self { full_scale_deg: 340.0, linearity: 0.0025, noise_deg: 0.03, adc_bits: 12 }
    }
}

impl PotentiometerSpec {
    /// The ADC step, degrees.
    pub fn step_deg(&self) -> f64 {
        self.full_scale_deg / f64::from(1u32 << self.adc_bits)
    }

    /// The largest linearity error, degrees.
    pub fn max_linearity_error_deg(&self) -> f64 {
        self.linearity * self.full_scale_deg
    }
}

/// One potentiometer's linearity error as a function of the joint angle.
#[derive(Clone, Debug)]
pub struct Linearity {
    full_scale: f64,
    amplitude: [f64; 3],
    phase: [f64; 3],
    max_error: f64,
}

impl Linearity {
    pub fn draw(spec: &PotentiometerSpec, rng: &mut SeededRng) -> Self {
        let raw: [f64; 3] = std::array::from_fn(|_| rng.uniform_in(0.2, 1.0));
        let total: f64 = raw.iter().sum();
        // Σ|aₕ| = 1 so that the error never exceeds the stated linearity.
        let amplitude = raw.map(|a| a / total);
        let phase = std::array::from_fn(|_| rng.uniform_in(0.0, std::f64::consts::TAU));
        Self { full_scale: spec.full_scale_deg, amplitude, phase, max_error: spec.max_linearity_error_deg() }
    }

    /// The error at joint angle `deg` (the joint's zero sits at mid-travel), degrees.
    pub fn error_deg(&self, deg: f64) -> f64 {
        let u = (deg + self.full_scale / 2.0) / self.full_scale;
        (0..3)
            .map(|h| self.amplitude[h] * (std::f64::consts::TAU * (h + 1) as f64 * u + self.phase[h]).sin())
            .sum::<f64>()
            * self.max_error
    }
}

/// The angles potentiometer `joint` of [`super::gait::JOINTS`] measures, given the true
/// joint angles at its sample times.
pub fn potentiometer(true_deg: &[f64], joint: usize, spec: &PotentiometerSpec, seed: u64, noise: bool) -> Vec<f64> {
    let name = super::gait::JOINTS[joint].0;
    let linearity = Linearity::draw(spec, &mut SeededRng::derived(seed, &["sim", "potentiometer", name, "linearity"]));
    let mut rng = SeededRng::derived(seed, &["sim", "potentiometer", name, "noise"]);
    let step = spec.step_deg();
    true_deg
        .iter()
        .map(|&truth| {
            let n = if noise { spec.noise_deg * rng.normal() } else { 0.0 };
            let analog = truth + linearity.error_deg(truth) + n;
            (analog / step).round() * step
        })
        .collect()
}

/// Optical marker-cluster angle noise per segment, degrees RMS (trunk, thigh, shank, foot).
pub const OPTICAL_NOISE_DEG: [f64; 4] = [0.15, 0.2, 0.2, 0.3];

/// The optical reference angle of segment `seg` at `times_s`.
pub fn optical(gait: &GaitTrajectory, seg: usize, times_s: &[f64], noise_deg: f64, seed: u64, noise: bool) -> Vec<f64> {
    let name = super::gait::SEGMENTS[seg];
    let mut rng = SeededRng::derived(seed, &["sim", "optical", name]);
    times_s
        .iter()
        .map(|&t| gait.at(t).segments[seg].value + if noise { noise_deg * rng.normal() } else { 0.0 })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linearity_error_stays_within_the_stated_fraction_of_full_scale() {
        let spec = PotentiometerSpec::default();
        for s in 0..20 {
            let l = Linearity::draw(&spec, &mut SeededRng::new(s, 0));
            let worst = (-1700..=1700).map(|k| l.error_deg(k as f64 * 0.1).abs()).fold(0.0, f64::max);
            assert!(worst <= 0.85 + 1e-12 && worst > 0.2, "{worst}");
        }
    }
}
