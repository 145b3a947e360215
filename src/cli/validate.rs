use std::path::PathBuf;
use std::process::ExitCode;

use optimizer::trial::import::{ImportOptions, import_dir};

#[derive(clap::Args)]
pub struct ValidateArgs {
    /// The trial directory (holding trial.toml or trial.json).
    pub trial_dir: PathBuf,
    /// Print the problems as JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: ValidateArgs) -> anyhow::Result<ExitCode> {
    match import_dir(&args.trial_dir, &ImportOptions::default()) {
        Ok(trial) => {
            let joints: Vec<&str> = trial.joints.iter().map(|j| j.name.as_str()).collect();
            let summary = format!(
                "{}: valid — {} samples at {} Hz ({:.1} s), segments {}, joints {}, calibrations {}",
                trial.name,
                trial.len(),
                trial.sample_rate_hz,
                trial.duration_s(),
                trial.segments.iter().map(|s| s.name.as_str()).collect::<Vec<_>>().join(", "),
                if joints.is_empty() { "none".to_string() } else { joints.join(", ") },
                trial.calibration_names().join(", "),
            );
            if args.json {
                println!("{}", serde_json::json!({ "valid": true, "summary": summary, "repairs": trial.repairs }));
            } else {
                println!("{summary}");
                for r in &trial.repairs {
                    println!("repaired: {r}");
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Err(invalid) => {
            if args.json {
                println!("{}", serde_json::json!({ "valid": false, "problems": invalid.problems }));
            } else {
                eprintln!("{}: {} problem(s)", args.trial_dir.display(), invalid.problems.len());
                for p in &invalid.problems {
                    println!("{p}");
                }
            }
            Ok(ExitCode::from(1))
        }
    }
}
