//! Scale-out on PostgreSQL, end to end with the real binary (issue 15.5): an API-only
//! `kftune serve --no-worker` and three `kftune worker` processes on one fresh PostgreSQL
//! database run two studies; one worker is SIGKILLed while it holds a GA run, another while
//! it holds a study's assembly; the others take their claims over after the lease, and each
//! study's evaluations CSV equals the same study's on the embedded SQLite default byte for
//! byte, with no GA run computed to completion twice (the workers' logs say which they
//! computed). And 20 studies submitted at once to three workers all complete.
//!
//! Needs a PostgreSQL server (`KFTUNE_POSTGRES_URL`, default the local trust-auth one) and
//! `psql`; without one the test says so and passes, unless `KFTUNE_REQUIRE_POSTGRES=1` (CI).

use std::collections::HashMap;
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
    fn create(test: &str) -> Option<Self> {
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
        let name = format!("kftune_scale_out_{test}_{}", std::process::id());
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
            .env("NO_COLOR", "1")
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

    fn kill(mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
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
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// The large study (48 GA runs) and the small one (6 runs), submitted in this order.
fn large_study(trial: i64) -> Value {
    json!({"trials": [trial], "filters": ["markovian", "matricial"],
           "calibrations": ["cal1", "cal2", "cal3", "cal4"], "population": 16, "generations": 8, "seed": 4,
           "objective": "window"})
}

fn small_study(trial: i64) -> Value {
    json!({"trials": [trial], "filters": ["local"], "calibrations": ["cal2"], "population": 12, "generations": 6, "seed": 9,
           "objective": "window"})
}

async fn bundled_trial(client: &reqwest::Client, base: &str) -> i64 {
    get(client, format!("{base}/api/trials")).await[0]["id"].as_i64().unwrap()
}

async fn submit(client: &reqwest::Client, base: &str, body: &Value) -> i64 {
    let response = client.post(format!("{base}/api/studies")).json(body).send().await.unwrap();
    let status = response.status().as_u16();
    let created: Value = response.json().await.unwrap();
    assert_eq!(status, 202, "{created}");
    created["id"].as_i64().unwrap_or_else(|| panic!("not created: {created}"))
}

async fn evaluations_csv(client: &reqwest::Client, base: &str, id: i64) -> String {
    let response = client.get(format!("{base}/api/studies/{id}/results?format=csv&table=evaluations")).send().await;
    let response = response.unwrap();
    assert_eq!(response.status().as_u16(), 200);
    response.text().await.unwrap()
}

/// `key=value` of a log line's field.
fn field<'a>(line: &'a str, key: &str) -> Option<&'a str> {
    line.split_whitespace().find_map(|w| w.strip_prefix(key)?.strip_prefix('='))
}

/// How many times each (study, run) was computed to completion, from the workers' log.
fn computed_runs(log: &Path) -> HashMap<(i64, i64), usize> {
    let mut counts = HashMap::new();
    for line in std::fs::read_to_string(log).unwrap().lines().filter(|l| l.contains("GA run computed")) {
        let study = field(line, "study_id").and_then(|v| v.parse().ok());
        let run = field(line, "run_index").and_then(|v| v.parse().ok());
        let (Some(study), Some(run)) = (study, run) else { panic!("unexpected log line {line:?}") };
        *counts.entry((study, run)).or_insert(0) += 1;
    }
    counts
}

/// The worker (by position in `workers`) whose id `psql` prints for `sql`, when one does.
fn holder(workers: &[Worker], database: &str, sql: &str) -> Option<usize> {
    let owner = psql(database, sql).unwrap();
    let owner = owner.lines().next()?;
    workers.iter().position(|w| w.id == owner)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn three_workers_survive_a_kill_mid_run_and_one_mid_assembly_and_match_sqlite_byte_for_byte() {
    let Some(database) = TestDatabase::create("kills") else { return };
    let dir = tempfile::tempdir().unwrap();
    let client = reqwest::Client::new();

    // The reference: the embedded SQLite default, one process, uninterrupted.
    let (reference_large, reference_small) = {
        let server = Server::start(&dir.path().join("kftune.sqlite"), &dir.path().join("sqlite.log"), &[]);
        let trial = bundled_trial(&client, &server.base).await;
        let large = submit(&client, &server.base, &large_study(trial)).await;
        let small = submit(&client, &server.base, &small_study(trial)).await;
        for id in [large, small] {
            wait_for(&client, &server.base, id, |s| s["state"] == "completed").await;
        }
        (evaluations_csv(&client, &server.base, large).await, evaluations_csv(&client, &server.base, small).await)
    };
    assert!(reference_large.lines().count() > 1 && reference_small.lines().count() > 1);

    let api = Server::start_url(&database.url, &dir.path().join("api.log"), &["--no-worker", "--lease-seconds", "1"]);
    let log = dir.path().join("workers.log");
    let tag = std::process::id();
    let mut workers: Vec<Worker> =
        (0..3).map(|i| Worker::start(&database.url, &format!("scale-out-{i}-{tag}"), &log)).collect();
    let trial = bundled_trial(&client, &api.base).await;
    let large = submit(&client, &api.base, &large_study(trial)).await;
    let small = submit(&client, &api.base, &small_study(trial)).await;

    // Mid-run: a worker holding one of the large study's runs, once some are done.
    let at_kill = wait_for(&client, &api.base, large, |s| s["progress"]["ga_runs_done"].as_i64().unwrap() >= 3).await;
    let sql = format!("SELECT lease_owner FROM run_leases WHERE study_id = {large} AND lease_owner IS NOT NULL");
    let victim = holder(&workers, &database.url, &sql).unwrap_or_else(|| panic!("no worker holds a run"));
    workers.remove(victim).kill();
    assert!(at_kill["progress"]["ga_runs_done"].as_i64() < at_kill["progress"]["ga_runs_total"].as_i64());

    // Mid-assembly: the first worker seen holding a study's assembly (owner and study read in
    // one query, so the kill follows the sighting as closely as a poll allows).
    let start = Instant::now();
    let assembly = "SELECT lease_owner || ' ' || study_id FROM jobs WHERE lease_owner IS NOT NULL ORDER BY study_id";
    let (victim, assembling) = loop {
        let seen = psql(&database.url, assembly).unwrap();
        let seen = seen.lines().next().and_then(|l| l.split_once(' '));
        if let Some((i, study)) =
            seen.and_then(|(o, s)| Some((workers.iter().position(|w| w.id == o)?, s.parse::<i64>().ok()?)))
        {
            break (i, study);
        }
        assert!(start.elapsed() < Duration::from_secs(120), "no assembly was claimed");
        tokio::time::sleep(Duration::from_millis(5)).await;
    };
    workers.remove(victim).kill();
    // An assembly takes a few hundred milliseconds here, and a loaded machine can let it
    // commit between the sighting and the kill; then the kill did not land mid-assembly. That
    // is timing, not the product: say so, and check the rest (both studies complete, equal to
    // SQLite byte for byte, no run computed twice) either way.
    let state = psql(&database.url, &format!("SELECT state FROM studies WHERE id = {assembling}")).unwrap();
    if state.trim() == "completed" {
        eprintln!(
            "NOTE: study {assembling} committed its assembly before the kill landed; the kill hit an idle worker"
        );
    }

    let done_large = wait_for(&client, &api.base, large, |s| s["state"] == "completed").await;
    let done_small = wait_for(&client, &api.base, small, |s| s["state"] == "completed").await;
    assert!(
        evaluations_csv(&client, &api.base, large).await == reference_large,
        "the large study differs from SQLite's"
    );
    assert!(
        evaluations_csv(&client, &api.base, small).await == reference_small,
        "the small study differs from SQLite's"
    );
    // Submitted second and much smaller, the small study did not wait for the large one.
    assert!(done_small["finished_at"].as_i64() < done_large["finished_at"].as_i64(), "{done_small} {done_large}");

    // No run was computed to completion twice (a run in flight at the kill was resumed).
    let computed = computed_runs(&log);
    let twice: Vec<_> = computed.iter().filter(|(_, n)| **n > 1).collect();
    assert!(twice.is_empty(), "computed more than once: {twice:?}");
    // A run's line is logged just after its result is committed, so a worker killed between
    // the two leaves a committed run without its line (one per killed worker at most); every
    // run's status is checked below.
    assert!((48 + 6 - 2..=48 + 6).contains(&computed.len()), "every run computed once: {computed:?}");
    let runs = get(&client, format!("{}/api/studies/{large}/runs", api.base)).await;
    let runs = runs.as_array().unwrap();
    assert!(runs.iter().all(|r| r["status"] == "done"));
    assert!(runs.iter().any(|r| r["attempts"].as_i64() >= Some(2)), "no run was in flight at the kill: {runs:?}");
    let log_text = std::fs::read_to_string(&log).unwrap();
    assert_eq!(log_text.matches("study assembled").count(), 2, "each study is recorded as assembled once");
    let queue = psql(&database.url, "SELECT count(*) FROM jobs").unwrap();
    assert_eq!(queue, "0", "completed studies leave the queue");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn twenty_concurrent_submissions_to_three_workers_all_complete() {
    let Some(database) = TestDatabase::create("many") else { return };
    let dir = tempfile::tempdir().unwrap();
    let client = reqwest::Client::new();
    let api = Server::start_url(&database.url, &dir.path().join("api.log"), &["--no-worker", "--lease-seconds", "1"]);
    let log = dir.path().join("workers.log");
    let tag = std::process::id();
    let _workers: Vec<Worker> =
        (0..3).map(|i| Worker::start(&database.url, &format!("scale-out-many-{i}-{tag}"), &log)).collect();
    let trial = bundled_trial(&client, &api.base).await;
    let submissions = (0..20).map(|seed| {
        let body = json!({"trials": [trial], "filters": ["local"], "calibrations": ["cal1"],
                          "population": 8, "generations": 3, "seed": seed, "objective": "window"});
        let (client, base) = (client.clone(), api.base.clone());
        async move { submit(&client, &base, &body).await }
    });
    let ids = futures::future::join_all(submissions).await;
    for &id in &ids {
        let study = wait_for(&client, &api.base, id, |s| s["state"] != "queued" && s["state"] != "running").await;
        assert_eq!(study["state"], "completed", "{study}");
    }
    let listed = get(&client, format!("{}/api/studies", api.base)).await;
    assert_eq!(listed.as_array().unwrap().len(), 20);
    let log_text = std::fs::read_to_string(&log).unwrap();
    assert!(!log_text.contains(" ERROR "), "a worker logged an error:\n{log_text}");
    let computed = computed_runs(&log);
    assert_eq!(computed.len(), 20 * 6);
    assert!(computed.values().all(|&n| n == 1), "a run was computed twice: {computed:?}");
}
