//! The OpenAPI document validated by an independent implementation: the Python
//! `openapi-spec-validator` (installed into `.ci/venv` by `.ci/run`). Without Python or the
//! package the test says so and passes; under `KFTUNE_REQUIRE_PYTHON=1` (CI) it fails instead.

use std::path::PathBuf;
use std::process::Command;

/// The interpreter that has `openapi_spec_validator`: `KFTUNE_PYTHON`, else the CI venv,
/// else `python3` on the PATH. `None` (with the reason) when none has it.
fn python_with_validator() -> Result<PathBuf, String> {
    let venv = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.ci/venv/bin/python");
    let candidates: Vec<PathBuf> = match std::env::var_os("KFTUNE_PYTHON") {
        Some(p) => vec![PathBuf::from(p)],
        None => vec![venv, PathBuf::from("python3")],
    };
    for python in &candidates {
        let found = Command::new(python)
            .args(["-c", "import openapi_spec_validator"])
            .output()
            .is_ok_and(|o| o.status.success());
        if found {
            return Ok(python.clone());
        }
    }
    Err(format!("no Python with openapi-spec-validator among {candidates:?} (bash .ci/run installs it into .ci/venv)"))
}

#[test]
fn the_openapi_document_passes_openapi_spec_validator() {
    let python = match python_with_validator() {
        Ok(p) => p,
        Err(why) if std::env::var("KFTUNE_REQUIRE_PYTHON").as_deref() != Ok("1") => {
            eprintln!("skipped: {why}");
            return;
        }
        Err(why) => panic!("KFTUNE_REQUIRE_PYTHON=1 but {why}"),
    };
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
