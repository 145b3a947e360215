//! Simulated calibration sessions (SPEC §15): a true sensor model put through each
//! protocol's motions, so that a fitted calibration can be checked against the truth.
//!
//! The sensor is rotated rigidly about its own origin (no centripetal term), so the specific
//! force is gravity seen in the sensor frame, `a = Rᵀ (0, 0, g)`. Poses are held still;
//! between them the sensor turns about one body-fixed axis with a rate profile
//! `θ̇(t) = (2θ/T) sin²(πt/T)`, whose derivatives all vanish at both ends, so a per-sample
//! sum of the rate integrates it to rounding. Rates are sampled at the sample instants and
//! turned into counts by the exact inverse of the calibration model
//! ([`crate::calibration::convert::counts_for`]), then white noise, 16-bit rounding and
//! clipping are applied. Labels are imucal's (`x_p`… `z_rot`), turntable stages `x_+100`,
//! multipose `static`/`motion`; transitions are unlabelled (blank `part`).
//!
//! The equipment's own errors can be added: a hand-turned rotation stops within
//! ±`hand_turn_error_deg` of its mark (each turn its own uniform draw, on top of the constant
//! `rotation_angle_error_deg`), and a turntable stage runs at its stated rate within a
//! relative ±`stage_rate_accuracy`. Both are drawn from their own stream of `seed`, so adding
//! them leaves the noise unchanged.

use nalgebra::{UnitQuaternion, Vector3};

use super::sensor::{COUNT_MAX, COUNT_MIN, model_units};
use crate::calibration::convert::counts_for;
use crate::calibration::session::{Part, Section, SessionSettings};
use crate::calibration::{CalibrationFile, ImuCalibration, Protocol, Session};
use crate::numeric::SeededRng;

/// White noise per sample, in physical units (the sensor's density × √(f_s/2)).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SessionNoise {
    pub gyro_deg_s: f64,
    pub accel_m_s2: f64,
}

impl SessionNoise {
    /// Quantisation only.
    pub const NONE: SessionNoise = SessionNoise { gyro_deg_s: 0.0, accel_m_s2: 0.0 };
    /// A consumer MEMS IMU at 200 Hz (0.01 deg/s/√Hz, 150 µg/√Hz).
    pub const TYPICAL: SessionNoise = SessionNoise { gyro_deg_s: 0.1, accel_m_s2: 0.015 };
}

/// What a simulated session records.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SessionSpec {
    pub protocol: Protocol,
    pub sample_rate_hz: f64,
    pub gravity_m_s2: f64,
    /// Length of each static pose, s.
    pub static_s: f64,
    /// Length of each motion between poses, s.
    pub motion_s: f64,
    /// Stated angle of each `*_rot` rotation (ferraris, temperature), degrees.
    pub rotation_angle_deg: f64,
    /// What the hand on the wheel really turned beyond the stated angle, degrees.
    pub rotation_angle_error_deg: f64,
    /// Each rotation's real angle also differs from the stated one by a uniform draw in ± this
    /// (a hand stopping the wheel at its mark), degrees.
    #[serde(default)]
    pub hand_turn_error_deg: f64,
    /// Length of each rotation, s.
    pub rotation_s: f64,
    /// Turntable stage rates (both directions are recorded), deg/s, and each stage's length.
    pub stage_rates_deg_s: Vec<f64>,
    pub stage_s: f64,
    /// Each stage's real rate is its stated rate × (1 + u), u uniform in ± this (the
    /// turntable's rate accuracy).
    #[serde(default)]
    pub stage_rate_accuracy: f64,
    /// Number of static poses of a multipose session.
    pub multipose_poses: usize,
    /// Temperatures: the session's (one) or the temperature protocol's plateaus, °C.
    pub temperatures_c: Vec<f64>,
    pub noise: SessionNoise,
    /// Seed of the motions (multipose attitudes).
    pub seed: u64,
    /// Seed of the noise (the same motions with independent noise: another value).
    pub noise_seed: u64,
}

impl SessionSpec {
    /// The defaults of each protocol: imucal's 360° rotations for Ferraris, a turntable at
    /// ±100…450 deg/s, 12 multipose poses, a 10–40 °C ramp.
    pub fn new(protocol: Protocol, seed: u64) -> Self {
        Self {
            protocol,
            sample_rate_hz: 200.0,
            gravity_m_s2: 9.81,
            static_s: 3.0,
            motion_s: 2.0,
            rotation_angle_deg: -360.0,
            rotation_angle_error_deg: 0.0,
            hand_turn_error_deg: 0.0,
            rotation_s: 4.0,
            // The paper's turntable went to 500 deg/s; a ±500 deg/s part whose sensitivity
            // is 2 % high clips before that (the session check says so), hence 450.
            stage_rates_deg_s: vec![100.0, 200.0, 300.0, 400.0, 450.0],
            stage_s: 4.0,
            stage_rate_accuracy: 0.0,
            multipose_poses: 12,
            temperatures_c: if protocol == Protocol::Temperature { vec![10.0, 25.0, 40.0] } else { vec![25.0] },
            noise: SessionNoise::TYPICAL,
            seed,
            noise_seed: seed,
        }
    }

    /// The settings `kftune calibrate` needs to fit the session as recorded.
    pub fn settings(&self) -> SessionSettings {
        SessionSettings {
            imu: None,
            rotation_angle_deg: Some(self.rotation_angle_deg),
            gravity_m_s2: Some(self.gravity_m_s2),
            reference_temperature_c: None,
            full_scale_counts: None,
        }
    }
}

/// Records samples and sections.
struct Recorder<'a> {
    model: &'a ImuCalibration,
    spec: &'a SessionSpec,
    wrapper: CalibrationFile,
    rng: SeededRng,
    /// The equipment's errors (hand-turn stops, turntable rates).
    equipment: SeededRng,
    nominal_gyro: f64,
    nominal_acc: f64,
    acc: [Vec<f64>; 3],
    gyr: [Vec<f64>; 3],
    temperature: Vec<f64>,
    sections: Vec<Section>,
    /// Body → world.
    attitude: UnitQuaternion<f64>,
    temp_c: f64,
}

impl Recorder<'_> {
    fn sample(&mut self, rate_deg_s: Vector3<f64>) {
        let g = self.spec.gravity_m_s2;
        let acc = self.attitude.inverse() * Vector3::new(0.0, 0.0, g);
        let (ua, ug) = counts_for(&self.wrapper, self.model, acc.into(), rate_deg_s.into(), self.temp_c);
        for a in 0..3 {
            let na = self.spec.noise.accel_m_s2 * self.nominal_acc * self.rng.normal();
            let ng = self.spec.noise.gyro_deg_s * self.nominal_gyro * self.rng.normal();
            self.acc[a].push((ua[a] + na).round().clamp(COUNT_MIN, COUNT_MAX));
            self.gyr[a].push((ug[a] + ng).round().clamp(COUNT_MIN, COUNT_MAX));
        }
        self.temperature.push((self.temp_c * 100.0).round() / 100.0);
    }

    fn samples(&self, seconds: f64) -> usize {
        (seconds * self.spec.sample_rate_hz).round() as usize
    }

    fn label(&mut self, label: &str, start: usize) {
        let end = self.acc[0].len();
        self.sections.push(Section { label: label.into(), start, end });
    }

    fn hold(&mut self, label: Option<&str>, seconds: f64) {
        let start = self.acc[0].len();
        for _ in 0..self.samples(seconds) {
            self.sample(Vector3::zeros());
        }
        if let Some(l) = label {
            self.label(l, start);
        }
    }

    /// Turn by `angle_deg` about the body-fixed unit `axis` in `seconds`.
    fn turn(&mut self, label: Option<&str>, axis: Vector3<f64>, angle_deg: f64, seconds: f64) {
        let n = self.samples(seconds).max(1);
        let dt = 1.0 / self.spec.sample_rate_hz;
        let t_total = n as f64 * dt;
        let start = self.acc[0].len();
        let start_attitude = self.attitude;
        for k in 0..n {
            let t = k as f64 * dt;
            let x = std::f64::consts::PI * t / t_total;
            let rate = 2.0 * angle_deg / t_total * x.sin().powi(2);
            // θ(t) = (θ/π)(x − sin x cos x).
            let theta = angle_deg / std::f64::consts::PI * (x - x.sin() * x.cos());
            self.attitude = start_attitude * UnitQuaternion::from_scaled_axis(axis * theta.to_radians());
            self.sample(axis * rate);
        }
        self.attitude = start_attitude * UnitQuaternion::from_scaled_axis(axis * angle_deg.to_radians());
        if let Some(l) = label {
            self.label(l, start);
        }
    }

    /// Spin at a constant rate about body `axis` (a turntable stage already at speed).
    fn spin(&mut self, label: &str, axis: usize, rate_deg_s: f64, seconds: f64) {
        let start = self.acc[0].len();
        let dt = 1.0 / self.spec.sample_rate_hz;
        let e = Vector3::from_fn(|i, _| if i == axis { 1.0 } else { 0.0 });
        for _ in 0..self.samples(seconds) {
            self.sample(e * rate_deg_s);
            self.attitude *= UnitQuaternion::from_scaled_axis(e * (rate_deg_s * dt).to_radians());
        }
        self.label(label, start);
    }

    /// Move to `target` (body → world) by one turn about a body-fixed axis.
    fn move_to(&mut self, label: Option<&str>, target: UnitQuaternion<f64>, seconds: f64) {
        let delta = self.attitude.inverse() * target;
        match delta.axis_angle() {
            Some((axis, angle)) => self.turn(label, axis.into_inner(), angle.to_degrees(), seconds),
            None => self.hold(label, seconds),
        }
    }
}

/// The attitude (body → world) with body `axis` pointing up (`positive`) or down.
fn pose_attitude(axis: usize, positive: bool) -> UnitQuaternion<f64> {
    let body = Vector3::from_fn(|i, _| if i == axis { 1.0 } else { 0.0 });
    let up = Vector3::new(0.0, 0.0, if positive { 1.0 } else { -1.0 });
    UnitQuaternion::rotation_between(&body, &up).unwrap_or_else(|| {
        // Antiparallel: half a turn about a perpendicular axis.
        let perp = if axis == 0 { Vector3::y() } else { Vector3::x() };
        UnitQuaternion::from_scaled_axis(perp * std::f64::consts::PI)
    })
}

/// Record one session of `spec.protocol` from `model` (the sensor as it really is). The
/// session is labelled; [`strip_labels`] removes them to exercise detection.
pub fn record_session(model: &ImuCalibration, spec: &SessionSpec) -> Session {
    let wrapper = CalibrationFile {
        format_version: crate::calibration::CALIBRATION_FORMAT_VERSION,
        protocol: "true".into(),
        units: model_units(),
        provenance: Default::default(),
        imus: Default::default(),
    };
    // Noise in counts from the model's own sensitivity (its gain's mean diagonal).
    let nominal = |m: &[[f64; 3]; 3]| 3.0 / (m[0][0].abs() + m[1][1].abs() + m[2][2].abs());
    let mut r = Recorder {
        model,
        spec,
        wrapper,
        rng: SeededRng::derived(spec.noise_seed, &["sim", "calibration_session", spec.protocol.name()]),
        equipment: SeededRng::derived(spec.seed, &["sim", "calibration_session", spec.protocol.name(), "equipment"]),
        nominal_gyro: nominal(&model.gyroscope.gain),
        nominal_acc: nominal(&model.accelerometer.gain),
        acc: Default::default(),
        gyr: Default::default(),
        temperature: Vec::new(),
        sections: Vec::new(),
        attitude: pose_attitude(2, true),
        temp_c: spec.temperatures_c.first().copied().unwrap_or(25.0),
    };
    let rotation = spec.rotation_angle_deg + spec.rotation_angle_error_deg.copysign(spec.rotation_angle_deg);
    match spec.protocol {
        Protocol::Ferraris | Protocol::Temperature => {
            for &t in &spec.temperatures_c {
                r.temp_c = t;
                ferraris_block(&mut r, rotation);
            }
        }
        Protocol::Turntable => {
            for axis in 0..3 {
                for positive in [true, false] {
                    r.move_to(None, pose_attitude(axis, positive), spec.motion_s);
                    r.hold(Some(Part::pose_label(axis, positive)), spec.static_s);
                }
            }
            for axis in 0..3 {
                r.move_to(None, pose_attitude(axis, true), spec.motion_s);
                r.hold(None, 0.5);
                for &rate in &spec.stage_rates_deg_s {
                    for sign in [1.0, -1.0] {
                        let w = sign * rate;
                        let label = format!("{}_{}{}", ["x", "y", "z"][axis], if w > 0.0 { "+" } else { "-" }, rate);
                        let a = spec.stage_rate_accuracy;
                        let real = if a > 0.0 { w * (1.0 + r.equipment.uniform_in(-a, a)) } else { w };
                        r.spin(&label, axis, real, spec.stage_s);
                    }
                }
            }
        }
        Protocol::Multipose => {
            let mut rng = SeededRng::derived(spec.seed, &["sim", "calibration_session", "multipose_poses"]);
            r.hold(Some("static"), spec.static_s);
            for _ in 1..spec.multipose_poses {
                // A random attitude: a uniform unit quaternion.
                let q = nalgebra::Quaternion::new(rng.normal(), rng.normal(), rng.normal(), rng.normal());
                r.move_to(Some("motion"), UnitQuaternion::from_quaternion(q), spec.motion_s);
                r.hold(Some("static"), spec.static_s);
            }
        }
    }
    Session {
        name: format!("simulated-{}-seed{}", spec.protocol.name(), spec.seed),
        sample_rate_hz: spec.sample_rate_hz,
        acc: r.acc,
        gyr: r.gyr,
        temperature_c: Some(r.temperature),
        labelled: Some(r.sections),
        data_file: "session.csv".into(),
        first_row: 2,
        settings: spec.settings(),
    }
}

/// The six poses, each followed (for x_p, y_p, z_p) by its rotation, as imucal records them.
fn ferraris_block(r: &mut Recorder, rotation_deg: f64) {
    for axis in 0..3 {
        for positive in [true, false] {
            r.move_to(None, pose_attitude(axis, positive), r.spec.motion_s);
            r.hold(Some(Part::pose_label(axis, positive)), r.spec.static_s);
        }
    }
    for axis in 0..3 {
        r.move_to(None, pose_attitude(axis, true), r.spec.motion_s);
        r.hold(None, 1.0);
        let e = Vector3::from_fn(|i, _| if i == axis { 1.0 } else { 0.0 });
        let h = r.spec.hand_turn_error_deg;
        let angle = if h > 0.0 { rotation_deg + r.equipment.uniform_in(-h, h) } else { rotation_deg };
        r.turn(Some(["x_rot", "y_rot", "z_rot"][axis]), e, angle, r.spec.rotation_s);
        r.hold(None, 1.0);
    }
}

/// The session without its labels (for automatic detection).
pub fn strip_labels(mut s: Session) -> Session {
    s.labelled = None;
    s
}

/// The session as a CSV in the form `kftune calibrate` reads (`part` column, counts,
/// temperature).
pub fn session_csv(s: &Session) -> String {
    let mut part = vec![""; s.len()];
    if let Some(sections) = &s.labelled {
        for sec in sections {
            for p in &mut part[sec.range()] {
                *p = &sec.label;
            }
        }
    }
    let mut out = String::from("part,acc_x,acc_y,acc_z,gyr_x,gyr_y,gyr_z,temperature_c\n");
    for k in 0..s.len() {
        let t = s.temperature_c.as_ref().map_or(String::new(), |t| format!("{}", t[k]));
        out.push_str(&format!(
            "{},{},{},{},{},{},{},{}\n",
            part[k], s.acc[0][k], s.acc[1][k], s.acc[2][k], s.gyr[0][k], s.gyr[1][k], s.gyr[2][k], t
        ));
    }
    out
}

/// Write `session` as a session directory: `session.csv` and a `session.toml` manifest
/// stating its rate, sections and the settings `spec` recorded it with.
pub fn write_session_dir(dir: &std::path::Path, session: &Session, spec: &SessionSpec) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let mut unlabelled = session.clone();
    let sections = unlabelled.labelled.take().unwrap_or_default();
    std::fs::write(dir.join("session.csv"), session_csv(&unlabelled))?;
    let mut toml = format!(
        "# A simulated {} calibration session (kftune simulate --calibration-sessions, seed {}).\n\
         data = \"session.csv\"\nsample_rate_hz = {}\ngravity_m_s2 = {}\n",
        spec.protocol.name(),
        spec.seed,
        session.sample_rate_hz,
        spec.gravity_m_s2
    );
    if matches!(spec.protocol, Protocol::Ferraris | Protocol::Temperature) {
        toml.push_str(&format!("rotation_angle_deg = {}\n", spec.rotation_angle_deg));
    }
    for s in &sections {
        toml.push_str(&format!("\n[[sections]]\nlabel = \"{}\"\nstart = {}\nend = {}\n", s.label, s.start, s.end));
    }
    std::fs::write(dir.join(crate::calibration::session::MANIFEST_FILE), toml)
}
