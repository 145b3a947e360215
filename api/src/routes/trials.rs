//! `/api/trials`: submit (multipart manifest + files, or the JSON document form), list, get,
//! delete. The handlers read the request and render the answer; what a submission does
//! (import, validation, storage) is [`crate::service::trials`]. Uploaded part names are
//! only keys of an in-memory map the manifest's file names are looked up in; they never
//! become paths on disk.

use std::collections::BTreeMap;
use std::sync::Arc;

use axum::Json;
use axum::body::Bytes;
use axum::extract::{FromRequest, Multipart, Path, Request, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use futures::StreamExt;
use optimizer::trial::manifest::TrialDocument;
use optimizer::trial::problems::{InvalidTrial, Problems};

use super::{body_error, media_type, parse_id};
use crate::error::{ApiError, ErrorBody};
use crate::server::AppState;
use crate::service::trials::{self, Submission};
use crate::store::TrialRecord;

/// The multipart part that holds the manifest.
pub const MANIFEST_PART: &str = "manifest";

/// The `Retry-After` of an upload refused because the upload slots are taken, seconds.
const UPLOAD_RETRY_AFTER_S: u64 = 5;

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
            manifest = Some((file_name, Vec::from(bytes)));
        } else if files.insert(name.clone(), Vec::from(bytes)).is_some() {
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
        (status = 503, description = "The upload slots are taken; retry after `Retry-After` seconds", body = ErrorBody),
        (status = 422, description = "Invalid trial: every problem, as `kftune validate --json` lists them", body = ErrorBody),
    )
)]
pub async fn create(State(state): State<AppState>, request: Request) -> Result<Response, ApiError> {
    // Held until the trial is stored: an upload's body, its parsed files and the import's
    // arrays together take several times the body's size, so uploads in flight are bounded.
    let Ok(_slot) = Arc::clone(&state.uploads).try_acquire_owned() else {
        // Read the body to its end (discarding it, at most the body limit) before answering:
        // a client still sending would otherwise see the connection reset, not the 503.
        let mut body = request.into_body().into_data_stream();
        while let Some(Ok(_)) = body.next().await {}
        return Err(ApiError::Busy {
            message: format!(
                "{} trial uploads are being processed; retry in {UPLOAD_RETRY_AFTER_S} s",
                state.config.max_uploads
            ),
            retry_after_s: UPLOAD_RETRY_AFTER_S,
        });
    };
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
    let record = trials::create(&state, submission).await?;
    let location = format!("/api/trials/{}", record.id);
    Ok((StatusCode::CREATED, [(header::LOCATION, location)], Json(record)).into_response())
}

/// List trials, oldest first, a page at a time.
#[utoipa::path(get, path = "/api/trials", tag = "trials",
    params(super::PageQuery),
    responses((status = 200, description = "This page of the stored trials, oldest first", body = Vec<TrialRecord>,
            headers(("X-Total-Count" = usize, description = "How many trials there are"))),
        (status = 400, description = "limit or offset out of bounds", body = crate::error::ErrorBody)))]
pub async fn list(
    State(state): State<AppState>,
    query: Result<axum::extract::Query<super::PageQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Response, ApiError> {
    let q = super::list_query(query)?;
    Ok(super::paged(trials::list(&state, super::page(q.limit, q.offset)?).await?))
}

/// One trial's summary.
#[utoipa::path(get, path = "/api/trials/{id}", tag = "trials",
    params(("id" = i64, Path, description = "Trial id")),
    responses((status = 200, body = TrialRecord), (status = 404, body = ErrorBody)))]
pub async fn get_one(State(state): State<AppState>, Path(id): Path<String>) -> Result<Json<TrialRecord>, ApiError> {
    Ok(Json(trials::get(&state, parse_id(&id, "trial")?).await?))
}

/// Delete a trial. A trial that a study uses is kept (409): the study's results refer to it.
#[utoipa::path(delete, path = "/api/trials/{id}", tag = "trials",
    params(("id" = i64, Path, description = "Trial id")),
    responses((status = 204, description = "Deleted"), (status = 404, body = ErrorBody),
        (status = 409, description = "Used by a study", body = ErrorBody)))]
pub async fn delete(State(state): State<AppState>, Path(id): Path<String>) -> Result<StatusCode, ApiError> {
    trials::delete(&state, parse_id(&id, "trial")?).await?;
    Ok(StatusCode::NO_CONTENT)
}
