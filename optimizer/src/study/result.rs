//! The study's result: tuned parameters, validation evaluations, aggregated results,
//! baselines, Table 1, convergence and statistics — the JSON of SPEC §13.

use serde::{Deserialize, Serialize};

use super::config::StudyConfig;
use super::table::Table1;
use super::{GaRunResult, Study};
use crate::filters::{FilterKind, FilterParams};
use crate::ga::{GenerationRecord, StopReason};
use crate::metrics::Evaluation;
use crate::protocol::Layout;

/// Version of the result document.
pub const STUDY_FORMAT_VERSION: u32 = 1;

/// How near a bound (in gene space) a tuned value is flagged.
pub const BOUND_MARGIN: f64 = 0.01;

/// One trial of the study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct TrialSummary {
    pub name: String,
    pub samples: usize,
    pub sample_rate_hz: f64,
    pub duration_s: f64,
    pub segments: Vec<String>,
    pub joints: Vec<String>,
    /// (calibration, protocol group)
    pub calibrations: Vec<(String, String)>,
    pub layout: Layout,
}

/// One tuned parameter set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ParameterSet {
    pub trial: String,
    pub filter: FilterKind,
    pub calibration: String,
    /// Optimisation start point, 0-based.
    pub start: usize,
    /// The GA's best cost: mean over segments of the RMSE on the optimisation window.
    pub training_rmse_deg: f64,
    pub values: FilterParams,
    /// Parameters tuned onto (within 1 % of) a bound that binds: moving the bound out would
    /// lower the training cost, so the bound, not the data, decided them.
    pub at_bounds: Vec<String>,
    /// Parameters tuned onto a bound where the cost no longer depends on them (e.g. ζ above
    /// every ρ of the window, a variance too small to matter): not a problem of the bounds.
    pub insensitive_at_bounds: Vec<String>,
    pub stop: StopReason,
    pub generations: usize,
    pub evaluations: usize,
    /// Which restart of its unit of work (0-based).
    #[serde(default)]
    pub restart: usize,
    /// The restart kept (best training fitness of its unit, ties to the lowest restart):
    /// only kept parameter sets are validated into `evaluations` and Table 1.
    #[serde(default = "kept_default")]
    pub kept: bool,
}

fn kept_default() -> bool {
    true
}

/// One validation of one parameter set on one segment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct EvaluationRecord {
    pub trial: String,
    pub filter: FilterKind,
    pub calibration: String,
    pub opt_start: usize,
    pub val_start: usize,
    pub segment: String,
    pub rmse_deg: f64,
    pub me_deg: f64,
    pub accel_fraction: f64,
    /// Fraction of the window's samples with a reference (scored); 1 and left out of JSON
    /// without reference gaps.
    #[serde(default = "crate::metrics::one", skip_serializing_if = "crate::metrics::is_one")]
    pub scored_fraction: f64,
}

/// One baseline on one validation window and segment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct BaselineRecord {
    pub trial: String,
    pub baseline: crate::filters::Baseline,
    pub calibration: String,
    pub val_start: usize,
    pub segment: String,
    pub rmse_deg: f64,
    pub me_deg: f64,
    /// Fraction of the window's samples with a reference (scored); 1 and left out of JSON
    /// without reference gaps.
    #[serde(default = "crate::metrics::one", skip_serializing_if = "crate::metrics::is_one")]
    pub scored_fraction: f64,
}

/// Aggregate over the evaluations of one method × calibration × segment (`segment` is
/// `"mean"` for the mean over segments, whose `accel_fraction_mean` is the filter-level use).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ResultRow {
    /// A filter name or a baseline name (`gyro-only`, `accel-only`, `vqf`).
    pub filter: String,
    pub calibration: String,
    pub segment: String,
    pub rmse_deg_mean: f64,
    pub rmse_deg_sd: f64,
    pub me_deg_mean: f64,
    pub accel_fraction_mean: f64,
    /// Mean over the evaluations of the fraction of samples scored (1 and left out of JSON
    /// without reference gaps).
    #[serde(default = "crate::metrics::one", skip_serializing_if = "crate::metrics::is_one")]
    pub scored_fraction_mean: f64,
    /// Number of evaluations aggregated (36 per trial for a filter, 6 for a baseline).
    pub n: usize,
}

/// Best cost per generation of one GA run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ConvergenceRecord {
    pub trial: String,
    pub filter: FilterKind,
    pub calibration: String,
    pub start: usize,
    #[serde(default)]
    pub restart: usize,
    pub history: Vec<GenerationRecord>,
}

/// The whole result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct StudyResult {
    pub format_version: u32,
    pub config: StudyConfig,
    pub trials: Vec<TrialSummary>,
    pub parameters: Vec<ParameterSet>,
    /// Filters and baselines, aggregated.
    pub results: Vec<ResultRow>,
    pub evaluations: Vec<EvaluationRecord>,
    pub baselines: Vec<BaselineRecord>,
    pub table1: Table1,
    pub convergence: Vec<ConvergenceRecord>,
    /// Repeated-measures ANOVA of the validation RMSEs (SPEC §8.2–8.3).
    pub statistics: super::statistics::StudyStatistics,
    /// How sure the verdict is: training vs validation, restart spread, bootstrap CIs of
    /// each mean and pairwise difference (SPEC §16).
    #[serde(default)]
    pub verdict: super::verdict::Verdict,
    /// What each trial's rests say about each segment's noise, per calibration (SPEC §16;
    /// the seeds of a `seed_from_data` study).
    #[serde(default)]
    pub physics: Vec<super::physics::SegmentPhysics>,
    pub notes: Vec<String>,
}

impl StudyResult {
    /// A filter's or baseline's mean validation RMSE (deg): the mean over its calibrations
    /// (and trials) of the segment-mean rows of `results`; `None` when the study has no such
    /// method. The single figure the comparisons in docs/results.md quote.
    pub fn mean_validation_rmse(&self, method: &str) -> Option<f64> {
        let rows: Vec<f64> = self
            .results
            .iter()
            .filter(|r| r.filter == method && r.segment == "mean")
            .map(|r| r.rmse_deg_mean)
            .collect();
        (!rows.is_empty()).then(|| rows.iter().sum::<f64>() / rows.len() as f64)
    }
}

/// Mean and sample standard deviation (0 for a single value).
/// The mean of fractions that are all 1 without reference gaps, kept exactly 1 then (a sum
/// of ones divided by the count is 1 anyway; this says so).
fn mean_or_one(v: &[f64]) -> f64 {
    if v.iter().all(|x| *x == 1.0) { 1.0 } else { v.iter().sum::<f64>() / v.len() as f64 }
}

pub fn mean_sd(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    if x.len() < 2 {
        return (mean, 0.0);
    }
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1.0);
    (mean, var.sqrt())
}

/// The validation evaluations of one method (a filter or a baseline) under one calibration,
/// keyed by (method name, calibration), in the order the methods first appear.
type PerMethod = Vec<((String, String), Vec<Evaluation>)>;

fn push_evaluation(per_method: &mut PerMethod, key: (String, String), e: Evaluation) {
    if let Some((_, v)) = per_method.iter_mut().find(|(k, _)| *k == key) {
        v.push(e);
    } else {
        per_method.push((key, vec![e]));
    }
}

/// What the GA runs contribute: their tuned parameters, convergence histories and
/// per-segment validation evaluations.
struct RunRecords {
    parameters: Vec<ParameterSet>,
    convergence: Vec<ConvergenceRecord>,
    evaluations: Vec<EvaluationRecord>,
    /// Every run's mean validation RMSE per (trial, validation start), kept or not, for the
    /// restart spread.
    run_validation: Vec<Vec<(usize, usize, f64)>>,
}

/// For each run, whether it is the one kept of its unit (same trial, filter, calibration,
/// start and objective): the lowest training cost, ties to the lowest restart.
pub(super) fn kept_runs(runs: &[GaRunResult]) -> Vec<bool> {
    let unit = |r: &GaRunResult| (r.spec.trial, r.spec.filter, r.spec.calibration.clone(), r.spec.start, r.spec.pooled);
    let mut best: std::collections::BTreeMap<_, usize> = std::collections::BTreeMap::new();
    for (i, r) in runs.iter().enumerate() {
        let cost = |j: usize| {
            let c = runs[j].outcome_state.best_cost;
            if c.is_nan() { f64::INFINITY } else { c }
        };
        best.entry(unit(r))
            .and_modify(|b| {
                if cost(i) < cost(*b) || (cost(i) == cost(*b) && r.spec.restart < runs[*b].spec.restart) {
                    *b = i;
                }
            })
            .or_insert(i);
    }
    let mut kept = vec![false; runs.len()];
    for i in best.into_values() {
        kept[i] = true;
    }
    kept
}

/// Validate every run's tuned parameters on the windows of the other half.
fn run_records(study: &Study, runs: &[GaRunResult], per_method: &mut PerMethod) -> RunRecords {
    let trial_names: Vec<String> = study.trials.iter().map(|t| t.name.clone()).collect();
    let segments: Vec<String> = study.trials[0].segments.iter().map(|s| s.name.clone()).collect();
    let mut records = RunRecords {
        parameters: Vec::new(),
        convergence: Vec::new(),
        evaluations: Vec::new(),
        run_validation: Vec::new(),
    };
    let kept = kept_runs(runs);
    for (run, &kept) in runs.iter().zip(&kept) {
        let spec = &run.spec;
        let space = study.space(spec.filter);
        let state = &run.outcome_state;
        let (at_bounds, insensitive_at_bounds) = study.bound_flags(run);
        records.parameters.push(ParameterSet {
            trial: trial_names[spec.trial].clone(),
            filter: spec.filter,
            calibration: spec.calibration.clone(),
            start: spec.start,
            training_rmse_deg: state.best_cost,
            values: space.params(&state.best_genes),
            at_bounds,
            insensitive_at_bounds,
            stop: run.stop,
            generations: state.generation,
            evaluations: state.evaluations,
            restart: spec.restart,
            kept,
        });
        records.convergence.push(ConvergenceRecord {
            trial: trial_names[spec.trial].clone(),
            filter: spec.filter,
            calibration: spec.calibration.clone(),
            start: spec.start,
            restart: spec.restart,
            history: state.history.clone(),
        });
        let validated = study.validate(run);
        records.run_validation.push(validated.iter().map(|(t, v, e)| (*t, *v, e.mean_rmse_deg)).collect());
        if !kept {
            continue;
        }
        for (t, v, e) in validated {
            for (i, s) in e.segments.iter().enumerate() {
                records.evaluations.push(EvaluationRecord {
                    trial: trial_names[t].clone(),
                    filter: spec.filter,
                    calibration: spec.calibration.clone(),
                    opt_start: spec.start,
                    val_start: v,
                    segment: segments[i].clone(),
                    rmse_deg: s.rmse_deg,
                    me_deg: s.me_deg,
                    accel_fraction: s.accel_fraction,
                    scored_fraction: s.scored_fraction,
                });
            }
            push_evaluation(per_method, (spec.filter.name().to_string(), spec.calibration.clone()), e);
        }
    }
    records
}

/// Evaluate the baselines (gyro only, accelerometer only) of every trial and calibration on
/// the validation windows.
fn baseline_records(study: &Study, per_method: &mut PerMethod) -> Vec<BaselineRecord> {
    let segments: Vec<String> = study.trials[0].segments.iter().map(|s| s.name.clone()).collect();
    let mut baselines = Vec::new();
    for (t, trial) in study.trials.iter().enumerate() {
        for c in study.calibrations() {
            for (b, v, e) in study.baselines(t, c) {
                for (i, s) in e.segments.iter().enumerate() {
                    baselines.push(BaselineRecord {
                        trial: trial.name.clone(),
                        baseline: b,
                        calibration: c.clone(),
                        val_start: v,
                        segment: segments[i].clone(),
                        rmse_deg: s.rmse_deg,
                        me_deg: s.me_deg,
                        scored_fraction: s.scored_fraction,
                    });
                }
                push_evaluation(per_method, (b.name().to_string(), c.clone()), e);
            }
        }
    }
    baselines
}

/// Mean and SD over each method's evaluations: one row per segment and one `mean` row.
fn aggregate(per_method: &PerMethod, segments: &[String]) -> Vec<ResultRow> {
    let mut results = Vec::new();
    for ((method, calibration), evals) in per_method {
        for (i, seg) in segments.iter().enumerate() {
            let rmse: Vec<f64> = evals.iter().map(|e| e.segments[i].rmse_deg).collect();
            let me: Vec<f64> = evals.iter().map(|e| e.segments[i].me_deg).collect();
            let acc: Vec<f64> = evals.iter().map(|e| e.segments[i].accel_fraction).collect();
            let scored: Vec<f64> = evals.iter().map(|e| e.segments[i].scored_fraction).collect();
            let (m, sd) = mean_sd(&rmse);
            results.push(ResultRow {
                filter: method.clone(),
                calibration: calibration.clone(),
                segment: seg.clone(),
                rmse_deg_mean: m,
                rmse_deg_sd: sd,
                me_deg_mean: mean_sd(&me).0,
                accel_fraction_mean: mean_sd(&acc).0,
                scored_fraction_mean: mean_or_one(&scored),
                n: evals.len(),
            });
        }
        let rmse: Vec<f64> = evals.iter().map(|e| e.mean_rmse_deg).collect();
        let me: Vec<f64> =
            evals.iter().map(|e| e.segments.iter().map(|s| s.me_deg).sum::<f64>() / e.segments.len() as f64).collect();
        let acc: Vec<f64> = evals.iter().map(|e| e.accel_fraction).collect();
        let scored: Vec<f64> = evals
            .iter()
            .map(|e| e.segments.iter().map(|s| s.scored_fraction).sum::<f64>() / e.segments.len() as f64)
            .collect();
        let (m, sd) = mean_sd(&rmse);
        results.push(ResultRow {
            filter: method.clone(),
            calibration: calibration.clone(),
            segment: "mean".into(),
            rmse_deg_mean: m,
            rmse_deg_sd: sd,
            me_deg_mean: mean_sd(&me).0,
            accel_fraction_mean: mean_sd(&acc).0,
            scored_fraction_mean: mean_or_one(&scored),
            n: evals.len(),
        });
    }
    results
}

/// The notes of the result: the conventions used, and the parameters tuned onto a bound.
fn notes(study: &Study, parameters: &[ParameterSet]) -> Vec<String> {
    let tuned = match (study.config.tune_init, study.config.initialisation) {
        (super::TuneInit::Cold, super::Initialisation::Warm) => "; tuned on cold-started windows (tune_init cold)",
        _ => "",
    };
    let mut notes = vec![format!(
        "Initialisation: {}{tuned}. Conventions: gating {}, gyro integration trapezoidal, initial gyro angle {:?}, P0 = diag({}, {}), unreliable accelerometers: {:?}.",
        match study.config.initialisation {
            super::Initialisation::Cold => "cold (a fresh filter at each window start, as in the paper)",
            super::Initialisation::Warm =>
                "warm (the filter runs from the start of its half; only the window is scored)",
        },
        "rho <= zeta",
        study.config.conventions.initial_angle,
        study.config.conventions.p0.p_theta,
        study.config.conventions.p0.p_b,
        study.config.conventions.unreliable,
    )];
    let flagged: Vec<String> = parameters
        .iter()
        .filter(|p| p.kept && !p.at_bounds.is_empty())
        .map(|p| format!("{} {} start {}: {}", p.filter, p.calibration, p.start, p.at_bounds.join(", ")))
        .collect();
    if !flagged.is_empty() {
        notes.push(format!(
            "Parameters tuned onto a bound (the bound, not the data, decided them): {}",
            flagged.join("; ")
        ));
    }
    notes
}

pub(super) fn assemble(study: &Study, runs: &[GaRunResult]) -> StudyResult {
    let segments: Vec<String> = study.trials[0].segments.iter().map(|s| s.name.clone()).collect();
    let mut per_method = PerMethod::new();
    let RunRecords { parameters, convergence, evaluations, run_validation } = run_records(study, runs, &mut per_method);
    let baselines = baseline_records(study, &mut per_method);
    let results = aggregate(&per_method, &segments);
    let trials: Vec<_> = (0..study.trials.len()).map(|t| study.trial_summary(t)).collect();
    let table1 =
        Table1::from_results(&results, &segments, study.calibrations(), &study.config.filters, &trials[0].calibrations);
    let stats_filters: Vec<FilterKind> = if study.config.statistics.filters.is_empty() {
        study.config.filters.iter().copied().filter(|f| f.is_kalman()).collect()
    } else {
        study.config.statistics.filters.clone()
    };
    let statistics = super::statistics::study_statistics(
        &evaluations,
        &trials,
        &stats_filters,
        study.config.statistics.calibration_factor,
    );
    let verdict = super::verdict::verdict(study, runs, &parameters, &run_validation);
    let notes = notes(study, &parameters);
    StudyResult {
        format_version: STUDY_FORMAT_VERSION,
        config: study.config.clone(),
        trials,
        parameters,
        results,
        evaluations,
        baselines,
        table1,
        convergence,
        statistics,
        verdict,
        physics: study.physics(),
        notes,
    }
}
