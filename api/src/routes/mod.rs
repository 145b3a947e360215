//! The HTTP surface: the router, the request id, the access checks (token; on a token-less
//! service the `Host` and `Origin` rules), the body limits, and the rewriting of any error
//! response made outside the handlers into the one JSON error shape.
//!
//! Layers, outermost first: request id → gzip compression → JSON errors (logs an internal error's detail under
//! the request id) → trace → host and origin check → token → body idle timeout → body limit.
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
use axum::http::{Method, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use serde::Deserialize;
use subtle::ConstantTimeEq;
use tower_http::compression::CompressionLayer;
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::timeout::RequestBodyTimeoutLayer;
use tower_http::trace::TraceLayer;

use crate::error::{ApiError, ErrorBody, InternalDetail, from_status};
use crate::server::AppState;

/// The header that carries a request's id, in the request (set here) and in the response.
pub const REQUEST_ID: &str = "x-request-id";

/// A request's id, in its extensions.
#[derive(Clone, Debug)]
pub struct RequestId(pub String);

/// The source of request ids: this process's start (so ids of different runs differ) and a
/// count.
#[derive(Debug)]
pub struct RequestIds {
    prefix: String,
    next: std::sync::atomic::AtomicU64,
}

impl RequestIds {
    pub fn new() -> Self {
        Self { prefix: format!("{:x}", crate::now_ms()), next: std::sync::atomic::AtomicU64::new(1) }
    }

    fn next(&self) -> String {
        format!("{}-{}", self.prefix, self.next.fetch_add(1, std::sync::atomic::Ordering::Relaxed))
    }
}

impl Default for RequestIds {
    fn default() -> Self {
        Self::new()
    }
}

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
        .route("/api/studies/{id}", get(studies::get_one).patch(studies::update).delete(studies::delete))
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
        .layer(RequestBodyTimeoutLayer::new(state.config.body_idle_timeout))
        .layer(middleware::from_fn_with_state(state.clone(), require_token))
        .layer(middleware::from_fn_with_state(state.clone(), same_origin))
        .layer(TraceLayer::new_for_http().make_span_with(|request: &Request| {
            let id = request.extensions().get::<RequestId>().map(|r| r.0.as_str()).unwrap_or("");
            tracing::info_span!("request", method = %request.method(), path = %request.uri().path(), request_id = %id)
        })
        // One access-log line per answered request at info (tower-http's default is debug).
        .on_response(tower_http::trace::DefaultOnResponse::new().level(tracing::Level::INFO)))
        .layer(middleware::from_fn_with_state(state.clone(), json_errors))
        // gzip when the client accepts it; tower-http's default predicate leaves event
        // streams (they must flush each event), images and bodies under 32 bytes alone.
        .layer(CompressionLayer::new())
        .layer(middleware::from_fn_with_state(state.clone(), request_id))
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
    let presented = request.headers().get(header::AUTHORIZATION).and_then(|v| v.to_str().ok()).and_then(bearer_token);
    match presented {
        Some(p) if bool::from(p.as_bytes().ct_eq(token.as_bytes())) => next.run(request).await,
        _ => ApiError::Unauthorized.into_response(),
    }
}

/// The token of an `Authorization` value: the scheme `Bearer` in any case (RFC 9110
/// §11.1: auth schemes are case-insensitive), whitespace, the token.
fn bearer_token(value: &str) -> Option<&str> {
    let (scheme, token) = value.trim_start().split_once([' ', '\t'])?;
    scheme.eq_ignore_ascii_case("bearer").then(|| token.trim())
}

/// Give every request an id (in its extensions and `x-request-id` header) and return it as
/// the response's `x-request-id`. The id is the service's own, never the client's, so a log
/// line's id is always one this process made.
async fn request_id(State(state): State<AppState>, mut request: Request, next: Next) -> Response {
    let id = state.request_ids.next();
    let value = header::HeaderValue::from_str(&id).expect("a request id is ASCII");
    request.headers_mut().insert(REQUEST_ID, value.clone());
    request.extensions_mut().insert(RequestId(id));
    let mut response = next.run(request).await;
    response.headers_mut().insert(REQUEST_ID, value);
    response
}

/// On a service without a token, answer only requests addressed to it by a name it knows
/// (`Host`; against DNS rebinding, where a foreign name resolves to loopback and the page
/// may read the answers) and refuse writes a page of another origin sent (CSRF: a browser
/// sends such forms and `text/plain` posts without asking).
async fn same_origin(State(state): State<AppState>, request: Request, next: Next) -> Response {
    if state.config.token.is_some() {
        return next.run(request).await;
    }
    let headers = request.headers();
    let host = headers.get(header::HOST).and_then(|v| v.to_str().ok());
    if let Some(host) = host
        && !state.config.allowed_hosts.iter().any(|h| *h == host_name(host))
    {
        return ApiError::Forbidden(format!(
            "this service does not answer to the host name {:?}; start it with --allow-host {} to allow it",
            host_name(host),
            host_name(host)
        ))
        .into_response();
    }
    let safe = matches!(*request.method(), Method::GET | Method::HEAD | Method::OPTIONS);
    if !safe {
        let origin = headers.get(header::ORIGIN).map(|v| v.to_str().unwrap_or("null"));
        let fetch_site = headers.get("sec-fetch-site").and_then(|v| v.to_str().ok());
        let same = match origin {
            // A browser names the page's origin; it must be this service's own.
            Some(origin) => {
                host.is_some_and(|host| origin.strip_prefix("http://").is_some_and(|o| o.eq_ignore_ascii_case(host)))
            }
            // No Origin: not a browser's cross-site request, unless Fetch Metadata says so.
            None => !matches!(fetch_site, Some("cross-site" | "same-site")),
        };
        if !same {
            return ApiError::Forbidden(format!(
                "{} from the origin {} is refused: only this service's own pages may write",
                request.method(),
                origin.unwrap_or("(another site)")
            ))
            .into_response();
        }
    }
    next.run(request).await
}

/// The host name of a `Host` value, lower case, without the port (and `[::1]` as `::1`).
fn host_name(host: &str) -> String {
    let host = host.trim();
    let name = if let Some(rest) = host.strip_prefix('[') {
        rest.split(']').next().unwrap_or("")
    } else {
        host.rsplit_once(':')
            .map_or(host, |(name, port)| if port.bytes().all(|b| b.is_ascii_digit()) { name } else { host })
    };
    name.trim_end_matches('.').to_ascii_lowercase()
}

/// Rewrite error responses that are not already JSON (axum's rejections, the body-limit
/// layer's 413, …) into the service's error shape, keeping the status; log the detail of an
/// internal error under the request id and put the id, not the detail, in the body.
async fn json_errors(State(state): State<AppState>, request: Request, next: Next) -> Response {
    let id = request.extensions().get::<RequestId>().map(|r| r.0.clone()).unwrap_or_default();
    let mut response = next.run(request).await;
    let status = response.status();
    if !(status.is_client_error() || status.is_server_error()) {
        return response;
    }
    if let Some(InternalDetail(detail)) = response.extensions_mut().remove::<InternalDetail>() {
        tracing::error!(request_id = %id, %status, error = %detail, "internal error");
        return internal_response(status, &id);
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
    if status.is_server_error() {
        tracing::error!(request_id = %id, %status, error = %detail, "internal error");
        return internal_response(status, &id);
    }
    let error = if status == StatusCode::PAYLOAD_TOO_LARGE {
        ApiError::PayloadTooLarge { limit_bytes: state.config.max_body_bytes }
    } else {
        from_status(status, &detail)
    };
    error.into_response()
}

/// The body of a 5xx whose detail stays in the log: the code, a message and the request id.
fn internal_response(status: StatusCode, id: &str) -> Response {
    let mut body: ErrorBody = ApiError::Internal(String::new()).body();
    body.error.message = format!("internal error; the service log has the details under request id {id}");
    body.error.request_id = Some(id.to_string());
    (status, axum::Json(body)).into_response()
}

/// A resource id from the path; anything that is not one names no resource (404).
pub fn parse_id(raw: &str, what: &str) -> Result<i64, ApiError> {
    raw.parse::<i64>().map_err(|_| ApiError::NotFound(format!("no {what} {raw:?}")))
}

/// Items of a list page when the request does not say.
pub const DEFAULT_LIMIT: usize = 1000;
/// The most items one page may ask for.
pub const MAX_LIMIT: usize = 10_000;
/// The largest offset (far beyond any list a service holds).
pub const MAX_OFFSET: usize = 1_000_000_000;

/// Pagination of a list endpoint. The answer stays a JSON array (this page of it);
/// `X-Total-Count` says how long the whole list is, so the next page is at
/// `offset + limit` while that is less than the total.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct PageQuery {
    /// Items per page, 1 to 10000 (default 1000).
    #[param(minimum = 1, maximum = 10000)]
    pub limit: Option<usize>,
    /// Items skipped before the page, 0-based (default 0).
    #[param(minimum = 0, maximum = 1000000000)]
    pub offset: Option<usize>,
}

/// The page `limit` and `offset` ask for, or why they are out of bounds.
pub(crate) fn page(limit: Option<usize>, offset: Option<usize>) -> Result<crate::service::Page, ApiError> {
    let limit = limit.unwrap_or(DEFAULT_LIMIT);
    if !(1..=MAX_LIMIT).contains(&limit) {
        return Err(ApiError::BadRequest(format!(
            "the query parameter limit must be between 1 and {MAX_LIMIT}, found {limit}"
        )));
    }
    let offset = offset.unwrap_or(0);
    if offset > MAX_OFFSET {
        return Err(ApiError::BadRequest(format!(
            "the query parameter offset must be at most {MAX_OFFSET}, found {offset}"
        )));
    }
    Ok(crate::service::Page { limit, offset })
}

/// A list page as a JSON array, with the whole list's length in `X-Total-Count`.
pub(crate) fn paged<T: serde::Serialize>(page: crate::service::Paged<T>) -> Response {
    let mut response = axum::Json(page.items).into_response();
    response.headers_mut().insert(TOTAL_COUNT, header::HeaderValue::from(page.total));
    response
}

/// The header with the length of a whole paginated list.
pub const TOTAL_COUNT: &str = "x-total-count";

/// A list endpoint's query, or a 400 naming the parameter that does not parse.
pub(crate) fn list_query<T>(
    query: Result<axum::extract::Query<T>, axum::extract::rejection::QueryRejection>,
) -> Result<T, ApiError> {
    query.map(|q| q.0).map_err(|e| {
        ApiError::BadRequest(format!(
            "{} (the query parameters limit and offset take non-negative integers)",
            e.body_text()
        ))
    })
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
