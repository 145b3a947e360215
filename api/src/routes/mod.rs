//! The HTTP surface: the router, the access check, and the rewriting of any error response
//! made outside the handlers into the one JSON error shape.
//!
//! One module per resource: [`trials`], [`studies`] (status, events, cancel, results,
//! traces), [`parameters`] (cross-study queries), [`calibrations`] (fitting a session),
//! [`health`], and [`openapi`] (the document
//! at `GET /api/openapi.json`).

pub mod calibrations;
pub mod health;
pub mod openapi;
pub mod parameters;
pub mod studies;
pub mod trials;

use axum::Router;
use axum::body::Body;
use axum::extract::{Request, State};
use axum::http::{StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use subtle::ConstantTimeEq;
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::trace::TraceLayer;

use crate::error::{ApiError, from_status};
use crate::server::AppState;

/// The whole application.
pub fn router(state: AppState) -> Router {
    let max_body = state.config.max_body_bytes;
    Router::new()
        .route("/", get(crate::dashboard::index))
        .route("/assets/{*path}", get(crate::dashboard::asset))
        .route("/healthz", get(health::healthz))
        .route("/api/openapi.json", get(openapi::document))
        .route("/api/trials", get(trials::list).post(trials::create))
        .route("/api/trials/{id}", get(trials::get_one).delete(trials::delete))
        .route("/api/studies", get(studies::list).post(studies::create))
        .route("/api/studies/{id}", get(studies::get_one))
        .route("/api/studies/{id}/events", get(studies::events))
        .route("/api/studies/{id}/cancel", post(studies::cancel))
        .route("/api/studies/{id}/runs", get(studies::runs))
        .route("/api/studies/{id}/result", get(studies::result))
        .route("/api/studies/{id}/parameters", get(studies::parameters))
        .route("/api/studies/{id}/results", get(studies::results))
        .route("/api/studies/{id}/evaluations", get(studies::evaluations))
        .route("/api/studies/{id}/statistics", get(studies::statistics))
        .route("/api/studies/{id}/convergence", get(studies::convergence))
        .route("/api/studies/{id}/traces", get(studies::traces))
        .route("/api/parameters", get(parameters::list))
        .route("/api/calibrations", post(calibrations::create))
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        // The limit is enforced once, here (axum's own default limit is off so that the two
        // cannot disagree); extractors see a length-limited body and report 413.
        .layer(axum::extract::DefaultBodyLimit::disable())
        .layer(RequestBodyLimitLayer::new(max_body))
        .layer(middleware::from_fn_with_state(state.clone(), require_token))
        .layer(TraceLayer::new_for_http())
        .layer(middleware::from_fn_with_state(state.clone(), json_errors))
        .with_state(state)
}

async fn not_found(request: Request) -> ApiError {
    ApiError::NotFound(format!("no such resource: {}", request.uri().path()))
}

async fn method_not_allowed(request: Request) -> ApiError {
    ApiError::MethodNotAllowed(format!("{} is not allowed on {}", request.method(), request.uri().path()))
}

/// With a token configured, every request but `/healthz` and the dashboard's static files needs `Authorization: Bearer
/// <token>`; the comparison takes the same time wherever the first difference is.
async fn require_token(State(state): State<AppState>, request: Request, next: Next) -> Response {
    let Some(token) = state.config.token.as_deref() else {
        return next.run(request).await;
    };
    // Health checks and the dashboard's static files (which hold no data: the page asks for
    // the token and sends it with every API request) are open.
    if request.uri().path() == "/healthz" || crate::dashboard::is_static_path(request.uri().path()) {
        return next.run(request).await;
    }
    let presented = request
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
        .map(str::trim);
    match presented {
        Some(p) if bool::from(p.as_bytes().ct_eq(token.as_bytes())) => next.run(request).await,
        _ => ApiError::Unauthorized.into_response(),
    }
}

/// Rewrite error responses that are not already JSON (axum's rejections, the body-limit
/// layer's 413, …) into the service's error shape, keeping the status.
async fn json_errors(State(state): State<AppState>, request: Request, next: Next) -> Response {
    let response = next.run(request).await;
    let status = response.status();
    if !(status.is_client_error() || status.is_server_error()) {
        return response;
    }
    let is_json = response
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    if is_json {
        return response;
    }
    let (_, body) = response.into_parts();
    let text = match axum::body::to_bytes(body, 64 * 1024).await {
        Ok(b) => String::from_utf8_lossy(&b).trim().to_string(),
        Err(_) => String::new(),
    };
    let detail = if text.is_empty() { status.canonical_reason().unwrap_or("error").to_string() } else { text };
    let error = if status == StatusCode::PAYLOAD_TOO_LARGE {
        ApiError::PayloadTooLarge { limit_bytes: state.config.max_body_bytes }
    } else {
        from_status(status, &detail)
    };
    error.into_response()
}

/// A resource id from the path; anything that is not one names no resource (404).
pub fn parse_id(raw: &str, what: &str) -> Result<i64, ApiError> {
    raw.parse::<i64>().map_err(|_| ApiError::NotFound(format!("no {what} {raw:?}")))
}

/// The media type of a request (lower-case, without parameters), if it has one.
pub fn media_type(request: &Request<Body>) -> Option<String> {
    request
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .map(|v| v.split(';').next().unwrap_or("").trim().to_ascii_lowercase())
}

/// Map a body-reading failure: too large → 413, anything else → 400.
pub fn body_error(limit: usize, status: StatusCode, detail: String) -> ApiError {
    if status == StatusCode::PAYLOAD_TOO_LARGE {
        ApiError::PayloadTooLarge { limit_bytes: limit }
    } else {
        ApiError::BadRequest(detail)
    }
}
