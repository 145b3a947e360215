//! The kinematic chain: from segment angles to what each IMU physically experiences.
//!
//! The global sagittal frame has X anterior, Y up and Z = X × Y (out of the subject's right
//! side). A segment at angle θ has axes x_s = (cos θ, sin θ), y_s = (−sin θ, cos θ), z_s = Z;
//! its long axis points proximally along +y_s. The chain is hip → knee → ankle, with the
//! trunk/pelvis above the hip:
//!
//! * knee = hip − L_thigh·y_thigh, ankle = knee − L_shank·y_shank;
//! * each sensor sits at a fixed offset (in its segment frame) from the segment's proximal
//!   joint (for the trunk: from the hip).
//!
//! The sensor point's acceleration is the hip's acceleration plus, per link, the second
//! derivative of R(θ)·o, which is R(θ)·(θ̈·J·o − θ̇²·o) with J the 90° rotation — evaluated
//! analytically from the gait's angle, rate and angular acceleration. The accelerometer reads
//! the specific force f = a − g_vec with g_vec = (0, −g, 0), expressed in the segment frame;
//! static, that is (g sin θ, g cos θ). The gyroscope's z_s rate is dθ/dt.
//!
//! On top of the rigid-body motion come:
//! * heel-strike impacts: a damped oscillation of the sensor point after each heel strike,
//!   largest at the foot and attenuated up the chain (the left heel strike reaches the pelvis
//!   and, weakly, the right stance leg). Their displacements are ≤ 3 mm, so they are treated
//!   as vibration of the attachment and left out of the angles;
//! * small out-of-plane motion, to first order: each segment rolls (about x_s) and rotates
//!   about its long axis (y_s) by a few degrees per stride, which the x_s and y_s gyroscope
//!   axes see as rates; the roll tilts gravity into z_s, and the hip sways sideways. The
//!   sagittal angle and the in-plane gravity components are kept exact (their second-order
//!   change, 1 − cos 4° ≈ 0.2%, is below the accelerometer's calibration errors).

use super::curves::Jet;
use super::gait::{FOOT, GaitState, HeelStrike, SHANK, THIGH, TRUNK};

/// Gravity used by the simulator, m/s² (the convention of `inputs`: g = 9.81).
pub const GRAVITY: f64 = 9.81;

/// Body dimensions and where the IMUs sit.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KinematicChain {
    /// Hip to knee, m (0.245 × height, Winter's anthropometric table).
    pub thigh_length_m: f64,
    /// Knee to ankle, m (0.246 × height).
    pub shank_length_m: f64,
    /// Sensor positions in their segment frames (x_s, y_s), m, from the proximal joint
    /// (trunk: from the hip; thigh: hip; shank: knee; foot: ankle).
    pub sensor_offsets_m: [[f64; 2]; 4],
    /// Hip vertical oscillation amplitude, m (twice per stride, lowest at heel strikes).
    pub hip_vertical_amplitude_m: f64,
    /// Hip fore-aft oscillation amplitude, m (twice per stride).
    pub hip_fore_aft_amplitude_m: f64,
    /// Hip lateral sway amplitude, m (once per stride).
    pub hip_lateral_amplitude_m: f64,
    /// Out-of-plane angle amplitudes per segment, degrees: (roll about x_s, rotation about y_s).
    pub out_of_plane_deg: [[f64; 2]; 4],
    /// Heel-strike impacts per segment.
    pub impacts: [Impact; 4],
}

/// A heel-strike transient: `a(t) = peak · e^{−t/τ} · sin(2π f t)` after the strike, along a
/// fixed direction of the global sagittal plane.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Impact {
    /// Amplitude after a right heel strike, m/s².
    pub peak_m_s2: f64,
    /// Fraction of it after a left heel strike.
    pub contralateral: f64,
    pub frequency_hz: f64,
    pub decay_s: f64,
}

/// Direction of the impact transient in the global frame: mostly up (the deceleration of the
/// falling limb), partly backward (the braking of the heel).
const IMPACT_DIRECTION: [f64; 2] = [-0.35, 0.9367496997597597];

/// How long after a heel strike its transient is still computed, in decay times.
const IMPACT_SPAN_DECAYS: f64 = 12.0;

impl KinematicChain {
    /// The chain of a 1.75 m subject in an H2-like exoskeleton.
    pub fn for_height(height_m: f64) -> Self {
        Self {
            thigh_length_m: 0.245 * height_m,
            shank_length_m: 0.246 * height_m,
            sensor_offsets_m: [
                // Trunk: on the exoskeleton's pelvis frame, behind and above the hip joint.
                [-0.12, 0.10],
                // Thigh: on the thigh link, 20 cm below the hip, slightly anterior.
                [0.02, -0.20],
                // Shank: on the shank link, 18 cm below the knee.
                [0.03, -0.18],
                // Foot: on the dorsum, 7 cm ahead of and 2 cm below the ankle joint.
                [0.07, -0.02],
            ],
            hip_vertical_amplitude_m: 0.0125,
            hip_fore_aft_amplitude_m: 0.01,
            hip_lateral_amplitude_m: 0.02,
            out_of_plane_deg: [[3.0, 4.0], [4.0, 5.0], [3.0, 5.0], [4.0, 3.0]],
            impacts: [
                Impact { peak_m_s2: 2.0, contralateral: 1.0, frequency_hz: 10.0, decay_s: 0.030 },
                Impact { peak_m_s2: 4.0, contralateral: 0.3, frequency_hz: 12.0, decay_s: 0.025 },
                Impact { peak_m_s2: 9.0, contralateral: 0.15, frequency_hz: 15.0, decay_s: 0.020 },
                Impact { peak_m_s2: 20.0, contralateral: 0.05, frequency_hz: 18.0, decay_s: 0.015 },
            ],
        }
    }
}

/// What one IMU experiences at one instant, in its segment frame (x_s, y_s, z_s).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SegmentMotion {
    /// Specific force, m/s².
    pub specific_force: [f64; 3],
    /// Angular rate, deg/s (z_s: dθ/dt).
    pub rate: [f64; 3],
}

/// A 2-vector rotated by θ (radians).
fn rotate(theta: f64, v: [f64; 2]) -> [f64; 2] {
    let (s, c) = theta.sin_cos();
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

/// The second time derivative of R(θ(t))·o for a fixed offset o (angles in degrees).
fn link_acceleration(angle: Jet, o: [f64; 2]) -> [f64; 2] {
    let (w, alpha) = (angle.d1.to_radians(), angle.d2.to_radians());
    // R(θ)·(α·J·o − ω²·o), J·o = (−o_y, o_x).
    rotate(angle.value.to_radians(), [-alpha * o[1] - w * w * o[0], alpha * o[0] - w * w * o[1]])
}

/// A phase-driven oscillation `amp · sin(2π k u + φ)` and its first two time derivatives.
fn oscillation(phase: Jet, k: f64, offset: f64, amp: f64) -> Jet {
    let w = std::f64::consts::TAU * k;
    let arg = w * phase.value + offset;
    let (s, c) = arg.sin_cos();
    // d/dt = amp·w·cos·u̇; d²/dt² = amp·(−w²·sin·u̇² + w·cos·ü).
    Jet { value: amp * s, d1: amp * w * c * phase.d1, d2: amp * (-w * w * s * phase.d1 * phase.d1 + w * c * phase.d2) }
}

impl KinematicChain {
    /// Hip acceleration in the global frame (X, Y, Z), m/s².
    fn hip_acceleration(&self, gait: &GaitState) -> [f64; 3] {
        let p = gait.phase;
        // Twice per stride: lowest at each heel strike (phase 0 and ½), fastest forward after it.
        let y = oscillation(p, 2.0, -std::f64::consts::FRAC_PI_2, self.hip_vertical_amplitude_m);
        let x = oscillation(p, 2.0, 0.0, self.hip_fore_aft_amplitude_m);
        let z = oscillation(p, 1.0, 0.0, self.hip_lateral_amplitude_m);
        [x.d2, y.d2, z.d2]
    }

    /// Acceleration of each sensor point in the global sagittal plane (rigid-body part), m/s².
    fn sensor_accelerations(&self, gait: &GaitState) -> ([[f64; 2]; 4], f64) {
        let hip = self.hip_acceleration(gait);
        let s = &gait.segments;
        let add = |a: [f64; 2], b: [f64; 2]| [a[0] + b[0], a[1] + b[1]];
        let hip2 = [hip[0], hip[1]];
        let knee = add(hip2, link_acceleration(s[THIGH], [0.0, -self.thigh_length_m]));
        let ankle = add(knee, link_acceleration(s[SHANK], [0.0, -self.shank_length_m]));
        let o = &self.sensor_offsets_m;
        (
            [
                add(hip2, link_acceleration(s[TRUNK], o[TRUNK])),
                add(hip2, link_acceleration(s[THIGH], o[THIGH])),
                add(knee, link_acceleration(s[SHANK], o[SHANK])),
                add(ankle, link_acceleration(s[FOOT], o[FOOT])),
            ],
            hip[2],
        )
    }

    /// What each IMU experiences at time `t`, given the gait state there and the heel strikes
    /// (sorted by time) whose transients may still ring. `impact_scale[k]` scales strike k
    /// (stride-to-stride variation of the impact).
    pub fn motion(
        &self,
        t: f64,
        gait: &GaitState,
        strikes: &[HeelStrike],
        impact_scale: &[f64],
        walking: bool,
    ) -> [SegmentMotion; 4] {
        let (acc, lateral) = self.sensor_accelerations(gait);
        let mut out = [SegmentMotion::default(); 4];
        for (seg, m) in out.iter_mut().enumerate() {
            let angle = gait.segments[seg];
            let theta = angle.value.to_radians();
            let mut a = acc[seg];
            // Impacts of strikes up to IMPACT_SPAN_DECAYS decay times ago.
            let imp = &self.impacts[seg];
            let span = IMPACT_SPAN_DECAYS * imp.decay_s;
            let first = strikes.partition_point(|h| h.time_s < t - span);
            for (k, h) in strikes.iter().enumerate().skip(first) {
                if h.time_s > t {
                    break;
                }
                let dt = t - h.time_s;
                let side = if h.right { 1.0 } else { imp.contralateral };
                let amp = imp.peak_m_s2
                    * side
                    * impact_scale[k]
                    * (-dt / imp.decay_s).exp()
                    * (std::f64::consts::TAU * imp.frequency_hz * dt).sin();
                a[0] += amp * IMPACT_DIRECTION[0];
                a[1] += amp * IMPACT_DIRECTION[1];
            }
            // Specific force in the global frame, then in the segment frame (R(θ)ᵀ).
            let f = [a[0], a[1] + GRAVITY];
            let fs = rotate(-theta, f);
            // Out-of-plane motion (first order), only while walking.
            let (roll, yaw) = if walking {
                let [r, y] = self.out_of_plane_deg[seg];
                (oscillation(gait.phase, 1.0, 0.3 + seg as f64, r), oscillation(gait.phase, 1.0, 1.1 + seg as f64, y))
            } else {
                (Jet::default(), Jet::default())
            };
            let fz = lateral + GRAVITY * theta.cos() * roll.value.to_radians().sin();
            m.specific_force = [fs[0], fs[1], fz];
            m.rate = [roll.d1, yaw.d1, angle.d1];
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simulate::gait::{GaitConfig, GaitTrajectory};

    #[test]
    fn a_static_segment_reads_gravity_as_the_conventions_say() {
        let chain = KinematicChain::for_height(1.75);
        let gait = GaitTrajectory::Static([-5.0, 20.0, -30.0, 10.0]);
        let m = chain.motion(1.0, &gait.at(1.0), &[], &[], false);
        for (seg, deg) in [-5.0f64, 20.0, -30.0, 10.0].iter().enumerate() {
            let th = deg.to_radians();
            let f = m[seg].specific_force;
            assert!((f[0] - GRAVITY * th.sin()).abs() < 1e-12);
            assert!((f[1] - GRAVITY * th.cos()).abs() < 1e-12);
            assert!(f[2].abs() < 1e-12);
            assert_eq!(m[seg].rate, [0.0; 3]);
        }
    }

    #[test]
    fn sensor_acceleration_is_the_second_derivative_of_its_position() {
        // Position of the shank sensor relative to the hip; compare its finite-difference
        // acceleration with the analytic one (hip motion excluded: same in both).
        let chain = KinematicChain::for_height(1.75);
        let g = GaitTrajectory::walking(&GaitConfig::default(), 30.0, 3);
        let pos = |t: f64| {
            let s = g.at(t).segments;
            let knee = rotate(s[THIGH].value.to_radians(), [0.0, -chain.thigh_length_m]);
            let o = rotate(s[SHANK].value.to_radians(), chain.sensor_offsets_m[SHANK]);
            [knee[0] + o[0], knee[1] + o[1]]
        };
        let h = 1e-4;
        for t in [1.0, 7.3, 12.9] {
            let (a, b, c) = (pos(t - h), pos(t), pos(t + h));
            let fd = [(a[0] - 2.0 * b[0] + c[0]) / (h * h), (a[1] - 2.0 * b[1] + c[1]) / (h * h)];
            let st = g.at(t);
            let hip = chain.hip_acceleration(&st);
            let acc = chain.sensor_accelerations(&st).0[SHANK];
            for i in 0..2 {
                assert!((acc[i] - hip[i] - fd[i]).abs() < 1e-3, "{t}: {} vs {}", acc[i] - hip[i], fd[i]);
            }
        }
    }
}
