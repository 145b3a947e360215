//! `/api/studies`: start a study (202, run in the background as a durable job), list, status
//! with progress, live events (SSE), cancel, GA-run states, and the parts of the result.
//!
//! The result parts are the corresponding fields of the CLI's `kftune tune --json`
//! document (`StudyResult`, SPEC §13), byte for byte the same serde types, so the same
//! trial, configuration and seed give the same numbers by CLI and by API.

use std::convert::Infallible;
use std::time::Duration;

use axum::Json;
use axum::body::Bytes;
use axum::extract::{FromRequest, Path, Query, Request, State};
use axum::http::{StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use futures::Stream;
use optimizer::filters::{Baseline, FilterKind, Unreliable, baseline_trace, trace};
use optimizer::protocol::Protocol;
use optimizer::study::{BaselineRecord, EvaluationRecord, Initialisation, ParameterSet, ResultRow, Study, StudyConfig};
use optimizer::trial::Trial;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use tokio::sync::broadcast::error::RecvError;

use super::{body_error, media_type, parse_id};
use crate::error::{ApiError, ErrorBody};
use crate::events::StudyEvent;
use crate::server::AppState;
use crate::store::{CancelOutcome, CreateStudyOutcome, GaRunRecord, NewGaRun, NewStudy, StudyRecord};

/// The body of `POST /api/studies`: trial ids and a configuration — the whole
/// `StudyConfig` under `config` (every field optional, defaults as `kftune tune`), and/or
/// the CLI's flags as flat fields, which override it as the flags override `--config`.
#[derive(Clone, Debug, Default, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateStudyRequest {
    /// Trial ids (several make a multi-trial study, trials as subjects).
    pub trials: Vec<i64>,
    /// A whole `StudyConfig` (the `config` object of a result); fields left out keep their defaults.
    #[schema(value_type = Option<Object>)]
    pub config: Option<StudyConfig>,
    /// `local`, `matricial`, `markovian`, `complementary`, `complementary-pi`, `soft`, `local-rts`,
    /// `matricial-rts`.
    #[schema(value_type = Option<Vec<String>>)]
    pub filters: Option<Vec<FilterKind>>,
    /// Calibration names (file stems); default all of the trial's.
    pub calibrations: Option<Vec<String>>,
    /// GA population size.
    pub population: Option<usize>,
    /// GA generations.
    pub generations: Option<usize>,
    pub seed: Option<u64>,
    /// Protocol overrides (trim_s, start_count, start_spacing_s, window_s, min_window_s).
    #[schema(value_type = Option<Object>)]
    pub protocol: Option<Protocol>,
    /// `cold` (the paper's) or `warm`.
    #[schema(value_type = Option<String>)]
    pub initialisation: Option<Initialisation>,
    /// `skip` (default) or `zero` (the paper's pseudo-code).
    #[schema(value_type = Option<String>)]
    pub unreliable: Option<Unreliable>,
    /// Let the GA tune p_θ too.
    pub tune_p_theta: Option<bool>,
}

impl CreateStudyRequest {
    /// The configuration: `config` (or the defaults) with the flat fields applied, exactly
    /// as `kftune tune` applies its flags to `--config`.
    pub fn resolved_config(&self) -> StudyConfig {
        let mut config = self.config.clone().unwrap_or_default();
        if let Some(f) = &self.filters {
            config.filters = f.clone();
        }
        if let Some(c) = &self.calibrations {
            config.calibrations = c.clone();
        }
        if let Some(p) = self.population {
            config.ga.population = p;
        }
        if let Some(g) = self.generations {
            config.ga.generations = g;
        }
        if let Some(s) = self.seed {
            config.seed = s;
        }
        if let Some(p) = self.protocol {
            config.protocol = p;
        }
        if let Some(i) = self.initialisation {
            config.initialisation = i;
        }
        if let Some(u) = self.unreliable {
            config.conventions.unreliable = u;
        }
        if let Some(t) = self.tune_p_theta {
            config.tune_p_theta = t;
        }
        config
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

async fn load_trials(state: &AppState, ids: &[i64]) -> Result<Vec<Trial>, ApiError> {
    let mut trials = Vec::new();
    let mut missing = Vec::new();
    for (i, &id) in ids.iter().enumerate() {
        match state.store.trial_data(id).await? {
            Some(json) => {
                let trial = tokio::task::spawn_blocking(move || serde_json::from_str::<Trial>(&json))
                    .await
                    .map_err(|e| ApiError::Internal(format!("reading a trial panicked: {e}")))?
                    .map_err(|e| ApiError::Internal(format!("stored trial {id} does not parse: {e}")))?;
                trials.push(trial);
            }
            None => missing.push((format!("trials[{i}]"), format!("no trial with id {id}"))),
        }
    }
    if missing.is_empty() { Ok(trials) } else { Err(ApiError::invalid_study(missing)) }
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

fn config_problems(problems: Vec<optimizer::study::ConfigProblem>) -> ApiError {
    ApiError::invalid_study(problems.into_iter().map(|p| (p.field, p.message)))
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
    let bytes = Bytes::from_request(request, &state).await.map_err(|e| body_error(limit, e.status(), e.body_text()))?;
    let mut de = serde_json::Deserializer::from_slice(&bytes);
    let body: CreateStudyRequest = match serde_path_to_error::deserialize(&mut de) {
        Ok(b) => b,
        Err(e) if e.inner().is_syntax() || e.inner().is_eof() => {
            return Err(ApiError::BadRequest(format!("the body is not valid JSON: {}", e.inner())));
        }
        Err(e) => return Err(ApiError::invalid_study([(error_field(&e), e.inner().to_string())])),
    };
    if body.trials.is_empty() {
        return Err(ApiError::invalid_study([("trials".to_string(), "expected at least one trial id".to_string())]));
    }
    let config = body.resolved_config();
    let problems = config.check();
    if !problems.is_empty() {
        return Err(config_problems(problems));
    }
    let trials = load_trials(&state, &body.trials).await?;
    // Setting the study up checks it against the trials (calibrations, protocol length,
    // joints for the Markovian filter) — the same checks the worker's set-up makes.
    let planned = tokio::task::spawn_blocking(move || {
        Study::new(trials, config).map(|study| {
            let runs: Vec<NewGaRun> = study
                .ga_runs()
                .iter()
                .map(|r| NewGaRun {
                    run_index: r.index as i64,
                    trial_index: r.trial as i64,
                    filter: r.filter.name().to_string(),
                    calibration: r.calibration.clone(),
                    start_point: r.start as i64,
                })
                .collect();
            (study.config, runs)
        })
    })
    .await
    .map_err(|e| ApiError::Internal(format!("planning the study panicked: {e}")))?;
    let (config, runs) = planned.map_err(|optimizer::study::StudyError::Config(p)| config_problems(p))?;
    let config_json =
        serde_json::to_string(&config).map_err(|e| ApiError::Internal(format!("serialising the config: {e}")))?;
    let new = NewStudy {
        config_json,
        trial_ids: body.trials.clone(),
        runs,
        generations_per_run: config.ga.generations as i64,
    };
    let study = match state.store.create_study(new).await? {
        CreateStudyOutcome::Created(s) => s,
        CreateStudyOutcome::UnknownTrial { position, id } => {
            return Err(ApiError::invalid_study([(format!("trials[{position}]"), format!("no trial with id {id}"))]));
        }
    };
    state.jobs.wake();
    tracing::info!(study_id = study.id, runs = study.progress.ga_runs_total, "study queued");
    let url = format!("/api/studies/{}", study.id);
    let created = StudyCreated { id: study.id, url: url.clone(), events_url: format!("{url}/events"), study };
    Ok((StatusCode::ACCEPTED, [(header::LOCATION, url)], Json(created)).into_response())
}

/// List studies.
#[utoipa::path(get, path = "/api/studies", tag = "studies",
    responses((status = 200, description = "Every study, oldest first", body = Vec<StudyRecord>)))]
pub async fn list(State(state): State<AppState>) -> Result<Json<Vec<StudyRecord>>, ApiError> {
    Ok(Json(state.store.list_studies().await?))
}

async fn study_or_404(state: &AppState, raw: &str) -> Result<StudyRecord, ApiError> {
    let id = parse_id(raw, "study")?;
    state.store.get_study(id).await?.ok_or_else(|| ApiError::NotFound(format!("no study {id}")))
}

/// A study's state (queued, running, completed, failed, cancelled) and progress.
#[utoipa::path(get, path = "/api/studies/{id}", tag = "studies",
    params(("id" = i64, Path, description = "Study id")),
    responses((status = 200, body = StudyRecord), (status = 404, body = ErrorBody)))]
pub async fn get_one(State(state): State<AppState>, Path(id): Path<String>) -> Result<Json<StudyRecord>, ApiError> {
    Ok(Json(study_or_404(&state, &id).await?))
}

/// The state of each GA run (pending, running, done), its saved generation and attempts.
#[utoipa::path(get, path = "/api/studies/{id}/runs", tag = "studies",
    params(("id" = i64, Path, description = "Study id")),
    responses((status = 200, body = Vec<GaRunRecord>), (status = 404, body = ErrorBody)))]
pub async fn runs(State(state): State<AppState>, Path(id): Path<String>) -> Result<Json<Vec<GaRunRecord>>, ApiError> {
    let study = study_or_404(&state, &id).await?;
    Ok(Json(state.store.ga_runs(study.id, false).await?))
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
    let id = parse_id(&id, "study")?;
    match state.store.request_cancel(id, crate::now_ms()).await? {
        CancelOutcome::NotFound => Err(ApiError::NotFound(format!("no study {id}"))),
        CancelOutcome::Cancelled(s) => {
            state.events.publish(StudyEvent { study_id: id, state: s.state, progress: s.progress, error: None });
            Ok((StatusCode::OK, Json(s)).into_response())
        }
        CancelOutcome::Requested(s) => {
            state.jobs.cancel_local(id);
            Ok((StatusCode::ACCEPTED, Json(s)).into_response())
        }
        CancelOutcome::AlreadyFinished(s) => {
            Err(ApiError::Conflict(format!("study {id} is already {}", s.state.as_str())))
        }
    }
}

fn event_of(study: &StudyRecord) -> StudyEvent {
    StudyEvent { study_id: study.id, state: study.state, progress: study.progress, error: study.error.clone() }
}

fn sse_event(event: &StudyEvent) -> Event {
    let name = if event.state.is_terminal() { event.state.as_str() } else { "progress" };
    Event::default().event(name).json_data(event).unwrap_or_else(|_| Event::default().event(name))
}

/// How often the event stream also reads the database (studies run by another process,
/// events skipped by a slow subscriber).
const EVENT_POLL: Duration = Duration::from_millis(500);

struct EventStream {
    state: AppState,
    study_id: i64,
    receiver: tokio::sync::broadcast::Receiver<StudyEvent>,
    shutdown: tokio::sync::watch::Receiver<bool>,
    poll: tokio::time::Interval,
    last: Option<StudyEvent>,
    finished: bool,
}

impl EventStream {
    /// The next event to send, or None when the stream ends.
    async fn next(&mut self) -> Option<StudyEvent> {
        loop {
            if self.finished || *self.shutdown.borrow() {
                return None;
            }
            let candidate = tokio::select! {
                received = self.receiver.recv() => match received {
                    Ok(e) if e.study_id == self.study_id => Some(e),
                    Ok(_) | Err(RecvError::Lagged(_)) => None,
                    Err(RecvError::Closed) => return None,
                },
                _ = self.poll.tick() => match self.state.store.get_study(self.study_id).await {
                    Ok(Some(s)) => Some(event_of(&s)),
                    Ok(None) => return None,
                    Err(_) => None,
                },
                _ = self.shutdown.changed() => return None,
            };
            let Some(event) = candidate else { continue };
            if self.last.as_ref() == Some(&event) {
                continue;
            }
            // Events from the database and the channel can interleave: never go backwards.
            if let Some(last) = &self.last
                && (last.state.is_terminal() || event.progress.generations_done < last.progress.generations_done)
            {
                continue;
            }
            self.finished = event.state.is_terminal();
            self.last = Some(event.clone());
            return Some(event);
        }
    }
}

/// Live progress as server-sent events: `progress` events (data: study id, state, progress)
/// while queued or running, then one `completed`, `failed` or `cancelled` event, after which
/// the stream ends. The first event is the current status.
#[utoipa::path(get, path = "/api/studies/{id}/events", tag = "studies",
    params(("id" = i64, Path, description = "Study id")),
    responses((status = 200, description = "text/event-stream of StudyEvent", content_type = "text/event-stream", body = StudyEvent),
        (status = 404, body = ErrorBody)))]
pub async fn events(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Sse<impl Stream<Item = Result<Event, Infallible>>>, ApiError> {
    // Subscribe before reading the snapshot, so nothing between the two is missed.
    let receiver = state.events.subscribe();
    let study = study_or_404(&state, &id).await?;
    let first = event_of(&study);
    let mut poll = tokio::time::interval(EVENT_POLL);
    poll.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let stream = EventStream {
        shutdown: state.shutdown.clone(),
        study_id: study.id,
        receiver,
        poll,
        finished: first.state.is_terminal(),
        last: Some(first.clone()),
        state,
    };
    let head = futures::stream::once(async move { Ok(sse_event(&first)) });
    let tail = futures::stream::unfold(stream, |mut s| async move {
        let event = s.next().await?;
        Some((Ok(sse_event(&event)), s))
    });
    use futures::StreamExt;
    Ok(Sse::new(head.chain(tail)).keep_alive(KeepAlive::default()))
}

/// The stored result of a completed study (409 while it is not completed).
async fn completed_result(state: &AppState, raw: &str) -> Result<(StudyRecord, String), ApiError> {
    let study = study_or_404(state, raw).await?;
    match state.store.study_result(study.id).await? {
        Some(json) => Ok((study, json)),
        None => Err(ApiError::Conflict(format!(
            "study {} is {}; results exist once it is completed",
            study.id,
            study.state.as_str()
        ))),
    }
}

async fn result_value(state: &AppState, raw: &str) -> Result<Value, ApiError> {
    let (_, json) = completed_result(state, raw).await?;
    serde_json::from_str(&json).map_err(|e| ApiError::Internal(format!("the stored result does not parse: {e}")))
}

/// The parts of a stored result the CSV and trace endpoints read, typed. Reading only these
/// (serde skips the rest) keeps a non-finite number elsewhere — JSON stores it as `null` —
/// from making the whole document unreadable.
#[derive(Deserialize)]
struct ResultParts {
    config: StudyConfig,
    trials: Vec<NamedTrial>,
    parameters: Vec<ParameterSet>,
    results: Vec<ResultRow>,
    evaluations: Vec<EvaluationRecord>,
    baselines: Vec<BaselineRecord>,
}

#[derive(Deserialize)]
struct NamedTrial {
    name: String,
}

async fn result_parts(state: &AppState, raw: &str) -> Result<(StudyRecord, ResultParts), ApiError> {
    let (study, json) = completed_result(state, raw).await?;
    let parts = tokio::task::spawn_blocking(move || serde_json::from_str::<ResultParts>(&json))
        .await
        .map_err(|e| ApiError::Internal(format!("reading the result panicked: {e}")))?
        .map_err(|e| ApiError::Internal(format!("the stored result does not parse: {e}")))?;
    Ok((study, parts))
}

fn pick(value: &Value, fields: &[&str]) -> Value {
    Value::Object(fields.iter().map(|f| (f.to_string(), value.get(*f).cloned().unwrap_or(Value::Null))).collect())
}

/// The whole result document, the same as `kftune tune --json` writes.
#[utoipa::path(get, path = "/api/studies/{id}/result", tag = "results",
    params(("id" = i64, Path, description = "Study id")),
    responses((status = 200, description = "StudyResult", body = Object), (status = 404, body = ErrorBody),
        (status = 409, description = "Not completed", body = ErrorBody)))]
pub async fn result(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    let (_, json) = completed_result(&state, &id).await?;
    Ok(([(header::CONTENT_TYPE, "application/json")], json).into_response())
}

/// Tuned parameters: `{parameters: [ParameterSet]}` (filter, calibration, start,
/// training_rmse_deg, values, …).
#[utoipa::path(get, path = "/api/studies/{id}/parameters", tag = "results",
    params(("id" = i64, Path, description = "Study id")),
    responses((status = 200, body = Object), (status = 404, body = ErrorBody), (status = 409, body = ErrorBody)))]
pub async fn parameters(State(state): State<AppState>, Path(id): Path<String>) -> Result<Json<Value>, ApiError> {
    Ok(Json(pick(&result_value(&state, &id).await?, &["parameters"])))
}

/// Query of the results endpoint.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
pub struct ResultsQuery {
    /// `json` (default) or `csv`.
    pub format: Option<String>,
    /// For CSV: `results` (default), `evaluations` or `baselines`.
    pub table: Option<String>,
}

fn csv_response<T: Serialize>(rows: &[T]) -> Result<Response, ApiError> {
    let mut writer = csv::Writer::from_writer(Vec::new());
    for row in rows {
        writer.serialize(row).map_err(|e| ApiError::Internal(format!("writing CSV: {e}")))?;
    }
    let bytes = writer.into_inner().map_err(|e| ApiError::Internal(format!("writing CSV: {e}")))?;
    Ok(([(header::CONTENT_TYPE, "text/csv; charset=utf-8")], bytes).into_response())
}

/// Validation results: `{results: [ResultRow], table1}` — or CSV rows with `?format=csv`
/// (`&table=evaluations` or `&table=baselines` for those rows instead).
#[utoipa::path(get, path = "/api/studies/{id}/results", tag = "results",
    params(("id" = i64, Path, description = "Study id"), ResultsQuery),
    responses((status = 200, body = Object, content_type = "application/json"),
        (status = 200, description = "CSV", body = String, content_type = "text/csv"),
        (status = 400, body = ErrorBody), (status = 404, body = ErrorBody), (status = 409, body = ErrorBody)))]
pub async fn results(
    State(state): State<AppState>,
    Path(id): Path<String>,
    query: Result<Query<ResultsQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Response, ApiError> {
    let Query(query) = query.map_err(|e| ApiError::BadRequest(e.body_text()))?;
    match query.format.as_deref().unwrap_or("json") {
        "json" => {
            if query.table.is_some() {
                return Err(ApiError::BadRequest("table= applies to format=csv".into()));
            }
            Ok(Json(pick(&result_value(&state, &id).await?, &["results", "table1"])).into_response())
        }
        "csv" => {
            let (_, result) = result_parts(&state, &id).await?;
            match query.table.as_deref().unwrap_or("results") {
                "results" => csv_response(&result.results),
                "evaluations" => csv_response(&result.evaluations),
                "baselines" => csv_response(&result.baselines),
                other => Err(ApiError::BadRequest(format!(
                    "table must be results, evaluations or baselines, found {other:?}"
                ))),
            }
        }
        other => Err(ApiError::BadRequest(format!("format must be json or csv, found {other:?}"))),
    }
}

/// Every validation evaluation: `{evaluations: [EvaluationRecord], baselines: [BaselineRecord]}`.
#[utoipa::path(get, path = "/api/studies/{id}/evaluations", tag = "results",
    params(("id" = i64, Path, description = "Study id")),
    responses((status = 200, body = Object), (status = 404, body = ErrorBody), (status = 409, body = ErrorBody)))]
pub async fn evaluations(State(state): State<AppState>, Path(id): Path<String>) -> Result<Json<Value>, ApiError> {
    Ok(Json(pick(&result_value(&state, &id).await?, &["evaluations", "baselines"])))
}

/// The repeated-measures ANOVA: `{statistics: StudyStatistics}`.
#[utoipa::path(get, path = "/api/studies/{id}/statistics", tag = "results",
    params(("id" = i64, Path, description = "Study id")),
    responses((status = 200, body = Object), (status = 404, body = ErrorBody), (status = 409, body = ErrorBody)))]
pub async fn statistics(State(state): State<AppState>, Path(id): Path<String>) -> Result<Json<Value>, ApiError> {
    Ok(Json(pick(&result_value(&state, &id).await?, &["statistics"])))
}

/// GA convergence (best and mean cost per generation of every run): `{convergence: [...]}`.
#[utoipa::path(get, path = "/api/studies/{id}/convergence", tag = "results",
    params(("id" = i64, Path, description = "Study id")),
    responses((status = 200, body = Object), (status = 404, body = ErrorBody), (status = 409, body = ErrorBody)))]
pub async fn convergence(State(state): State<AppState>, Path(id): Path<String>) -> Result<Json<Value>, ApiError> {
    Ok(Json(pick(&result_value(&state, &id).await?, &["convergence"])))
}

/// Query of the traces endpoint.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
pub struct TraceQuery {
    /// The filter whose tuned parameters are traced.
    pub filter: String,
    /// The calibration.
    pub calibration: String,
    /// One segment (default: all).
    pub segment: Option<String>,
    /// The parameter set: the GA run of this optimisation start (default 0).
    pub opt_start: Option<usize>,
    /// The validation window (default 0).
    pub val_start: Option<usize>,
    /// `validation` (default) or `optimisation` (the window the parameters were tuned on).
    pub window: Option<String>,
    /// Trial id, for a multi-trial study (default: its first trial).
    pub trial: Option<i64>,
}

/// One segment's trace.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct SegmentTrace {
    pub segment: String,
    pub reference_deg: Vec<f64>,
    pub estimate_deg: Vec<f64>,
    pub gyro_only_deg: Vec<f64>,
    pub accel_only_deg: Vec<f64>,
    /// The vqf baseline (absent when the inputs have no 6-D signals).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vqf_deg: Option<Vec<f64>>,
    /// Whether the step's update used this segment's accelerometer.
    pub accel_update: Vec<bool>,
    /// Scores over the scored samples (from `score_start`).
    pub rmse_deg: f64,
    pub me_deg: f64,
    pub accel_fraction: f64,
}

/// A filter run for plots (the paper's Fig. 4 and 5).
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct TraceResponse {
    pub study_id: i64,
    pub trial_id: i64,
    pub filter: String,
    pub calibration: String,
    pub opt_start: usize,
    /// The validation window traced (absent for `window=optimisation`).
    pub val_start: Option<usize>,
    pub window: String,
    /// `cold` or `warm`: a warm run starts at its half's start and is scored from `score_start`.
    #[schema(value_type = String)]
    pub initialisation: Initialisation,
    /// Trial sample index of the first traced sample (the filter's initialisation).
    pub first_sample: usize,
    pub score_start: usize,
    /// One past the last traced sample.
    pub end: usize,
    pub time_s: Vec<f64>,
    pub segments: Vec<SegmentTrace>,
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
    let (study, result) = result_parts(&state, &id).await?;
    let position = match q.trial {
        None => 0,
        Some(t) => study
            .trial_ids
            .iter()
            .position(|&x| x == t)
            .ok_or_else(|| ApiError::NotFound(format!("study {} has no trial {t}", study.id)))?,
    };
    let trial_id = study.trial_ids[position];
    let filter: FilterKind = q.filter.parse().map_err(ApiError::BadRequest)?;
    let opt_start = q.opt_start.unwrap_or(0);
    let optimisation = match q.window.as_deref().unwrap_or("validation") {
        "validation" => false,
        "optimisation" => true,
        other => {
            return Err(ApiError::BadRequest(format!("window must be validation or optimisation, found {other:?}")));
        }
    };
    let trial_name = result.trials.get(position).map(|t| t.name.clone()).unwrap_or_default();
    let parameter_set = result
        .parameters
        .iter()
        .find(|p| p.trial == trial_name && p.filter == filter && p.calibration == q.calibration && p.start == opt_start)
        .cloned()
        .ok_or_else(|| {
            ApiError::NotFound(format!(
                "study {} has no parameters for filter {filter}, calibration {:?}, opt_start {opt_start}",
                study.id, q.calibration
            ))
        })?;
    let trials = load_trials(&state, &study.trial_ids).await?;
    let mut config = result.config.clone();
    config.calibrations = vec![q.calibration.clone()];
    let study_id = study.id;
    let val_start = q.val_start.unwrap_or(0);
    let segment = q.segment.clone();
    let calibration = q.calibration.clone();
    let traced = tokio::task::spawn_blocking(move || -> Result<TraceResponse, ApiError> {
        let setup =
            Study::new(trials, config).map_err(|e| ApiError::Internal(format!("re-creating the study: {e}")))?;
        let layout = setup.layout(position);
        let window = if optimisation {
            layout.optimisation.get(opt_start).copied()
        } else {
            layout.validation.get(val_start).copied()
        }
        .ok_or_else(|| {
            ApiError::NotFound(format!("the protocol has {} start points per half", layout.validation.len()))
        })?;
        let run = setup.run_of(&window);
        let data = setup.prepared(position, &calibration);
        let trial = &setup.trials[position];
        let names: Vec<String> = trial.segments.iter().map(|s| s.name.clone()).collect();
        let chosen: Vec<usize> = match &segment {
            None => (0..names.len()).collect(),
            Some(s) => vec![names.iter().position(|n| n == s).ok_or_else(|| {
                ApiError::NotFound(format!("the trial has no segment {s:?} (segments: {})", names.join(", ")))
            })?],
        };
        let t = trace(data, &parameter_set.values, &setup.config.conventions, run);
        let gyro = baseline_trace(data, Baseline::GyroOnly, run);
        let accel = baseline_trace(data, Baseline::AccelOnly, run);
        let vqf = Baseline::Vqf.supported(data).then(|| baseline_trace(data, Baseline::Vqf, run));
        let segments = chosen
            .into_iter()
            .map(|i| SegmentTrace {
                segment: names[i].clone(),
                reference_deg: data.inputs.segments[i].reference_deg[run.init..run.end].to_vec(),
                estimate_deg: t.estimate_deg[i].clone(),
                gyro_only_deg: gyro[i].clone(),
                accel_only_deg: accel[i].clone(),
                vqf_deg: vqf.as_ref().map(|v| v[i].clone()),
                accel_update: t.accel_mask.iter().map(|m| m & (1 << i) != 0).collect(),
                rmse_deg: t.evaluation.segments[i].rmse_deg,
                me_deg: t.evaluation.segments[i].me_deg,
                accel_fraction: t.evaluation.segments[i].accel_fraction,
            })
            .collect();
        Ok(TraceResponse {
            study_id,
            trial_id,
            filter: filter.name().to_string(),
            calibration,
            opt_start,
            val_start: (!optimisation).then_some(val_start),
            window: if optimisation { "optimisation" } else { "validation" }.into(),
            initialisation: setup.config.initialisation,
            first_sample: run.init,
            score_start: run.score_start,
            end: run.end,
            time_s: trial.time_s[run.init..run.end].to_vec(),
            segments,
        })
    })
    .await
    .map_err(|e| ApiError::Internal(format!("tracing panicked: {e}")))??;
    Ok(Json(traced))
}

/// Shared by the OpenAPI document: the JSON example of a study submission.
pub fn example_request() -> Value {
    json!({"trials": [1], "filters": ["local", "matricial"], "calibrations": ["cal1", "cal3"],
           "population": 12, "generations": 5, "seed": 7})
}
