//! `GET /healthz`: the process is up and its database answers. Never needs a token.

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
    pub database: String,
    pub version: String,
    /// This process's worker id (the lease owner name of the studies it runs).
    pub worker: String,
    pub worker_threads: usize,
}

/// Liveness and database reachability.
#[utoipa::path(get, path = "/healthz", tag = "health",
    responses((status = 200, body = Health), (status = 503, description = "Database unreachable", body = Health)))]
pub async fn healthz(State(state): State<AppState>) -> (StatusCode, Json<Health>) {
    let (status, database) = match state.store.ping().await {
        Ok(()) => (StatusCode::OK, "ok".to_string()),
        Err(e) => (StatusCode::SERVICE_UNAVAILABLE, e.to_string()),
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
