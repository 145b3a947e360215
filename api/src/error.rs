//! The one error type of the service and its one JSON shape.
//!
//! Every failure a client can see — from a handler, an extractor, the body limit, the router
//! or the access check — leaves the service as
//!
//! ```json
//! {"error": {"code": "invalid_trial", "message": "…", "problems": [ … ]}}
//! ```
//!
//! `code` is stable and machine-readable, `message` is for people, `problems` (present for
//! 422s) lists every problem found: for a trial the same list `kftune validate --json`
//! prints (file, row, column, field, message), for a study configuration `{field, message}`.
//!
//! An internal error's detail (a database's error text, say) never reaches the client: it
//! is logged with the request's id, and the 500 body carries only that id (`request_id`),
//! which is also every response's `x-request-id` header.

use axum::Json;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::store::StoreError;

/// Why a request failed.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    #[error("{0}")]
    BadRequest(String),
    #[error("missing or wrong API token")]
    Unauthorized,
    #[error("{0}")]
    Forbidden(String),
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    MethodNotAllowed(String),
    #[error("{0}")]
    Conflict(String),
    #[error("the request body is larger than the limit of {limit_bytes} bytes")]
    PayloadTooLarge { limit_bytes: usize },
    #[error("{0}")]
    UnsupportedMediaType(String),
    /// The trial was rejected by import; `problems` are [`optimizer::trial::Problem`]s.
    #[error("{message}")]
    InvalidTrial { message: String, problems: Vec<Value> },
    /// The study request was rejected; `problems` are `{field, message}` objects.
    #[error("{message}")]
    InvalidStudy { message: String, problems: Vec<Value> },
    /// Too many requests of one kind in progress; retry after `retry_after_s` seconds.
    #[error("{message}")]
    Busy { message: String, retry_after_s: u64 },
    /// A calibration session was rejected; `problems` are [`optimizer::trial::Problem`]s.
    #[error("{message}")]
    InvalidSession { message: String, problems: Vec<Value> },
    /// The detail is logged with the request id, never sent.
    #[error("internal error")]
    Internal(String),
}

/// The detail of an internal error, carried in the response's extensions from the handler
/// to the middleware that logs it with the request id (and removed there).
#[derive(Clone, Debug)]
pub struct InternalDetail(pub String);

/// The body of every error response.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ErrorBody {
    pub error: ErrorDetail,
}

/// What went wrong.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ErrorDetail {
    /// Stable, machine-readable: `bad_request`, `unauthorized`, `not_found`,
    /// `method_not_allowed`, `conflict`, `payload_too_large`, `unsupported_media_type`,
    /// `invalid_trial`, `invalid_study`, `invalid_session`, `forbidden`, `busy`, `internal`.
    pub code: String,
    pub message: String,
    /// The request's id (500 responses): the service log has the details under it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub request_id: Option<String>,
    /// Every problem found (422 responses only).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    #[schema(value_type = Vec<Object>)]
    pub problems: Vec<Value>,
}

impl ApiError {
    pub fn status(&self) -> StatusCode {
        match self {
            ApiError::BadRequest(_) => StatusCode::BAD_REQUEST,
            ApiError::Unauthorized => StatusCode::UNAUTHORIZED,
            ApiError::Forbidden(_) => StatusCode::FORBIDDEN,
            ApiError::NotFound(_) => StatusCode::NOT_FOUND,
            ApiError::MethodNotAllowed(_) => StatusCode::METHOD_NOT_ALLOWED,
            ApiError::Conflict(_) => StatusCode::CONFLICT,
            ApiError::PayloadTooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::UnsupportedMediaType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ApiError::InvalidTrial { .. } | ApiError::InvalidStudy { .. } | ApiError::InvalidSession { .. } => {
                StatusCode::UNPROCESSABLE_ENTITY
            }
            ApiError::Busy { .. } => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    pub fn code(&self) -> &'static str {
        match self {
            ApiError::BadRequest(_) => "bad_request",
            ApiError::Unauthorized => "unauthorized",
            ApiError::Forbidden(_) => "forbidden",
            ApiError::NotFound(_) => "not_found",
            ApiError::MethodNotAllowed(_) => "method_not_allowed",
            ApiError::Conflict(_) => "conflict",
            ApiError::PayloadTooLarge { .. } => "payload_too_large",
            ApiError::UnsupportedMediaType(_) => "unsupported_media_type",
            ApiError::InvalidTrial { .. } => "invalid_trial",
            ApiError::InvalidStudy { .. } => "invalid_study",
            ApiError::Busy { .. } => "busy",
            ApiError::InvalidSession { .. } => "invalid_session",
            ApiError::Internal(_) => "internal",
        }
    }

    pub fn body(&self) -> ErrorBody {
        let problems = match self {
            ApiError::InvalidTrial { problems, .. }
            | ApiError::InvalidStudy { problems, .. }
            | ApiError::InvalidSession { problems, .. } => problems.clone(),
            _ => Vec::new(),
        };
        ErrorBody {
            error: ErrorDetail { code: self.code().into(), message: self.to_string(), problems, request_id: None },
        }
    }

    /// A 422 for a trial import failure, carrying every problem.
    pub fn invalid_trial(invalid: &optimizer::trial::problems::InvalidTrial) -> Self {
        ApiError::InvalidTrial {
            message: format!("the trial is invalid: {} problem(s)", invalid.problems.len()),
            problems: invalid.problems.iter().map(|p| serde_json::to_value(p).unwrap_or(Value::Null)).collect(),
        }
    }

    /// A 422 for a calibration session that cannot be fitted, carrying every problem.
    pub fn invalid_session(problems: Vec<optimizer::trial::Problem>) -> Self {
        ApiError::InvalidSession {
            message: format!("the calibration session cannot be fitted: {} problem(s)", problems.len()),
            problems: problems.iter().map(|p| serde_json::to_value(p).unwrap_or(Value::Null)).collect(),
        }
    }

    /// A 422 for a study request, one `{field, message}` per problem.
    pub fn invalid_study(problems: impl IntoIterator<Item = (String, String)>) -> Self {
        let problems: Vec<Value> = problems
            .into_iter()
            .map(|(field, message)| serde_json::json!({"field": field, "message": message}))
            .collect();
        let fields: Vec<&str> = problems.iter().filter_map(|p| p["field"].as_str()).collect();
        ApiError::InvalidStudy { message: format!("the study request is invalid ({})", fields.join(", ")), problems }
    }
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        ApiError::Internal(format!("storage: {e}"))
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = self.status();
        let mut response = (status, Json(self.body())).into_response();
        match self {
            ApiError::Unauthorized => {
                response.headers_mut().insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
            }
            ApiError::Busy { retry_after_s, .. } => {
                response.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from(retry_after_s));
            }
            ApiError::Internal(detail) => {
                response.extensions_mut().insert(InternalDetail(detail));
            }
            _ => {}
        }
        response
    }
}

/// Turn an error response made outside the handlers (axum's own 405, a body-limit 413 from
/// a layer, …) into the JSON shape, keeping its status.
pub fn from_status(status: StatusCode, detail: &str) -> ApiError {
    match status {
        StatusCode::BAD_REQUEST => ApiError::BadRequest(detail.to_string()),
        StatusCode::UNAUTHORIZED => ApiError::Unauthorized,
        StatusCode::FORBIDDEN => ApiError::Forbidden(detail.to_string()),
        StatusCode::NOT_FOUND => ApiError::NotFound(detail.to_string()),
        StatusCode::METHOD_NOT_ALLOWED => ApiError::MethodNotAllowed(detail.to_string()),
        StatusCode::CONFLICT => ApiError::Conflict(detail.to_string()),
        StatusCode::UNSUPPORTED_MEDIA_TYPE => ApiError::UnsupportedMediaType(detail.to_string()),
        StatusCode::UNPROCESSABLE_ENTITY => {
            ApiError::InvalidStudy { message: detail.to_string(), problems: Vec::new() }
        }
        _ if status.is_client_error() => ApiError::BadRequest(detail.to_string()),
        _ => ApiError::Internal(detail.to_string()),
    }
}
