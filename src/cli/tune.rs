//! `kftune tune TRIAL_DIR…`: a whole study offline — GA runs, validation, Table 1.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use optimizer::filters::{FilterKind, Unreliable};
use optimizer::ga::Cancellation;
use optimizer::study::{Initialisation, Objective, Study, StudyConfig, StudyError, StudyOverrides};
use optimizer::trial::import::{ImportOptions, import_dir};

use super::study_flags::{ProtocolFlags, problem_lines};

#[derive(clap::Args)]
pub struct TuneArgs {
    /// Trial directories (several make a multi-trial study with trials as subjects).
    #[arg(required = true)]
    pub trial_dirs: Vec<PathBuf>,
    /// Filters to tune, comma separated: local, matricial, markovian, complementary,
    /// complementary-pi, soft, lp-local, local-rts, matricial-rts, soft-rts, lp-local-rts
    /// (RTS-smoothed, offline); or `all` for every filter the trials support (the baselines
    /// gyro-only, accel-only and vqf are always reported).
    #[arg(long, value_delimiter = ',', value_parser = parse_filter)]
    pub filters: Option<Vec<FilterChoice>>,
    /// Calibrations by name (file stem), comma separated; default all of the trial's.
    #[arg(long, value_delimiter = ',')]
    pub calibrations: Option<Vec<String>>,
    /// GA population size.
    #[arg(long)]
    pub population: Option<usize>,
    /// GA generations.
    #[arg(long)]
    pub generations: Option<usize>,
    /// The seed every random draw flows from.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Filter initialisation per window: cold (the paper's) or warm.
    #[arg(long, value_parser = parse_init)]
    pub init: Option<Initialisation>,
    /// Unreliable accelerometers: skip their rows (default) or keep them with z = 0 (the
    /// paper's pseudo-code).
    #[arg(long, value_parser = parse_unreliable)]
    pub unreliable: Option<Unreliable>,
    /// Let the GA tune p_θ, the initial angle variance (`--tune-p-theta false` turns off a
    /// config file's `true`).
    #[arg(long, num_args = 0..=1, default_missing_value = "true", value_name = "BOOL")]
    pub tune_p_theta: Option<bool>,
    /// The GA's fitness: `window` (the paper's: one GA run per optimisation window) or
    /// `pooled` (one run per filter × calibration, fitness = mean RMSE over every
    /// optimisation window of every trial).
    #[arg(long, value_name = "window|pooled")]
    pub objective: Option<Objective>,
    /// GA runs per unit of work, each from a seed derived from --seed; the best training
    /// fitness is kept and the spread between them reported.
    #[arg(long, value_name = "K")]
    pub restarts: Option<usize>,
    /// Start a quarter of each GA run's initial population at what the trial's rests say
    /// about the noise (σ²g, σ²a, ζ; σ²bg from long rests); `--seed-from-data false` turns
    /// off a config file's `true`. The estimates are printed either way.
    #[arg(long, num_args = 0..=1, default_missing_value = "true", value_name = "BOOL")]
    pub seed_from_data: Option<bool>,
    #[command(flatten)]
    pub protocol: ProtocolFlags,
    /// Write the whole result as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
}

/// One item of `--filters`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FilterChoice {
    /// Every filter the trials support.
    All,
    One(FilterKind),
}

fn parse_filter(s: &str) -> Result<FilterChoice, String> {
    if s == "all" { Ok(FilterChoice::All) } else { s.parse().map(FilterChoice::One) }
}

fn parse_init(s: &str) -> Result<Initialisation, String> {
    match s {
        "cold" => Ok(Initialisation::Cold),
        "warm" => Ok(Initialisation::Warm),
        _ => Err(format!("expected cold or warm, found {s:?}")),
    }
}

fn parse_unreliable(s: &str) -> Result<Unreliable, String> {
    match s {
        "skip" => Ok(Unreliable::Skip),
        "zero" => Ok(Unreliable::Zero),
        _ => Err(format!("expected skip or zero, found {s:?}")),
    }
}

impl TuneArgs {
    /// The overrides the flags describe (the same type the API's study request becomes).
    pub fn overrides(&self) -> StudyOverrides {
        StudyOverrides {
            // `all` is every filter here; `run` drops those the trials cannot support.
            filters: self.filters.as_ref().map(|f| {
                if f.contains(&FilterChoice::All) {
                    FilterKind::ALL.to_vec()
                } else {
                    f.iter().filter_map(|c| if let FilterChoice::One(k) = c { Some(*k) } else { None }).collect()
                }
            }),
            calibrations: self.calibrations.clone(),
            population: self.population,
            generations: self.generations,
            seed: self.seed,
            initialisation: self.init,
            unreliable: self.unreliable,
            tune_p_theta: self.tune_p_theta,
            objective: self.objective,
            restarts: self.restarts,
            seed_from_data: self.seed_from_data,
            ..self.protocol.overrides()
        }
    }
}

/// The study configuration the flags describe: `--config` (or the defaults) with the flags
/// applied by [`StudyOverrides::apply`].
pub fn config_from(args: &TuneArgs) -> anyhow::Result<StudyConfig> {
    Ok(args.overrides().applied_to(Some(args.protocol.base()?)))
}

pub fn run(args: TuneArgs) -> anyhow::Result<ExitCode> {
    if let Some(t) = args.threads {
        rayon::ThreadPoolBuilder::new().num_threads(t).build_global().context("setting the thread count")?;
    }
    // Read before the trials so a bad --config is reported without importing anything.
    let mut config = config_from(&args)?;
    let mut trials = Vec::new();
    for dir in &args.trial_dirs {
        match import_dir(dir, &ImportOptions::default()) {
            Ok(t) => trials.push(t),
            Err(invalid) => {
                eprintln!("{}: {} problem(s)", dir.display(), invalid.problems.len());
                for p in &invalid.problems {
                    eprintln!("  {p}");
                }
                return Ok(ExitCode::from(1));
            }
        }
    }
    if args.filters.as_ref().is_some_and(|f| f.contains(&FilterChoice::All)) {
        config.filters.retain(|k| trials.iter().all(|t| k.supports(t.segments.len(), t.joints.len())));
    }
    let study = match Study::new(trials, config) {
        Ok(s) => s,
        Err(StudyError::Config(problems)) => {
            eprintln!("invalid study: {} problem(s)", problems.len());
            for line in problem_lines(&problems) {
                eprintln!("  {line}");
            }
            return Ok(ExitCode::from(1));
        }
    };
    let runs = study.ga_runs().len();
    let total = (runs * study.config.ga.generations) as u64;
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} generations ({msg}) ETA {eta}",
        )
        .expect("valid progress template"),
    );
    let started = Instant::now();
    let result = study
        .run_all(
            &|p| {
                bar.set_position(p.generations_done as u64);
                bar.set_message(format!("{}/{} GA runs", p.ga_runs_done, p.ga_runs_total));
            },
            &Cancellation::new(),
        )
        .map_err(|_| anyhow::anyhow!("the study was cancelled"))?;
    bar.finish_and_clear();
    let elapsed = started.elapsed().as_secs_f64();
    let evaluations: usize = result.parameters.iter().map(|p| p.evaluations).sum::<usize>()
        + result.evaluations.len() / result.trials[0].segments.len();
    print!("{}", result.table1.to_text());
    println!(
        "{} GA runs ({} filters × {} calibrations × {}{} × {} restarts), population {}, {} generations, seed {}, {} start{}",
        runs,
        study.config.filters.len(),
        study.calibrations().len(),
        match study.config.objective {
            Objective::Window => format!("{} starts (objective window)", study.config.protocol.start_count),
            Objective::Pooled => format!("{} starts pooled (objective pooled)", study.config.protocol.start_count),
        },
        if study.trials.len() > 1 { format!(" × {} trials", study.trials.len()) } else { String::new() },
        study.config.restarts,
        study.config.ga.population,
        study.config.ga.generations,
        study.config.seed,
        match study.config.initialisation {
            Initialisation::Cold => "cold",
            Initialisation::Warm => "warm",
        },
        if study.config.seed_from_data { ", seeded from the trial's rests" } else { "" }
    );
    println!(
        "{evaluations} evaluations in {elapsed:.2} s ({:.0} evaluations/s on {} threads)",
        evaluations as f64 / elapsed,
        rayon::current_num_threads()
    );
    for note in &result.notes {
        println!("note: {note}");
    }
    println!();
    print!("{}", result.verdict.to_text());
    println!();
    print!("{}", optimizer::study::physics::to_text(&result.physics));
    println!();
    print!("{}", result.statistics.to_text());
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&result)?;
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        tune: TuneArgs,
    }

    /// The same overrides, given as `kftune tune` flags over `--config` and as the API's study
    /// request over its `config`, give the same configuration.
    #[test]
    fn flags_and_the_api_request_resolve_to_the_same_config() {
        let base = serde_json::json!({"seed": 3, "tune_p_theta": true, "protocol": {"trim_s": 5, "min_window_s": 1}});
        let file = tempfile::NamedTempFile::new().unwrap();
        std::fs::write(file.path(), base.to_string()).unwrap();
        let cases: [(&[&str], serde_json::Value); 3] = [
            (
                &["--trim", "10%", "--starts", "3", "--spacing", "0.5", "--window", "6"],
                serde_json::json!({"trim": "10%", "starts": 3, "spacing": 0.5, "window": 6.0}),
            ),
            (
                &["--trim", "2", "--filters", "local,matricial", "--tune-p-theta", "false", "--init", "warm"],
                serde_json::json!({"trim": 2, "filters": ["local", "matricial"], "tune_p_theta": false, "initialisation": "warm"}),
            ),
            (
                &[
                    "--population",
                    "9",
                    "--generations",
                    "4",
                    "--seed",
                    "8",
                    "--unreliable",
                    "zero",
                    "--calibrations",
                    "cal2",
                ],
                serde_json::json!({"population": 9, "generations": 4, "seed": 8, "unreliable": "zero", "calibrations": ["cal2"]}),
            ),
        ];
        for (flags, fields) in cases {
            let mut argv = vec!["tune", "trial-dir", "--config", file.path().to_str().unwrap()];
            argv.extend_from_slice(flags);
            let args = Cli::try_parse_from(&argv).unwrap().tune;
            let mut request = fields.clone();
            request["trials"] = serde_json::json!([1]);
            request["config"] = base.clone();
            let request: api::routes::studies::CreateStudyRequest = serde_json::from_value(request).unwrap();
            let from_flags = config_from(&args).unwrap();
            assert_eq!(from_flags, request.resolved_config(), "{flags:?} vs {fields}");
            assert_ne!(from_flags, StudyConfig::default(), "{flags:?} changed nothing");
        }
        // A bare --tune-p-theta still means true.
        let args = Cli::try_parse_from(["tune", "d", "--tune-p-theta"]).unwrap().tune;
        assert!(config_from(&args).unwrap().tune_p_theta);
    }
}
