//! `/api/trials`: submit (multipart manifest + files, or the JSON document form), list, get,
//! delete.
//!
//! A submission is imported and validated completely before anything is stored, with the
//! same import and options as `kftune validate`, so a rejected trial (422) lists the same
//! problems and leaves nothing behind. Uploaded part names are only keys of an in-memory
//! map the manifest's file names are looked up in; they never become paths on disk.

use std::collections::BTreeMap;

use axum::Json;
use axum::body::Bytes;
use axum::extract::{FromRequest, Multipart, Path, Request, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use optimizer::trial::Trial;
use optimizer::trial::import::{ImportOptions, UploadedFiles, import_document, import_with, parse_manifest_text};
use optimizer::trial::manifest::TrialDocument;
use optimizer::trial::problems::{InvalidTrial, Problems};
use serde_json::{Value, json};

use super::{body_error, media_type, parse_id};
use crate::error::{ApiError, ErrorBody};
use crate::server::AppState;
use crate::store::{DeleteTrialOutcome, NewTrial, TrialRecord};

/// The multipart part that holds the manifest.
pub const MANIFEST_PART: &str = "manifest";

/// Import a trial from uploaded files (the manifest's own file name tells TOML from JSON).
pub fn import_uploaded(
    manifest_name: &str,
    manifest_text: &str,
    files: &BTreeMap<String, Vec<u8>>,
) -> Result<Trial, InvalidTrial> {
    let manifest = parse_manifest_text(manifest_name, manifest_text)?;
    import_with(manifest_name, manifest, &UploadedFiles { files }, &ImportOptions::default())
}

/// The listing summary of a trial.
pub fn summary(trial: &Trial) -> Value {
    json!({
        "name": trial.name,
        "samples": trial.len(),
        "sample_rate_hz": trial.sample_rate_hz,
        "duration_s": trial.duration_s(),
        "imu_format": trial.imu_format,
        "segments": trial.segments.iter().map(|s| s.name.as_str()).collect::<Vec<_>>(),
        "joints": trial.joints.iter().map(|j| j.name.as_str()).collect::<Vec<_>>(),
        "calibrations": trial.calibration_names().iter().map(|c| {
            let protocol = trial.calibration(c).map(|x| x.file.protocol.clone()).unwrap_or_else(|| "as-recorded".into());
            json!({"name": c, "protocol": protocol})
        }).collect::<Vec<_>>(),
        "has_truth": trial.segments.iter().all(|s| s.truth_deg.is_some()),
        "metadata": trial.metadata,
    })
}

/// The row to store for a validated trial: the `Trial` itself, serialised (it reads back
/// to the identical value), and its summary.
pub fn new_trial(trial: &Trial, source: &str) -> Result<NewTrial, serde_json::Error> {
    Ok(NewTrial {
        name: trial.name.clone(),
        source: source.into(),
        summary: summary(trial),
        trial_json: serde_json::to_string(trial)?,
    })
}

fn one_problem(file: &str, message: String) -> ApiError {
    let mut p = Problems::new();
    p.file(file, message);
    ApiError::invalid_trial(&InvalidTrial { problems: p.into_vec() })
}

/// The manifest's name for import: the uploaded file name's last component when it says
/// `.toml` or `.json`, else guessed from the content.
fn manifest_name(file_name: Option<&str>, text: &str) -> &'static str {
    let base = file_name.map(|f| f.rsplit(['/', '\\']).next().unwrap_or(f).to_ascii_lowercase());
    match base.as_deref() {
        Some(b) if b.ends_with(".json") => "trial.json",
        Some(b) if b.ends_with(".toml") => "trial.toml",
        _ if text.trim_start().starts_with('{') => "trial.json",
        _ => "trial.toml",
    }
}

/// The part name a client sent in RFC 5987 form (`name*=utf-8''calibrations%2Fcal1.json`;
/// reqwest does this for names with `/`), which the multipart parser does not read itself.
fn extended_name(headers: &axum::http::HeaderMap) -> Option<String> {
    let disposition = headers.get(header::CONTENT_DISPOSITION)?.to_str().ok()?;
    let value = disposition.split(';').map(str::trim).find_map(|p| p.strip_prefix("name*="))?;
    let encoded = value.trim_matches('"');
    let encoded = match encoded.find("''") {
        Some(i) => &encoded[i + 2..],
        None => encoded,
    };
    percent_decode(encoded)
}

fn percent_decode(s: &str) -> Option<String> {
    let bytes = s.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'%' {
            let hex = std::str::from_utf8(bytes.get(i + 1..i + 3)?).ok()?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(bytes[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

enum Submission {
    Files { manifest_name: &'static str, manifest_text: String, files: BTreeMap<String, Vec<u8>> },
    Document(Box<TrialDocument>),
}

async fn read_multipart(state: &AppState, request: Request) -> Result<Submission, ApiError> {
    let limit = state.config.max_body_bytes;
    let mut multipart =
        Multipart::from_request(request, state).await.map_err(|e| body_error(limit, e.status(), e.body_text()))?;
    let mut manifest: Option<(Option<String>, Vec<u8>)> = None;
    let mut files = BTreeMap::new();
    loop {
        let field = match multipart.next_field().await {
            Ok(Some(f)) => f,
            Ok(None) => break,
            Err(e) => return Err(body_error(limit, e.status(), e.body_text())),
        };
        let name = match field.name() {
            Some(n) => n.to_string(),
            None => extended_name(field.headers()).unwrap_or_default(),
        };
        let file_name = field.file_name().map(str::to_string);
        let bytes = field.bytes().await.map_err(|e| body_error(limit, e.status(), e.body_text()))?;
        if name.is_empty() {
            return Err(ApiError::BadRequest("every multipart part needs a name".into()));
        }
        if name == MANIFEST_PART {
            if manifest.is_some() {
                return Err(ApiError::BadRequest("the manifest part appears twice".into()));
            }
            manifest = Some((file_name, bytes.to_vec()));
        } else if files.insert(name.clone(), bytes.to_vec()).is_some() {
            return Err(ApiError::BadRequest(format!("the part {name:?} appears twice")));
        }
    }
    let Some((file_name, bytes)) = manifest else {
        return Err(one_problem(
            MANIFEST_PART,
            format!(
                "expected a multipart part named {MANIFEST_PART:?} holding trial.toml or trial.json (parts: {})",
                files.keys().cloned().collect::<Vec<_>>().join(", ")
            ),
        ));
    };
    let Ok(text) = String::from_utf8(bytes) else {
        return Err(one_problem(MANIFEST_PART, "expected UTF-8 text".into()));
    };
    Ok(Submission::Files { manifest_name: manifest_name(file_name.as_deref(), &text), manifest_text: text, files })
}

async fn read_document(state: &AppState, request: Request) -> Result<Submission, ApiError> {
    let limit = state.config.max_body_bytes;
    let bytes = Bytes::from_request(request, state).await.map_err(|e| body_error(limit, e.status(), e.body_text()))?;
    let mut de = serde_json::Deserializer::from_slice(&bytes);
    match serde_path_to_error::deserialize::<_, TrialDocument>(&mut de) {
        Ok(doc) => Ok(Submission::Document(Box::new(doc))),
        Err(e) if e.inner().is_syntax() || e.inner().is_eof() => {
            Err(ApiError::BadRequest(format!("the body is not valid JSON: {}", e.inner())))
        }
        Err(e) => {
            let mut p = Problems::new();
            p.field("request body", &e.path().to_string(), e.inner().to_string());
            Err(ApiError::invalid_trial(&InvalidTrial { problems: p.into_vec() }))
        }
    }
}

/// Submit a trial.
#[utoipa::path(
    post, path = "/api/trials", tag = "trials",
    request_body(
        description = "multipart/form-data: a part named `manifest` (trial.toml or trial.json, the file name tells which) and one part per file the manifest names, named by the path the manifest uses (`imu.csv`, `calibrations/cal1.json`, …). application/json: the document form {manifest, tables: {file: {column: [cells]}}, calibrations: {path: calibration}}.",
        content((Object = "multipart/form-data"), (Object = "application/json")),
    ),
    responses(
        (status = 201, description = "Imported and stored", body = TrialRecord, headers(("Location" = String, description = "The trial's URL"))),
        (status = 400, description = "Malformed body", body = ErrorBody),
        (status = 413, description = "Body over the limit", body = ErrorBody),
        (status = 415, description = "Neither multipart/form-data nor application/json", body = ErrorBody),
        (status = 422, description = "Invalid trial: every problem, as `kftune validate --json` lists them", body = ErrorBody),
    )
)]
pub async fn create(State(state): State<AppState>, request: Request) -> Result<Response, ApiError> {
    let submission = match media_type(&request).as_deref() {
        Some("multipart/form-data") => read_multipart(&state, request).await?,
        Some("application/json") => read_document(&state, request).await?,
        other => {
            return Err(ApiError::UnsupportedMediaType(format!(
                "expected multipart/form-data or application/json, found {}",
                other.unwrap_or("no content type")
            )));
        }
    };
    // Import parses and resamples whole recordings: CPU work, off the async runtime.
    let imported = tokio::task::spawn_blocking(move || match submission {
        Submission::Files { manifest_name, manifest_text, files } => {
            import_uploaded(manifest_name, &manifest_text, &files)
        }
        Submission::Document(doc) => import_document(&doc, &ImportOptions::default()),
    })
    .await
    .map_err(|e| ApiError::Internal(format!("import panicked: {e}")))?;
    let trial = imported.map_err(|invalid| ApiError::invalid_trial(&invalid))?;
    let new = tokio::task::spawn_blocking(move || new_trial(&trial, "upload"))
        .await
        .map_err(|e| ApiError::Internal(format!("serialising the trial panicked: {e}")))?
        .map_err(|e| ApiError::Internal(format!("serialising the trial: {e}")))?;
    let record = state.store.insert_trial(new).await?;
    tracing::info!(trial_id = record.id, name = %record.name, "trial stored");
    let location = format!("/api/trials/{}", record.id);
    Ok((StatusCode::CREATED, [(header::LOCATION, location)], Json(record)).into_response())
}

/// List trials.
#[utoipa::path(get, path = "/api/trials", tag = "trials",
    responses((status = 200, description = "Every stored trial, oldest first", body = Vec<TrialRecord>)))]
pub async fn list(State(state): State<AppState>) -> Result<Json<Vec<TrialRecord>>, ApiError> {
    Ok(Json(state.store.list_trials().await?))
}

/// One trial's summary.
#[utoipa::path(get, path = "/api/trials/{id}", tag = "trials",
    params(("id" = i64, Path, description = "Trial id")),
    responses((status = 200, body = TrialRecord), (status = 404, body = ErrorBody)))]
pub async fn get_one(State(state): State<AppState>, Path(id): Path<String>) -> Result<Json<TrialRecord>, ApiError> {
    let id = parse_id(&id, "trial")?;
    state.store.get_trial(id).await?.map(Json).ok_or_else(|| ApiError::NotFound(format!("no trial {id}")))
}

/// Delete a trial. A trial that a study uses is kept (409): the study's results refer to it.
#[utoipa::path(delete, path = "/api/trials/{id}", tag = "trials",
    params(("id" = i64, Path, description = "Trial id")),
    responses((status = 204, description = "Deleted"), (status = 404, body = ErrorBody),
        (status = 409, description = "Used by a study", body = ErrorBody)))]
pub async fn delete(State(state): State<AppState>, Path(id): Path<String>) -> Result<StatusCode, ApiError> {
    let id = parse_id(&id, "trial")?;
    match state.store.delete_trial(id).await? {
        DeleteTrialOutcome::Deleted => Ok(StatusCode::NO_CONTENT),
        DeleteTrialOutcome::NotFound => Err(ApiError::NotFound(format!("no trial {id}"))),
        DeleteTrialOutcome::InUse(studies) => Err(ApiError::Conflict(format!(
            "trial {id} is used by study {}; studies keep their trials",
            studies.iter().map(|s| s.to_string()).collect::<Vec<_>>().join(", ")
        ))),
    }
}
