//! `GET /api/parameters`: tuned parameters across completed studies, filtered by filter,
//! calibration, trial, study and segment — what a controller designer copies out.

use axum::extract::{Query, State};
use axum::response::Response;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::error::{ApiError, ErrorBody};
use crate::server::AppState;
use crate::store::ParameterQuery;

/// Filters (all optional).
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ParametersQuery {
    /// `local`, `matricial`, `markovian`, `complementary`, `complementary-pi`, `soft`, `lp-local`,
    /// `local-rts`, `matricial-rts`, `markovian-rts`, `soft-rts`, `lp-local-rts`.
    pub filter: Option<optimizer::filters::FilterKind>,
    /// Calibration name.
    pub calibration: Option<String>,
    /// Trial id.
    pub trial: Option<i64>,
    /// Study id.
    pub study: Option<i64>,
    /// One segment: `values` then holds that segment's parameters (plus the filter-wide
    /// ones: the Markovian ζ and σ²e, a tuned p_θ).
    pub segment: Option<String>,
    /// Parameter sets per page, 1 to 10000 (default 1000); `X-Total-Count` has how many match.
    #[param(minimum = 1, maximum = 10000)]
    pub limit: Option<usize>,
    /// Parameter sets skipped before the page (default 0).
    #[param(minimum = 0, maximum = 1000000000)]
    pub offset: Option<usize>,
}

/// One tuned parameter set.
#[derive(Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct TunedParameters {
    pub study_id: i64,
    pub trial_id: i64,
    pub trial: String,
    pub filter: String,
    pub calibration: String,
    /// Optimisation start point, 0-based.
    pub start: i64,
    pub training_rmse_deg: f64,
    /// Present when the query named a segment.
    pub segment: Option<String>,
    /// The filter's parameters (`FilterParams`), or one segment's.
    #[schema(value_type = Object)]
    pub values: Value,
    /// Parameters tuned onto a bound.
    pub at_bounds: Vec<String>,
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

/// Tuned parameters across completed studies.
#[utoipa::path(get, path = "/api/parameters", tag = "parameters",
    params(ParametersQuery),
    responses((status = 200, description = "This page of the matching parameter sets", body = Vec<TunedParameters>,
            headers(("X-Total-Count" = usize, description = "How many parameter sets match"))),
        (status = 400, body = ErrorBody)))]
pub async fn list(
    State(state): State<AppState>,
    query: Result<Query<ParametersQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Response, ApiError> {
    let q = super::list_query(query)?;
    let page = super::page(q.limit, q.offset)?;
    let rows = state
        .store
        .parameters(&ParameterQuery {
            filter: q.filter.map(|f| f.name().to_string()),
            calibration: q.calibration.clone(),
            trial_id: q.trial,
            study_id: q.study,
        })
        .await?;
    let mut out = Vec::new();
    for row in rows {
        let values = row.parameter_set.get("values").cloned().unwrap_or(Value::Null);
        let at_bounds: Vec<String> =
            row.parameter_set.get("at_bounds").and_then(|v| serde_json::from_value(v.clone()).ok()).unwrap_or_default();
        let (segment, values) = match &q.segment {
            None => (None, values),
            Some(s) => match row.segments.iter().position(|n| n == s) {
                Some(i) => (Some(s.clone()), segment_values(&values, i)),
                // This study's trial has no such segment: not a match.
                None => continue,
            },
        };
        out.push(TunedParameters {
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
        });
    }
    Ok(super::paged(page.of(out)))
}
