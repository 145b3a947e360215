//! The parts of a completed study's stored result: the whole document, chosen top-level
//! fields, and the CSV tables. The result is the CLI's `StudyResult`, stored once when the
//! study completes; nothing here recomputes it.

use optimizer::study::{BaselineRecord, EvaluationRecord, ParameterSet, ResultRow, StudyConfig};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::error::ApiError;
use crate::server::AppState;
use crate::store::StudyRecord;

/// The stored result (JSON) of completed study `id` (409 while it is not completed).
pub(crate) async fn document(state: &AppState, id: i64) -> Result<(StudyRecord, String), ApiError> {
    let study = super::studies::get(state, id).await?;
    match state.store.study_result(study.id).await? {
        Some(json) => Ok((study, json)),
        None => Err(ApiError::Conflict(format!(
            "study {} is {}; results exist once it is completed",
            study.id,
            study.state.as_str()
        ))),
    }
}

/// The top-level `fields` of the result of study `id`, as one object.
pub(crate) async fn fields(state: &AppState, id: i64, fields: &[&str]) -> Result<Value, ApiError> {
    let (_, json) = document(state, id).await?;
    let value: Value = serde_json::from_str(&json)
        .map_err(|e| ApiError::Internal(format!("the stored result does not parse: {e}")))?;
    Ok(Value::Object(fields.iter().map(|f| (f.to_string(), value.get(*f).cloned().unwrap_or(Value::Null))).collect()))
}

/// The parts of a stored result the CSV and trace endpoints read, typed. Reading only these
/// (serde skips the rest) keeps a non-finite number elsewhere — JSON stores it as `null` —
/// from making the whole document unreadable.
#[derive(Deserialize)]
pub(crate) struct ResultParts {
    pub config: StudyConfig,
    pub trials: Vec<NamedTrial>,
    pub parameters: Vec<ParameterSet>,
    pub results: Vec<ResultRow>,
    pub evaluations: Vec<EvaluationRecord>,
    pub baselines: Vec<BaselineRecord>,
}

#[derive(Deserialize)]
pub(crate) struct NamedTrial {
    pub name: String,
}

pub(crate) async fn parts(state: &AppState, id: i64) -> Result<(StudyRecord, ResultParts), ApiError> {
    let (study, json) = document(state, id).await?;
    let parts = tokio::task::spawn_blocking(move || serde_json::from_str::<ResultParts>(&json))
        .await
        .map_err(|e| ApiError::Internal(format!("reading the result panicked: {e}")))?
        .map_err(|e| ApiError::Internal(format!("the stored result does not parse: {e}")))?;
    Ok((study, parts))
}

/// The tables of a result that have a CSV form.
#[derive(Clone, Copy, Debug)]
pub(crate) enum CsvTable {
    Results,
    Evaluations,
    Baselines,
}

/// One table of the result of study `id` as CSV.
pub(crate) async fn csv_table(state: &AppState, id: i64, table: CsvTable) -> Result<Vec<u8>, ApiError> {
    let (_, result) = parts(state, id).await?;
    match table {
        CsvTable::Results => to_csv(&result.results),
        CsvTable::Evaluations => to_csv(&result.evaluations),
        CsvTable::Baselines => to_csv(&result.baselines),
    }
}

fn to_csv<T: Serialize>(rows: &[T]) -> Result<Vec<u8>, ApiError> {
    let mut writer = csv::Writer::from_writer(Vec::new());
    for row in rows {
        writer.serialize(row).map_err(|e| ApiError::Internal(format!("writing CSV: {e}")))?;
    }
    writer.into_inner().map_err(|e| ApiError::Internal(format!("writing CSV: {e}")))
}
