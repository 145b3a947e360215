//! `kftune tune TRIAL_DIR…`: a whole study offline — GA runs, validation, Table 1.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use optimizer::filters::{FilterKind, Unreliable};
use optimizer::ga::Cancellation;
use optimizer::study::{Initialisation, Study, StudyConfig};
use optimizer::trial::import::{ImportOptions, import_dir};

#[derive(clap::Args)]
pub struct TuneArgs {
    /// Trial directories (several make a multi-trial study with trials as subjects).
    #[arg(required = true)]
    pub trial_dirs: Vec<PathBuf>,
    /// Filters to tune, comma separated: local, matricial, markovian, complementary,
    /// complementary-pi, soft, local-rts, matricial-rts (RTS-smoothed, offline); or `all` for every filter the trials support (the baselines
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
    /// Let the GA tune p_θ, the initial angle variance.
    #[arg(long)]
    pub tune_p_theta: bool,
    /// A study configuration (JSON, the `config` object of a result); flags override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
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

/// The study configuration the flags describe.
pub fn config_from(args: &TuneArgs) -> anyhow::Result<StudyConfig> {
    let mut config: StudyConfig = match &args.config {
        Some(p) => {
            serde_json::from_str(&std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?)
                .with_context(|| format!("{} is not a study configuration", p.display()))?
        }
        None => StudyConfig::default(),
    };
    if let Some(f) = &args.filters {
        // `all` is every filter here; `run` drops those the trials cannot support.
        config.filters = if f.contains(&FilterChoice::All) {
            FilterKind::ALL.to_vec()
        } else {
            f.iter().filter_map(|c| if let FilterChoice::One(k) = c { Some(*k) } else { None }).collect()
        };
    }
    if let Some(c) = &args.calibrations {
        config.calibrations = c.clone();
    }
    if let Some(p) = args.population {
        config.ga.population = p;
    }
    if let Some(g) = args.generations {
        config.ga.generations = g;
    }
    if let Some(s) = args.seed {
        config.seed = s;
    }
    if let Some(i) = args.init {
        config.initialisation = i;
    }
    if let Some(u) = args.unreliable {
        config.conventions.unreliable = u;
    }
    if args.tune_p_theta {
        config.tune_p_theta = true;
    }
    Ok(config)
}

pub fn run(args: TuneArgs) -> anyhow::Result<ExitCode> {
    if let Some(t) = args.threads {
        rayon::ThreadPoolBuilder::new().num_threads(t).build_global().context("setting the thread count")?;
    }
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
    let mut config = config_from(&args)?;
    if args.filters.as_ref().is_some_and(|f| f.contains(&FilterChoice::All)) {
        config.filters.retain(|k| trials.iter().all(|t| k.supports(t.segments.len(), t.joints.len())));
    }
    let study = match Study::new(trials, config) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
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
        "{} GA runs ({} filters × {} calibrations × {} starts{}), population {}, {} generations, seed {}, {} start",
        runs,
        study.config.filters.len(),
        study.calibrations().len(),
        study.config.protocol.start_count,
        if study.trials.len() > 1 { format!(" × {} trials", study.trials.len()) } else { String::new() },
        study.config.ga.population,
        study.config.ga.generations,
        study.config.seed,
        match study.config.initialisation {
            Initialisation::Cold => "cold",
            Initialisation::Warm => "warm",
        }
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
    print!("{}", result.statistics.to_text());
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&result)?;
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(ExitCode::SUCCESS)
}
