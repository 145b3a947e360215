//! Trials: import a submission (the same import and options as `kftune validate`), store
//! it, list, get and delete. A submission is imported and validated completely before
//! anything is stored, so a rejected trial (422) leaves nothing behind.

use std::collections::BTreeMap;

use optimizer::trial::Trial;
use optimizer::trial::import::{ImportOptions, UploadedFiles, import_document, import_with, parse_manifest_text};
use optimizer::trial::manifest::TrialDocument;
use optimizer::trial::problems::InvalidTrial;
use serde_json::{Value, json};

use crate::error::ApiError;
use crate::server::AppState;
use crate::store::{DeleteTrialOutcome, NewTrial, TrialRecord};

/// A trial as submitted: uploaded files (manifest and the files it names), or the JSON
/// document form.
pub(crate) enum Submission {
    Files { manifest_name: &'static str, manifest_text: String, files: BTreeMap<String, Vec<u8>> },
    Document(Box<TrialDocument>),
}

/// Import a trial from uploaded files (the manifest's own file name tells TOML from JSON).
pub(crate) fn import_uploaded(
    manifest_name: &str,
    manifest_text: &str,
    files: &BTreeMap<String, Vec<u8>>,
) -> Result<Trial, InvalidTrial> {
    let manifest = parse_manifest_text(manifest_name, manifest_text)?;
    import_with(manifest_name, manifest, &UploadedFiles { files }, &ImportOptions::default())
}

/// The listing summary of a trial.
pub(crate) fn summary(trial: &Trial) -> Value {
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
pub(crate) fn new_trial(trial: &Trial, source: &str) -> Result<NewTrial, serde_json::Error> {
    Ok(NewTrial {
        name: trial.name.clone(),
        source: source.into(),
        summary: summary(trial),
        trial_json: serde_json::to_string(trial)?,
    })
}

/// Import `submission` and store it; the stored record.
pub(crate) async fn create(state: &AppState, submission: Submission) -> Result<TrialRecord, ApiError> {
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
    Ok(with_filter_support(record))
}

/// The record as served: its stored summary plus `filters`, every filter with whether the
/// trial supports it and why not (`optimizer::study::filter_support`). Computed from the
/// summary's segments and joints when read, not stored, so trials stored before a rule
/// changed are judged by today's rules.
fn with_filter_support(mut record: TrialRecord) -> TrialRecord {
    let count = |key: &str| record.summary[key].as_array().map_or(0, Vec::len);
    let filters: Vec<Value> = optimizer::study::filter_support(count("segments"), count("joints"))
        .into_iter()
        .map(|(kind, reason)| json!({"name": kind.name(), "supported": reason.is_none(), "reason": reason}))
        .collect();
    if let Some(summary) = record.summary.as_object_mut() {
        summary.insert("filters".into(), Value::Array(filters));
    }
    record
}

/// Page `page` of the list, oldest first.
pub(crate) async fn list(state: &AppState, page: super::Page) -> Result<super::Paged<TrialRecord>, ApiError> {
    let mut paged = state.store.list_trials(page).await?;
    paged.items = paged.items.into_iter().map(with_filter_support).collect();
    Ok(paged)
}

pub(crate) async fn get(state: &AppState, id: i64) -> Result<TrialRecord, ApiError> {
    let record = state.store.get_trial(id).await?.ok_or_else(|| ApiError::NotFound(format!("no trial {id}")))?;
    Ok(with_filter_support(record))
}

/// Delete a trial no study uses (409 naming the studies that do: their results refer to it).
pub(crate) async fn delete(state: &AppState, id: i64) -> Result<(), ApiError> {
    match state.store.delete_trial(id).await? {
        DeleteTrialOutcome::Deleted => Ok(()),
        DeleteTrialOutcome::NotFound => Err(ApiError::NotFound(format!("no trial {id}"))),
        DeleteTrialOutcome::InUse(studies) => Err(ApiError::Conflict(format!(
            "trial {id} is used by study {}; delete the studies first",
            studies.iter().map(|s| s.to_string()).collect::<Vec<_>>().join(", ")
        ))),
    }
}

/// Read and parse the stored trials `ids`, in order; an id with no trial is a 422 naming
/// its position (`trials[i]`).
pub(crate) async fn load(state: &AppState, ids: &[i64]) -> Result<Vec<Trial>, ApiError> {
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
