//! The parts of a completed study's stored result: the whole document, chosen top-level
//! fields, and the CSV tables. The result is the CLI's `StudyResult`, stored once when the
//! study completes; nothing here recomputes it, and a completed study's result is parsed and
//! each answer rendered once ([`super::result_cache`]).

use optimizer::filters::FilterKind;
use optimizer::study::result::ConvergenceRecord;
use optimizer::study::statistics::anova_cells;
use optimizer::study::{
    BaselineRecord, CalibrationFactor, EvaluationRecord, ParameterSet, ResultRow, StudyConfig, TrialSummary,
};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::sync::Arc;

use axum::body::Bytes;

use super::result_cache::ParsedResult;
use crate::error::ApiError;
use crate::server::AppState;
use crate::store::{StudyRecord, StudyState};

/// The parsed result of study `id` (409 while it has none): from the cache when the study is
/// completed and was read before, else read from the store and parsed once, off the async
/// threads.
pub(crate) async fn parsed(state: &AppState, id: i64) -> Result<(StudyRecord, Arc<ParsedResult>), ApiError> {
    let study = super::studies::get(state, id).await?;
    let completed = study.state == StudyState::Completed;
    if completed && let Some(parsed) = state.results.get(study.id, study.created_at) {
        return Ok((study, parsed));
    }
    let Some(json) = state.store.study_result(study.id).await? else {
        return Err(ApiError::Conflict(format!(
            "study {} is {}; results exist once it is completed",
            study.id,
            study.state.as_str()
        )));
    };
    let parsed = tokio::task::spawn_blocking(move || ParsedResult::parse(json))
        .await
        .map_err(|e| ApiError::Internal(format!("reading the result panicked: {e}")))?
        .map_err(ApiError::Internal)?;
    let parsed = Arc::new(parsed);
    if completed {
        state.results.insert(study.id, study.created_at, Arc::clone(&parsed));
    }
    Ok((study, parsed))
}

/// What of a result is asked for.
#[derive(Clone, Copy, Debug)]
pub(crate) enum PartKind {
    /// The whole document.
    Document,
    /// These top-level fields, as one JSON object.
    Fields(&'static [&'static str]),
    /// One table as CSV.
    Csv(CsvTable),
}

/// One answer about a study's result: its bytes, an entity tag naming exactly these bytes,
/// and whether they can be cached (the study is completed: they never change while it exists).
pub(crate) struct ResultPart {
    pub body: Bytes,
    pub etag: String,
    pub immutable: bool,
}

/// The `kind` part of the result of study `id`, rendered once per completed study.
pub(crate) async fn part(state: &AppState, id: i64, kind: PartKind) -> Result<ResultPart, ApiError> {
    let (study, parsed) = parsed(state, id).await?;
    let (name, body) = match kind {
        PartKind::Document => ("document".to_string(), parsed.json.clone()),
        PartKind::Fields(fields) => {
            let name = format!("json-{}", fields.join("-"));
            let body = parsed.rendered(&name, |p| {
                let object: serde_json::Map<String, Value> =
                    fields.iter().map(|f| (f.to_string(), p.top.get(*f).cloned().unwrap_or(Value::Null))).collect();
                serde_json::to_vec(&object).map_err(|e| format!("writing JSON: {e}"))
            });
            (name, body.map_err(ApiError::Internal)?)
        }
        PartKind::Csv(table) => {
            let name = format!("csv-{table:?}").to_ascii_lowercase();
            let parsed_ref = Arc::clone(&parsed);
            // A large table takes a while to write: off the async threads (once).
            let body = tokio::task::spawn_blocking(move || {
                parsed_ref.rendered(&name.clone(), |p| {
                    let parts = p.parts.as_ref().map_err(Clone::clone)?;
                    csv_table(parts, table).map_err(|e| e.to_string())
                })
            })
            .await
            .map_err(|e| ApiError::Internal(format!("writing CSV panicked: {e}")))?
            .map_err(ApiError::Internal)?;
            (format!("csv-{table:?}").to_ascii_lowercase(), body)
        }
    };
    Ok(ResultPart {
        body,
        etag: format!("W/\"s{}-{}-{name}\"", study.id, parsed.tag),
        immutable: study.state == StudyState::Completed,
    })
}

/// The parts of a stored result the CSV and trace endpoints read, typed. Reading only these
/// (serde skips the rest) keeps a non-finite number elsewhere — JSON stores it as `null` —
/// from making the whole document unreadable.
#[derive(Deserialize)]
pub(crate) struct ResultParts {
    pub config: StudyConfig,
    pub trials: Vec<TrialSummary>,
    pub parameters: Vec<ParameterSet>,
    pub results: Vec<ResultRow>,
    pub evaluations: Vec<EvaluationRecord>,
    pub baselines: Vec<BaselineRecord>,
    pub convergence: Vec<ConvergenceRecord>,
    pub statistics: StatisticsSettings,
}

/// What the stored statistics say of how the ANOVA was set up.
#[derive(Deserialize)]
pub(crate) struct StatisticsSettings {
    pub calibration_factor: CalibrationFactor,
    pub filters: Vec<FilterKind>,
}

/// Every CSV table of a result document as the API serves it, by file name: what
/// `kftune tune --csv DIR` writes, so a download and the CLI's files are the same bytes.
pub fn csv_files(json: String) -> Result<Vec<(&'static str, Vec<u8>)>, String> {
    let parsed = ParsedResult::parse(json)?;
    let parts = parsed.parts.as_ref().map_err(Clone::clone)?;
    CsvTable::ALL
        .iter()
        .map(|&(name, table)| csv_table(parts, table).map(|bytes| (name, bytes)).map_err(|e| e.to_string()))
        .collect()
}

/// The tables of a result that have a CSV form.
#[derive(Clone, Copy, Debug)]
pub(crate) enum CsvTable {
    Results,
    Evaluations,
    Baselines,
    Parameters,
    Convergence,
    Statistics,
}

impl CsvTable {
    /// Every table, with the file name `kftune tune --csv` gives it.
    pub(crate) const ALL: [(&'static str, CsvTable); 6] = [
        ("results.csv", CsvTable::Results),
        ("evaluations.csv", CsvTable::Evaluations),
        ("baselines.csv", CsvTable::Baselines),
        ("parameters.csv", CsvTable::Parameters),
        ("convergence.csv", CsvTable::Convergence),
        ("statistics.csv", CsvTable::Statistics),
    ];
}

/// One table of a result as CSV: tidy, one row per value, every row naming
/// its trial, filter, calibration and the calibration's protocol `group`.
fn csv_table(result: &ResultParts, table: CsvTable) -> Result<Vec<u8>, ApiError> {
    match table {
        CsvTable::Results => to_csv(&result.results),
        CsvTable::Evaluations => to_csv(&evaluation_rows(result)),
        CsvTable::Baselines => to_csv(&result.baselines),
        CsvTable::Parameters => to_csv(&parameter_rows(result)),
        CsvTable::Convergence => to_csv(&convergence_rows(result)),
        CsvTable::Statistics => {
            let filters = &result.statistics.filters;
            to_csv(&anova_cells(&result.evaluations, &result.trials, filters, result.statistics.calibration_factor))
        }
    }
}

/// The protocol group of `calibration` in `trial` (empty when the trial does not list it).
fn group_of(result: &ResultParts, trial: &str, calibration: &str) -> String {
    let summary = result.trials.iter().find(|t| t.name == trial).or(result.trials.first());
    summary
        .and_then(|t| t.calibrations.iter().find(|(c, _)| c == calibration))
        .map(|(_, g)| g.clone())
        .unwrap_or_default()
}

/// One validation, with the subject it is in the study's design.
#[derive(Serialize)]
struct EvaluationRow<'a> {
    trial: &'a str,
    /// `o{opt}-v{val}` (1-based); with several trials prefixed by the trial's name.
    subject: String,
    filter: &'static str,
    calibration: &'a str,
    group: String,
    opt_start: usize,
    val_start: usize,
    segment: &'a str,
    rmse_deg: f64,
    me_deg: f64,
    accel_fraction: f64,
}

fn evaluation_rows(result: &ResultParts) -> Vec<EvaluationRow<'_>> {
    let several = result.trials.len() > 1;
    result
        .evaluations
        .iter()
        .map(|e| {
            let combination = format!("o{}-v{}", e.opt_start + 1, e.val_start + 1);
            EvaluationRow {
                trial: &e.trial,
                subject: if several { format!("{} {combination}", e.trial) } else { combination },
                filter: e.filter.name(),
                calibration: &e.calibration,
                group: group_of(result, &e.trial, &e.calibration),
                opt_start: e.opt_start,
                val_start: e.val_start,
                segment: &e.segment,
                rmse_deg: e.rmse_deg,
                me_deg: e.me_deg,
                accel_fraction: e.accel_fraction,
            }
        })
        .collect()
}

/// One tuned value: `element` is the segment or joint it belongs to (empty for a
/// filter-wide value such as the Markovian ζ).
#[derive(Serialize)]
struct ParameterRow<'a> {
    trial: &'a str,
    filter: &'static str,
    calibration: &'a str,
    group: String,
    start: usize,
    training_rmse_deg: f64,
    element: String,
    parameter: String,
    value: f64,
    at_bound: bool,
}

fn parameter_rows(result: &ResultParts) -> Vec<ParameterRow<'_>> {
    let mut out = Vec::new();
    for p in &result.parameters {
        let trial = result.trials.iter().find(|t| t.name == p.trial).or(result.trials.first());
        let values = serde_json::to_value(&p.values).unwrap_or(Value::Null);
        let Value::Object(map) = values else { continue };
        let mut push = |element: String, parameter: &str, value: &Value| {
            if let Some(value) = value.as_f64() {
                let name = if element.is_empty() { parameter.to_string() } else { format!("{element}.{parameter}") };
                out.push(ParameterRow {
                    trial: &p.trial,
                    filter: p.filter.name(),
                    calibration: &p.calibration,
                    group: group_of(result, &p.trial, &p.calibration),
                    start: p.start,
                    training_rmse_deg: p.training_rmse_deg,
                    at_bound: p.at_bounds.contains(&name),
                    element,
                    parameter: parameter.to_string(),
                    value,
                });
            }
        };
        for (key, value) in &map {
            match value {
                // Per segment (objects) or per joint (numbers), in the trial's order.
                Value::Array(items) => {
                    for (i, item) in items.iter().enumerate() {
                        let names = trial.map(|t| if item.is_object() { &t.segments } else { &t.joints });
                        let element = names.and_then(|n| n.get(i)).cloned().unwrap_or_else(|| i.to_string());
                        match item {
                            Value::Object(fields) => fields.iter().for_each(|(k, v)| push(element.clone(), k, v)),
                            v => push(element, key, v),
                        }
                    }
                }
                v => push(String::new(), key, v),
            }
        }
    }
    out
}

/// One generation of one GA run.
#[derive(Serialize)]
struct ConvergenceRow<'a> {
    trial: &'a str,
    filter: &'static str,
    calibration: &'a str,
    group: String,
    start: usize,
    generation: usize,
    /// Empty when no candidate had a finite cost.
    best_cost: Option<f64>,
    mean_cost: Option<f64>,
    evaluations: usize,
}

fn convergence_rows(result: &ResultParts) -> Vec<ConvergenceRow<'_>> {
    let finite = |x: f64| x.is_finite().then_some(x);
    result
        .convergence
        .iter()
        .flat_map(|c| {
            let group = group_of(result, &c.trial, &c.calibration);
            c.history.iter().map(move |g| ConvergenceRow {
                trial: &c.trial,
                filter: c.filter.name(),
                calibration: &c.calibration,
                group: group.clone(),
                start: c.start,
                generation: g.generation,
                best_cost: finite(g.best_cost),
                mean_cost: finite(g.mean_cost),
                evaluations: g.evaluations,
            })
        })
        .collect()
}

fn to_csv<T: Serialize>(rows: &[T]) -> Result<Vec<u8>, ApiError> {
    let mut writer = csv::Writer::from_writer(Vec::new());
    for row in rows {
        writer.serialize(row).map_err(|e| ApiError::Internal(format!("writing CSV: {e}")))?;
    }
    writer.into_inner().map_err(|e| ApiError::Internal(format!("writing CSV: {e}")))
}
