//! `kftune validate TRIAL_DIR`: import a trial and list every problem; with `--config` or
//! protocol flags, also check it against that study (SPEC §13).

use std::path::PathBuf;
use std::process::ExitCode;

use optimizer::protocol::Protocol;
use optimizer::study::Study;
use optimizer::trial::Trial;
use optimizer::trial::import::{ImportOptions, import_dir};

use super::study_flags::{ProtocolFlags, problem_lines};

#[derive(clap::Args)]
pub struct ValidateArgs {
    /// The trial directory (holding trial.toml or trial.json).
    pub trial_dir: PathBuf,
    /// Print the problems as JSON instead of text.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub protocol: ProtocolFlags,
}

fn summary(trial: &Trial) -> String {
    let joints: Vec<&str> = trial.joints.iter().map(|j| j.name.as_str()).collect();
    format!(
        "{}: valid — {} samples at {} Hz ({:.1} s), segments {}, joints {}, calibrations {}",
        trial.name,
        trial.len(),
        trial.sample_rate_hz,
        trial.duration_s(),
        trial.segments.iter().map(|s| s.name.as_str()).collect::<Vec<_>>().join(", "),
        if joints.is_empty() { "none".to_string() } else { joints.join(", ") },
        trial.calibration_names().join(", "),
    )
}

pub fn run(args: ValidateArgs) -> anyhow::Result<ExitCode> {
    // Read first, so a bad --config is an error before anything is imported.
    let config = args.protocol.overrides().applied_to(Some(args.protocol.base()?));
    let trial = match import_dir(&args.trial_dir, &ImportOptions::default()) {
        Ok(trial) => trial,
        Err(invalid) => {
            if args.json {
                println!("{}", serde_json::json!({ "valid": false, "problems": invalid.problems }));
            } else {
                eprintln!("{}: {} problem(s)", args.trial_dir.display(), invalid.problems.len());
                for p in &invalid.problems {
                    println!("{p}");
                }
            }
            return Ok(ExitCode::from(1));
        }
    };
    let mut notes = Vec::new();
    if args.protocol.any() {
        let problems = Study::check(std::slice::from_ref(&trial), &config);
        if !problems.is_empty() {
            if args.json {
                println!("{}", serde_json::json!({ "valid": false, "study_problems": problems }));
            } else {
                eprintln!("{}: valid as a trial, but not for this study: {} problem(s)", trial.name, problems.len());
                for line in problem_lines(&problems) {
                    println!("{line}");
                }
            }
            return Ok(ExitCode::from(1));
        }
        let layout = config.protocol.layout(trial.len(), trial.sample_rate_hz).expect("checked by Study::check");
        notes.push(format!(
            "fits the study's protocol: {} windows of {:.2} s in each half",
            layout.optimisation.len(),
            layout.window_samples as f64 / trial.sample_rate_hz
        ));
    } else if let Err(why) = Protocol::default().layout(trial.len(), trial.sample_rate_hz) {
        notes.push(format!(
            "not long enough for the default protocol ({why}); pass the study's --trim/--starts/--spacing/--window or --config to check it against that"
        ));
    }
    if trial.joints.is_empty() {
        notes.push("no joint sensors: the default filter set leaves out the Markovian filter".into());
    }
    if args.json {
        println!(
            "{}",
            serde_json::json!({ "valid": true, "summary": summary(&trial), "repairs": trial.repairs, "notes": notes })
        );
    } else {
        println!("{}", summary(&trial));
        for r in &trial.repairs {
            println!("repaired: {r}");
        }
        for n in &notes {
            println!("note: {n}");
        }
    }
    Ok(ExitCode::SUCCESS)
}
