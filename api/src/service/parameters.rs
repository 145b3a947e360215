//! Tuned parameters across completed studies (`GET /api/parameters`): the stored rows
//! matching a query, one page of them, each trimmed to one segment when the query names one.

use serde_json::Value;

use super::{Page, Paged};
use crate::error::ApiError;
use crate::routes::parameters::TunedParameters;
use crate::server::AppState;
use crate::store::{ParameterQuery, ParameterRow};

/// Page `page` of the parameter sets `query` matches (the store filters, segment included,
/// and pages, so a page costs what it holds), by study then GA run.
pub(crate) async fn list(
    state: &AppState,
    query: ParameterQuery,
    page: Page,
) -> Result<Paged<TunedParameters>, ApiError> {
    let rows = state.store.parameters(&query, page).await?;
    let segment = query.segment.as_deref();
    Ok(Paged { items: rows.items.into_iter().map(|row| tuned(row, segment)).collect(), total: rows.total })
}

/// A stored row as the API shows it: with `segment`, that segment's values only (the store
/// returned only rows whose trial has it).
fn tuned(row: ParameterRow, segment: Option<&str>) -> TunedParameters {
    let values = row.parameter_set.get("values").cloned().unwrap_or(Value::Null);
    let at_bounds: Vec<String> =
        row.parameter_set.get("at_bounds").and_then(|v| serde_json::from_value(v.clone()).ok()).unwrap_or_default();
    let (segment, values) = match segment.and_then(|s| row.segments.iter().position(|n| n == s).map(|i| (s, i))) {
        Some((s, i)) => (Some(s.to_string()), segment_values(&values, i)),
        None => (None, values),
    };
    TunedParameters {
        study_id: row.study_id,
        trial_id: row.trial_id,
        trial: row.trial_name,
        filter: row.filter,
        calibration: row.calibration,
        start: row.start_point,
        training_rmse_deg: row.training_rmse_deg,
        segment,
        values,
        at_bounds,
    }
}

/// The part of `values` about one segment (index `i`): its entry of `segments`, with the
/// filter-wide fields kept beside it.
fn segment_values(values: &Value, i: usize) -> Value {
    let mut out = serde_json::Map::new();
    if let Value::Object(map) = values {
        for (k, v) in map {
            if k == "segments" {
                if let Some(Value::Object(seg)) = v.get(i) {
                    out.extend(seg.clone());
                }
            } else {
                out.insert(k.clone(), v.clone());
            }
        }
    }
    Value::Object(out)
}
