//! The paper's study protocol (SPEC §7): per trial, trim, split into an optimisation and a
//! validation half, six start points per half; one GA run per filter × calibration ×
//! optimisation start; every tuned parameter set validated at every validation start
//! (6 × 6 = 36 evaluations per filter × calibration); Table 1 with the baselines beside the
//! filters; the statistics of SPEC §8.2–8.3.
//!
//! The work is split so a service can run it as durable jobs: [`Study::ga_runs`] lists the
//! units of work, [`Study::run_ga`] runs (or resumes) one, [`Study::assemble`] validates and
//! summarises the finished runs. [`Study::run_all`] does everything in-process (the CLI); both
//! paths compute the same numbers.

pub mod config;
pub mod overrides;
pub mod physics;
pub mod result;
pub mod statistics;
pub mod table;
pub mod verdict;

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

pub use config::{
    CalibrationFactor, ConfigProblem, Initialisation, MAX_RESTARTS, Objective, StatisticsConfig, StudyConfig, TuneInit,
};
pub use overrides::{StudyOverrides, Trim};
pub use result::{
    BaselineRecord, EvaluationRecord, ParameterSet, ResultRow, STUDY_FORMAT_VERSION, StudyResult, TrialSummary,
};

use crate::calibration::physical_signals;
use crate::filters::{Baseline, FilterKind, PreparedInputs, Run, SegmentImu6, evaluate, evaluate_baseline};
use crate::ga::{
    Cancellation, Control, FilterProblem, FilterSpace, GaState, GeneticAlgorithm, Observer, PooledProblem, Problem,
    StopReason,
};
use crate::inputs::FilterInputs;
use crate::numeric::SeededRng;
use crate::protocol::{Layout, Window};
use crate::trial::{ImuFormat, Trial};

/// Why a study cannot be set up.
#[derive(Clone, Debug, PartialEq, thiserror::Error, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub enum StudyError {
    #[error("invalid study configuration: {}", .0.iter().map(|p| p.to_string()).collect::<Vec<_>>().join("; "))]
    Config(Vec<ConfigProblem>),
}

/// One unit of work: a GA run for one filter, calibration and optimisation start of a trial
/// (the `window` objective), or for one filter and calibration over every optimisation
/// window of every trial (`pooled`); `restart` numbers the runs of one such unit.
#[derive(Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct GaRunSpec {
    /// Position in [`Study::ga_runs`].
    pub index: usize,
    /// Index into the study's trials.
    pub trial: usize,
    pub filter: FilterKind,
    pub calibration: String,
    /// Optimisation start point, 0-based (0 for a pooled run).
    pub start: usize,
    /// Which of the unit's restarts, 0-based; restart 0 draws the paper's random stream.
    #[serde(default)]
    pub restart: usize,
    /// A pooled run: its fitness covers every optimisation window of every trial.
    #[serde(default)]
    pub pooled: bool,
}

/// A finished GA run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct GaRunResult {
    pub spec: GaRunSpec,
    pub outcome_state: GaState,
    pub stop: StopReason,
}

/// Progress of a study, for bars and events.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct StudyProgress {
    pub ga_runs_done: usize,
    pub ga_runs_total: usize,
    pub generations_done: usize,
    pub generations_total: usize,
}

/// A study ready to run: configuration checked, inputs of every (trial, calibration) prepared.
pub struct Study {
    pub config: StudyConfig,
    pub trials: Vec<Trial>,
    layouts: Vec<Layout>,
    calibrations: Vec<String>,
    /// (trial, calibration) → prepared inputs.
    prepared: BTreeMap<(usize, String), PreparedInputs>,
    spaces: BTreeMap<FilterKind, FilterSpace>,
    runs: Vec<GaRunSpec>,
    /// (trial, calibration) → what the trial's rests say about each segment's noise.
    physics: BTreeMap<(usize, String), Vec<physics::SegmentPhysics>>,
}

/// The most GA runs one study may plan (trials × filters × calibrations × start points):
/// each is a stored GA state and a job step, so one request must not ask for millions.
pub const MAX_GA_RUNS: usize = 10_000;

/// The most individuals a study's GA states may hold together (runs × population): every
/// finished run's population is kept (in memory by `run_all`, in the database by the
/// service). The paper's study holds 72 × 60 = 4 320.
pub const MAX_GA_INDIVIDUALS: usize = 2_000_000;

/// The most generation records a study may write (runs × generations; one per generation
/// of every run, in its history). The paper's study writes 72 × 60 = 4 320.
pub const MAX_GA_GENERATIONS: usize = 10_000_000;

/// Whether `config.filters` is the default set ([`StudyConfig::default`]'s), which adapts to
/// what the trials support instead of being refused.
fn is_default_filter_set(filters: &[FilterKind]) -> bool {
    filters == FilterKind::DEFAULT
}

/// Why a filter cannot run on a trial: its family and what that family needs.
#[derive(Clone, Debug, PartialEq)]
struct Unsupported {
    family: &'static str,
    need: String,
}

impl Unsupported {
    /// "the Markovian filter needs …", as a configuration problem says it.
    fn message(&self) -> String {
        format!("the {} filter {}", self.family, self.need)
    }

    /// "The Markovian filter is not in this study: it needs …." — the default set's note.
    fn note(&self) -> String {
        format!("The {} filter is not in this study: it {}.", self.family, self.need)
    }
}

/// Why `kind` cannot run on trials with `segments` segments and `joints` joints, if it cannot
/// (the rule [`FilterKind::supports`] states, in words).
fn unsupported(kind: FilterKind, segments: usize, joints: usize) -> Option<Unsupported> {
    if kind.supports(segments, joints) {
        return None;
    }
    // Only the Markovian and Matricial filters (and their smoothers) have requirements.
    let (family, need) = if kind.is_markovian() && joints == 0 {
        ("Markovian", "needs joint sensors and the trial has none".to_string())
    } else if kind.is_markovian() {
        (
            "Markovian",
            format!(
                "supports at most {} segments, the trial has {segments}",
                crate::filters::kernels::MARKOVIAN_MAX_SEGMENTS
            ),
        )
    } else {
        // The Matricial filter updates only when at least two IMUs are reliable (SPEC §6).
        (
            "Matricial",
            format!(
                "needs at least two segments (it updates only when two IMUs are reliable, so on {} it would never \
                 read an accelerometer), the trial has {segments}",
                if segments == 1 { "one" } else { "none" }
            ),
        )
    };
    Some(Unsupported { family, need })
}

/// Every filter (`FilterKind::ALL`, in order) with the reason it cannot run on trials with
/// `segments` segments and `joints` joints, `None` where it can: what the dashboard's study
/// form offers.
pub fn filter_support(segments: usize, joints: usize) -> Vec<(FilterKind, Option<String>)> {
    FilterKind::ALL.into_iter().map(|k| (k, unsupported(k, segments, joints).map(|u| u.message()))).collect()
}

/// The filters a study of `trials` tunes when none were chosen: every filter of the default
/// set the trials support (SPEC §3: no joint sensors → no Markovian; one segment → no
/// Matricial). Also the reasons for anything left out.
pub fn default_filters(trials: &[Trial]) -> (Vec<FilterKind>, Option<String>) {
    let Some(first) = trials.first() else { return (FilterKind::DEFAULT.to_vec(), None) };
    let (mut kept, mut notes) = (Vec::new(), Vec::new());
    for kind in FilterKind::DEFAULT {
        match unsupported(kind, first.segments.len(), first.joints.len()) {
            None => kept.push(kind),
            Some(why) => notes.push(why.note()),
        }
    }
    (kept, (!notes.is_empty()).then(|| notes.join(" ")))
}

impl Study {
    /// Check `config` against `trials` and prepare everything the GA runs read. Every
    /// problem is reported, each naming its field. The default filter set becomes the set
    /// the trials support ([`default_filters`]).
    pub fn new(trials: Vec<Trial>, mut config: StudyConfig) -> Result<Self, StudyError> {
        if is_default_filter_set(&config.filters) {
            config.filters = default_filters(&trials).0;
        }
        let problems = Self::check(&trials, &config);
        if !problems.is_empty() {
            return Err(StudyError::Config(problems));
        }
        let calibrations = Self::chosen_calibrations(&trials[0], &config);
        let layouts = trials
            .iter()
            .map(|t| config.protocol.layout(t.len(), t.sample_rate_hz))
            .collect::<Result<Vec<_>, _>>()
            .expect("Study::check laid every trial out");
        let prepared = Self::prepare(&trials, &calibrations, &config).map_err(StudyError::Config)?;
        let segments: Vec<String> = trials[0].segments.iter().map(|s| s.name.clone()).collect();
        let joints: Vec<String> = trials[0].joints.iter().map(|j| j.name.clone()).collect();
        let spaces = config
            .filters
            .iter()
            .map(|&k| (k, FilterSpace::new(k, &segments, &joints, &config.bounds, config.tune_p_theta)))
            .collect();
        let runs = Self::plan_runs(trials.len(), &calibrations, &config);
        let physics = prepared
            .iter()
            .map(|((t, c), data)| ((*t, c.clone()), physics::estimate(&data.inputs, &trials[*t].name, c)))
            .collect();
        Ok(Self { config, trials, layouts, calibrations, prepared, spaces, runs, physics })
    }

    /// Every problem of `config` on its own and against `trials` (without preparing any
    /// inputs): what `kftune validate --config` reports, and what `Study::new` refuses.
    pub fn check(trials: &[Trial], config: &StudyConfig) -> Vec<ConfigProblem> {
        let fitted;
        let config = if is_default_filter_set(&config.filters) {
            fitted = StudyConfig { filters: default_filters(trials).0, ..config.clone() };
            &fitted
        } else {
            config
        };
        let mut problems = config.check();
        if trials.is_empty() {
            problems.push(ConfigProblem { field: "trials".into(), message: "expected at least one trial".into() });
            return problems;
        }
        Self::check_trials_match(trials, &mut problems);
        Self::check_calibrations(trials, config, &mut problems);
        Self::check_filters(trials, config, &mut problems);
        if problems.iter().all(|p| !p.field.starts_with("protocol")) {
            Self::check_layouts(trials, config, &mut problems);
        }
        if problems.is_empty() {
            let units = match config.objective {
                Objective::Window => trials.len() * config.protocol.start_count,
                Objective::Pooled => 1,
            };
            let runs = units
                * config.filters.len()
                * Self::chosen_calibrations(&trials[0], config).len()
                * config.restarts.max(1);
            let individuals = runs.saturating_mul(config.ga.population);
            let generations = runs.saturating_mul(config.ga.generations);
            if runs <= MAX_GA_RUNS && individuals > MAX_GA_INDIVIDUALS {
                problems.push(ConfigProblem {
                    field: "ga.population".into(),
                    message: format!(
                        "{runs} GA runs × population {} = {individuals} individuals; a study may hold at most {MAX_GA_INDIVIDUALS}",
                        config.ga.population
                    ),
                });
            }
            if runs <= MAX_GA_RUNS && generations > MAX_GA_GENERATIONS {
                problems.push(ConfigProblem {
                    field: "ga.generations".into(),
                    message: format!(
                        "{runs} GA runs × {} generations = {generations}; a study may run at most {MAX_GA_GENERATIONS} generations in all",
                        config.ga.generations
                    ),
                });
            }
            if runs > MAX_GA_RUNS {
                problems.push(ConfigProblem {
                    field: "protocol.start_count".into(),
                    message: format!(
                        "the study would plan {runs} GA runs ({} trials × {} filters × calibrations × {} starts × {} restarts, objective {}); at most {MAX_GA_RUNS} are allowed",
                        trials.len(),
                        config.filters.len(),
                        config.protocol.start_count,
                        config.restarts,
                        config.objective.name()
                    ),
                });
            }
        }
        problems
    }

    /// Trials of one study share segments and joints, and have distinct names (a GA run's
    /// random stream derives from its trial's name).
    fn check_trials_match(trials: &[Trial], problems: &mut Vec<ConfigProblem>) {
        let first = &trials[0];
        let segments: Vec<&str> = first.segments.iter().map(|s| s.name.as_str()).collect();
        let joints: Vec<&str> = first.joints.iter().map(|j| j.name.as_str()).collect();
        let mut names = BTreeMap::new();
        for (t, trial) in trials.iter().enumerate() {
            if let Some(earlier) = names.insert(trial.name.as_str(), t) {
                problems.push(ConfigProblem {
                    field: format!("trials[{t}]"),
                    message: format!(
                        "trial name {:?} is also the name of trials[{earlier}]; the trials of a study need distinct names (each GA run's random stream derives from its trial's name) — rename one in its manifest",
                        trial.name
                    ),
                });
            }
            let s: Vec<&str> = trial.segments.iter().map(|s| s.name.as_str()).collect();
            let j: Vec<&str> = trial.joints.iter().map(|j| j.name.as_str()).collect();
            if t > 0 && (s != segments || j != joints) {
                problems.push(ConfigProblem {
                    field: format!("trials[{t}]"),
                    message: format!(
                        "trials of one study need the same segments and joints; {} has segments [{}] and joints [{}], {} has [{}] and [{}]",
                        first.name,
                        segments.join(", "),
                        joints.join(", "),
                        trial.name,
                        s.join(", "),
                        j.join(", ")
                    ),
                });
            }
        }
    }

    /// The calibrations a study uses: the configured ones, or all the first trial carries.
    fn chosen_calibrations(first: &Trial, config: &StudyConfig) -> Vec<String> {
        if config.calibrations.is_empty() { first.calibration_names() } else { config.calibrations.clone() }
    }

    fn check_calibrations(trials: &[Trial], config: &StudyConfig, problems: &mut Vec<ConfigProblem>) {
        let calibrations = Self::chosen_calibrations(&trials[0], config);
        for (t, trial) in trials.iter().enumerate() {
            let names = trial.calibration_names();
            for c in &calibrations {
                if !names.contains(c) {
                    problems.push(ConfigProblem {
                        field: "calibrations".into(),
                        message: format!(
                            "trial {} (trials[{t}]) has no calibration {c:?}; it has {}",
                            trial.name,
                            names.join(", ")
                        ),
                    });
                }
            }
        }
        if trials.iter().any(|t| config.bounds.tau_g.0 < t.dt()) {
            let dt = trials.iter().map(|t| t.dt()).fold(0.0, f64::max);
            problems.push(ConfigProblem {
                field: "bounds.tau_g".into(),
                message: format!(
                    "the lower bound {} s is below the sample period {dt} s: F = I + A·T needs τg ≥ T (so 1 − T/τg ≥ 0)",
                    config.bounds.tau_g.0
                ),
            });
        }
    }

    fn check_filters(trials: &[Trial], config: &StudyConfig, problems: &mut Vec<ConfigProblem>) {
        let (segments, joints) = (trials[0].segments.len(), trials[0].joints.len());
        // A filter and its smoother share a reason; it is reported once.
        let mut reasons: Vec<Unsupported> = Vec::new();
        for why in config.filters.iter().filter_map(|&f| unsupported(f, segments, joints)) {
            if !reasons.contains(&why) {
                reasons.push(why);
            }
        }
        for why in reasons {
            problems.push(ConfigProblem { field: "filters".into(), message: why.message() });
        }
    }

    /// Each trial is long enough for the study's protocol (SPEC §3: judged here, against the
    /// study's own protocol, not at import).
    fn check_layouts(trials: &[Trial], config: &StudyConfig, problems: &mut Vec<ConfigProblem>) {
        for (t, trial) in trials.iter().enumerate() {
            match config.protocol.layout(trial.len(), trial.sample_rate_hz) {
                Err(m) => {
                    problems.push(ConfigProblem { field: format!("protocol (trials[{t}] {})", trial.name), message: m })
                }
                Ok(layout) => {
                    for m in thinly_scored_windows(trial, &layout, config.min_scored_fraction) {
                        problems.push(ConfigProblem {
                            field: format!("min_scored_fraction (trials[{t}] {})", trial.name),
                            message: m,
                        });
                    }
                }
            }
        }
    }

    /// The prepared filter inputs of every (trial, calibration).
    fn prepare(
        trials: &[Trial],
        calibrations: &[String],
        config: &StudyConfig,
    ) -> Result<BTreeMap<(usize, String), PreparedInputs>, Vec<ConfigProblem>> {
        let input_config = config.conventions.input_config();
        let mut prepared = BTreeMap::new();
        let mut problems = Vec::new();
        for (t, trial) in trials.iter().enumerate() {
            for c in calibrations {
                match physical_signals(trial, c) {
                    Ok(physical) => {
                        prepared.insert(
                            (t, c.clone()),
                            PreparedInputs::new(FilterInputs::new(trial, &physical, input_config))
                                .with_imu6(SegmentImu6::of_trial(trial, &physical)),
                        );
                    }
                    Err(ps) => problems.extend(ps.into_iter().map(|p| ConfigProblem {
                        field: format!("calibrations ({})", trial.name),
                        message: p.to_string(),
                    })),
                }
            }
        }
        if problems.is_empty() { Ok(prepared) } else { Err(problems) }
    }

    /// The GA runs in their fixed order: trial, filter, calibration, start, restart (window
    /// objective; with one restart the paper's order) or filter, calibration, restart (pooled).
    fn plan_runs(trials: usize, calibrations: &[String], config: &StudyConfig) -> Vec<GaRunSpec> {
        let mut runs = Vec::new();
        let restarts = config.restarts.max(1);
        let pooled = config.objective == Objective::Pooled;
        let (trials, starts) = if pooled { (1, 1) } else { (trials, config.protocol.start_count) };
        for t in 0..trials {
            for &filter in &config.filters {
                for c in calibrations {
                    for start in 0..starts {
                        for restart in 0..restarts {
                            runs.push(GaRunSpec {
                                index: runs.len(),
                                trial: t,
                                filter,
                                calibration: c.clone(),
                                start,
                                restart,
                                pooled,
                            });
                        }
                    }
                }
            }
        }
        runs
    }

    /// Notes every result of this study carries about how it was set up.
    fn setup_notes(&self) -> Vec<String> {
        match default_filters(&self.trials).1 {
            Some(note) if !self.config.filters.contains(&FilterKind::Markovian) => vec![note],
            _ => Vec::new(),
        }
    }

    /// The GA runs, in a fixed order.
    pub fn ga_runs(&self) -> &[GaRunSpec] {
        &self.runs
    }

    pub fn calibrations(&self) -> &[String] {
        &self.calibrations
    }

    pub fn layout(&self, trial: usize) -> &Layout {
        &self.layouts[trial]
    }

    pub fn space(&self, filter: FilterKind) -> &FilterSpace {
        &self.spaces[&filter]
    }

    pub fn prepared(&self, trial: usize, calibration: &str) -> &PreparedInputs {
        &self.prepared[&(trial, calibration.to_string())]
    }

    /// The run (samples to initialise at, score from and end at) of `window`, as validated.
    pub fn run_of(&self, window: &Window) -> Run {
        Self::run_with(self.config.initialisation, window)
    }

    /// The run of an optimisation window as the GA tunes on it (`tune_init`).
    pub fn training_run_of(&self, window: &Window) -> Run {
        match self.config.tune_init {
            TuneInit::Same => self.run_of(window),
            TuneInit::Cold => Self::run_with(Initialisation::Cold, window),
        }
    }

    fn run_with(initialisation: Initialisation, window: &Window) -> Run {
        match initialisation {
            Initialisation::Cold => Run::cold(window.start, window.end),
            Initialisation::Warm => Run { init: window.half_start, score_start: window.start, end: window.end },
        }
    }

    /// The random stream of one GA run: derived from the study seed and the run's identity,
    /// so runs do not shift each other's numbers. A window run's restart 0 draws exactly the
    /// stream the paper's single run always drew.
    pub fn rng_for(&self, spec: &GaRunSpec) -> SeededRng {
        let start = spec.start.to_string();
        let restart = format!("restart {}", spec.restart);
        if spec.pooled {
            let trials: Vec<&str> = self.trials.iter().map(|t| t.name.as_str()).collect();
            let trials = trials.join("\u{1f}");
            return SeededRng::derived(
                self.config.seed,
                &["ga pooled", &trials, spec.filter.name(), &spec.calibration, &restart],
            );
        }
        let mut labels = vec!["ga", &self.trials[spec.trial].name, spec.filter.name(), &spec.calibration, &start];
        if spec.restart > 0 {
            labels.push(&restart);
        }
        SeededRng::derived(self.config.seed, &labels)
    }

    /// What the rests of every trial say about each segment's noise, per trial and
    /// calibration in the study's order.
    pub fn physics(&self) -> Vec<physics::SegmentPhysics> {
        (0..self.trials.len())
            .flat_map(|t| self.calibrations.iter().flat_map(move |c| self.physics[&(t, c.clone())].iter().cloned()))
            .collect()
    }

    /// The data-seeded part of a GA run's initial population (`seed_from_data`; empty
    /// without it): drawn from the run's own derived stream, so the random rest of the
    /// population is the stream the run always drew.
    pub fn data_seeds(&self, spec: &GaRunSpec) -> Vec<Vec<f64>> {
        if !self.config.seed_from_data {
            return Vec::new();
        }
        let trials = if spec.pooled { 0..self.trials.len() } else { spec.trial..spec.trial + 1 };
        let estimates: Vec<&physics::SegmentPhysics> =
            trials.clone().flat_map(|t| self.physics[&(t, spec.calibration.clone())].iter()).collect();
        let names: Vec<&str> = trials.map(|t| self.trials[t].name.as_str()).collect();
        let (start, restart) = (spec.start.to_string(), spec.restart.to_string());
        let mut rng = SeededRng::derived(
            self.config.seed,
            &["data seeds", &names.join("\u{1f}"), spec.filter.name(), &spec.calibration, &start, &restart],
        );
        physics::seed_population(
            self.space(spec.filter),
            &estimates,
            self.trials[spec.trial].dt(),
            physics::seeded_count(self.config.ga.population),
            &mut rng,
        )
    }

    /// The windows (prepared inputs and run) a GA run's fitness averages over: its own
    /// optimisation window, or every optimisation window of every trial when pooled.
    pub fn training_windows(&self, spec: &GaRunSpec) -> Vec<(&PreparedInputs, Run)> {
        if spec.pooled {
            (0..self.trials.len())
                .flat_map(|t| {
                    let data = self.prepared(t, &spec.calibration);
                    self.layouts[t].optimisation.iter().map(move |w| (data, self.training_run_of(w)))
                })
                .collect()
        } else {
            let window = self.layouts[spec.trial].optimisation[spec.start];
            vec![(self.prepared(spec.trial, &spec.calibration), self.training_run_of(&window))]
        }
    }

    /// The cost function a GA run minimises.
    fn problem_for(&self, spec: &GaRunSpec) -> Box<dyn Problem + '_> {
        let mut windows = self.training_windows(spec);
        if spec.pooled {
            Box::new(PooledProblem { windows, space: self.space(spec.filter), conventions: self.config.conventions })
        } else {
            let (data, run) = windows.remove(0);
            Box::new(FilterProblem { data, space: self.space(spec.filter), conventions: self.config.conventions, run })
        }
    }

    /// Run one GA, fresh or from a saved state. The observer sees the state after each
    /// generation (save it there to resume later). Returns the finished run, or the state at
    /// which it was cancelled.
    pub fn run_ga(
        &self,
        spec: &GaRunSpec,
        resume: Option<GaState>,
        observer: &mut dyn Observer,
        cancel: &Cancellation,
    ) -> Result<GaRunResult, Box<GaState>> {
        let problem = self.problem_for(spec);
        let ga = GeneticAlgorithm::new(self.config.ga.clone());
        let state = match resume {
            Some(s) => s,
            None => ga.init(problem.as_ref(), self.rng_for(spec), &self.data_seeds(spec)),
        };
        let outcome = ga.run(problem.as_ref(), state, observer, cancel);
        match outcome.stop {
            StopReason::Cancelled => Err(Box::new(outcome.state)),
            stop => Ok(GaRunResult { spec: spec.clone(), outcome_state: outcome.state, stop }),
        }
    }

    /// Run every GA run (in parallel over runs; each run's fitness is parallel too) and
    /// assemble the result. `progress` is called after every generation of any run.
    pub fn run_all(
        &self,
        progress: &(dyn Fn(StudyProgress) + Sync),
        cancel: &Cancellation,
    ) -> Result<StudyResult, StudyProgress> {
        let total_generations = self.runs.len() * self.config.ga.generations;
        let generations = AtomicUsize::new(0);
        let done = AtomicUsize::new(0);
        let report = |extra_run: usize| StudyProgress {
            ga_runs_done: done.load(Ordering::SeqCst) + extra_run,
            ga_runs_total: self.runs.len(),
            generations_done: generations.load(Ordering::SeqCst),
            generations_total: total_generations,
        };
        let results: Vec<Option<GaRunResult>> = self
            .runs
            .par_iter()
            .map(|spec| {
                let mut observer = |s: &GaState| {
                    if s.generation > 0 {
                        generations.fetch_add(1, Ordering::SeqCst);
                        progress(report(0));
                    }
                    Control::Continue
                };
                let r = self.run_ga(spec, None, &mut observer, cancel).ok();
                if let Some(r) = &r {
                    // A run that stopped early (target, stagnation) still counts its whole budget.
                    generations.fetch_add(
                        self.config.ga.generations.saturating_sub(r.outcome_state.generation),
                        Ordering::SeqCst,
                    );
                    done.fetch_add(1, Ordering::SeqCst);
                    progress(report(0));
                }
                r
            })
            .collect();
        if results.iter().any(Option::is_none) {
            return Err(report(0));
        }
        Ok(self.assemble(results.into_iter().flatten().collect()))
    }

    /// Validate every finished GA run at every validation start, evaluate the baselines, and
    /// build Table 1 and the statistics. `results` may come in any order.
    pub fn assemble(&self, mut results: Vec<GaRunResult>) -> StudyResult {
        results.sort_by_key(|r| r.spec.index);
        assert_eq!(results.len(), self.runs.len(), "every GA run must be finished before assembly");
        let mut result = result::assemble(self, &results);
        result.notes.extend(self.setup_notes());
        result
    }

    /// Basic facts of a trial for the result.
    pub fn trial_summary(&self, t: usize) -> TrialSummary {
        let trial = &self.trials[t];
        TrialSummary {
            name: trial.name.clone(),
            samples: trial.len(),
            sample_rate_hz: trial.sample_rate_hz,
            duration_s: trial.duration_s(),
            segments: trial.segments.iter().map(|s| s.name.clone()).collect(),
            joints: trial.joints.iter().map(|j| j.name.clone()).collect(),
            calibrations: self
                .calibrations
                .iter()
                .map(|c| {
                    let group = match trial.imu_format {
                        ImuFormat::Physical => "as-recorded".to_string(),
                        ImuFormat::Raw => trial.calibration(c).map(|x| x.file.protocol.clone()).unwrap_or_default(),
                    };
                    (c.clone(), group)
                })
                .collect(),
            layout: self.layouts[t].clone(),
        }
    }

    /// Evaluate one tuned parameter set on every validation window of its trial (of every
    /// trial, for a pooled run): (trial, validation start, evaluation).
    pub fn validate(&self, run: &GaRunResult) -> Vec<(usize, usize, crate::metrics::Evaluation)> {
        let space = self.space(run.spec.filter);
        let params = space.params(&run.outcome_state.best_genes);
        let trials = if run.spec.pooled { 0..self.trials.len() } else { run.spec.trial..run.spec.trial + 1 };
        let mut out = Vec::new();
        for t in trials {
            let data = self.prepared(t, &run.spec.calibration);
            for (v, w) in self.layouts[t].validation.iter().enumerate() {
                out.push((t, v, evaluate(data, &params, &self.config.conventions, self.run_of(w))));
            }
        }
        out
    }

    /// Which tuned values sit on a bound, split into binding ones (moving the bound out lowers
    /// the training cost by more than 0.1 %) and insensitive ones. Each is named like
    /// `thigh.zeta (upper bound)`.
    pub fn bound_flags(&self, run: &GaRunResult) -> (Vec<String>, Vec<String>) {
        let space = self.space(run.spec.filter);
        let genes = &run.outcome_state.best_genes;
        let values = space.space.decode(genes);
        let windows = self.training_windows(&run.spec);
        let cost = |v: &[f64]| {
            let params = space.params_from_values(v);
            windows
                .iter()
                .map(|(data, r)| evaluate(data, &params, &self.config.conventions, *r).mean_rmse_deg)
                .sum::<f64>()
                / windows.len() as f64
        };
        let at = cost(&values);
        let (mut binding, mut insensitive) = (Vec::new(), Vec::new());
        for (i, upper) in space.space.near_bounds(genes, result::BOUND_MARGIN) {
            let label = format!("{} ({} bound)", space.space.parameters[i].name, if upper { "upper" } else { "lower" });
            let def = &space.space.parameters[i];
            // τg cannot go below the sample period (the discretisation's limit).
            let limit =
                if def.name.ends_with("tau_g") && !upper { Some(self.trials[run.spec.trial].dt()) } else { None };
            let beyond =
                space.space.beyond_bound(i, upper).map(|b| limit.map_or(b, |t| b.max(t))).filter(|b| *b != def.lo);
            let beyond = beyond.map(|b| {
                let mut v = values.clone();
                v[i] = b;
                cost(&v)
            });
            match beyond {
                Some(c) if c.is_finite() && c < at - 1e-3 * at.abs().max(1e-9) => binding.push(label),
                Some(_) => insensitive.push(label),
                None => insensitive.push(label + ", a hard limit"),
            }
        }
        (binding, insensitive)
    }

    /// Baselines on every validation window of a trial and calibration.
    pub fn baselines(&self, trial: usize, calibration: &str) -> Vec<(Baseline, usize, crate::metrics::Evaluation)> {
        let data = self.prepared(trial, calibration);
        let mut out = Vec::new();
        for b in Baseline::ALL.into_iter().filter(|b| b.supported(data)) {
            for (v, w) in self.layouts[trial].validation.iter().enumerate() {
                out.push((b, v, evaluate_baseline(data, b, self.run_of(w))));
            }
        }
        out
    }
}

/// The windows of `layout` in which some segment's reference (with gaps) covers less than
/// `min` of the samples, one message each (at most a few, then a count).
fn thinly_scored_windows(trial: &Trial, layout: &crate::protocol::Layout, min: f64) -> Vec<String> {
    const LISTED: usize = 5;
    let mut out = Vec::new();
    let mut more = 0;
    let windows = layout
        .optimisation
        .iter()
        .map(|w| ("optimisation", w))
        .chain(layout.validation.iter().map(|w| ("validation", w)));
    for (half, w) in windows {
        for s in &trial.segments {
            let span = &s.reference_deg[w.start..w.end];
            let scored = span.iter().filter(|v| !v.is_nan()).count() as f64 / span.len() as f64;
            if scored < min {
                if out.len() < LISTED {
                    out.push(format!(
                        "the reference of segment {:?} covers {:.1}% of {half} window {} (samples {}–{}), below min_scored_fraction = {min}",
                        s.name,
                        100.0 * scored,
                        w.start_point + 1,
                        w.start,
                        w.end
                    ));
                } else {
                    more += 1;
                }
            }
        }
    }
    if more > 0 {
        out.push(format!("and {more} more window(s) and segment(s) below min_scored_fraction = {min}"));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::Protocol;
    use crate::trial::import::{ImportOptions, import_dir};

    /// A simulated trial of `seconds`, imported as a study reads it.
    fn trial(seed: u64, seconds: f64, joints: bool) -> Trial {
        let mut config = crate::simulate::SimulationConfig::new(seed);
        config.duration_s = seconds;
        let mut simulated = crate::simulate::simulate(&config);
        if !joints {
            simulated.drop_joints();
        }
        let dir = tempfile::tempdir().unwrap();
        simulated.write(dir.path()).unwrap();
        import_dir(dir.path(), &ImportOptions::default()).unwrap()
    }

    fn fields(e: StudyError) -> Vec<String> {
        let StudyError::Config(problems) = e;
        problems.into_iter().map(|p| p.field).collect()
    }

    #[test]
    fn two_trials_of_one_name_are_refused_since_they_would_share_ga_streams() {
        let a = trial(41, 8.0, true);
        let mut b = trial(42, 8.0, true);
        let protocol = Protocol { trim_s: 0.5, start_count: 2, window_s: Some(2.0), ..Protocol::default() };
        let config = StudyConfig { protocol, calibrations: vec!["cal1".into()], ..StudyConfig::default() };
        assert!(Study::new(vec![a.clone(), b.clone()], config.clone()).is_ok());
        b.name = a.name.clone();
        let e = Study::new(vec![a, b], config).err().expect("refused");
        assert_eq!(fields(e), ["trials[1]"]);
    }

    #[test]
    fn a_study_of_more_than_max_ga_runs_is_refused_before_preparing_anything() {
        // 100 starts × 4 filters × 4 calibrations × 7 trials = 11 200 runs.
        let trials: Vec<Trial> = (0..7).map(|i| trial(50 + i, 4.5, true)).collect();
        let protocol = Protocol {
            trim_s: 0.0,
            start_count: 100,
            start_spacing_s: 0.0,
            window_s: Some(2.0),
            ..Protocol::default()
        };
        // The paper's objective plans one run per start point.
        let config = StudyConfig { protocol, objective: Objective::Window, ..StudyConfig::default() };
        let problems = Study::check(&trials, &config);
        assert_eq!(problems.len(), 1, "{problems:?}");
        assert!(problems[0].message.contains("11200 GA runs"), "{problems:?}");
        // Six trials (9 600 runs) are fine …
        assert!(Study::check(&trials[..6], &config).is_empty());
        // … but not with 9 600 populations of 300, or 9 600 × 1 100 generations.
        let mut big = config.clone();
        big.ga.population = 300;
        big.ga.generations = 1_100;
        let fields: Vec<String> = Study::check(&trials[..6], &big).into_iter().map(|p| p.field).collect();
        assert_eq!(fields, ["ga.population", "ga.generations"]);
    }

    #[test]
    fn the_default_filter_set_follows_the_trial_and_an_explicit_markovian_or_its_smoother_is_refused() {
        let no_joints = trial(43, 8.0, false);
        let protocol = Protocol { trim_s: 0.5, start_count: 2, window_s: Some(2.0), ..Protocol::default() };
        let config = StudyConfig { protocol, calibrations: vec!["cal1".into()], ..StudyConfig::default() };
        let study = Study::new(vec![no_joints.clone()], config.clone()).unwrap();
        assert_eq!(study.config.filters, [FilterKind::Local, FilterKind::Matricial, FilterKind::Complementary]);
        assert_eq!(study.setup_notes().len(), 1);
        let with_joints = Study::new(vec![trial(44, 8.0, true)], config.clone()).unwrap();
        assert_eq!(with_joints.config.filters, FilterKind::DEFAULT);
        assert!(with_joints.setup_notes().is_empty());
        for filter in [FilterKind::Markovian, FilterKind::MarkovianRts] {
            let explicit = StudyConfig { filters: vec![filter], ..config.clone() };
            assert_eq!(fields(Study::new(vec![no_joints.clone()], explicit).err().expect("refused")), ["filters"]);
        }
    }
}
