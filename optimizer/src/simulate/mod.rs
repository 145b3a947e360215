//! The trial simulator (SPEC §12): physically faithful synthetic walking trials,
//! deterministic from a seed, in the on-disk form [`crate::trial::import`] reads.
//!
//! The paper's recordings are not public, so kftune ships a trial made here. It imitates
//! the paper's experiment — 60 s of treadmill walking at 1.5 km/h in a lower-limb
//! exoskeleton, four IMUs on the right leg and pelvis, joint potentiometers, an optical
//! reference, two simplified and two complex IMU calibrations — from first principles:
//!
//! 1. [`gait`]: the true segment angles (periodic gait curves with stride-to-stride
//!    variability, C² in time);
//! 2. [`chain`]: the kinematic chain turning angles into each sensor's specific force and
//!    angular rate (hip motion, segment lengths, sensor offsets, heel-strike impacts,
//!    out-of-plane motion), at the internal rate (≥ 1 kHz);
//! 3. [`sensor`]: the true sensors (exact calibration-schema models plus noise, bias
//!    instability, self-heating and 16-bit quantisation), decimated to the IMU rate by a
//!    centred window mean;
//! 4. [`calibrations`]: the true sensor parameters, and the four calibrations fitted from
//!    calibration sessions recorded from the true sensors ([`sessions`]);
//! 5. [`instruments`]: potentiometers and the optical reference;
//! 6. [`output`]: the manifest, CSV tables and the trial directory.
//!
//! Every random draw comes from its own [`crate::numeric::SeededRng`] stream derived from
//! the seed and a label path (`["sim", "imu", "thigh", "gyro_white_noise_z"]`, …), so one
//! component's draws never shift another's, and switching a component off (noise, motion)
//! leaves the others' streams unchanged.

pub mod calibrations;
pub mod chain;
pub mod curves;
pub mod gait;
pub mod instruments;
pub mod output;
pub mod sensor;
pub mod sessions;

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

pub use calibrations::{CalibrationPlan, FittedCalibration, SensorSpec};
pub use chain::{GRAVITY, KinematicChain};
pub use gait::{GaitConfig, GaitCurves, GaitTrajectory, HeelStrike, JOINTS, SEGMENTS};
pub use instruments::PotentiometerSpec;
pub use sensor::{Heating, Mounting, NoiseModel, SensorOutput, TrueSensor};

use crate::calibration::{CalibrationFile, ImuCalibration, Provenance};
use crate::numeric::SeededRng;
use crate::trial::write::{CsvTable, write_trial_dir};
use crate::trial::{Manifest, PhysicalImu};

/// Ranges the self-heating of each IMU is drawn from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeatingSpec {
    /// Temperature at the start of the trial (the exoskeleton has been on for a while), °C.
    pub start_c: (f64, f64),
    /// Final rise above it, °C.
    pub rise_c: (f64, f64),
    /// Time constant, s.
    pub time_constant_s: (f64, f64),
}

impl Default for HeatingSpec {
    fn default() -> Self {
        // With these ranges the sensors warm by 1.0–1.8 °C over a 60 s trial.
        Self { start_c: (26.0, 28.0), rise_c: (3.0, 4.0), time_constant_s: (100.0, 140.0) }
    }
}

/// Everything the simulator needs; [`SimulationConfig::new`] gives the bundled trial's values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulationConfig {
    pub seed: u64,
    /// Trial length, s (60).
    pub duration_s: f64,
    /// IMU output rate, Hz (50).
    pub imu_rate_hz: f64,
    /// Rate the motion and the sensors are simulated at, Hz (1000); an integer multiple of
    /// the IMU rate, at least 1 kHz.
    pub internal_rate_hz: f64,
    /// Potentiometer rate, Hz (1000).
    pub potentiometer_rate_hz: f64,
    /// Optical reference rate, Hz (100).
    pub optical_rate_hz: f64,
    /// Treadmill speed, km/h (1.5); recorded in the metadata. The gait curves are those of
    /// slow exoskeleton walking; the speed is not an input of the kinematic model.
    pub speed_kmh: f64,
    /// Subject height (segment lengths scale with it), m.
    pub height_m: f64,
    pub gait: GaitConfig,
    /// Hold the segments (trunk, thigh, shank, foot) still at these angles (degrees) instead
    /// of walking — for tests of static sensor behaviour.
    pub static_pose_deg: Option<[f64; 4]>,
    /// White noise and bias instability of the IMUs (off: only the deterministic model and
    /// quantisation remain).
    pub sensor_noise: bool,
    /// Noise of the potentiometers and of the optical reference.
    pub instrument_noise: bool,
    pub sensor: SensorSpec,
    pub gyro_noise: NoiseModel,
    pub accel_noise: NoiseModel,
    pub heating: HeatingSpec,
    /// How cal1 and cal2 are made (sessions and fit).
    pub simplified: CalibrationPlan,
    /// How cal3 and cal4 are made.
    pub complex: CalibrationPlan,
    pub potentiometer: PotentiometerSpec,
    /// Optical angle noise per segment, degrees RMS.
    pub optical_noise_deg: [f64; 4],
}

impl SimulationConfig {
    /// The defaults (those of the bundled trial) with the given seed.
    pub fn new(seed: u64) -> Self {
        // 0.008 deg/s/√Hz and 10 deg/h-class bias instability.
        let gyro_noise = NoiseModel { density: 0.008, bias_sd: 0.003, bias_correlation_s: 60.0 };
        // 200 µg/√Hz and 0.05 mg bias instability.
        let accel_noise = NoiseModel {
            density: 200e-6 * crate::STANDARD_GRAVITY,
            bias_sd: 0.05e-3 * crate::STANDARD_GRAVITY,
            bias_correlation_s: 60.0,
        };
        // The calibration sessions see the same parts' white noise at their sample rate.
        let session_noise = |rate_hz: f64| sessions::SessionNoise {
            gyro_deg_s: gyro_noise.density * (rate_hz / 2.0).sqrt(),
            accel_m_s2: accel_noise.density * (rate_hz / 2.0).sqrt(),
        };
        let rate = sessions::SessionSpec::new(crate::calibration::Protocol::Ferraris, 0).sample_rate_hz;
        Self {
            seed,
            duration_s: 60.0,
            imu_rate_hz: 50.0,
            internal_rate_hz: 1000.0,
            potentiometer_rate_hz: 1000.0,
            optical_rate_hz: 100.0,
            speed_kmh: 1.5,
            height_m: 1.75,
            gait: GaitConfig::default(),
            static_pose_deg: None,
            sensor_noise: true,
            instrument_noise: true,
            sensor: SensorSpec::default(),
            gyro_noise,
            accel_noise,
            heating: HeatingSpec::default(),
            simplified: CalibrationPlan::simplified(session_noise(rate)),
            complex: CalibrationPlan::complex(session_noise(rate)),
            potentiometer: PotentiometerSpec::default(),
            optical_noise_deg: instruments::OPTICAL_NOISE_DEG,
        }
    }

    /// Internal samples per IMU sample.
    pub fn decimation(&self) -> usize {
        (self.internal_rate_hz / self.imu_rate_hz).round() as usize
    }

    /// Number of IMU samples.
    pub fn imu_samples(&self) -> usize {
        (self.duration_s * self.imu_rate_hz).round() as usize
    }

    /// Problems with the settings, one message each (empty when it can be simulated).
    pub fn check(&self) -> Vec<String> {
        let mut out = Vec::new();
        let positive = |x: f64| x.is_finite() && x > 0.0;
        for (name, v) in [
            ("duration_s", self.duration_s),
            ("imu_rate_hz", self.imu_rate_hz),
            ("internal_rate_hz", self.internal_rate_hz),
            ("potentiometer_rate_hz", self.potentiometer_rate_hz),
            ("optical_rate_hz", self.optical_rate_hz),
            ("height_m", self.height_m),
            ("gait.stride_period_s", self.gait.stride_period_s),
        ] {
            if !positive(v) {
                out.push(format!("{name} must be a positive number, found {v}"));
            }
        }
        if !out.is_empty() {
            return out;
        }
        if self.internal_rate_hz < 1000.0 {
            out.push(format!("internal_rate_hz must be at least 1000 Hz, found {}", self.internal_rate_hz));
        }
        let ratio = self.internal_rate_hz / self.imu_rate_hz;
        if (ratio - ratio.round()).abs() > 1e-9 {
            out.push(format!(
                "internal_rate_hz ({}) must be an integer multiple of imu_rate_hz ({})",
                self.internal_rate_hz, self.imu_rate_hz
            ));
        }
        if self.imu_samples() < 4 {
            out.push(format!("the trial must have at least 4 IMU samples, found {}", self.imu_samples()));
        }
        if self.duration_s > 3600.0 {
            out.push(format!("duration_s is limited to one hour, found {}", self.duration_s));
        }
        let (lo, hi) = self.gait.stride_period_limits_s;
        if !(positive(lo) && lo <= hi) {
            out.push(format!("gait.stride_period_limits_s must be positive and ordered, found ({lo}, {hi})"));
        }
        out
    }
}

/// A simulated trial: what is written to disk, and the truth behind it.
#[derive(Clone, Debug)]
pub struct SimulatedTrial {
    pub config: SimulationConfig,
    pub manifest: Manifest,
    /// imu.csv, joints.csv, reference.csv, truth.csv.
    pub tables: Vec<CsvTable>,
    /// (path in the trial directory, calibration): cal1, cal2 simplified; cal3, cal4 complex.
    pub calibrations: Vec<(String, CalibrationFile)>,
    /// The sessions each calibration was fitted from: (calibration name, directory name
    /// `<segment>-<protocol>`, session, how it was recorded).
    pub calibration_sessions: Vec<(String, String, crate::calibration::Session, sessions::SessionSpec)>,
    /// The true sensors, one per segment (in [`SEGMENTS`] order).
    pub true_sensors: Vec<TrueSensor>,
    /// IMU time stamps, s.
    pub imu_time_s: Vec<f64>,
    /// True absolute angles at the IMU times, degrees, per segment.
    pub truth_deg: Vec<Vec<f64>>,
    /// The true physical signals (window means, sensor axes) at the IMU times, per segment.
    pub true_physical: Vec<PhysicalImu>,
    /// The sensors' raw output, per segment.
    pub outputs: Vec<SensorOutput>,
    /// Heel strikes during the trial.
    pub heel_strikes: Vec<HeelStrike>,
    /// IMU samples with some axis clipped at the 16-bit range, over all sensors.
    pub clipped_samples: usize,
}

impl SimulatedTrial {
    /// Write the trial directory (trial.toml, CSV files, calibrations/cal1…4.json).
    pub fn write(&self, dir: &Path) -> std::io::Result<()> {
        write_trial_dir(dir, &self.manifest, &self.tables, &self.calibrations)
    }

    /// Leave out the joint sensors (no `joints.csv`, no `[joints]` section): a trial as a lab
    /// without potentiometers exports it.
    pub fn drop_joints(&mut self) {
        self.manifest.joints = None;
        self.tables.retain(|t| t.file != "joints.csv");
    }

    /// A calibration holding the true models: converts the raw counts exactly (up to
    /// quantisation and noise).
    pub fn exact_calibration(&self) -> CalibrationFile {
        let imus: BTreeMap<String, ImuCalibration> =
            self.true_sensors.iter().map(|s| (s.segment.clone(), s.model.clone())).collect();
        calibrations::calibration_file(
            "exact",
            Provenance {
                fitted_by: "kftune simulate".into(),
                fitted_at: "synthetic".into(),
                method: "the simulator's true sensor models".into(),
                residuals: BTreeMap::new(),
                notes: None,
                session: None,
                standard_errors: BTreeMap::new(),
            },
            imus,
        )
    }

    /// The calibration stored at `cal{index}` (1-based, as in the paper).
    pub fn calibration(&self, name: &str) -> Option<&CalibrationFile> {
        self.calibrations.iter().find(|(p, _)| Path::new(p).file_stem().is_some_and(|s| s == name)).map(|(_, c)| c)
    }
}

/// Run the simulator. Panics if `config.check()` reports a problem (check it first when the
/// settings come from a user).
pub fn simulate(config: &SimulationConfig) -> SimulatedTrial {
    let problems = config.check();
    assert!(problems.is_empty(), "invalid simulation config: {}", problems.join("; "));
    let seed = config.seed;
    let gait = match config.static_pose_deg {
        Some(angles) => GaitTrajectory::Static(angles),
        None => GaitTrajectory::walking(&config.gait, config.duration_s, seed),
    };
    let walking = config.static_pose_deg.is_none();
    let chain = KinematicChain::for_height(config.height_m);
    let n = config.imu_samples();
    let dt = 1.0 / config.imu_rate_hz;
    let imu_time_s: Vec<f64> = (0..n).map(|k| k as f64 * dt).collect();

    // Heel strikes (a little beyond the trial so transients entering it are complete).
    let heel_strikes = gait.heel_strikes(-0.5, config.duration_s + 0.5, 0.01);
    let mut impact_rng = SeededRng::derived(seed, &["sim", "impact", "scale"]);
    let impact_scale: Vec<f64> = heel_strikes.iter().map(|_| impact_rng.uniform_in(0.8, 1.2)).collect();

    // The true sensors.
    let true_sensors: Vec<TrueSensor> = SEGMENTS
        .iter()
        .enumerate()
        .map(|(i, &name)| {
            let model = calibrations::true_model(
                &config.sensor,
                &mut SeededRng::derived(seed, &["sim", "imu", name, "true_model"]),
            );
            let mut h = SeededRng::derived(seed, &["sim", "imu", name, "heating"]);
            let hs = &config.heating;
            let heating = Heating {
                start_c: h.uniform_in(hs.start_c.0, hs.start_c.1),
                rise_c: h.uniform_in(hs.rise_c.0, hs.rise_c.1),
                time_constant_s: h.uniform_in(hs.time_constant_s.0, hs.time_constant_s.1),
            };
            TrueSensor {
                segment: name.to_string(),
                mounting: sensor::MOUNTINGS[i],
                model,
                gyro_counts_per_deg_s: config.sensor.gyro_counts_per_deg_s,
                accel_counts_per_m_s2: config.sensor.accel_counts_per_g / crate::STANDARD_GRAVITY,
                gyro_noise: config.gyro_noise,
                accel_noise: config.accel_noise,
                heating,
            }
        })
        .collect();

    // Motion at the internal rate, averaged over a window centred on each IMU time stamp.
    let decimation = config.decimation();
    let internal_dt = 1.0 / config.internal_rate_hz;
    let mut inputs: Vec<sensor::SensorInput> = (0..4)
        .map(|_| sensor::SensorInput {
            acc: std::array::from_fn(|_| vec![0.0; n]),
            gyr: std::array::from_fn(|_| vec![0.0; n]),
            acc_noise: std::array::from_fn(|_| vec![0.0; n]),
            gyr_noise: std::array::from_fn(|_| vec![0.0; n]),
        })
        .collect();
    let mut white: Vec<[[SeededRng; 3]; 2]> = SEGMENTS
        .iter()
        .map(|&name| {
            std::array::from_fn(|kind| {
                std::array::from_fn(|axis| {
                    let label = format!("{}_white_noise_{}", ["accel", "gyro"][kind], ["x", "y", "z"][axis]);
                    SeededRng::derived(seed, &["sim", "imu", name, &label])
                })
            })
        })
        .collect();
    let noise_sd: Vec<(f64, f64)> =
        true_sensors.iter().map(|s| s.white_noise_counts(config.internal_rate_hz)).collect();
    let inv = 1.0 / decimation as f64;
    for (k, &t) in imu_time_s.iter().enumerate() {
        for j in 0..decimation {
            let tau = t + (j as f64 + 0.5 - decimation as f64 / 2.0) * internal_dt;
            let state = gait.at(tau);
            let motion = chain.motion(tau, &state, &heel_strikes, &impact_scale, walking);
            for (seg, m) in motion.iter().enumerate() {
                let mount = &true_sensors[seg].mounting;
                let acc = mount.to_sensor(m.specific_force);
                let gyr = mount.to_sensor(m.rate);
                let inp = &mut inputs[seg];
                for a in 0..3 {
                    inp.acc[a][k] += acc[a] * inv;
                    inp.gyr[a][k] += gyr[a] * inv;
                    if config.sensor_noise {
                        inp.acc_noise[a][k] += noise_sd[seg].0 * white[seg][0][a].normal() * inv;
                        inp.gyr_noise[a][k] += noise_sd[seg].1 * white[seg][1][a].normal() * inv;
                    }
                }
            }
        }
    }
    let outputs: Vec<SensorOutput> = true_sensors
        .iter()
        .zip(&inputs)
        .map(|(s, inp)| s.output(inp, &imu_time_s, dt, config.sensor_noise, seed))
        .collect();
    let clipped_samples = outputs.iter().map(|o| o.clipped_samples).sum();
    let true_physical: Vec<PhysicalImu> =
        inputs.iter().map(|inp| PhysicalImu { acc: inp.acc.clone(), gyr: inp.gyr.clone() }).collect();
    let truth_deg: Vec<Vec<f64>> =
        (0..4).map(|s| imu_time_s.iter().map(|&t| gait.at(t).segments[s].value).collect()).collect();

    // The four calibrations, fitted from sessions recorded from the true sensors.
    let truths: BTreeMap<String, ImuCalibration> =
        true_sensors.iter().map(|s| (s.segment.clone(), s.model.clone())).collect();
    let mut calibrations = Vec::new();
    let mut calibration_sessions = Vec::new();
    for i in 1..=4 {
        let name = format!("cal{i}");
        let plan = if i <= 2 { &config.simplified } else { &config.complex };
        let fitted_at = format!("2016-02-{:02}", 1 + 7 * (i - 1));
        let fitted = calibrations::fit_trial_calibration(&name, plan, &truths, seed, &fitted_at)
            .unwrap_or_else(|e| panic!("the simulated calibration sessions must fit: {e}"));
        calibrations.push((format!("calibrations/{name}.json"), fitted.file));
        calibration_sessions
            .extend(fitted.sessions.into_iter().map(|(dir, session, spec)| (name.clone(), dir, session, spec)));
    }

    let tables = output::tables(config, &gait, &imu_time_s, &outputs, &truth_deg);
    let manifest = output::manifest(config, &true_sensors, &calibrations);
    SimulatedTrial {
        config: config.clone(),
        manifest,
        tables,
        calibrations,
        calibration_sessions,
        true_sensors,
        imu_time_s,
        truth_deg,
        true_physical,
        outputs,
        heel_strikes: heel_strikes.into_iter().filter(|h| (0.0..config.duration_s).contains(&h.time_s)).collect(),
        clipped_samples,
    }
}
