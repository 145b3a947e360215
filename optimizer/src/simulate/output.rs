//! Writing the simulated trial: the manifest, the CSV tables and the calibration provenance.
//!
//! Layout (SPEC §3's canonical form): `trial.toml`; `imu.csv` (IMU rate: raw counts as
//! integers, temperature in °C); `joints.csv` (potentiometer rate, degrees); `reference.csv`
//! (optical rate, degrees); `truth.csv` (true angles at the IMU times, degrees, 6 decimals);
//! `calibrations/cal1.json … cal4.json`. All streams share the IMU's clock origin.

use super::SimulationConfig;
use super::gait::{GaitTrajectory, JOINTS, SEGMENTS};
use super::instruments;
use super::sensor::{SensorOutput, TrueSensor};
use crate::calibration::CalibrationFile;
use crate::trial::manifest::{
    AngleTable, AngleUnit, ImuFormat, ImuTable, JointSpec, JointTable, MANIFEST_FORMAT_VERSION, Manifest, Metadata,
    SegmentSpec, TimeUnit,
};
use crate::trial::write::{CsvTable, NumberFormat};

const AXES: [&str; 3] = ["x", "y", "z"];

fn times(n: usize, rate: f64) -> Vec<f64> {
    (0..n).map(|k| k as f64 / rate).collect()
}

/// The four CSV tables.
pub fn tables(
    config: &SimulationConfig,
    gait: &GaitTrajectory,
    imu_time_s: &[f64],
    outputs: &[SensorOutput],
    truth_deg: &[Vec<f64>],
) -> Vec<CsvTable> {
    let time = |t: Vec<f64>| ("time_s".to_string(), NumberFormat::Decimals(3), t);
    let mut imu = vec![time(imu_time_s.to_vec())];
    for (name, out) in SEGMENTS.iter().zip(outputs) {
        for (axis, counts) in AXES.iter().zip(&out.acc_counts) {
            imu.push((format!("{name}_acc_{axis}"), NumberFormat::Integer, counts.clone()));
        }
        for (axis, counts) in AXES.iter().zip(&out.gyr_counts) {
            imu.push((format!("{name}_gyr_{axis}"), NumberFormat::Integer, counts.clone()));
        }
        imu.push((format!("{name}_temp_c"), NumberFormat::Decimals(2), out.temperature_c.clone()));
    }
    let noise = config.instrument_noise;
    let seed = config.seed;
    let pot_t =
        times((config.duration_s * config.potentiometer_rate_hz).round() as usize, config.potentiometer_rate_hz);
    let mut joints = vec![time(pot_t.clone())];
    let states: Vec<_> = pot_t.iter().map(|&t| gait.at(t)).collect();
    for (j, (name, _, _)) in JOINTS.iter().enumerate() {
        let true_deg: Vec<f64> = states.iter().map(|s| s.joint_deg(j)).collect();
        let values = instruments::potentiometer(&true_deg, j, &config.potentiometer, seed, noise);
        joints.push((format!("{name}_deg"), NumberFormat::Decimals(3), values));
    }
    let opt_t = times((config.duration_s * config.optical_rate_hz).round() as usize, config.optical_rate_hz);
    let mut reference = vec![time(opt_t.clone())];
    for (s, name) in SEGMENTS.iter().enumerate() {
        let values = instruments::optical(gait, s, &opt_t, config.optical_noise_deg[s], seed, noise);
        reference.push((format!("{name}_deg"), NumberFormat::Decimals(3), values));
    }
    let mut truth = vec![time(imu_time_s.to_vec())];
    for (name, values) in SEGMENTS.iter().zip(truth_deg) {
        truth.push((format!("{name}_deg"), NumberFormat::Decimals(6), values.clone()));
    }
    vec![
        CsvTable { file: "imu.csv".into(), columns: imu },
        CsvTable { file: "joints.csv".into(), columns: joints },
        CsvTable { file: "reference.csv".into(), columns: reference },
        CsvTable { file: "truth.csv".into(), columns: truth },
    ]
}

fn angle_table(file: &str) -> AngleTable {
    AngleTable {
        file: file.into(),
        time_column: "time_s".into(),
        time_unit: TimeUnit::Seconds,
        angle_unit: AngleUnit::Degrees,
        columns: SEGMENTS.iter().map(|s| (s.to_string(), format!("{s}_deg"))).collect(),
        ignored_columns: Vec::new(),
        csv: Default::default(),
        time_offset_s: 0.0,
        allow_gaps: false,
        c3d: None,
    }
}

/// The manifest describing the tables.
pub fn manifest(
    config: &SimulationConfig,
    sensors: &[TrueSensor],
    calibrations: &[(String, CalibrationFile)],
) -> Manifest {
    let segments = sensors
        .iter()
        .map(|s| {
            let name = &s.segment;
            let map = s.mounting.sagittal_mapping();
            SegmentSpec {
                name: name.clone(),
                acc_columns: std::array::from_fn(|a| format!("{name}_acc_{}", AXES[a])),
                gyr_columns: std::array::from_fn(|a| format!("{name}_gyr_{}", AXES[a])),
                temperature_column: Some(format!("{name}_temp_c")),
                gyro_axis: map.gyro_axis,
                accel_cos_axis: map.accel_cos_axis,
                accel_sin_axis: map.accel_sin_axis,
            }
        })
        .collect();
    let sensors = JOINTS
        .iter()
        .map(|(name, p, d)| JointSpec {
            name: name.to_string(),
            column: format!("{name}_deg"),
            proximal: SEGMENTS[*p].into(),
            distal: SEGMENTS[*d].into(),
            // hip = θ_thigh − θ_trunk, knee = θ_thigh − θ_shank, ankle = θ_foot − θ_shank.
            sign: if *name == "knee" { 1.0 } else { -1.0 },
            offset_deg: 0.0,
        })
        .collect();
    let motion = match config.static_pose_deg {
        Some(p) => format!("standing still at trunk/thigh/shank/foot = {:?} deg", p),
        None => {
            format!("treadmill walking at {} km/h, mean stride {} s", config.speed_kmh, config.gait.stride_period_s)
        }
    };
    Manifest {
        format_version: MANIFEST_FORMAT_VERSION,
        name: format!("synthetic-walk-seed-{}", config.seed),
        calibrations: calibrations.iter().map(|(p, _)| p.clone()).collect(),
        metadata: Metadata {
            subject: Some(format!("synthetic subject, {} m (simulated right leg and pelvis)", config.height_m)),
            speed_kmh: Some(config.speed_kmh),
            device: Some(
                "simulated MEMS IMUs (±500 deg/s at 65.5 LSB/(deg/s), ±8 g at 4096 LSB/g, 16-bit) on an H2-like exoskeleton with joint potentiometers".into(),
            ),
            notes: Some(format!(
                "SYNTHETIC trial made by kftune's simulator (seed {}, {} s, {motion}); not a recording. truth.csv holds the true angles.",
                config.seed, config.duration_s
            )),
        },
        imu: ImuTable {
            file: "imu.csv".into(),
            time_column: "time_s".into(),
            time_unit: TimeUnit::Seconds,
            sample_rate_hz: config.imu_rate_hz,
            format: ImuFormat::Raw,
            acc_unit: None,
            gyr_unit: None,
            ignored_columns: Vec::new(),
            csv: Default::default(),
            time_offset_s: 0.0,
            clock_repair: None,
        },
        segments,
        reference: angle_table("reference.csv"),
        joints: Some(JointTable {
            file: "joints.csv".into(),
            time_column: "time_s".into(),
            time_unit: TimeUnit::Seconds,
            angle_unit: AngleUnit::Degrees,
            sensors,
            ignored_columns: Vec::new(),
            csv: Default::default(),
            time_offset_s: 0.0,
            max_gap_s: None,
        }),
        truth: Some(angle_table("truth.csv")),
    }
}
