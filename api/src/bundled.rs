//! The bundled trial (`datasets/bundled-walk`, SPEC §12), embedded in the binary so the
//! service can load it from any working directory. It is imported like an upload — the
//! same validation, the same `Trial` — and inserted once per database.

use std::collections::BTreeMap;

use crate::store::{Store, StoreResult, TrialRecord};

/// The marker in `meta` that records the bundled trial was loaded (value: its trial id).
pub const LOADED_KEY: &str = "bundled_trial_loaded";

/// The manifest's file name (tells import it is TOML).
pub const MANIFEST_NAME: &str = "trial.toml";

/// The manifest text.
pub const MANIFEST: &str = include_str!("../../datasets/bundled-walk/trial.toml");

/// The files the manifest names, by the names it uses.
pub const FILES: [(&str, &[u8]); 8] = [
    ("imu.csv", include_bytes!("../../datasets/bundled-walk/imu.csv")),
    ("joints.csv", include_bytes!("../../datasets/bundled-walk/joints.csv")),
    ("reference.csv", include_bytes!("../../datasets/bundled-walk/reference.csv")),
    ("truth.csv", include_bytes!("../../datasets/bundled-walk/truth.csv")),
    ("calibrations/cal1.json", include_bytes!("../../datasets/bundled-walk/calibrations/cal1.json")),
    ("calibrations/cal2.json", include_bytes!("../../datasets/bundled-walk/calibrations/cal2.json")),
    ("calibrations/cal3.json", include_bytes!("../../datasets/bundled-walk/calibrations/cal3.json")),
    ("calibrations/cal4.json", include_bytes!("../../datasets/bundled-walk/calibrations/cal4.json")),
];

/// The uploaded-files map of the bundled trial.
pub fn files() -> BTreeMap<String, Vec<u8>> {
    FILES.iter().map(|(name, bytes)| (name.to_string(), bytes.to_vec())).collect()
}

/// The bundled trial, imported from the embedded files like an upload.
pub fn trial() -> optimizer::trial::Trial {
    crate::service::trials::import_uploaded(MANIFEST_NAME, MANIFEST, &files())
        .expect("the bundled trial is valid (checked by the test suite)")
}

/// Insert the bundled trial unless this database already had it (even if since deleted).
/// Returns the new record when it was inserted now.
pub async fn load_once(store: &dyn Store) -> StoreResult<Option<TrialRecord>> {
    // Import parses and resamples the whole recording: CPU work, off the async runtime.
    let new = tokio::task::spawn_blocking(|| crate::service::trials::new_trial(&trial(), "bundled"))
        .await
        .map_err(|e| crate::store::StoreError::Corrupt(format!("importing the bundled trial panicked: {e}")))?
        .map_err(|e| crate::store::StoreError::Corrupt(format!("serialising the bundled trial: {e}")))?;
    store.insert_trial_once(LOADED_KEY, new).await
}
