//! `/api/studies`: start a study (202, run in the background as a durable job), list, status
//! with progress, live events (SSE), cancel, GA-run states, and the parts of the result.
//! The handlers read the request and render the answer; what each does is
//! [`crate::service::studies`], [`crate::service::results`] and [`crate::service::traces`].
//!
//! The result parts are the corresponding fields of the CLI's `kftune tune --json`
//! document (`StudyResult`, SPEC §13), byte for byte the same serde types, so the same
//! trial, configuration and seed give the same numbers by CLI and by API.

use std::convert::Infallible;

use axum::Json;
use axum::body::Bytes;
use axum::extract::{FromRequest, FromRequestParts, Path, Query, Request, State};
use axum::http::request::Parts;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use optimizer::filters::{FilterKind, Unreliable};
use optimizer::protocol::Protocol;
use optimizer::study::{Initialisation, Objective, StudyConfig, StudyOverrides, Trim, TuneInit};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use super::{body_error, media_type, parse_id};
use crate::error::{ApiError, ErrorBody};
use crate::events::StudyEvent;
use crate::server::AppState;
use crate::service::results::{self, CsvTable, PartKind, ResultPart};
use crate::service::studies::{self, Cancelled, RunProgress};
use crate::service::traces::{self, TraceResponse, TraceSpec};
use crate::store::StudyRecord;

/// The body of `POST /api/studies`: trial ids and a configuration — the whole
/// `StudyConfig` under `config` (every field optional, defaults as `kftune tune`), and/or
/// the CLI's flags as flat fields, which override it as the flags override `--config`.
#[derive(Clone, Debug, Default, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateStudyRequest {
    /// Trial ids (several make a multi-trial study, trials as subjects).
    pub trials: Vec<i64>,
    /// A whole `StudyConfig` (the `config` object of a result); fields left out keep their defaults.
    pub config: Option<StudyConfig>,
    /// `local`, `matricial`, `markovian`, `complementary`, `complementary-pi`, `soft`, `lp-local`,
    /// `local-rts`, `matricial-rts`, `markovian-rts`, `soft-rts`, `lp-local-rts`.
    pub filters: Option<Vec<FilterKind>>,
    /// Calibration names (file stems); default all of the trial's.
    pub calibrations: Option<Vec<String>>,
    /// GA population size.
    pub population: Option<usize>,
    /// GA generations.
    pub generations: Option<usize>,
    pub seed: Option<u64>,
    /// A whole protocol (trim_s, trim_percent, start_count, start_spacing_s, window_s,
    /// min_window_s); `trim`, `starts`, `spacing` and `window` apply after it.
    pub protocol: Option<Protocol>,
    /// `cold` (the paper's) or `warm`.
    pub initialisation: Option<Initialisation>,
    /// `skip` (default) or `zero` (the paper's pseudo-code).
    pub unreliable: Option<Unreliable>,
    /// Let the GA tune p_θ too.
    pub tune_p_theta: Option<bool>,
    /// Discarded at each end: seconds (a number) or a percentage of the trial (`"10%"`), as `--trim`.
    #[schema(value_type = Option<Value>)]
    pub trim: Option<Trim>,
    /// Start points per half, as `--starts`.
    pub starts: Option<usize>,
    /// Seconds between start points, as `--spacing`.
    pub spacing: Option<f64>,
    /// Window length in seconds, as `--window`.
    pub window: Option<f64>,
    /// `window` (the paper's: one GA run per optimisation window) or `pooled`, as `--objective`.
    #[schema(value_type = Option<String>)]
    pub objective: Option<Objective>,
    /// GA runs per unit of work from derived seeds, the best kept, as `--restarts`.
    pub restarts: Option<usize>,
    /// A name for the study (at most 200 characters, one line); no part of the computation.
    pub name: Option<String>,
    /// Notes on the study (at most 10000 characters); no part of the computation.
    pub notes: Option<String>,
    /// Seed part of the GA's initial population from the trial's rests, as `--seed-from-data`.
    pub seed_from_data: Option<bool>,
    /// `same` (tune with `initialisation`, the default) or `cold` (tune on cold-started
    /// windows, validate with `initialisation`), as `--tune-init`.
    #[schema(value_type = Option<String>)]
    pub tune_init: Option<TuneInit>,
}

impl CreateStudyRequest {
    /// The configuration: `config` (or the defaults) with the flat fields applied, exactly
    /// as `kftune tune` applies its flags to `--config`.
    pub fn resolved_config(&self) -> StudyConfig {
        let overrides = StudyOverrides {
            filters: self.filters.clone(),
            calibrations: self.calibrations.clone(),
            population: self.population,
            generations: self.generations,
            seed: self.seed,
            initialisation: self.initialisation,
            unreliable: self.unreliable,
            tune_p_theta: self.tune_p_theta,
            protocol: self.protocol,
            trim: self.trim,
            starts: self.starts,
            spacing: self.spacing,
            window: self.window,
            objective: self.objective,
            restarts: self.restarts,
            seed_from_data: self.seed_from_data,
            tune_init: self.tune_init,
        };
        overrides.applied_to(self.config.clone())
    }
}

/// The answer to a study submission.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct StudyCreated {
    pub id: i64,
    /// The study's status URL.
    pub url: String,
    /// Its live events (SSE).
    pub events_url: String,
    pub study: StudyRecord,
}

/// The field a deserialisation error is about: its path, plus the field serde reports
/// missing (serde names a missing field in the message, not in the path).
pub fn error_field(e: &serde_path_to_error::Error<serde_json::Error>) -> String {
    let path = e.path().to_string();
    let message = e.inner().to_string();
    let missing = message.strip_prefix("missing field `").and_then(|m| m.split('`').next());
    match (path.as_str(), missing) {
        (".", Some(m)) => m.to_string(),
        (".", None) => "body".to_string(),
        (p, Some(m)) => format!("{p}.{m}"),
        (p, None) => p.to_string(),
    }
}

/// Start a study.
#[utoipa::path(post, path = "/api/studies", tag = "studies",
    request_body(content = CreateStudyRequest, content_type = "application/json"),
    responses(
        (status = 202, description = "Queued; follow `url` or `events_url`", body = StudyCreated,
            headers(("Location" = String, description = "The study's URL"))),
        (status = 400, description = "Not JSON", body = ErrorBody),
        (status = 413, body = ErrorBody),
        (status = 415, description = "Not application/json", body = ErrorBody),
        (status = 422, description = "Invalid configuration; each problem names its field", body = ErrorBody),
    ))]
pub async fn create(State(state): State<AppState>, request: Request) -> Result<Response, ApiError> {
    let body: CreateStudyRequest = json_body(&state, request).await?;
    let config = body.resolved_config();
    let text = studies::StudyTextChange { name: body.name, notes: body.notes };
    let study = studies::create(&state, body.trials, config, text).await?;
    let url = format!("/api/studies/{}", study.id);
    let created = StudyCreated { id: study.id, url: url.clone(), events_url: format!("{url}/events"), study };
    Ok((StatusCode::ACCEPTED, [(header::LOCATION, url)], Json(created)).into_response())
}

/// List studies, oldest first, a page at a time.
#[utoipa::path(get, path = "/api/studies", tag = "studies",
    params(super::PageQuery),
    responses((status = 200, description = "This page of the studies, oldest first", body = Vec<StudyRecord>,
            headers(("X-Total-Count" = usize, description = "How many studies there are"))),
        (status = 400, description = "limit or offset out of bounds", body = ErrorBody)))]
pub async fn list(State(state): State<AppState>, query: QueryResult<super::PageQuery>) -> Result<Response, ApiError> {
    let q = super::list_query(query)?;
    Ok(super::paged(studies::list(&state, super::page(q.limit, q.offset)?).await?))
}

/// A study's state (queued, running, completed, failed, cancelled) and progress.
#[utoipa::path(get, path = "/api/studies/{id}", tag = "studies",
    params(("id" = i64, Path, description = "Study id")),
    responses((status = 200, body = StudyRecord), (status = 404, body = ErrorBody)))]
pub async fn get_one(State(state): State<AppState>, Path(id): Path<String>) -> Result<Json<StudyRecord>, ApiError> {
    Ok(Json(studies::get(&state, parse_id(&id, "study")?).await?))
}

/// The body of `PATCH /api/studies/{id}`: the fields to change; a field left out keeps its
/// value, an empty string clears it.
#[derive(Clone, Debug, Default, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct UpdateStudyRequest {
    /// The study's name (at most 200 characters, one line).
    pub name: Option<String>,
    /// Notes on the study (at most 10000 characters).
    pub notes: Option<String>,
}

/// Change a study's name or notes (any state; the computation is not touched).
#[utoipa::path(patch, path = "/api/studies/{id}", tag = "studies",
    params(("id" = i64, Path, description = "Study id")),
    request_body(content = UpdateStudyRequest, content_type = "application/json"),
    responses((status = 200, description = "The updated study", body = StudyRecord),
        (status = 400, description = "Not JSON", body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 413, body = ErrorBody), (status = 415, description = "Not application/json", body = ErrorBody),
        (status = 422, description = "A name or notes too long; the problem names its field", body = ErrorBody)))]
pub async fn update(
    State(state): State<AppState>,
    Path(id): Path<String>,
    request: Request,
) -> Result<Json<StudyRecord>, ApiError> {
    let id = parse_id(&id, "study")?;
    let body: UpdateStudyRequest = json_body(&state, request).await?;
    let change = studies::StudyTextChange { name: body.name, notes: body.notes };
    Ok(Json(studies::update_text(&state, id, change).await?))
}

/// A JSON request body, typed: 415 unless `application/json`, 400 unless JSON, 422 naming
/// the field serde refused.
async fn json_body<T: serde::de::DeserializeOwned>(state: &AppState, request: Request) -> Result<T, ApiError> {
    match media_type(&request).as_deref() {
        Some("application/json") => {}
        other => {
            return Err(ApiError::UnsupportedMediaType(format!(
                "expected application/json, found {}",
                other.unwrap_or("no content type")
            )));
        }
    }
    let limit = state.config.max_body_bytes;
    let bytes = Bytes::from_request(request, state).await.map_err(|e| body_error(limit, e.status(), e.body_text()))?;
    let mut de = serde_json::Deserializer::from_slice(&bytes);
    match serde_path_to_error::deserialize(&mut de) {
        Ok(b) => Ok(b),
        Err(e) if e.inner().is_syntax() || e.inner().is_eof() => {
            Err(ApiError::BadRequest(format!("the body is not valid JSON: {}", e.inner())))
        }
        Err(e) => Err(ApiError::invalid_study([(error_field(&e), e.inner().to_string())])),
    }
}

/// Delete a study with its GA runs and results; a running study is cancelled first. Its
/// trials stay (and can be deleted once no study uses them).
#[utoipa::path(delete, path = "/api/studies/{id}", tag = "studies",
    params(("id" = i64, Path, description = "Study id")),
    responses((status = 204, description = "Deleted"), (status = 404, body = ErrorBody)))]
pub async fn delete(State(state): State<AppState>, Path(id): Path<String>) -> Result<StatusCode, ApiError> {
    studies::delete(&state, parse_id(&id, "study")?).await?;
    Ok(StatusCode::NO_CONTENT)
}

/// Query of the GA-run states.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct RunsQuery {
    /// Also each run's best training cost and its cost per generation so far (from its saved
    /// state while it runs, from its result once done): the convergence of a study still
    /// running, and what a cancelled or failed study finished.
    pub history: Option<bool>,
}

/// The state of each GA run (pending, running, done), its saved generation and attempts;
/// with `?history=true` also its costs so far.
#[utoipa::path(get, path = "/api/studies/{id}/runs", tag = "studies",
    params(("id" = i64, Path, description = "Study id"), RunsQuery),
    responses((status = 200, body = Vec<RunProgress>), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn runs(
    State(state): State<AppState>,
    Path(id): Path<String>,
    query: QueryResult<RunsQuery>,
) -> Result<Json<Vec<RunProgress>>, ApiError> {
    let Query(q) = query.map_err(|e| ApiError::BadRequest(e.body_text()))?;
    Ok(Json(studies::runs(&state, parse_id(&id, "study")?, q.history.unwrap_or(false)).await?))
}

/// Ask a study to stop.
#[utoipa::path(post, path = "/api/studies/{id}/cancel", tag = "studies",
    params(("id" = i64, Path, description = "Study id")),
    responses(
        (status = 200, description = "It was queued and is now cancelled", body = StudyRecord),
        (status = 202, description = "It is running and stops at the end of the generation in flight", body = StudyRecord),
        (status = 404, body = ErrorBody),
        (status = 409, description = "Already completed, failed or cancelled", body = ErrorBody),
    ))]
pub async fn cancel(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    match studies::cancel(&state, parse_id(&id, "study")?).await? {
        Cancelled::Now(s) => Ok((StatusCode::OK, Json(s)).into_response()),
        Cancelled::Requested(s) => Ok((StatusCode::ACCEPTED, Json(s)).into_response()),
    }
}

fn sse_event(event: &StudyEvent) -> Event {
    let name = if event.state.is_terminal() { event.state.as_str() } else { "progress" };
    Event::default().event(name).id(event.id()).json_data(event).unwrap_or_else(|_| Event::default().event(name))
}

/// The events stream's request header, for the OpenAPI document only (the handler reads it
/// with [`last_event_id`]). Declared as a non-nullable string that is not required: an
/// `Option` header would be documented as nullable, and a schema-driven client would then send
/// the text `null`. The pattern is exactly what [`StudyEvent::parse_id`] accepts of the ids
/// this stream sends, or empty (the SSE standard's "no last event id"), so every value the
/// document allows is one the handler takes. It ends
/// in `(?![\s\S])` (end of input) rather than `$`: Python's `$`, which schema-driven
/// generators such as hypothesis use, also matches before a final newline, and they would
/// then send `1-2-1\n`.
#[derive(utoipa::IntoParams)]
#[into_params(parameter_in = Header)]
#[allow(dead_code)]
struct EventsResume {
    /// The id of the last event received (`GENERATIONS-RUNS-STAGE`); only newer events are sent
    #[param(rename = "Last-Event-ID", required = false, pattern = "^(?:[0-9]{1,18}-[0-9]{1,18}-[0-2])?(?![\\s\\S])")]
    last_event_id: String,
}

/// The `Last-Event-ID` a reconnecting client sends: the id of the last event it received.
/// Empty is the same as absent: in the SSE standard an empty last event id means none.
fn last_event_id(headers: &HeaderMap) -> Result<Option<crate::events::Sequence>, ApiError> {
    let Some(value) = headers.get("last-event-id") else { return Ok(None) };
    let refuse = |found: &str| {
        ApiError::BadRequest(format!(
            "the Last-Event-ID header must be the id of an event this stream sent (GENERATIONS-RUNS-STAGE), found {found}"
        ))
    };
    // Bytes that are not visible ASCII are no id (and not an empty one).
    let text = value.to_str().map_err(|_| refuse("bytes that are not visible ASCII"))?.trim();
    if text.is_empty() {
        return Ok(None);
    }
    StudyEvent::parse_id(text).map(Some).ok_or_else(|| refuse(&format!("{text:?}")))
}

/// Live progress as server-sent events: `progress` events (data: study id, state, progress)
/// while queued or running, then one `completed`, `failed` or `cancelled` event, after which
/// the stream ends. The first event is the current status. Every event has an id that grows
/// with progress; a client reconnecting with `Last-Event-ID` gets only newer events, and 204
/// (no more to come: an EventSource stops reconnecting) when it already has the final one.
#[utoipa::path(get, path = "/api/studies/{id}/events", tag = "studies",
    params(("id" = i64, Path, description = "Study id"), EventsResume),
    responses((status = 200, description = "text/event-stream: each event's `data` is a StudyEvent as JSON, its `id` the progress sequence",
            content_type = "text/event-stream", body = super::openapi::StudyEventMessage),
        (status = 204, description = "The client already has the study's final event"),
        (status = 400, description = "Last-Event-ID is not an event id", body = ErrorBody),
        (status = 404, body = ErrorBody)))]
pub async fn events(
    State(state): State<AppState>,
    Path(id): Path<String>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let resume = last_event_id(&headers)?;
    let Some(stream) = studies::events(&state, parse_id(&id, "study")?, resume).await? else {
        return Ok(StatusCode::NO_CONTENT.into_response());
    };
    use futures::StreamExt;
    let stream = stream.map(|e| Ok::<_, Infallible>(sse_event(&e)));
    Ok(Sse::new(stream).keep_alive(KeepAlive::default()).into_response())
}

/// The whole result document, the same as `kftune tune --json` writes.
#[utoipa::path(get, path = "/api/studies/{id}/result", tag = "results",
    params(("id" = i64, Path, description = "Study id")),
    responses((status = 200, description = "StudyResult", body = optimizer::study::StudyResult), (status = 404, body = ErrorBody),
        (status = 409, description = "Not completed", body = ErrorBody)))]
pub async fn result(State(state): State<AppState>, request: PartRequest<AnyQuery>) -> Result<Response, ApiError> {
    Ok(request.render(Format::Json, results::part(&state, request.id, PartKind::Document).await?))
}

/// Cache-Control of a completed study's result parts: they never change while the study
/// exists, but it can be deleted, so a cache revalidates (a 304 carries no body).
const IMMUTABLE_WHILE_IT_EXISTS: &str = "private, no-cache";

/// The answer to a request for `part`: 304 when `If-None-Match` names its ETag, else the
/// bytes; either way with the ETag and, for a completed study, `Cache-Control`.
fn conditional(headers: &HeaderMap, part: ResultPart, content_type: &'static str) -> Response {
    let cache_control = if part.immutable { IMMUTABLE_WHILE_IT_EXISTS } else { "no-store" };
    let etag = HeaderValue::from_str(&part.etag).ok();
    let matches = headers.get_all(header::IF_NONE_MATCH).iter().filter_map(|v| v.to_str().ok()).any(|v| {
        v.split(',')
            .map(str::trim)
            .any(|t| t == "*" || t.trim_start_matches("W/") == part.etag.trim_start_matches("W/"))
    });
    let mut response = if matches {
        StatusCode::NOT_MODIFIED.into_response()
    } else {
        ([(header::CONTENT_TYPE, content_type)], part.body).into_response()
    };
    let h = response.headers_mut();
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static(cache_control));
    if let Some(etag) = etag {
        h.insert(header::ETAG, etag);
    }
    response
}

/// The form of a result part: JSON (default) or CSV.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    #[default]
    Json,
    Csv,
}

/// Query of the result parts that also come as CSV.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct FormatQuery {
    /// `json` (default) or `csv` (tidy: one row per value, with trial, calibration and group columns).
    pub format: Option<Format>,
}

impl Format {
    /// The part of a result this form asks for: the top-level `fields` as JSON, or `table` as CSV.
    fn part(self, fields: &'static [&'static str], table: CsvTable) -> PartKind {
        match self {
            Format::Json => PartKind::Fields(fields),
            Format::Csv => PartKind::Csv(table),
        }
    }

    fn content_type(self) -> &'static str {
        match self {
            Format::Json => "application/json",
            Format::Csv => "text/csv; charset=utf-8",
        }
    }
}

type QueryResult<T> = Result<Query<T>, axum::extract::rejection::QueryRejection>;

/// The query of an endpoint that declares none: anything is ignored.
#[derive(Debug, Default, Deserialize)]
pub struct AnyQuery {}

/// A request for a part of a study's result, parsed as every such handler parses it: the
/// query (400 naming the parameter that does not parse), then the study id (404), with the
/// headers kept for the conditional answer ([`PartRequest::render`]).
pub struct PartRequest<Q> {
    id: i64,
    query: Q,
    headers: HeaderMap,
}

impl<S: Send + Sync, Q: serde::de::DeserializeOwned> FromRequestParts<S> for PartRequest<Q> {
    type Rejection = Response;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Response> {
        let Path(id) = Path::<String>::from_request_parts(parts, state).await.map_err(IntoResponse::into_response)?;
        let Query(query) = Query::<Q>::from_request_parts(parts, state)
            .await
            .map_err(|e| ApiError::BadRequest(e.body_text()).into_response())?;
        let id = parse_id(&id, "study").map_err(IntoResponse::into_response)?;
        Ok(Self { id, query, headers: parts.headers.clone() })
    }
}

impl<Q> PartRequest<Q> {
    /// The answer with `part` in `format`, conditional on the request's `If-None-Match`.
    fn render(&self, format: Format, part: ResultPart) -> Response {
        conditional(&self.headers, part, format.content_type())
    }
}

/// Tuned parameters: `{parameters: [ParameterSet]}` (filter, calibration, start,
/// training_rmse_deg, values, …) — or, with `?format=csv`, one row per tuned value (trial,
/// filter, calibration, group, start, training_rmse_deg, element, parameter, value, at_bound).
#[utoipa::path(get, path = "/api/studies/{id}/parameters", tag = "results",
    params(("id" = i64, Path, description = "Study id"), FormatQuery),
    responses((status = 200, description = "JSON, or CSV with `?format=csv`",
            content((super::openapi::ParametersPart = "application/json"), (String = "text/csv"))),
        (status = 400, body = ErrorBody), (status = 404, body = ErrorBody), (status = 409, body = ErrorBody)))]
pub async fn parameters(
    State(state): State<AppState>,
    request: PartRequest<FormatQuery>,
) -> Result<Response, ApiError> {
    let format = request.query.format.unwrap_or_default();
    let kind = format.part(&["parameters"], CsvTable::Parameters);
    Ok(request.render(format, results::part(&state, request.id, kind).await?))
}

/// Which table `GET /api/studies/{id}/results?format=csv` returns.
#[derive(Clone, Copy, Debug, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum ResultsTable {
    Results,
    Evaluations,
    Baselines,
}

/// Query of the results endpoint.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ResultsQuery {
    /// `json` (default) or `csv`.
    pub format: Option<Format>,
    /// For CSV: `results` (default), `evaluations` or `baselines`; JSON ignores it.
    pub table: Option<ResultsTable>,
}

/// Validation results: `{results: [ResultRow], table1}` — or CSV rows with `?format=csv`
/// (`&table=evaluations` or `&table=baselines` for those rows instead).
#[utoipa::path(get, path = "/api/studies/{id}/results", tag = "results",
    params(("id" = i64, Path, description = "Study id"), ResultsQuery),
    responses((status = 200, description = "JSON, or CSV with `?format=csv`",
            content((super::openapi::ResultsPart = "application/json"), (String = "text/csv"))),
        (status = 400, body = ErrorBody), (status = 404, body = ErrorBody), (status = 409, body = ErrorBody)))]
pub async fn results(State(state): State<AppState>, request: PartRequest<ResultsQuery>) -> Result<Response, ApiError> {
    // `table` picks the CSV table; the JSON answer has them all.
    let format = request.query.format.unwrap_or_default();
    let table = match request.query.table.unwrap_or(ResultsTable::Results) {
        ResultsTable::Results => CsvTable::Results,
        ResultsTable::Evaluations => CsvTable::Evaluations,
        ResultsTable::Baselines => CsvTable::Baselines,
    };
    let kind = format.part(&["results", "table1"], table);
    Ok(request.render(format, results::part(&state, request.id, kind).await?))
}

/// Every validation evaluation: `{evaluations: [EvaluationRecord], baselines: [BaselineRecord]}`
/// — or, with `?format=csv`, one row per evaluation with its `subject` (`o{opt}-v{val}`) and
/// calibration `group`, ready for `kftune anova`.
#[utoipa::path(get, path = "/api/studies/{id}/evaluations", tag = "results",
    params(("id" = i64, Path, description = "Study id"), FormatQuery),
    responses((status = 200, description = "JSON, or CSV with `?format=csv`",
            content((super::openapi::EvaluationsPart = "application/json"), (String = "text/csv"))),
        (status = 400, body = ErrorBody), (status = 404, body = ErrorBody), (status = 409, body = ErrorBody)))]
pub async fn evaluations(
    State(state): State<AppState>,
    request: PartRequest<FormatQuery>,
) -> Result<Response, ApiError> {
    let format = request.query.format.unwrap_or_default();
    let kind = format.part(&["evaluations", "baselines"], CsvTable::Evaluations);
    Ok(request.render(format, results::part(&state, request.id, kind).await?))
}

/// The repeated-measures ANOVA: `{statistics: StudyStatistics}` — or, with `?format=csv`, the
/// long table it was computed from (subject, calibration level, filter, segment, rmse_deg),
/// on which `kftune anova` reproduces it.
#[utoipa::path(get, path = "/api/studies/{id}/statistics", tag = "results",
    params(("id" = i64, Path, description = "Study id"), FormatQuery),
    responses((status = 200, description = "JSON, or CSV with `?format=csv`",
            content((super::openapi::StatisticsPart = "application/json"), (String = "text/csv"))),
        (status = 400, body = ErrorBody), (status = 404, body = ErrorBody), (status = 409, body = ErrorBody)))]
pub async fn statistics(
    State(state): State<AppState>,
    request: PartRequest<FormatQuery>,
) -> Result<Response, ApiError> {
    let format = request.query.format.unwrap_or_default();
    let kind = format.part(&["statistics"], CsvTable::Statistics);
    Ok(request.render(format, results::part(&state, request.id, kind).await?))
}

/// GA convergence (best and mean cost per generation of every run): `{convergence: [...]}` —
/// or, with `?format=csv`, one row per run and generation.
#[utoipa::path(get, path = "/api/studies/{id}/convergence", tag = "results",
    params(("id" = i64, Path, description = "Study id"), FormatQuery),
    responses((status = 200, description = "JSON, or CSV with `?format=csv`",
            content((super::openapi::ConvergencePart = "application/json"), (String = "text/csv"))),
        (status = 400, body = ErrorBody), (status = 404, body = ErrorBody), (status = 409, body = ErrorBody)))]
pub async fn convergence(
    State(state): State<AppState>,
    request: PartRequest<FormatQuery>,
) -> Result<Response, ApiError> {
    let format = request.query.format.unwrap_or_default();
    let kind = format.part(&["convergence"], CsvTable::Convergence);
    Ok(request.render(format, results::part(&state, request.id, kind).await?))
}

/// Which window a trace covers.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum TraceWindow {
    #[default]
    Validation,
    Optimisation,
}

/// Query of the traces endpoint.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct TraceQuery {
    /// The filter whose tuned parameters are traced.
    pub filter: FilterKind,
    /// The calibration.
    pub calibration: String,
    /// One segment (default: all).
    pub segment: Option<String>,
    /// The parameter set: the GA run of this optimisation start (default 0).
    pub opt_start: Option<usize>,
    /// The validation window (default 0).
    pub val_start: Option<usize>,
    /// `validation` (default) or `optimisation` (the window the parameters were tuned on).
    pub window: Option<TraceWindow>,
    /// Trial id, for a multi-trial study (default: its first trial).
    pub trial: Option<i64>,
}

/// Per-sample reference, estimate, gyro-only and accelerometer-only angles and update
/// flags of one tuned parameter set on one window, recomputed from the stored trial.
#[utoipa::path(get, path = "/api/studies/{id}/traces", tag = "results",
    params(("id" = i64, Path, description = "Study id"), TraceQuery),
    responses((status = 200, body = TraceResponse), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 409, body = ErrorBody)))]
pub async fn traces(
    State(state): State<AppState>,
    Path(id): Path<String>,
    query: Result<Query<TraceQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Json<TraceResponse>, ApiError> {
    let Query(q) = query.map_err(|e| ApiError::BadRequest(e.body_text()))?;
    let filter = q.filter;
    let optimisation = q.window.unwrap_or_default() == TraceWindow::Optimisation;
    let spec = TraceSpec {
        filter,
        calibration: q.calibration,
        segment: q.segment,
        opt_start: q.opt_start.unwrap_or(0),
        val_start: q.val_start.unwrap_or(0),
        optimisation,
        trial: q.trial,
    };
    Ok(Json(traces::trace_study(&state, parse_id(&id, "study")?, spec).await?))
}

/// Shared by the OpenAPI document: the JSON example of a study submission.
pub fn example_request() -> Value {
    json!({"trials": [1], "filters": ["local", "matricial"], "calibrations": ["cal1", "cal3"],
           "population": 12, "generations": 5, "seed": 7})
}
