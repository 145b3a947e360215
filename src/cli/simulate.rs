//! `kftune simulate`: write a synthetic trial made by the simulator (SPEC §12, §13).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use optimizer::simulate::{SimulationConfig, simulate};

#[derive(clap::Args)]
pub struct SimulateArgs {
    /// Seed of every random draw (the same seed always gives the same files).
    #[arg(long)]
    pub seed: u64,
    /// The trial directory to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Trial length in seconds.
    #[arg(long, default_value_t = 60.0)]
    pub duration: f64,
    /// IMU output rate in Hz (the internal rate, 1 kHz, must be a multiple of it).
    #[arg(long, default_value_t = 50.0)]
    pub imu_rate: f64,
    /// Mean stride period in seconds.
    #[arg(long, default_value_t = 1.8)]
    pub stride_period: f64,
    /// Hold the segments still at these angles instead of walking: trunk,thigh,shank,foot in degrees.
    #[arg(long, value_delimiter = ',', num_args = 4, value_name = "DEG")]
    pub static_pose: Option<Vec<f64>>,
    /// Leave out white noise and bias instability of the IMUs (quantisation remains).
    #[arg(long)]
    pub no_sensor_noise: bool,
    /// Leave out the joint sensors (no joints.csv): a trial only the non-Markovian filters can tune.
    #[arg(long)]
    pub no_joints: bool,
    /// Write into a non-empty directory, replacing the files the trial consists of.
    #[arg(long)]
    pub force: bool,
    /// Also write calibration sessions that `kftune calibrate` reads: the sessions each of the
    /// trial's calibrations was fitted from (DIR/cal1/<segment>-ferraris/, …), and one session
    /// of every protocol (ferraris, turntable, multipose, temperature) from each IMU's true
    /// sensor model (DIR/<segment>-<protocol>/).
    #[arg(long, value_name = "DIR")]
    pub calibration_sessions: Option<PathBuf>,
}

pub fn run(args: SimulateArgs) -> anyhow::Result<ExitCode> {
    let mut config = SimulationConfig::new(args.seed);
    config.duration_s = args.duration;
    config.imu_rate_hz = args.imu_rate;
    config.gait.stride_period_s = args.stride_period;
    config.sensor_noise = !args.no_sensor_noise;
    if let Some(p) = &args.static_pose {
        config.static_pose_deg = Some([p[0], p[1], p[2], p[3]]);
    }
    let problems = config.check();
    if !problems.is_empty() {
        bail!("cannot simulate: {}", problems.join("; "));
    }
    if !args.force && args.out.exists() {
        let non_empty = std::fs::read_dir(&args.out)
            .with_context(|| format!("cannot read {}", args.out.display()))?
            .next()
            .is_some();
        if non_empty {
            bail!("{} is not empty; pass --force to write into it anyway", args.out.display());
        }
    }
    let start = std::time::Instant::now();
    let mut trial = simulate(&config);
    if args.no_joints {
        trial.drop_joints();
    }
    trial.write(&args.out).with_context(|| format!("cannot write the trial to {}", args.out.display()))?;
    let n = trial.imu_time_s.len();
    let simplified = trial.calibrations.iter().filter(|(_, c)| c.protocol == "simplified").count();
    println!(
        "wrote {}: synthetic trial {}, {:.1} s, {n} IMU samples at {} Hz (4 segments, raw counts), {}, optical reference at {} Hz, truth, {} calibrations ({simplified} simplified, {} complex), {} clipped samples, in {:.0} ms",
        args.out.display(),
        trial.manifest.name,
        config.duration_s,
        config.imu_rate_hz,
        if args.no_joints { "no joints".to_string() } else { format!("joints at {} Hz", config.potentiometer_rate_hz) },
        config.optical_rate_hz,
        trial.calibrations.len(),
        trial.calibrations.len() - simplified,
        trial.clipped_samples,
        start.elapsed().as_secs_f64() * 1e3,
    );
    if let Some(dir) = &args.calibration_sessions {
        use optimizer::calibration::Protocol;
        use optimizer::simulate::sessions::{SessionSpec, record_session, write_session_dir};
        for sensor in &trial.true_sensors {
            for protocol in Protocol::ALL {
                let spec = SessionSpec::new(protocol, args.seed);
                let session = record_session(&sensor.model, &spec);
                let out = dir.join(format!("{}-{}", sensor.segment, protocol.name()));
                write_session_dir(&out, &session, &spec)
                    .with_context(|| format!("cannot write the session {}", out.display()))?;
            }
        }
        for (cal, name, session, spec) in &trial.calibration_sessions {
            let out = dir.join(cal).join(name);
            write_session_dir(&out, session, spec)
                .with_context(|| format!("cannot write the session {}", out.display()))?;
        }
        println!(
            "wrote {} calibration sessions ({} IMUs × ferraris, turntable, multipose, temperature) and the {} sessions \
             the trial's calibrations were fitted from (DIR/cal1/…) under {}",
            4 * trial.true_sensors.len(),
            trial.true_sensors.len(),
            trial.calibration_sessions.len(),
            dir.display()
        );
    }
    if config.duration_s < optimizer::protocol::Protocol::default().min_duration_s() {
        eprintln!(
            "note: {} s is shorter than the default study protocol needs ({} s); tune it with a shorter protocol (e.g. --trim 2 --starts 3)",
            config.duration_s,
            optimizer::protocol::Protocol::default().min_duration_s()
        );
    }
    Ok(ExitCode::SUCCESS)
}
