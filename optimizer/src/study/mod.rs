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
pub mod result;
pub mod statistics;
pub mod table;

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

pub use config::{CalibrationFactor, ConfigProblem, Initialisation, StatisticsConfig, StudyConfig};
pub use result::{
    BaselineRecord, EvaluationRecord, ParameterSet, ResultRow, STUDY_FORMAT_VERSION, StudyResult, TrialSummary,
};

use crate::calibration::physical_signals;
use crate::filters::{Baseline, FilterKind, PreparedInputs, Run, SegmentImu6, evaluate, evaluate_baseline};
use crate::ga::{Cancellation, Control, FilterProblem, FilterSpace, GaState, GeneticAlgorithm, Observer, StopReason};
use crate::inputs::FilterInputs;
use crate::numeric::SeededRng;
use crate::protocol::{Layout, Window};
use crate::trial::{ImuFormat, Trial};

/// Why a study cannot be set up.
#[derive(Clone, Debug, PartialEq, thiserror::Error, Serialize, Deserialize)]
pub enum StudyError {
    #[error("invalid study configuration: {}", .0.iter().map(|p| p.to_string()).collect::<Vec<_>>().join("; "))]
    Config(Vec<ConfigProblem>),
}

/// One unit of work: a GA run for one filter, calibration and optimisation start of a trial.
#[derive(Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct GaRunSpec {
    /// Position in [`Study::ga_runs`].
    pub index: usize,
    /// Index into the study's trials.
    pub trial: usize,
    pub filter: FilterKind,
    pub calibration: String,
    /// Optimisation start point, 0-based.
    pub start: usize,
}

/// A finished GA run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GaRunResult {
    pub spec: GaRunSpec,
    pub outcome_state: GaState,
    pub stop: StopReason,
}

/// Progress of a study, for bars and events.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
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
}

impl Study {
    /// Check `config` against `trials` and prepare everything the GA runs read. Every
    /// problem is reported, each naming its field.
    pub fn new(trials: Vec<Trial>, config: StudyConfig) -> Result<Self, StudyError> {
        let mut problems = config.check();
        let mut push = |field: &str, message: String| problems.push(ConfigProblem { field: field.into(), message });
        if trials.is_empty() {
            push("trials", "expected at least one trial".into());
            return Err(StudyError::Config(problems));
        }
        let first = &trials[0];
        let segments: Vec<String> = first.segments.iter().map(|s| s.name.clone()).collect();
        let joints: Vec<String> = first.joints.iter().map(|j| j.name.clone()).collect();
        for (t, trial) in trials.iter().enumerate().skip(1) {
            let s: Vec<String> = trial.segments.iter().map(|s| s.name.clone()).collect();
            let j: Vec<String> = trial.joints.iter().map(|j| j.name.clone()).collect();
            if s != segments || j != joints {
                push(
                    &format!("trials[{t}]"),
                    format!(
                        "trials of one study need the same segments and joints; {} has segments [{}] and joints [{}], {} has [{}] and [{}]",
                        first.name,
                        segments.join(", "),
                        joints.join(", "),
                        trial.name,
                        s.join(", "),
                        j.join(", ")
                    ),
                );
            }
        }
        let available = first.calibration_names();
        let calibrations = if config.calibrations.is_empty() { available.clone() } else { config.calibrations.clone() };
        for (t, trial) in trials.iter().enumerate() {
            let names = trial.calibration_names();
            for c in &calibrations {
                if !names.contains(c) {
                    push(
                        "calibrations",
                        format!(
                            "trial {} (trials[{t}]) has no calibration {c:?}; it has {}",
                            trial.name,
                            names.join(", ")
                        ),
                    );
                }
            }
        }
        if trials.iter().any(|t| config.bounds.tau_g.0 < t.dt()) {
            let dt = trials.iter().map(|t| t.dt()).fold(0.0, f64::max);
            push(
                "bounds.tau_g",
                format!(
                    "the lower bound {} s is below the sample period {dt} s: F = I + A·T needs τg ≥ T (so 1 − T/τg ≥ 0)",
                    config.bounds.tau_g.0
                ),
            );
        }
        if config.filters.contains(&FilterKind::Markovian) && joints.is_empty() {
            push("filters", "the Markovian filter needs joint sensors and the trial has none".into());
        }
        if config.filters.contains(&FilterKind::Markovian)
            && segments.len() > crate::filters::kernels::MARKOVIAN_MAX_SEGMENTS
        {
            push(
                "filters",
                format!(
                    "the Markovian filter supports at most {} segments, the trial has {}",
                    crate::filters::kernels::MARKOVIAN_MAX_SEGMENTS,
                    segments.len()
                ),
            );
        }
        let mut layouts = Vec::new();
        for (t, trial) in trials.iter().enumerate() {
            match config.protocol.layout(trial.len(), trial.sample_rate_hz) {
                Ok(l) => layouts.push(l),
                Err(m) => push(&format!("protocol (trials[{t}] {})", trial.name), m),
            }
        }
        if !problems.is_empty() {
            return Err(StudyError::Config(problems));
        }
        let input_config = config.conventions.input_config();
        let mut prepared = BTreeMap::new();
        for (t, trial) in trials.iter().enumerate() {
            for c in &calibrations {
                match physical_signals(trial, c) {
                    Ok(physical) => {
                        prepared.insert(
                            (t, c.clone()),
                            PreparedInputs::new(FilterInputs::new(trial, &physical, input_config))
                                .with_imu6(SegmentImu6::of_trial(trial, &physical)),
                        );
                    }
                    Err(ps) => {
                        for p in ps {
                            problems.push(ConfigProblem {
                                field: format!("calibrations ({})", trial.name),
                                message: p.to_string(),
                            });
                        }
                    }
                }
            }
        }
        if !problems.is_empty() {
            return Err(StudyError::Config(problems));
        }
        let spaces = config
            .filters
            .iter()
            .map(|&k| (k, FilterSpace::new(k, &segments, &joints, &config.bounds, config.tune_p_theta)))
            .collect();
        let mut runs = Vec::new();
        for t in 0..trials.len() {
            for &filter in &config.filters {
                for c in &calibrations {
                    for start in 0..config.protocol.start_count {
                        runs.push(GaRunSpec { index: runs.len(), trial: t, filter, calibration: c.clone(), start });
                    }
                }
            }
        }
        Ok(Self { config, trials, layouts, calibrations, prepared, spaces, runs })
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

    /// The run (samples to initialise at, score from and end at) of `window`.
    pub fn run_of(&self, window: &Window) -> Run {
        match self.config.initialisation {
            Initialisation::Cold => Run::cold(window.start, window.end),
            Initialisation::Warm => Run { init: window.half_start, score_start: window.start, end: window.end },
        }
    }

    /// The random stream of one GA run: derived from the study seed and the run's identity,
    /// so runs do not shift each other's numbers.
    pub fn rng_for(&self, spec: &GaRunSpec) -> SeededRng {
        let start = spec.start.to_string();
        SeededRng::derived(
            self.config.seed,
            &["ga", &self.trials[spec.trial].name, spec.filter.name(), &spec.calibration, &start],
        )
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
        let window = self.layouts[spec.trial].optimisation[spec.start];
        let problem = FilterProblem {
            data: self.prepared(spec.trial, &spec.calibration),
            space: self.space(spec.filter),
            conventions: self.config.conventions,
            run: self.run_of(&window),
        };
        let ga = GeneticAlgorithm::new(self.config.ga.clone());
        let state = match resume {
            Some(s) => s,
            None => ga.init(&problem, self.rng_for(spec), &[]),
        };
        let outcome = ga.run(&problem, state, observer, cancel);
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
        result::assemble(self, &results)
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

    /// Evaluate one tuned parameter set on every validation window of its trial.
    pub fn validate(&self, run: &GaRunResult) -> Vec<crate::metrics::Evaluation> {
        let space = self.space(run.spec.filter);
        let params = space.params(&run.outcome_state.best_genes);
        let data = self.prepared(run.spec.trial, &run.spec.calibration);
        self.layouts[run.spec.trial]
            .validation
            .iter()
            .map(|w| evaluate(data, &params, &self.config.conventions, self.run_of(w)))
            .collect()
    }

    /// Which tuned values sit on a bound, split into binding ones (moving the bound out lowers
    /// the training cost by more than 0.1 %) and insensitive ones. Each is named like
    /// `thigh.zeta (upper bound)`.
    pub fn bound_flags(&self, run: &GaRunResult) -> (Vec<String>, Vec<String>) {
        let space = self.space(run.spec.filter);
        let genes = &run.outcome_state.best_genes;
        let values = space.space.decode(genes);
        let data = self.prepared(run.spec.trial, &run.spec.calibration);
        let window = self.layouts[run.spec.trial].optimisation[run.spec.start];
        let cost = |v: &[f64]| {
            evaluate(data, &space.params_from_values(v), &self.config.conventions, self.run_of(&window)).mean_rmse_deg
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
