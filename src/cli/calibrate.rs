//! `kftune calibrate`: fit a calibration file from a calibration session (SPEC §13, §15).
//!
//! The session is a directory with a `session.toml` manifest or one CSV with a `part`
//! column plus `--sample-rate-hz`. Flags override the manifest's settings. A bad session
//! lists every problem (exit 1) and writes nothing.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use optimizer::calibration::session::SessionSettings;
use optimizer::calibration::{FitOptions, Protocol, RateForm, fit_session, read_session, with_temperature_terms};

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum ProtocolArg {
    Ferraris,
    Turntable,
    Multipose,
    Temperature,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum RateCorrectionArg {
    Table,
    Polynomial,
}

#[derive(clap::Args)]
pub struct CalibrateArgs {
    /// The calibration protocol the session follows.
    #[arg(long, value_enum)]
    pub protocol: ProtocolArg,
    /// The calibration file to write (JSON, SPEC §4).
    #[arg(long)]
    pub out: PathBuf,
    /// The session: a directory with session.toml, or one CSV (then --sample-rate-hz).
    pub session: PathBuf,
    /// Sample rate of a session CSV, Hz (overrides a manifest's).
    #[arg(long)]
    pub sample_rate_hz: Option<f64>,
    /// Stated angle of each x_rot/y_rot/z_rot rotation in degrees, signed as the gyro reads
    /// it [default: -360, imucal's convention; the paper's hand wheel: -90 or 90].
    #[arg(long, allow_hyphen_values = true)]
    pub rotation_angle_deg: Option<f64>,
    /// Local gravity, m/s² [default: 9.81, imucal's].
    #[arg(long)]
    pub gravity: Option<f64>,
    /// T₀ of the fitted model, °C [default: 25].
    #[arg(long, allow_hyphen_values = true)]
    pub reference_temperature: Option<f64>,
    /// |counts| at which the sensor saturates [default: 32767].
    #[arg(long)]
    pub full_scale_counts: Option<f64>,
    /// The IMU's name in the file (the trial segment it calibrates) [default: imu].
    #[arg(long)]
    pub imu: Option<String>,
    /// The file's protocol group label (e.g. simplified, complex) [default: the protocol].
    #[arg(long)]
    pub group: Option<String>,
    /// Form of the turntable's velocity-dependent correction.
    #[arg(long, value_enum, default_value = "table")]
    pub rate_correction: RateCorrectionArg,
    /// Odd degree of the polynomial correction.
    #[arg(long, default_value_t = 3)]
    pub polynomial_degree: usize,
    /// A temperature-protocol session of the same IMU whose temperature terms (b₁, M₁) are
    /// added to this fit (the temperature protocol combined with any other).
    #[arg(long, value_name = "SESSION")]
    pub temperature_session: Option<PathBuf>,
    /// The fit's date for the provenance [default: today, UTC].
    #[arg(long)]
    pub fitted_at: Option<String>,
    /// Replace an existing output file.
    #[arg(long)]
    pub force: bool,
    /// Print the problems (or the fit's residuals) as JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: CalibrateArgs) -> anyhow::Result<ExitCode> {
    if args.out.exists() && !args.force {
        bail!("{} exists; pass --force to replace it", args.out.display());
    }
    let protocol = match args.protocol {
        ProtocolArg::Ferraris => Protocol::Ferraris,
        ProtocolArg::Turntable => Protocol::Turntable,
        ProtocolArg::Multipose => Protocol::Multipose,
        ProtocolArg::Temperature => Protocol::Temperature,
    };
    let fit = read_session(&args.session, args.sample_rate_hz).and_then(|session| {
        let flags = SessionSettings {
            imu: args.imu.clone(),
            rotation_angle_deg: args.rotation_angle_deg,
            gravity_m_s2: args.gravity,
            reference_temperature_c: args.reference_temperature,
            full_scale_counts: args.full_scale_counts,
        };
        let options = FitOptions {
            group: args.group.clone(),
            rate_form: match args.rate_correction {
                RateCorrectionArg::Table => RateForm::Table,
                RateCorrectionArg::Polynomial => RateForm::OddPolynomial { degree: args.polynomial_degree },
            },
            fitted_at: args.fitted_at.clone().unwrap_or_else(today_utc),
            ..FitOptions::default()
        }
        .with_settings(&flags.clone().or(&session.settings));
        let mut fit = fit_session(&session, protocol, &options)?;
        if let Some(path) = &args.temperature_session {
            let t_session = read_session(path, args.sample_rate_hz)?;
            let t_options = options.clone().with_settings(&flags.clone().or(&t_session.settings));
            let t_fit = fit_session(&t_session, Protocol::Temperature, &t_options)?;
            let base_temperature = session.temperature_c.as_ref().map(|t| t.iter().sum::<f64>() / t.len() as f64);
            with_temperature_terms(&mut fit, &t_fit, base_temperature);
        }
        Ok(fit)
    });
    let fit = match fit {
        Ok(f) => f,
        Err(problems) => {
            if args.json {
                println!("{}", serde_json::json!({ "valid": false, "problems": problems }));
            } else {
                eprintln!("{}: {} problem(s); nothing written", args.session.display(), problems.len());
                for p in &problems {
                    println!("{p}");
                }
            }
            return Ok(ExitCode::from(1));
        }
    };
    std::fs::write(&args.out, fit.file.to_json_pretty() + "\n")
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    if args.json {
        println!("{}", serde_json::json!({ "valid": true, "out": args.out, "sections": fit.sections }));
    } else {
        println!(
            "wrote {}: {} calibration of {:?} from {} sections of {}",
            args.out.display(),
            protocol.name(),
            fit.file.imus.keys().next().map(String::as_str).unwrap_or(""),
            fit.sections.len(),
            args.session.display()
        );
        for (k, v) in fit.file.provenance.residuals.iter().filter(|(k, _)| !k.contains('@')) {
            println!("  {k} = {v:.6}");
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// Today's date (UTC) as YYYY-MM-DD, from the system clock (days → civil date, H. Hinnant's
/// algorithm).
fn today_utc() -> String {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let z = (secs / 86_400) as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!("{year:04}-{month:02}-{day:02}")
}
