//! Scale-out on PostgreSQL, end to end with the real binary: an API-only
//! `kftune serve --no-worker` and two `kftune worker` processes on one fresh PostgreSQL
//! database run a study; the worker holding it is SIGKILLed mid-study, the other takes it
//! over after the lease, and the evaluations CSV equals the same study's on the embedded
//! SQLite default byte for byte, with no finished GA run computed again.
//!
//! Needs a PostgreSQL server (`KFTUNE_POSTGRES_URL`, default the local trust-auth one) and
//! `psql`; without one the test says so and passes, unless `KFTUNE_REQUIRE_POSTGRES=1` (CI).

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

mod common;
use common::Server;

fn server_url() -> String {
    std::env::var("KFTUNE_POSTGRES_URL").unwrap_or_else(|_| "postgres://postgres@127.0.0.1:5432/postgres".into())
}

/// `psql URL -Atc SQL`: its trimmed output, or its error text.
fn psql(url: &str, sql: &str) -> Result<String, String> {
    let out = Command::new("psql").arg(url).args(["-v", "ON_ERROR_STOP=1", "-Atc", sql]).output();
    match out {
        Ok(o) if o.status.success() => Ok(String::from_utf8_lossy(&o.stdout).trim().to_string()),
        Ok(o) => Err(String::from_utf8_lossy(&o.stderr).trim().to_string()),
        Err(e) => Err(format!("cannot run psql: {e}")),
    }
}

/// A fresh database, dropped (with its connections) when this is.
struct TestDatabase {
    name: String,
    url: String,
}

impl TestDatabase {
    fn create() -> Option<Self> {
        let server = server_url();
        if let Err(why) = psql(&server, "SELECT 1") {
            let required = std::env::var("KFTUNE_REQUIRE_POSTGRES").is_ok_and(|v| v == "1");
            assert!(!required, "PostgreSQL at {server} is required (KFTUNE_REQUIRE_POSTGRES=1) but: {why}");
            // Straight to stderr, past the test harness's capture, so that a passing run shows it.
            use std::io::Write;
            let _ = writeln!(
                std::io::stderr(),
                "SKIPPED scale_out: no PostgreSQL at {server} ({why}); KFTUNE_REQUIRE_POSTGRES=1 fails instead"
            );
            return None;
        }
        let name = format!("kftune_scale_out_{}", std::process::id());
        psql(&server, &format!("DROP DATABASE IF EXISTS {name} WITH (FORCE)")).unwrap();
        psql(&server, &format!("CREATE DATABASE {name}")).unwrap();
        let base = server.rsplit_once('/').map_or(server.as_str(), |(b, _)| b).to_string();
        Some(Self { url: format!("{base}/{name}"), name })
    }
}

impl Drop for TestDatabase {
    fn drop(&mut self) {
        if let Err(e) = psql(&server_url(), &format!("DROP DATABASE IF EXISTS {} WITH (FORCE)", self.name)) {
            eprintln!("could not drop test database {}: {e}", self.name);
        }
    }
}

/// A `kftune worker` process, killed when dropped.
struct Worker {
    child: Child,
    id: String,
}

impl Worker {
    fn start(database: &str, id: &str, log: &Path) -> Self {
        let stderr = std::fs::OpenOptions::new().create(true).append(true).open(log).unwrap();
        let mut child = Command::new(env!("CARGO_BIN_EXE_kftune"))
            .args(["worker", "--threads", "1", "--lease-seconds", "1", "--database", database, "--worker-id", id])
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .expect("kftune worker starts");
        let mut stdout = BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        stdout.read_line(&mut line).unwrap();
        std::thread::spawn(move || std::io::copy(&mut stdout, &mut std::io::sink()));
        let id = line.split_whitespace().nth(2).unwrap_or_default().to_string();
        assert!(line.starts_with("kftune worker ") && !id.is_empty(), "unexpected first line {line:?}");
        Self { child, id }
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

async fn get(client: &reqwest::Client, url: String) -> Value {
    client.get(url).send().await.unwrap().json().await.unwrap()
}

/// Poll the study until `until` holds (bounded: 120 s).
async fn wait_for(client: &reqwest::Client, base: &str, id: i64, until: impl Fn(&Value) -> bool) -> Value {
    let start = Instant::now();
    loop {
        let study = get(client, format!("{base}/api/studies/{id}")).await;
        if until(&study) {
            return study;
        }
        assert!(start.elapsed() < Duration::from_secs(120), "study {id} did not get there: {study}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Submit the study on `base`'s bundled trial; its id.
async fn submit(client: &reqwest::Client, base: &str) -> i64 {
    let trials = get(client, format!("{base}/api/trials")).await;
    let trial = trials[0]["id"].as_i64().unwrap();
    let body = json!({"trials": [trial], "filters": ["markovian", "matricial"],
                      "calibrations": ["cal1", "cal2", "cal3", "cal4"], "population": 16, "generations": 8, "seed": 4,
                      "objective": "window"});
    let created: Value =
        client.post(format!("{base}/api/studies")).json(&body).send().await.unwrap().json().await.unwrap();
    created["id"].as_i64().unwrap_or_else(|| panic!("not created: {created}"))
}

async fn evaluations_csv(client: &reqwest::Client, base: &str, id: i64) -> String {
    let response = client.get(format!("{base}/api/studies/{id}/results?format=csv&table=evaluations")).send().await;
    let response = response.unwrap();
    assert_eq!(response.status().as_u16(), 200);
    response.text().await.unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn workers_on_postgres_survive_a_sigkill_and_match_sqlite_byte_for_byte() {
    let Some(database) = TestDatabase::create() else { return };
    let dir = tempfile::tempdir().unwrap();
    let client = reqwest::Client::new();

    // The reference: the embedded SQLite default, one process, uninterrupted.
    let reference = {
        let server = Server::start(&dir.path().join("kftune.sqlite"), &dir.path().join("sqlite.log"), &[]);
        let id = submit(&client, &server.base).await;
        wait_for(&client, &server.base, id, |s| s["state"] == "completed").await;
        evaluations_csv(&client, &server.base, id).await
    };
    assert!(reference.lines().count() > 1, "{reference}");

    let log = dir.path().join("postgres.log");
    let api = Server::start_url(&database.url, &log, &["--no-worker", "--lease-seconds", "1"]);
    let ids = [format!("scale-out-a-{}", std::process::id()), format!("scale-out-b-{}", std::process::id())];
    let mut workers = vec![Worker::start(&database.url, &ids[0], &log), Worker::start(&database.url, &ids[1], &log)];
    let id = submit(&client, &api.base).await;
    let at_kill = wait_for(&client, &api.base, id, |s| s["progress"]["ga_runs_done"].as_i64().unwrap() >= 3).await;
    let owner = psql(&database.url, &format!("SELECT lease_owner FROM jobs WHERE study_id = {id}")).unwrap();
    let holder = workers.iter().position(|w| w.id == owner).unwrap_or_else(|| panic!("no worker holds it: {owner:?}"));
    let mut killed = workers.remove(holder);
    killed.child.kill().unwrap();
    killed.child.wait().unwrap();
    let done_at_kill = at_kill["progress"]["ga_runs_done"].as_i64().unwrap();
    let total = at_kill["progress"]["ga_runs_total"].as_i64().unwrap();
    assert!(done_at_kill < total, "the study finished before the kill: {at_kill}");

    wait_for(&client, &api.base, id, |s| s["state"] == "completed").await;
    let csv = evaluations_csv(&client, &api.base, id).await;
    assert!(csv == reference, "the evaluations CSV on PostgreSQL differs from SQLite's");
    let runs = get(&client, format!("{}/api/studies/{id}/runs", api.base)).await;
    let runs = runs.as_array().unwrap();
    assert!(runs.iter().all(|r| r["status"] == "done"));
    let computed_once = runs.iter().filter(|r| r["attempts"] == 1).count() as i64;
    assert!(computed_once >= done_at_kill, "finished runs were recomputed: {runs:?}");
    assert!(runs.iter().any(|r| r["attempts"] == 2), "no run was in flight at the kill: {runs:?}");
    let owner_after = psql(&database.url, &format!("SELECT count(*) FROM jobs WHERE study_id = {id}")).unwrap();
    assert_eq!(owner_after, "0", "a completed study leaves the queue");
}
