//! The OpenAPI document validated by an independent implementation: the Python
//! `openapi-spec-validator` (installed into `.ci/venv` by `.ci/run`). Without Python or the
//! package the test says so and passes; under `KFTUNE_REQUIRE_PYTHON=1` (CI) it fails instead.

mod common;

use std::process::Command;

use common::python_with;

#[test]
fn the_openapi_document_passes_openapi_spec_validator() {
    let Some(python) = python_with(&["openapi_spec_validator"]) else { return };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("openapi.json");
    std::fs::write(&path, serde_json::to_vec_pretty(api::routes::openapi::openapi_json()).unwrap()).unwrap();
    let out =
        Command::new(&python).args(["-m", "openapi_spec_validator"]).arg(&path).output().expect("the validator runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "openapi-spec-validator rejects the document:\n{stdout}\n{stderr}");
    assert!(stdout.contains("OK"), "unexpected validator output:\n{stdout}\n{stderr}");
}
