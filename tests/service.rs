//! `kftune serve` as a process: the numbers of a study by API equal `kftune tune --json`'s,
//! and a server killed with SIGKILL in the middle of a study, started again on the same
//! database, finishes it with exactly those numbers, recomputing no finished GA run.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use futures::StreamExt;
use serde_json::{Value, json};

mod common;
use common::Server;

fn kftune() -> Command {
    Command::new(env!("CARGO_BIN_EXE_kftune"))
}

fn bundled() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/bundled-walk")
}

/// Follow a study's events until `stop` is true or the stream ends; returns the last event.
async fn follow(base: &str, id: i64, mut stop: impl FnMut(&Value) -> bool) -> (String, Value) {
    let response = reqwest::get(format!("{base}/api/studies/{id}/events")).await.unwrap();
    assert_eq!(response.status().as_u16(), 200);
    let mut stream = response.bytes_stream();
    let mut buffer = String::new();
    let mut last = (String::new(), Value::Null);
    while let Some(chunk) = stream.next().await {
        buffer.push_str(&String::from_utf8_lossy(&chunk.unwrap()));
        while let Some(end) = buffer.find("\n\n") {
            let block: String = buffer.drain(..end + 2).collect();
            let name = block.lines().find_map(|l| l.strip_prefix("event:")).map(|s| s.trim().to_string());
            let data = block.lines().find_map(|l| l.strip_prefix("data:"));
            if let (Some(name), Some(data)) = (name, data) {
                last = (name, serde_json::from_str(data.trim()).unwrap());
                if stop(&last.1) {
                    return last;
                }
            }
        }
    }
    last
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_study_survives_sigkill_and_matches_the_cli() {
    let dir = tempfile::tempdir().unwrap();
    // The reference: the CLI, uninterrupted.
    let reference_path = dir.path().join("reference.json");
    let status = kftune()
        .arg("tune")
        .arg(bundled())
        .args(["--filters", "markovian,matricial", "--calibrations", "cal1,cal2,cal3,cal4"])
        .args(["--population", "16", "--generations", "8", "--seed", "4", "--objective", "window", "--json"])
        .arg(&reference_path)
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    let reference: Value = serde_json::from_slice(&std::fs::read(&reference_path).unwrap()).unwrap();

    let database = dir.path().join("kftune.sqlite");
    let log = dir.path().join("serve.log");
    let server = Server::start(&database, &log, &["--lease-seconds", "1"]);
    let client = reqwest::Client::new();
    let trials: Value = client.get(format!("{}/api/trials", server.base)).send().await.unwrap().json().await.unwrap();
    assert_eq!(trials[0]["source"], "bundled", "the bundled trial is loaded on first start");
    let trial = trials[0]["id"].as_i64().unwrap();
    let body = json!({"trials": [trial], "filters": ["markovian", "matricial"],
                      "calibrations": ["cal1", "cal2", "cal3", "cal4"], "population": 16, "generations": 8, "seed": 4,
                      "objective": "window"});
    let created: Value =
        client.post(format!("{}/api/studies", server.base)).json(&body).send().await.unwrap().json().await.unwrap();
    let id = created["id"].as_i64().unwrap();
    let total = created["study"]["progress"]["ga_runs_total"].as_i64().unwrap();
    assert_eq!(total, 48);

    // Kill it once a few GA runs are done.
    let (_, at_kill) = follow(&server.base, id, |d| d["progress"]["ga_runs_done"].as_i64().unwrap() >= 3).await;
    server.kill();
    let done_at_kill = at_kill["progress"]["ga_runs_done"].as_i64().unwrap();
    assert!((3..total).contains(&done_at_kill), "{at_kill}");

    // Start again on the same database: the lease expires, the study resumes and completes.
    let server = Server::start(&database, &log, &["--lease-seconds", "1"]);
    let (state, _) = follow(&server.base, id, |_| false).await;
    assert_eq!(state, "completed");
    let result: Value =
        client.get(format!("{}/api/studies/{id}/result", server.base)).send().await.unwrap().json().await.unwrap();
    assert_eq!(result, reference, "the resumed study's result differs from the uninterrupted CLI run");
    let runs: Value =
        client.get(format!("{}/api/studies/{id}/runs", server.base)).send().await.unwrap().json().await.unwrap();
    let runs = runs.as_array().unwrap();
    assert!(runs.iter().all(|r| r["status"] == "done"));
    let computed_once = runs.iter().filter(|r| r["attempts"] == 1).count() as i64;
    assert!(computed_once >= done_at_kill, "finished runs were recomputed: {runs:?}");
    assert!(runs.iter().any(|r| r["attempts"] == 2), "no run was in flight at the kill: {runs:?}");
    // The bundled trial is not loaded a second time.
    let trials: Value = client.get(format!("{}/api/trials", server.base)).send().await.unwrap().json().await.unwrap();
    assert_eq!(trials.as_array().unwrap().len(), 1);
}

#[test]
fn serve_refuses_a_public_address_without_a_token() {
    let dir = tempfile::tempdir().unwrap();
    let output = kftune()
        .args(["serve", "--bind", "0.0.0.0:0", "--no-bundled", "--database"])
        .arg(format!("sqlite://{}", dir.path().join("db.sqlite").display()))
        .env_remove("KFTUNE_API_TOKEN")
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("without an API token"), "{stderr}");
}

#[test]
fn serve_refuses_a_zero_body_limit_and_names_a_database_it_cannot_open_once() {
    let dir = tempfile::tempdir().unwrap();
    let memory = ["--database", "sqlite::memory:", "--bind", "127.0.0.1:0", "--no-bundled"];
    let stderr = refused(kftune().args(["serve", "--max-body-mb", "0"]).args(memory));
    assert!(stderr.contains("--max-body-mb"), "{stderr}");

    let url = format!("sqlite://{}/missing/kftune.sqlite", dir.path().display());
    let stderr = refused(kftune().args(["serve", "--no-bundled", "--bind", "127.0.0.1:0", "--database", &url]));
    assert_eq!(stderr.matches(&*url).count(), 1, "{stderr}");
    assert_eq!(stderr.matches("unable to open database file").count(), 1, "{stderr}");
}

/// Run `command`, which must exit unsuccessfully (a server that started is killed after
/// 60 s and fails the test); its stderr.
fn refused(command: &mut Command) -> String {
    let mut child = command.stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap();
    for _ in 0..600 {
        if let Some(status) = child.try_wait().unwrap() {
            assert!(!status.success());
            let mut stderr = String::new();
            std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
            return stderr;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    child.kill().unwrap();
    panic!("the server started instead of refusing");
}
