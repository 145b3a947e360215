//! `kftune tune TRIAL_DIR…`: a whole study offline — GA runs, validation, Table 1.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use optimizer::filters::{FilterKind, Unreliable};
use optimizer::ga::Cancellation;
use optimizer::study::{Initialisation, Objective, Study, StudyConfig, StudyError, StudyOverrides, TuneInit};
use optimizer::trial::import::{ImportOptions, import_dir};

use super::study_flags::{ProtocolFlags, problem_lines};

#[derive(clap::Args)]
pub struct TuneArgs {
    /// Trial directories (several make a multi-trial study with trials as subjects).
    #[arg(required = true)]
    pub trial_dirs: Vec<PathBuf>,
    #[arg(long, value_delimiter = ',', value_parser = filter_parser(), value_name = "FILTER,...", help = with_default(
        "Filters to tune, comma separated (-rts: RTS-smoothed, offline), or `all` for every filter the trials support; the baselines gyro-only, accel-only and vqf are always reported",
        &default_filters()))]
    pub filters: Option<Vec<FilterChoice>>,
    #[arg(long, value_delimiter = ',', value_name = "NAME,...", help = with_default("Calibrations by name (file stem), comma separated", "all of the trial's"))]
    pub calibrations: Option<Vec<String>>,
    #[arg(long, value_name = "N", help = with_default("GA population size", &StudyConfig::default().ga.population.to_string()))]
    pub population: Option<usize>,
    #[arg(long, value_name = "N", help = with_default("GA generations", &StudyConfig::default().ga.generations.to_string()))]
    pub generations: Option<usize>,
    #[arg(long, value_name = "N", help = with_default("The seed every random draw flows from", &StudyConfig::default().seed.to_string()))]
    pub seed: Option<u64>,
    #[arg(long, value_enum, help = with_default("Filter initialisation per window", &serde_name(&StudyConfig::default().initialisation)))]
    pub init: Option<InitArg>,
    #[arg(long, value_enum, help = with_default("What to do with the rows of an unreliable accelerometer", &serde_name(&StudyConfig::default().conventions.unreliable)))]
    pub unreliable: Option<UnreliableArg>,
    /// Let the GA tune p_θ, the initial angle variance (`--tune-p-theta false` turns off a
    /// config file's `true`).
    #[arg(long, num_args = 0..=1, default_missing_value = "true", value_name = "BOOL")]
    pub tune_p_theta: Option<bool>,
    #[arg(long, value_enum, help = with_default("The GA's fitness", &serde_name(&StudyConfig::default().objective)))]
    pub objective: Option<ObjectiveArg>,
    #[arg(long, value_name = "K", help = with_default(
        "GA runs per unit of work, each from a seed derived from --seed; the best training fitness is kept and the spread between them reported",
        &StudyConfig::default().restarts.to_string()))]
    pub restarts: Option<usize>,
    /// Start a quarter of each GA run's initial population at what the trial's rests say
    /// about the noise (σ²g, σ²a, ζ; σ²bg from long rests); `--seed-from-data false` turns
    /// off a config file's `true`. The estimates are printed either way.
    #[arg(long, num_args = 0..=1, default_missing_value = "true", value_name = "BOOL")]
    pub seed_from_data: Option<bool>,
    #[arg(long, value_enum, help = with_default(
        "The initialisation the GA tunes with: the study's own (--init) or cold, whatever --init says; validation always uses --init",
        &serde_name(&StudyConfig::default().tune_init)))]
    pub tune_init: Option<TuneInitArg>,
    #[command(flatten)]
    pub protocol: ProtocolFlags,
    /// Write the whole result as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write every table as CSV into this directory (created if missing): results,
    /// evaluations, baselines, parameters, convergence and statistics, the same files the
    /// API serves with `?format=csv`.
    #[arg(long, value_name = "DIR")]
    pub csv: Option<PathBuf>,
    /// Print Table 1 only (no progress bar, summary, verdict or ANOVA).
    #[arg(long, short)]
    pub quiet: bool,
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

/// `--filters`: every filter's name and `all`, listed in `--help`.
fn filter_parser() -> impl clap::builder::TypedValueParser<Value = FilterChoice> {
    use clap::builder::TypedValueParser;
    let names = std::iter::once("all").chain(FilterKind::ALL.iter().map(|k| k.name()));
    clap::builder::PossibleValuesParser::new(names).map(|s| match s.as_str() {
        "all" => FilterChoice::All,
        name => FilterChoice::One(name.parse().expect("a listed filter name parses")),
    })
}

fn default_filters() -> String {
    StudyConfig::default().filters.iter().map(|f| f.name()).collect::<Vec<_>>().join(",")
}

/// The name a value serialises to (`cold`, `skip`, `window`): the flag value meaning it.
fn serde_name<T: serde::Serialize>(value: &T) -> String {
    serde_json::to_value(value).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default()
}

/// A flag's help with its default (the defaults of an absent `--config`).
pub(crate) fn with_default(help: &str, default: &str) -> String {
    format!("{help} [default: {default}]")
}

/// `--init`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum InitArg {
    /// The paper's: every window starts from the filter's initial state.
    Cold,
    /// A window starts where the filter stood at its half's start.
    Warm,
}

/// `--unreliable`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum UnreliableArg {
    /// Skip their rows.
    Skip,
    /// Keep them with z = 0 (the paper's pseudo-code).
    Zero,
}

/// `--tune-init`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum TuneInitArg {
    /// As `--init` (the paper's).
    Same,
    /// Cold-started training windows: for a warm study, six independent starts instead of one run.
    Cold,
}

/// `--objective`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ObjectiveArg {
    /// The paper's: one GA run per optimisation window.
    Window,
    /// One run per filter × calibration, fitness = mean RMSE over every optimisation window of every trial.
    Pooled,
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
            initialisation: self.init.map(|i| match i {
                InitArg::Cold => Initialisation::Cold,
                InitArg::Warm => Initialisation::Warm,
            }),
            unreliable: self.unreliable.map(|u| match u {
                UnreliableArg::Skip => Unreliable::Skip,
                UnreliableArg::Zero => Unreliable::Zero,
            }),
            tune_p_theta: self.tune_p_theta,
            objective: self.objective.map(|o| match o {
                ObjectiveArg::Window => Objective::Window,
                ObjectiveArg::Pooled => Objective::Pooled,
            }),
            restarts: self.restarts,
            seed_from_data: self.seed_from_data,
            tune_init: self.tune_init.map(|t| match t {
                TuneInitArg::Same => TuneInit::Same,
                TuneInitArg::Cold => TuneInit::Cold,
            }),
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
    let bar = if args.quiet { ProgressBar::hidden() } else { ProgressBar::new(total) };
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
    print!("{}", super::tables::table1(&result.table1));
    if let Some(dir) = &args.csv {
        write_csv(dir, &result)?;
    }
    if args.quiet {
        if let Some(path) = &args.json {
            write_json(path, &result)?;
        }
        return Ok(ExitCode::SUCCESS);
    }
    if let Some(dir) = &args.csv {
        println!("wrote the tables as CSV to {}", dir.display());
    }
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
        match (study.config.initialisation, study.config.tune_init) {
            (Initialisation::Cold, _) => "cold",
            (Initialisation::Warm, TuneInit::Same) => "warm",
            (Initialisation::Warm, TuneInit::Cold) => "warm (tuned cold)",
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
        write_json(path, &result)?;
        println!("wrote {}", path.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn write_json(path: &std::path::Path, result: &optimizer::study::StudyResult) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(result)?;
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// Every table as CSV in `dir`, written by the service's own CSV writer.
fn write_csv(dir: &std::path::Path, result: &optimizer::study::StudyResult) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let files = api::csv_files(serde_json::to_string(result)?).map_err(|e| anyhow::anyhow!(e))?;
    for (name, bytes) in files {
        let path = dir.join(name);
        std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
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
                &[
                    "--trim",
                    "2",
                    "--filters",
                    "local,matricial",
                    "--tune-p-theta",
                    "false",
                    "--init",
                    "warm",
                    "--tune-init",
                    "same",
                ],
                serde_json::json!({"trim": 2, "filters": ["local", "matricial"], "tune_p_theta": false, "initialisation": "warm", "tune_init": "same"}),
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
