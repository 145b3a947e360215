//! The dashboard in a real browser: `kftune serve` on a temporary database runs a small
//! study, then `tests/browser/dashboard.mjs` (playwright-core driving Debian's headless
//! Chromium) visits every view, checks the DOM contract against the API's own numbers,
//! starts a study from the form and watches its progress arrive live, and saves one
//! screenshot per view.
//!
//! Needs `node`, `/usr/bin/chromium` and `npm ci --prefix tests/browser`; without them the
//! test says so and passes, unless `KFTUNE_REQUIRE_BROWSER=1` (as `.ci/run` sets), when it
//! fails. `KFTUNE_SCREENSHOTS=docs/dashboard cargo test --test dashboard_browser` keeps the
//! screenshots there (a relative path is taken from the repository root).

use std::io::{BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

mod common;
use common::Server;

const CHROMIUM: &str = "/usr/bin/chromium";

/// The token of the second, token-guarded service.
const GUARD_TOKEN: &str = "dashboard-test-token";

/// The small study the views are checked on (and docs/dashboard.md shows): every Kalman
/// filter, every calibration, the paper's per-window objective (six starts to choose from), a short GA.
fn study_body(trial: i64) -> Value {
    json!({"trials": [trial], "filters": ["local", "matricial", "markovian"], "calibrations": ["cal1", "cal2", "cal3", "cal4"],
           "population": 20, "generations": 15, "seed": 3, "objective": "window"})
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Copy a directory tree.
fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let path = entry.unwrap().path();
        let target = to.join(path.file_name().unwrap());
        if path.is_dir() {
            copy_dir(&path, &target);
        } else {
            std::fs::copy(&path, &target).unwrap();
        }
    }
}

/// Every file under `dir`.
fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() { out.extend(walk(&path)) } else { out.push(path) }
    }
    out
}

/// What is missing for the browser test, if anything.
fn missing_prerequisites() -> Vec<String> {
    let mut missing = Vec::new();
    match Command::new("node").arg("--version").stdout(Stdio::null()).stderr(Stdio::null()).status() {
        Ok(status) if status.success() => {}
        _ => missing.push("`node` (Node.js 20 or later) is not on PATH".to_string()),
    }
    if !Path::new(CHROMIUM).exists() {
        missing.push(format!("{CHROMIUM} is missing (apt-get install chromium)"));
    }
    if !root().join("tests/browser/node_modules/playwright-core").is_dir() {
        missing
            .push("tests/browser/node_modules/playwright-core is missing (npm ci --prefix tests/browser)".to_string());
    }
    missing
}

/// A child process killed when dropped.
struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Read a pipe to its end on a thread.
fn collect(pipe: impl Read + Send + 'static) -> std::thread::JoinHandle<String> {
    std::thread::spawn(move || {
        let mut bytes = Vec::new();
        let _ = BufReader::new(pipe).read_to_end(&mut bytes);
        String::from_utf8_lossy(&bytes).into_owned()
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_in_a_real_browser() {
    let missing = missing_prerequisites();
    if !missing.is_empty() {
        let message = format!("browser test prerequisites missing: {}", missing.join("; "));
        if std::env::var("KFTUNE_REQUIRE_BROWSER").is_ok_and(|v| v == "1") {
            panic!("{message} (KFTUNE_REQUIRE_BROWSER=1)");
        }
        // Straight to stderr, not eprintln!: the harness would swallow that on success, and
        // a skip should be seen.
        let _ = writeln!(
            std::io::stderr(),
            "SKIPPED the_dashboard_in_a_real_browser: {message}; set KFTUNE_REQUIRE_BROWSER=1 to fail instead"
        );
        return;
    }

    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("kftune.sqlite"), &dir.path().join("serve.log"), &[]);
    // A second service that requires a token: the page must ask for it and then work.
    let guarded =
        Server::start(&dir.path().join("guarded.sqlite"), &dir.path().join("guarded.log"), &["--token", GUARD_TOKEN]);
    let base = server.base.clone();
    let client = reqwest::Client::new();

    let trials: Value = client.get(format!("{base}/api/trials")).send().await.unwrap().json().await.unwrap();
    assert_eq!(trials[0]["source"], "bundled", "the bundled trial is loaded on first start: {trials}");
    let trial = trials[0]["id"].as_i64().unwrap();

    let response = client.post(format!("{base}/api/studies")).json(&study_body(trial)).send().await.unwrap();
    let status = response.status().as_u16();
    let created: Value = response.json().await.unwrap();
    assert_eq!(status, 202, "POST /api/studies: {created}");
    let study = created["id"].as_i64().unwrap();

    // Wait until it is completed.
    let started = Instant::now();
    loop {
        let record: Value =
            client.get(format!("{base}/api/studies/{study}")).send().await.unwrap().json().await.unwrap();
        match record["state"].as_str() {
            Some("completed") => break,
            Some("queued" | "running") => {}
            _ => panic!("study {study} did not complete: {record}\n{}", server.log_tail()),
        }
        assert!(
            started.elapsed() < Duration::from_secs(180),
            "study {study} still not completed after 180 s: {record}\n{}",
            server.log_tail()
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    eprintln!("study {study} completed in {:.1} s", started.elapsed().as_secs_f64());

    // Screenshots: KFTUNE_SCREENSHOTS (relative to the repository root) or a temporary directory.
    let screenshots = match std::env::var_os("KFTUNE_SCREENSHOTS").filter(|s| !s.is_empty()) {
        Some(path) => root().join(path),
        None => dir.path().join("screenshots"),
    };
    std::fs::create_dir_all(&screenshots).unwrap();

    // Two trial directories for the upload form: a copy of the bundled trial under another
    // name, and a copy with a text cell in imu.csv that import must refuse.
    let valid = dir.path().join("upload-valid");
    copy_dir(&root().join("datasets/bundled-walk"), &valid);
    let manifest = std::fs::read_to_string(valid.join("trial.toml")).unwrap();
    std::fs::write(
        valid.join("trial.toml"),
        manifest.replacen("name = \"synthetic-walk-seed-2016\"", "name = \"uploaded-from-the-dashboard\"", 1),
    )
    .unwrap();
    let invalid = dir.path().join("upload-invalid");
    copy_dir(&root().join("datasets/bundled-walk"), &invalid);
    let imu = std::fs::read_to_string(invalid.join("imu.csv")).unwrap();
    let mut lines: Vec<String> = imu.lines().map(str::to_string).collect();
    let mut cells: Vec<String> = lines[5].split(',').map(str::to_string).collect();
    cells[2] = "abc".into();
    lines[5] = cells.join(",");
    std::fs::write(invalid.join("imu.csv"), lines.join("\n") + "\n").unwrap();

    // A trial without joint sensors, for the form's greyed-out Markovian filter.
    let no_joints = dir.path().join("no-joints");
    let simulated = Command::new(env!("CARGO_BIN_EXE_kftune"))
        .args(["simulate", "--seed", "12", "--duration", "20", "--no-joints", "--out"])
        .arg(&no_joints)
        .output()
        .unwrap();
    assert!(simulated.status.success(), "{}", String::from_utf8_lossy(&simulated.stderr));
    let mut form = reqwest::multipart::Form::new();
    for entry in walk(&no_joints) {
        let name = entry.strip_prefix(&no_joints).unwrap().to_string_lossy().replace('\\', "/");
        let part = reqwest::multipart::Part::bytes(std::fs::read(&entry).unwrap()).file_name(name.clone());
        form = form.part(if name == "trial.toml" { "manifest".to_string() } else { name }, part);
    }
    let response = client.post(format!("{base}/api/trials")).multipart(form).send().await.unwrap();
    let status = response.status().as_u16();
    let uploaded: Value = response.json().await.unwrap();
    assert_eq!(status, 201, "uploading a trial without joints: {uploaded}");
    let no_joints_trial = uploaded["id"].as_i64().unwrap().to_string();

    let mut child = Command::new("node")
        .arg(root().join("tests/browser/dashboard.mjs"))
        .args(["--base", &base, "--study", &study.to_string(), "--trial", &trial.to_string(), "--screenshots"])
        .arg(&screenshots)
        .arg("--upload-valid")
        .arg(&valid)
        .arg("--upload-invalid")
        .arg(&invalid)
        .args(["--token-base", &guarded.base, "--token", GUARD_TOKEN])
        .args(["--no-joints-trial", &no_joints_trial])
        .current_dir(root())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("node starts");
    let stdout = collect(child.stdout.take().unwrap());
    let stderr = collect(child.stderr.take().unwrap());
    let mut node = KillOnDrop(child);
    // The script bounds every wait itself; this is only a backstop.
    let deadline = Instant::now() + Duration::from_secs(600);
    let status = loop {
        if let Some(status) = node.0.try_wait().unwrap() {
            break Some(status);
        }
        if Instant::now() > deadline {
            let _ = node.0.kill();
            break None;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    let (stdout, stderr) = (stdout.join().unwrap(), stderr.join().unwrap());
    print!("{stdout}");
    eprint!("{stderr}");
    if !status.is_some_and(|s| s.success()) {
        // Keep the screenshots (and the database and server log beside them) to look at.
        let _ = dir.keep();
    }
    match status {
        Some(status) if status.success() => {}
        Some(status) => {
            // The whole report is above (captured stdout); repeat only its summary.
            let summary = stdout.rfind("== report").map_or(stdout.as_str(), |at| &stdout[at..]);
            panic!(
                "tests/browser/dashboard.mjs failed ({status}):\n{summary}{stderr}\n{}\nscreenshots: {}",
                server.log_tail(),
                screenshots.display()
            )
        }
        None => panic!("tests/browser/dashboard.mjs did not finish within 600 s:\n{stdout}{stderr}"),
    }
    eprintln!("dashboard screenshots in {}", screenshots.display());
    drop(server);
}
