//! `GET /healthz`: the process is up and its database answers *and can be written* (a read
//! alone would keep saying ok on a full disk). Never needs a token.

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use serde::Serialize;

use crate::server::AppState;

/// Health.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct Health {
    /// `ok` or `unavailable`.
    pub status: String,
    /// `ok`, `cannot read` or `cannot write` (the details are in the service's log).
    pub database: String,
    pub version: String,
    /// This process's worker id (the lease owner name of the studies it runs).
    pub worker: String,
    pub worker_threads: usize,
}

/// Liveness and database reachability.
#[utoipa::path(get, path = "/healthz", tag = "health",
    responses((status = 200, body = Health), (status = 503, description = "Database unreachable or not writable", body = Health)))]
pub async fn healthz(State(state): State<AppState>) -> (StatusCode, Json<Health>) {
    let (status, database) = match crate::service::health::database(&state).await {
        Ok(()) => (StatusCode::OK, "ok".to_string()),
        Err(problem) => (StatusCode::SERVICE_UNAVAILABLE, problem),
    };
    let health = Health {
        status: if status == StatusCode::OK { "ok" } else { "unavailable" }.into(),
        database,
        version: env!("CARGO_PKG_VERSION").into(),
        worker: state.jobs.worker_id().to_string(),
        worker_threads: state.jobs.threads(),
    };
    (status, Json(health))
}
