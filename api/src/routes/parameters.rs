//! `GET /api/parameters`: tuned parameters across completed studies, filtered by filter,
//! calibration, trial, study and segment — what a controller designer copies out.

use axum::extract::{Query, State};
use axum::response::Response;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::error::{ApiError, ErrorBody};
use crate::server::AppState;
use crate::service::parameters;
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
    let matching = ParameterQuery {
        filter: q.filter.map(|f| f.name().to_string()),
        calibration: q.calibration,
        trial_id: q.trial,
        study_id: q.study,
        segment: q.segment,
    };
    Ok(super::paged(parameters::list(&state, matching, page).await?))
}
