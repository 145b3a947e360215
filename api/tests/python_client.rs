//! The Python client of docs/python.md, run as its script against a test server with the
//! bundled trial: it starts a study, waits, and checks its CSV tables against the JSON.

mod common;

use common::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_documented_python_client_runs_a_study_and_reads_its_tables() {
    let Some(python) = python_with(&["pandas"]) else { return };
    let app = spawn_app().await;
    app.submit_bundled().await;
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/python/kftune_client.py");
    let base = app.url("");
    // Blocking, off the runtime's workers: the server answers the script on them.
    let out = tokio::task::spawn_blocking(move || std::process::Command::new(&python).arg(&script).arg(&base).output())
        .await
        .unwrap()
        .expect("python runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the client failed:\n{stdout}\n{stderr}");
    // Its table: one line per filter × calibration, with the mean RMSE.
    assert!(stdout.lines().any(|l| l.starts_with("local") && l.contains("cal1")), "{stdout}");
    assert!(stdout.contains("tuned values"), "{stdout}");
    app.shutdown().await;
}
