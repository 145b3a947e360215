//! The findings of the break-it pass (issue 17), each kept as a reproduction: storage
//! faults, deletion, error text, slow clients, cross-site requests, upload bounds, names and
//! start-up checks. Faults are simulated with SQLite triggers that roll a transaction back
//! the way a full disk does.

mod common;

use std::time::Duration;

use common::*;
use optimizer::study::Objective;
use serde_json::{Value, json};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// A second connection to the app's database, for faults and inspection.
async fn side_pool(app: &TestApp) -> sqlx::SqlitePool {
    sqlx::SqlitePool::connect(&app.database_url).await.unwrap()
}

async fn set_fault(pool: &sqlx::SqlitePool, tables: &[&str]) {
    sqlx::query("DELETE FROM fault").execute(pool).await.unwrap();
    for t in tables {
        sqlx::query("INSERT INTO fault VALUES (?)").bind(*t).execute(pool).await.unwrap();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn healthz_reports_a_database_that_cannot_write() {
    let app = spawn_app().await;
    let pool = side_pool(&app).await;
    install_write_faults(&pool, &["meta", "trials"]).await;
    let (status, health) = app.get_json("/healthz").await;
    assert_eq!((status, health["database"].as_str()), (200, Some("ok")), "{health}");

    set_fault(&pool, &["meta", "trials"]).await;
    let (status, health) = app.get_json("/healthz").await;
    assert_eq!(status, 503, "{health}");
    assert_eq!(health["status"], "unavailable");
    assert_eq!(health["database"], "cannot write");
    // The failed upload is a 500 without the database's words, with the request's id.
    let r = app.post_bundled().await;
    assert_eq!(r.status().as_u16(), 500);
    let id = r.headers()["x-request-id"].to_str().unwrap().to_string();
    let text = r.text().await.unwrap();
    assert!(!text.contains("disk is full") && !text.contains("database:"), "{text}");
    let body: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(body["error"]["code"], "internal");
    assert_eq!(body["error"]["request_id"], id.as_str());

    set_fault(&pool, &[]).await;
    for _ in 0..10 {
        let (status, health) = app.get_json("/healthz").await;
        assert_eq!(status, 200, "{health}");
    }
    app.submit_bundled().await;
    app.shutdown().await;
}

/// The paper's window objective: 24 GA runs, more units in flight at once (the worker's 8
/// claims) than the study has retries. One storage failure fails all of them together; it
/// used to count one retry per unit, so the study failed within a few hundred milliseconds.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_study_that_hit_a_storage_failure_is_retried_and_completes_with_the_same_numbers() {
    storage_failure_is_retried_once(Objective::Window, None).await;
}

/// The pooled objective: 4 units, fewer than the worker's claims.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_pooled_study_that_hit_a_storage_failure_is_retried_and_completes_with_the_same_numbers() {
    storage_failure_is_retried_once(Objective::Pooled, None).await;
}

/// The same failure on PostgreSQL (a trigger raising `disk_full`).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_study_that_hit_a_storage_failure_on_postgres_is_retried_and_completes_with_the_same_numbers() {
    let Some(db) = common::postgres::PgTestDb::create("storage failure on PostgreSQL").await else { return };
    storage_failure_is_retried_once(Objective::Window, Some(&db.url)).await;
}

/// The test's own connection to the app's database, on either backend.
enum Side {
    Sqlite(sqlx::SqlitePool),
    Postgres(sqlx::PgPool),
}

impl Side {
    async fn connect(url: &str) -> Side {
        if api::store::is_postgres_url(url) {
            Side::Postgres(sqlx::PgPool::connect(url).await.unwrap())
        } else {
            Side::Sqlite(sqlx::SqlitePool::connect(url).await.unwrap())
        }
    }

    /// Make every write to `ga_runs` fail the way a full disk does, from the moment the next
    /// study's job is inserted (after its GA runs, in the same transaction).
    async fn fail_ga_runs_after_the_next_study(&self) {
        match self {
            Side::Sqlite(pool) => {
                install_write_faults(pool, &["ga_runs"]).await;
                sqlx::query(
                    "CREATE TRIGGER arm_fault AFTER INSERT ON jobs BEGIN INSERT INTO fault VALUES ('ga_runs'); END",
                )
                .execute(pool)
                .await
                .unwrap();
            }
            Side::Postgres(pool) => {
                sqlx::raw_sql(
                    "CREATE TABLE fault (tbl TEXT NOT NULL); \
                     CREATE FUNCTION simulated_fault() RETURNS trigger LANGUAGE plpgsql AS $$ BEGIN \
                       IF EXISTS (SELECT 1 FROM fault WHERE tbl = TG_TABLE_NAME) THEN \
                         RAISE EXCEPTION 'could not extend file: No space left on device (simulated)' \
                           USING ERRCODE = 'disk_full'; \
                       END IF; RETURN NEW; END $$; \
                     CREATE TRIGGER fault_ga_runs BEFORE INSERT OR UPDATE ON ga_runs \
                       FOR EACH ROW EXECUTE FUNCTION simulated_fault(); \
                     CREATE FUNCTION arm_fault() RETURNS trigger LANGUAGE plpgsql AS $$ BEGIN \
                       INSERT INTO fault VALUES ('ga_runs'); RETURN NEW; END $$; \
                     CREATE TRIGGER arm_fault AFTER INSERT ON jobs FOR EACH ROW EXECUTE FUNCTION arm_fault();",
                )
                .execute(pool)
                .await
                .unwrap();
            }
        }
    }

    async fn clear_faults(&self) {
        match self {
            Side::Sqlite(pool) => set_fault(pool, &[]).await,
            Side::Postgres(pool) => {
                sqlx::query("DELETE FROM fault").execute(pool).await.unwrap();
            }
        }
    }

    /// The study's state, error and storage retries (0 once its job row is gone).
    async fn retry_state(&self, id: i64) -> (String, Option<String>, i64) {
        const SQL: &str = "SELECT s.state, s.error, coalesce(j.retries, 0) FROM studies s \
             LEFT JOIN jobs j ON j.study_id = s.id WHERE s.id = $1";
        match self {
            Side::Sqlite(pool) => sqlx::query_as(SQL).bind(id).fetch_one(pool).await.unwrap(),
            Side::Postgres(pool) => sqlx::query_as(SQL).bind(id).fetch_one(pool).await.unwrap(),
        }
    }
}

/// A study whose GA-run writes all fail from its start is retried once — one backoff for
/// all its units in flight — and, the fault gone, completes with the CLI's numbers.
async fn storage_failure_is_retried_once(objective: Objective, postgres: Option<&str>) {
    let app = match postgres {
        Some(url) => spawn_app_with(|c| c.database_url = url.to_string()).await,
        None => spawn_app().await,
    };
    let trial = app.submit_bundled().await;
    let side = Side::connect(&app.database_url).await;
    side.fail_ga_runs_after_the_next_study().await;
    let (mut body, mut config) = small_study(trial, 5);
    body["objective"] = serde_json::to_value(objective).unwrap();
    config.objective = objective;
    let id = app.start_study(&body).await;
    // Wait (bounded) until the worker has given the job back after the failure.
    let mut state = side.retry_state(id).await;
    for _ in 0..600 {
        assert_ne!(state.0, "failed", "the study failed instead of being retried: {:?}", state.1);
        if state.2 > 0 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
        state = side.retry_state(id).await;
    }
    assert!(state.2 >= 1, "the job was not given back after the storage failure: {state:?}");
    // Every unit in flight failed; during the backoff (2 s) they count no further retries.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let state = side.retry_state(id).await;
    assert_eq!((state.0.as_str(), state.2), ("queued", 1), "one failure is one retry: {state:?}");
    side.clear_faults().await;
    assert_eq!(app.wait_finished(id).await, "completed");
    let (_, result) = app.get_json(&format!("/api/studies/{id}/result")).await;
    assert_eq!(result, cli_result(config));
    app.shutdown().await;
    if let Side::Postgres(pool) = side {
        pool.close().await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_database_error_is_logged_not_sent() {
    let app = spawn_app().await;
    let pool = side_pool(&app).await;
    sqlx::query("DROP TABLE parameter_sets").execute(&pool).await.unwrap();
    let r = app.client.get(app.url("/api/parameters")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 500);
    let id = r.headers()["x-request-id"].to_str().unwrap().to_string();
    let body: Value = r.json().await.unwrap();
    let text = body.to_string();
    assert!(!text.contains("parameter_sets") && !text.contains("no such table"), "{text}");
    assert_eq!(body["error"]["request_id"], id.as_str());
    assert!(body["error"]["message"].as_str().unwrap().contains(&id));
    // Every response carries an id, each its own.
    let a = app.client.get(app.url("/healthz")).send().await.unwrap();
    let b = app.client.get(app.url("/healthz")).send().await.unwrap();
    assert_ne!(a.headers()["x-request-id"], b.headers()["x-request-id"]);
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn studies_can_be_deleted_and_then_their_trials() {
    let app = spawn_app().await;
    let trial = app.submit_bundled().await;
    let (body, _) = small_study(trial, 3);
    let finished = app.start_study(&body).await;
    assert_eq!(app.wait_finished(finished).await, "completed");
    let big = json!({"trials": [trial], "filters": ["markovian"], "population": 30, "generations": 200, "seed": 1});
    let running = app.start_study(&big).await;
    app.follow(running, |_, d| d["progress"]["generations_done"].as_i64().unwrap() > 0).await;

    // The trial is in use: 409 naming both studies.
    let r = app.client.delete(app.url(&format!("/api/trials/{trial}"))).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 409);
    let message = r.json::<Value>().await.unwrap()["error"]["message"].as_str().unwrap().to_string();
    assert!(message.contains(&finished.to_string()) && message.contains(&running.to_string()), "{message}");

    // A running study is stopped and deleted; so is a completed one, with its parameters.
    for id in [running, finished] {
        let r = app.client.delete(app.url(&format!("/api/studies/{id}"))).send().await.unwrap();
        assert_eq!(r.status().as_u16(), 204);
        let (status, _) = app.get_json(&format!("/api/studies/{id}")).await;
        assert_eq!(status, 404);
    }
    let (_, params) = app.get_json(&format!("/api/parameters?study={finished}")).await;
    assert_eq!(params.as_array().unwrap().len(), 0, "{params}");
    let r = app.client.delete(app.url(&format!("/api/studies/{running}"))).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 404);
    let r = app.client.delete(app.url(&format!("/api/trials/{trial}"))).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 204);
    // The worker that ran the deleted study wrote nothing after: no rows came back.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let pool = side_pool(&app).await;
    let rows: i64 = sqlx::query_scalar("SELECT (SELECT count(*) FROM ga_runs) + (SELECT count(*) FROM jobs)")
        .fetch_one(&pool)
        .await
        .unwrap();
    assert_eq!(rows, 0);
    let (status, health) = app.get_json("/healthz").await;
    assert_eq!(status, 200, "{health}");
    app.shutdown().await;
}

/// Open a connection and send `text` without finishing the request.
async fn half_sent(addr: &str, text: &str) -> tokio::net::TcpStream {
    let mut stream = tokio::net::TcpStream::connect(addr).await.unwrap();
    stream.write_all(text.as_bytes()).await.unwrap();
    stream
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn half_sent_requests_are_closed_and_do_not_lock_the_server_out() {
    let app = spawn_app_with(|c| {
        c.connections.max_connections = 8;
        c.connections.header_read_timeout = Duration::from_millis(500);
        c.connections.body_idle_timeout = Duration::from_millis(500);
    })
    .await;
    let addr = app.base.trim_start_matches("http://").to_string();
    let mut held = Vec::new();
    for i in 0..24 {
        held.push(if i % 2 == 0 {
            // A head that never ends.
            half_sent(&addr, "GET /api/trials HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ").await
        } else {
            // A whole head, then a body that stalls.
            half_sent(&addr, "POST /api/studies HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n{\"tri").await
        });
    }
    // More half-sent requests than connection slots, and the server still answers.
    let (status, _) = tokio::time::timeout(Duration::from_secs(60), app.get_json("/healthz")).await.unwrap();
    assert_eq!(status, 200);
    // Every held connection is closed by the server (EOF, possibly after an error response).
    for (i, mut stream) in held.into_iter().enumerate() {
        let mut rest = Vec::new();
        let read = tokio::time::timeout(Duration::from_secs(60), stream.read_to_end(&mut rest)).await;
        assert!(read.is_ok(), "held connection {i} was never closed");
    }
    // An idle keep-alive connection is closed too.
    let mut idle = half_sent(&addr, "").await;
    let mut rest = Vec::new();
    assert!(tokio::time::timeout(Duration::from_secs(60), idle.read_to_end(&mut rest)).await.is_ok());
    app.shutdown().await;
}

async fn raw_request(addr: &str, request: &str) -> (u16, String) {
    let mut stream = tokio::net::TcpStream::connect(addr).await.unwrap();
    stream.write_all(request.as_bytes()).await.unwrap();
    let mut response = Vec::new();
    tokio::time::timeout(Duration::from_secs(30), stream.read_to_end(&mut response)).await.unwrap().unwrap();
    let text = String::from_utf8_lossy(&response).to_string();
    let status = text.split(' ').nth(1).and_then(|s| s.parse().ok()).unwrap_or(0);
    (status, text)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cross_site_writes_and_foreign_hosts_are_refused() {
    let app = spawn_app().await;
    let trial = app.submit_bundled().await;
    let (body, _) = small_study(trial, 2);
    let addr = app.base.trim_start_matches("http://").to_string();
    let id = app.start_study(&body).await;

    // A page on another site posting a "simple" request (no preflight): refused.
    let cancel = format!(
        "POST /api/studies/{id}/cancel HTTP/1.1\r\nHost: {addr}\r\nOrigin: http://evil.example\r\n\
         Content-Type: text/plain\r\nContent-Length: 2\r\nConnection: close\r\n\r\n{{}}"
    );
    let (status, text) = raw_request(&addr, &cancel).await;
    assert_eq!(status, 403, "{text}");
    assert!(text.contains("\"forbidden\""), "{text}");
    let r = app
        .client
        .post(app.url("/api/trials"))
        .header("Origin", "http://evil.example")
        // Only the manifest: the server answers before reading a body, and a client still
        // writing megabytes of CSV would see a reset instead of the 403.
        .multipart(trial_form(
            &trial_files(&bundled_dir()).into_iter().filter(|(name, _)| name == "trial.toml").collect(),
        ))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 403);
    // Another local origin (another port) is another site too; so is `null` and Fetch Metadata's cross-site.
    let other_port = format!("http://127.0.0.1:{}", app.handle.as_ref().unwrap().addr.port() + 1);
    for (name, value) in [("Origin", other_port.as_str()), ("Origin", "null"), ("Sec-Fetch-Site", "cross-site")] {
        let r =
            app.client.post(app.url(&format!("/api/studies/{id}/cancel"))).header(name, value).send().await.unwrap();
        assert_eq!(r.status().as_u16(), 403, "{name}: {value}");
    }
    let (_, trials) = app.get_json("/api/trials").await;
    assert_eq!(trials.as_array().unwrap().len(), 1, "the cross-site upload stored a trial");

    // DNS rebinding: a foreign name for this address, even on a read.
    let (status, text) =
        raw_request(&addr, "GET /api/trials HTTP/1.1\r\nHost: evil.example:8080\r\nConnection: close\r\n\r\n").await;
    assert_eq!(status, 403, "{text}");
    for host in ["localhost", "LOCALHOST:1", "[::1]:8080", "127.0.0.1"] {
        let (status, text) =
            raw_request(&addr, &format!("GET /healthz HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n")).await;
        assert_eq!(status, 200, "{host}: {text}");
    }

    // The service's own page (same origin) may write.
    let r = app
        .client
        .post(app.url(&format!("/api/studies/{id}/cancel")))
        .header("Origin", app.base.as_str())
        .header("Sec-Fetch-Site", "same-origin")
        .send()
        .await
        .unwrap();
    assert!([200, 202, 409].contains(&r.status().as_u16()), "{}", r.status());
    app.shutdown().await;

    // A configured name is allowed.
    let app = spawn_app_with(|c| c.allowed_hosts = vec!["kftune.lan".into()]).await;
    let addr = app.base.trim_start_matches("http://").to_string();
    let (status, _) =
        raw_request(&addr, "GET /healthz HTTP/1.1\r\nHost: kftune.lan:8080\r\nConnection: close\r\n\r\n").await;
    assert_eq!(status, 200);
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn uploads_beyond_the_limit_are_refused_with_retry_after() {
    let app = spawn_app_with(|c| c.max_uploads = 1).await;
    let addr = app.base.trim_start_matches("http://").to_string();
    // One upload in progress: its head and the start of a large body.
    let slow = half_sent(
        &addr,
        &format!(
            "POST /api/trials HTTP/1.1\r\nHost: {addr}\r\nContent-Type: multipart/form-data; boundary=b\r\n\
             Content-Length: 50000000\r\n\r\n--b\r\nContent-Disposition: form-data; name=\"imu.csv\"\r\n\r\nt,a\r\n"
        ),
    )
    .await;
    // Until the server has taken it up, a second upload may still get through to import
    // (and fail there); once it has, the second is refused.
    let mut refused = None;
    for _ in 0..200 {
        // A whole upload: refused, it still gets its answer (not a reset connection).
        let r = app.post_bundled().await;
        if r.status().as_u16() == 503 {
            refused = Some(r);
            break;
        }
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
    let r = refused.expect("a second upload was never refused");
    assert_eq!(r.headers()["retry-after"], "5");
    assert_eq!(r.json::<Value>().await.unwrap()["error"]["code"], "busy");
    // Other requests are not affected, and the slot comes back when the upload ends.
    assert_eq!(app.get_json("/api/trials").await.0, 200);
    drop(slow);
    let mut stored = false;
    for _ in 0..200 {
        let r = app.post_bundled().await;
        if r.status().as_u16() == 201 {
            stored = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
    assert!(stored, "the upload slot never came back");
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn names_are_bounded_and_free_of_control_characters() {
    let app = spawn_app().await;
    let files = trial_files(&bundled_dir());
    let manifest = String::from_utf8(files["trial.toml"].clone()).unwrap();
    let name_line = manifest.lines().find(|l| l.trim_start().starts_with("name")).unwrap().to_string();
    for (bad, what) in [("walk\\u0000one", "control"), (&*"x".repeat(201), "at most 200")] {
        let mut changed = files.clone();
        changed
            .insert("trial.toml".into(), manifest.replacen(&name_line, &format!("name = \"{bad}\""), 1).into_bytes());
        let r = app.client.post(app.url("/api/trials")).multipart(trial_form(&changed)).send().await.unwrap();
        assert_eq!(r.status().as_u16(), 422);
        let body: Value = r.json().await.unwrap();
        let problems = body["error"]["problems"].as_array().unwrap();
        assert!(
            problems.iter().any(|p| p["field"] == "name" && p["message"].as_str().unwrap().contains(what)),
            "{body}"
        );
    }
    let (_, trials) = app.get_json("/api/trials").await;
    assert!(trials.as_array().unwrap().is_empty());
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_bearer_scheme_is_case_insensitive_and_a_zero_body_limit_is_refused() {
    let app = spawn_app_with(|c| c.token = Some("s3cret".into())).await;
    for value in ["Bearer s3cret", "bearer s3cret", "BEARER  s3cret"] {
        let r = app.client.get(app.url("/api/trials")).header("Authorization", value).send().await.unwrap();
        assert_eq!(r.status().as_u16(), 200, "{value}");
    }
    for value in ["Bearer wrong", "Basic s3cret", "bearers3cret", "s3cret"] {
        let r = app.client.get(app.url("/api/trials")).header("Authorization", value).send().await.unwrap();
        assert_eq!(r.status().as_u16(), 401, "{value}");
    }
    app.shutdown().await;

    let dir = tempfile::tempdir().unwrap();
    let mut config = test_config(dir.path());
    config.max_body_bytes = 0;
    let error = api::start(config).await.err().expect("a zero body limit is refused");
    assert!(error.to_string().contains("body limit"), "{error}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_database_that_cannot_be_opened_is_named_once() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = test_config(dir.path());
    let path = dir.path().join("missing-dir").join("kftune.sqlite");
    config.database_url = format!("sqlite://{}", path.display());
    let error = api::start(config).await.err().expect("the database cannot be opened");
    let report = format!("{:?}", anyhow_like(&error));
    assert_eq!(report.matches(&*path.display().to_string()).count(), 1, "{report}");
    assert_eq!(report.matches("unable to open database file").count(), 1, "{report}");
}

/// The message and every source, as `anyhow` prints an error.
fn anyhow_like(error: &dyn std::error::Error) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(s) = source {
        text.push_str(&format!("\nCaused by: {s}"));
        source = s.source();
    }
    text
}
