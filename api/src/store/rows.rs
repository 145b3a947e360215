//! Row mapping shared by both backends: a query's row (a `SqliteRow` or a `PgRow`, read
//! through [`Columns`]) into the store's records. Both backends store the same columns with
//! the same meaning — integers as 64-bit, JSON documents as TEXT — so one mapping serves
//! both; each backend keeps its own SQL.

use serde_json::Value;
use sqlx::{ColumnIndex, Decode, Row, Type};

use super::{
    GaRunRecord, ParameterRow, Progress, RunStatus, StoreError, StoreResult, StudyRecord, StudyState, TrialRecord,
};

/// The typed columns of a row, named; implemented for the rows of every sqlx backend whose
/// types decode as these.
pub(crate) trait Columns {
    fn int(&self, column: &str) -> StoreResult<i64>;
    fn opt_int(&self, column: &str) -> StoreResult<Option<i64>>;
    fn text(&self, column: &str) -> StoreResult<String>;
    fn opt_text(&self, column: &str) -> StoreResult<Option<String>>;
    fn real(&self, column: &str) -> StoreResult<f64>;
}

impl<R: Row> Columns for R
where
    for<'a> &'a str: ColumnIndex<R>,
    i64: for<'r> Decode<'r, R::Database> + Type<R::Database>,
    f64: for<'r> Decode<'r, R::Database> + Type<R::Database>,
    String: for<'r> Decode<'r, R::Database> + Type<R::Database>,
{
    fn int(&self, column: &str) -> StoreResult<i64> {
        Ok(self.try_get(column)?)
    }
    fn opt_int(&self, column: &str) -> StoreResult<Option<i64>> {
        Ok(self.try_get(column)?)
    }
    fn text(&self, column: &str) -> StoreResult<String> {
        Ok(self.try_get(column)?)
    }
    fn opt_text(&self, column: &str) -> StoreResult<Option<String>> {
        Ok(self.try_get(column)?)
    }
    fn real(&self, column: &str) -> StoreResult<f64> {
        Ok(self.try_get(column)?)
    }
}

/// A stored JSON document; `what` names it in the error.
pub(crate) fn parse_json(text: &str, what: &str) -> StoreResult<Value> {
    serde_json::from_str(text).map_err(|e| StoreError::Corrupt(format!("{what}: {e}")))
}

/// `id, name, source, created_at, summary` of `trials`.
pub(crate) fn trial_record(row: &impl Columns) -> StoreResult<TrialRecord> {
    Ok(TrialRecord {
        id: row.int("id")?,
        name: row.text("name")?,
        source: row.text("source")?,
        created_at: row.int("created_at")?,
        summary: parse_json(&row.text("summary")?, "trial summary")?,
    })
}

/// A study row with its derived progress and its trial ids as a comma-separated list
/// (`trial_ids`, in the study's order), as each backend's `STUDY_COLUMNS` select them.
pub(crate) fn study_record(row: &impl Columns) -> StoreResult<StudyRecord> {
    let trial_ids = row
        .opt_text("trial_ids")?
        .unwrap_or_default()
        .split(',')
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<i64>().map_err(|e| StoreError::Corrupt(format!("trial id {s:?}: {e}"))))
        .collect::<StoreResult<Vec<i64>>>()?;
    Ok(StudyRecord {
        id: row.int("id")?,
        state: StudyState::parse(&row.text("state")?)?,
        trial_ids,
        config: parse_json(&row.text("config")?, "study config")?,
        progress: Progress {
            ga_runs_done: row.int("ga_runs_done")?,
            ga_runs_total: row.int("ga_runs_total")?,
            generations_done: row.int("generations_done")?,
            generations_total: row.int("generations_total")?,
        },
        error: row.opt_text("error")?,
        name: row.opt_text("name")?,
        notes: row.opt_text("notes")?,
        cancel_requested: row.int("cancel_requested")? != 0,
        created_at: row.int("created_at")?,
        updated_at: row.int("updated_at")?,
        started_at: row.opt_int("started_at")?,
        finished_at: row.opt_int("finished_at")?,
    })
}

/// A `ga_runs` row: the columns of `queue::RUN_COLUMNS` plus `ga_state` and `result` (NULL
/// when the documents were not asked for).
pub(crate) fn ga_run_record(row: &impl Columns) -> StoreResult<GaRunRecord> {
    Ok(GaRunRecord {
        run_index: row.int("run_index")?,
        trial_index: row.int("trial_index")?,
        filter: row.text("filter")?,
        calibration: row.text("calibration")?,
        start_point: row.int("start_point")?,
        status: RunStatus::parse(&row.text("status")?)?,
        generation: row.opt_int("generation")?,
        attempts: row.int("attempts")?,
        resumed_from: row.opt_int("resumed_from")?,
        updated_at: row.int("updated_at")?,
        ga_state: row.opt_text("ga_state")?,
        result: row.opt_text("result")?,
    })
}

/// A `parameter_sets` row (`segments` and `parameter_set` are JSON text).
pub(crate) fn parameter_row(row: &impl Columns) -> StoreResult<ParameterRow> {
    Ok(ParameterRow {
        study_id: row.int("study_id")?,
        run_index: row.int("run_index")?,
        trial_id: row.int("trial_id")?,
        trial_name: row.text("trial_name")?,
        filter: row.text("filter")?,
        calibration: row.text("calibration")?,
        start_point: row.int("start_point")?,
        training_rmse_deg: row.real("training_rmse_deg")?,
        segments: serde_json::from_str(&row.text("segments")?)
            .map_err(|e| StoreError::Corrupt(format!("segment names: {e}")))?,
        parameter_set: parse_json(&row.text("parameter_set")?, "parameter set")?,
    })
}
