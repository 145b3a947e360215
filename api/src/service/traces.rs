//! Per-sample traces of one tuned parameter set on one window (the paper's Fig. 4 and 5),
//! recomputed from the stored trial: the study is set up again for just the traced trial,
//! filter and calibration (so only those inputs are prepared), with the stored
//! configuration, so the windows and inputs are the ones the study used.

use optimizer::filters::{Baseline, FilterKind, baseline_trace, trace};
use optimizer::study::{Initialisation, Study};
use serde::Serialize;

use crate::error::ApiError;
use crate::server::AppState;

/// What to trace.
#[derive(Clone, Debug)]
pub(crate) struct TraceSpec {
    pub filter: FilterKind,
    pub calibration: String,
    /// One segment (None: all).
    pub segment: Option<String>,
    /// The parameter set: the GA run of this optimisation start.
    pub opt_start: usize,
    /// The validation window.
    pub val_start: usize,
    /// Trace the optimisation window the parameters were tuned on instead.
    pub optimisation: bool,
    /// Trial id, for a multi-trial study (None: its first trial).
    pub trial: Option<i64>,
}

/// One segment's trace.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct SegmentTrace {
    pub segment: String,
    pub reference_deg: Vec<f64>,
    pub estimate_deg: Vec<f64>,
    pub gyro_only_deg: Vec<f64>,
    pub accel_only_deg: Vec<f64>,
    /// The vqf baseline (absent when the inputs have no 6-D signals).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vqf_deg: Option<Vec<f64>>,
    /// Whether the step's update used this segment's accelerometer.
    pub accel_update: Vec<bool>,
    /// Scores over the scored samples (from `score_start`).
    pub rmse_deg: f64,
    pub me_deg: f64,
    pub accel_fraction: f64,
}

/// A filter run for plots (the paper's Fig. 4 and 5).
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct TraceResponse {
    pub study_id: i64,
    pub trial_id: i64,
    pub filter: String,
    pub calibration: String,
    pub opt_start: usize,
    /// The validation window traced (absent for `window=optimisation`).
    pub val_start: Option<usize>,
    pub window: String,
    /// `cold` or `warm`: a warm run starts at its half's start and is scored from `score_start`.
    #[schema(value_type = String)]
    pub initialisation: Initialisation,
    /// Trial sample index of the first traced sample (the filter's initialisation).
    pub first_sample: usize,
    pub score_start: usize,
    /// One past the last traced sample.
    pub end: usize,
    pub time_s: Vec<f64>,
    pub segments: Vec<SegmentTrace>,
}

/// Trace `spec` for completed study `id`.
pub(crate) async fn trace_study(state: &AppState, id: i64, spec: TraceSpec) -> Result<TraceResponse, ApiError> {
    let (study, parsed) = super::results::parsed(state, id).await?;
    let result = parsed.parts.as_ref().map_err(|e| ApiError::Internal(e.clone()))?;
    let position = match spec.trial {
        None => 0,
        Some(t) => study
            .trial_ids
            .iter()
            .position(|&x| x == t)
            .ok_or_else(|| ApiError::NotFound(format!("study {} has no trial {t}", study.id)))?,
    };
    let trial_id = study.trial_ids[position];
    let trial_name = result.trials.get(position).map(|t| t.name.clone()).unwrap_or_default();
    let parameter_set = result
        .parameters
        .iter()
        .find(|p| {
            p.trial == trial_name
                && p.filter == spec.filter
                && p.calibration == spec.calibration
                && p.start == spec.opt_start
        })
        .cloned()
        .ok_or_else(|| {
            ApiError::NotFound(format!(
                "study {} has no parameters for filter {}, calibration {:?}, opt_start {}",
                study.id, spec.filter, spec.calibration, spec.opt_start
            ))
        })?;
    let trials = super::trials::load(state, &[trial_id]).await?;
    let mut config = result.config.clone();
    config.calibrations = vec![spec.calibration.clone()];
    config.filters = vec![spec.filter];
    // The statistics settings name the study's filters; a trace computes no statistics.
    config.statistics.filters.clear();
    let study_id = study.id;
    tokio::task::spawn_blocking(move || -> Result<TraceResponse, ApiError> {
        let setup =
            Study::new(trials, config).map_err(|e| ApiError::Internal(format!("re-creating the study: {e}")))?;
        let layout = setup.layout(0);
        let window = if spec.optimisation {
            layout.optimisation.get(spec.opt_start).copied()
        } else {
            layout.validation.get(spec.val_start).copied()
        }
        .ok_or_else(|| {
            ApiError::NotFound(format!("the protocol has {} start points per half", layout.validation.len()))
        })?;
        let run = setup.run_of(&window);
        let data = setup.prepared(0, &spec.calibration);
        let trial = &setup.trials[0];
        let names: Vec<String> = trial.segments.iter().map(|s| s.name.clone()).collect();
        let chosen: Vec<usize> = match &spec.segment {
            None => (0..names.len()).collect(),
            Some(s) => vec![names.iter().position(|n| n == s).ok_or_else(|| {
                ApiError::NotFound(format!("the trial has no segment {s:?} (segments: {})", names.join(", ")))
            })?],
        };
        let t = trace(data, &parameter_set.values, &setup.config.conventions, run);
        let gyro = baseline_trace(data, Baseline::GyroOnly, run);
        let accel = baseline_trace(data, Baseline::AccelOnly, run);
        let vqf = Baseline::Vqf.supported(data).then(|| baseline_trace(data, Baseline::Vqf, run));
        let segments = chosen
            .into_iter()
            .map(|i| SegmentTrace {
                segment: names[i].clone(),
                reference_deg: data.inputs.segments[i].reference_deg[run.init..run.end].to_vec(),
                estimate_deg: t.estimate_deg[i].clone(),
                gyro_only_deg: gyro[i].clone(),
                accel_only_deg: accel[i].clone(),
                vqf_deg: vqf.as_ref().map(|v| v[i].clone()),
                accel_update: t.accel_mask.iter().map(|m| m & (1 << i) != 0).collect(),
                rmse_deg: t.evaluation.segments[i].rmse_deg,
                me_deg: t.evaluation.segments[i].me_deg,
                accel_fraction: t.evaluation.segments[i].accel_fraction,
            })
            .collect();
        Ok(TraceResponse {
            study_id,
            trial_id,
            filter: spec.filter.name().to_string(),
            calibration: spec.calibration,
            opt_start: spec.opt_start,
            val_start: (!spec.optimisation).then_some(spec.val_start),
            window: if spec.optimisation { "optimisation" } else { "validation" }.into(),
            initialisation: setup.config.initialisation,
            first_sample: run.init,
            score_start: run.score_start,
            end: run.end,
            time_s: trial.time_s[run.init..run.end].to_vec(),
            segments,
        })
    })
    .await
    .map_err(|e| ApiError::Internal(format!("tracing panicked: {e}")))?
}
