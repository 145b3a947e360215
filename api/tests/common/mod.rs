//! Test harness: the real service on port 0 with its own temporary database, a reqwest
//! client, the bundled trial as multipart, an SSE follower, and the in-process CLI path
//! (`Study::run_all`) to compare numbers with.
#![allow(dead_code)]

pub mod postgres;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use api::ServerConfig;
use api::jobs::JobTiming;
use futures::StreamExt;
use optimizer::filters::FilterKind;
use optimizer::ga::{Cancellation, GaConfig};
use optimizer::study::{Study, StudyConfig};
use optimizer::trial::import::{ImportOptions, import_dir};
use serde_json::Value;

/// The bundled trial directory.
pub fn bundled_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets/bundled-walk")
}

/// The files of a trial directory, by the relative names its manifest uses.
pub fn trial_files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(root, &path, out);
            } else {
                let name = path.strip_prefix(root).unwrap().to_string_lossy().replace('\\', "/");
                out.insert(name, std::fs::read(&path).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

/// A multipart form: the manifest as the `manifest` part, every other file as a part named
/// by its relative path.
pub fn trial_form(files: &BTreeMap<String, Vec<u8>>) -> reqwest::multipart::Form {
    let mut form = reqwest::multipart::Form::new();
    for (name, bytes) in files {
        let part = reqwest::multipart::Part::bytes(bytes.clone()).file_name(name.clone());
        form = if name == "trial.toml" || name == "trial.json" {
            form.part("manifest", part)
        } else {
            form.part(name.clone(), part)
        };
    }
    form
}

pub struct TestApp {
    pub base: String,
    pub client: reqwest::Client,
    pub handle: Option<api::ServerHandle>,
    pub database_url: String,
    pub dir: tempfile::TempDir,
}

/// The test defaults: a file database in a fresh temporary directory, loopback port 0,
/// two GA threads, no bundled trial (tests submit it themselves), short leases.
pub fn test_config(dir: &Path) -> ServerConfig {
    let mut config = ServerConfig::new(format!("sqlite://{}", dir.join("kftune.sqlite").display()));
    config.bind = "127.0.0.1:0".parse().unwrap();
    config.workers = 2;
    config.load_bundled = false;
    config.timing = JobTiming::with_lease(Duration::from_secs(2));
    config
}

pub async fn spawn_app() -> TestApp {
    spawn_app_with(|_| {}).await
}

pub async fn spawn_app_with(adjust: impl FnOnce(&mut ServerConfig)) -> TestApp {
    let dir = tempfile::tempdir().unwrap();
    let mut config = test_config(dir.path());
    adjust(&mut config);
    start_on(dir, config).await
}

/// Start (again) on an existing directory and configuration.
pub async fn start_on(dir: tempfile::TempDir, config: ServerConfig) -> TestApp {
    let database_url = config.database_url.clone();
    let handle = api::start(config).await.expect("the service starts");
    TestApp {
        base: format!("http://{}", handle.addr),
        client: reqwest::Client::new(),
        handle: Some(handle),
        database_url,
        dir,
    }
}

impl TestApp {
    pub fn url(&self, path: &str) -> String {
        format!("{}{}", self.base, path)
    }

    pub async fn get_json(&self, path: &str) -> (u16, Value) {
        let r = self.client.get(self.url(path)).send().await.unwrap();
        let status = r.status().as_u16();
        (status, r.json().await.unwrap())
    }

    pub async fn post_json(&self, path: &str, body: &Value) -> (u16, Value) {
        let r = self.client.post(self.url(path)).json(body).send().await.unwrap();
        let status = r.status().as_u16();
        (status, r.json().await.unwrap())
    }

    /// Post the bundled trial by multipart; the response.
    pub async fn post_bundled(&self) -> reqwest::Response {
        self.client
            .post(self.url("/api/trials"))
            .multipart(trial_form(&trial_files(&bundled_dir())))
            .send()
            .await
            .unwrap()
    }

    /// Submit the bundled trial by multipart; returns its id.
    pub async fn submit_bundled(&self) -> i64 {
        let r = self.post_bundled().await;
        let status = r.status().as_u16();
        let body: Value = r.json().await.unwrap();
        assert_eq!(status, 201, "{body}");
        body["id"].as_i64().unwrap()
    }

    /// Start a study; returns its id.
    pub async fn start_study(&self, body: &Value) -> i64 {
        let (status, created) = self.post_json("/api/studies", body).await;
        assert_eq!(status, 202, "{created}");
        created["id"].as_i64().unwrap()
    }

    /// Follow a study's SSE stream to its end (or until `stop` says so); returns the events.
    pub async fn follow(&self, id: i64, stop: impl FnMut(&str, &Value) -> bool) -> Vec<(String, Value)> {
        follow_events(&self.client, &self.url(&format!("/api/studies/{id}/events")), stop).await
    }

    /// Follow the study to its end and return its final state.
    pub async fn wait_finished(&self, id: i64) -> String {
        let events = self.follow(id, |_, _| false).await;
        events.last().map(|(name, _)| name.clone()).unwrap_or_default()
    }

    pub async fn shutdown(mut self) -> (tempfile::TempDir, String) {
        if let Some(h) = self.handle.take() {
            h.shutdown().await.unwrap();
        }
        (self.dir, self.database_url)
    }
}

/// One server-sent event: its id (if it has one), name (`message` when unnamed) and data.
#[derive(Clone, Debug)]
pub struct SseEvent {
    pub id: Option<String>,
    pub name: String,
    pub data: Value,
}

/// The events of an SSE response, until the stream ends or `stop(event)` is true (the
/// event that stopped it included). Blocks without data (keep-alive comments) are skipped.
pub async fn read_events(response: reqwest::Response, mut stop: impl FnMut(&SseEvent) -> bool) -> Vec<SseEvent> {
    let mut stream = response.bytes_stream();
    let mut buffer = String::new();
    let mut events = Vec::new();
    while let Some(chunk) = stream.next().await {
        buffer.push_str(&String::from_utf8_lossy(&chunk.unwrap()));
        while let Some(end) = buffer.find("\n\n") {
            let block: String = buffer.drain(..end + 2).collect();
            let (mut id, mut name, mut data) = (None, "message".to_string(), String::new());
            for line in block.lines() {
                if let Some(v) = line.strip_prefix("id:") {
                    id = Some(v.trim().to_string());
                } else if let Some(v) = line.strip_prefix("event:") {
                    name = v.trim().to_string();
                } else if let Some(v) = line.strip_prefix("data:") {
                    data.push_str(v.trim());
                }
            }
            if data.is_empty() {
                continue;
            }
            let event = SseEvent { id, name, data: serde_json::from_str(&data).unwrap() };
            let done = stop(&event);
            events.push(event);
            if done {
                return events;
            }
        }
    }
    events
}

/// Read server-sent events from `url` until the stream ends or `stop(event, data)` is true.
pub async fn follow_events(
    client: &reqwest::Client,
    url: &str,
    mut stop: impl FnMut(&str, &Value) -> bool,
) -> Vec<(String, Value)> {
    let response = client.get(url).send().await.unwrap();
    assert_eq!(response.status().as_u16(), 200);
    assert!(response.headers()["content-type"].to_str().unwrap().starts_with("text/event-stream"));
    read_events(response, |e| stop(&e.name, &e.data)).await.into_iter().map(|e| (e.name, e.data)).collect()
}

/// What `kftune tune` computes for the bundled trial and `config`, as JSON.
pub fn cli_result(config: StudyConfig) -> Value {
    let trial = import_dir(&bundled_dir(), &ImportOptions::default()).unwrap();
    let study = Study::new(vec![trial], config).unwrap();
    let result = study.run_all(&|_| {}, &Cancellation::new()).unwrap();
    serde_json::to_value(result).unwrap()
}

/// The configuration `kftune tune --filters … --calibrations … --population … --generations …
/// --seed … --objective window` resolves to (the paper's objective, whose per-window structure
/// the tests count).
pub fn config_for(
    filters: &[FilterKind],
    calibrations: &[&str],
    population: usize,
    generations: usize,
    seed: u64,
) -> StudyConfig {
    StudyConfig {
        filters: filters.to_vec(),
        calibrations: calibrations.iter().map(|c| c.to_string()).collect(),
        seed,
        ga: GaConfig { population, generations, ..GaConfig::default() },
        objective: optimizer::study::Objective::Window,
        ..StudyConfig::default()
    }
}

/// The small study the tests run: its request body and the configuration it resolves to.
pub fn small_study(trial: i64, seed: u64) -> (Value, StudyConfig) {
    let body = serde_json::json!({
        "trials": [trial],
        "filters": ["local", "markovian"],
        "calibrations": ["cal1", "cal3"],
        "population": 12,
        "generations": 4,
        "seed": seed,
        "objective": "window",
    });
    let config = config_for(&[FilterKind::Local, FilterKind::Markovian], &["cal1", "cal3"], 12, 4, seed);
    (body, config)
}

/// Make writes to `tables` fail the way a full disk does: SQLite rolls the whole transaction
/// back by itself (`RAISE(ROLLBACK)`), so the driver's own ROLLBACK then finds none. The
/// fault is on while the table `fault` has a row naming the table.
pub async fn install_write_faults(pool: &sqlx::SqlitePool, tables: &[&str]) {
    sqlx::query("CREATE TABLE IF NOT EXISTS fault (tbl TEXT NOT NULL)").execute(pool).await.unwrap();
    for table in tables {
        for event in ["INSERT", "UPDATE"] {
            let sql = format!(
                "CREATE TRIGGER fault_{table}_{event} BEFORE {event} ON {table} \
                 WHEN EXISTS (SELECT 1 FROM fault WHERE tbl = '{table}') \
                 BEGIN SELECT RAISE(ROLLBACK, 'database or disk is full (simulated)'); END"
            );
            sqlx::query(&sql).execute(pool).await.unwrap();
        }
    }
}

/// A Python interpreter that imports every one of `modules`: `KFTUNE_PYTHON`, else the CI venv
/// (`.ci/venv`, made by `.ci/run`), else `python3`. `None` means skip, with the reason
/// printed — unless `KFTUNE_REQUIRE_PYTHON=1` (CI), which panics instead.
pub fn python_with(modules: &[&str]) -> Option<PathBuf> {
    let venv = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.ci/venv/bin/python");
    let candidates: Vec<PathBuf> = match std::env::var_os("KFTUNE_PYTHON") {
        Some(p) => vec![PathBuf::from(p)],
        None => vec![venv, PathBuf::from("python3")],
    };
    let import = format!("import {}", modules.join(", "));
    for python in &candidates {
        let ok = std::process::Command::new(python).args(["-c", &import]).output().is_ok_and(|o| o.status.success());
        if ok {
            return Some(python.clone());
        }
    }
    let why = format!("no Python that can `{import}` among {candidates:?} (bash .ci/run installs one into .ci/venv)");
    if std::env::var("KFTUNE_REQUIRE_PYTHON").as_deref() == Ok("1") {
        panic!("KFTUNE_REQUIRE_PYTHON=1 but {why}");
    }
    eprintln!("skipped: {why}");
    None
}
