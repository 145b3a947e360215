//! Bad input and access: every rejection has its status, the one JSON error shape, and
//! leaves nothing stored.

mod common;

use common::*;
use optimizer::trial::import::{ImportOptions, import_dir};
use serde_json::{Value, json};

fn assert_error(body: &Value, code: &str) {
    assert_eq!(body["error"]["code"], code, "{body}");
    assert!(body["error"]["message"].as_str().is_some_and(|m| !m.is_empty()), "{body}");
}

/// POST `path` over a plain TCP connection with the extra header lines `head` and the raw
/// `body` bytes, then read the whole response (the request asks the server to close).
/// Returns the status and the JSON body.
async fn raw_exchange(app: &TestApp, path: &str, head: &str, body: &[u8]) -> (u16, Value) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let addr = app.base.trim_start_matches("http://");
    let mut stream = tokio::net::TcpStream::connect(addr).await.unwrap();
    let request = format!("POST {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n{head}\r\n");
    stream.write_all(request.as_bytes()).await.unwrap();
    stream.write_all(body).await.unwrap();
    let mut response = Vec::new();
    tokio::time::timeout(std::time::Duration::from_secs(30), stream.read_to_end(&mut response))
        .await
        .expect("the server neither answered nor closed")
        .unwrap();
    let text = String::from_utf8_lossy(&response);
    let status =
        text.split(' ').nth(1).and_then(|s| s.parse().ok()).unwrap_or_else(|| panic!("no status line: {text}"));
    // The body is one JSON object; its framing (length or chunks) does not matter here.
    let json = match (text.find('{'), text.rfind('}')) {
        (Some(a), Some(b)) => serde_json::from_str(&text[a..=b]).unwrap_or(Value::Null),
        _ => Value::Null,
    };
    (status, json)
}

async fn counts(app: &TestApp) -> (usize, usize) {
    let (_, trials) = app.get_json("/api/trials").await;
    let (_, studies) = app.get_json("/api/studies").await;
    (trials.as_array().unwrap().len(), studies.as_array().unwrap().len())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_invalid_trial_is_rejected_with_the_problems_validate_lists() {
    let app = spawn_app().await;
    let mut files = trial_files(&bundled_dir());
    // A text cell, a renamed reference column, and a calibration that is not JSON.
    let imu = String::from_utf8(files["imu.csv"].clone()).unwrap();
    let mut lines: Vec<String> = imu.lines().map(str::to_string).collect();
    let mut cells: Vec<String> = lines[5].split(',').map(str::to_string).collect();
    cells[2] = "abc".into();
    lines[5] = cells.join(",");
    files.insert("imu.csv".into(), (lines.join("\n") + "\n").into_bytes());
    let reference = String::from_utf8(files["reference.csv"].clone()).unwrap().replacen("thigh_deg", "thigh_dg", 1);
    files.insert("reference.csv".into(), reference.into_bytes());
    files.insert("calibrations/cal2.json".into(), b"{not json".to_vec());

    // What `kftune validate` says about the same files on disk.
    let dir = tempfile::tempdir().unwrap();
    for (name, bytes) in &files {
        let path = dir.path().join(name);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, bytes).unwrap();
    }
    let expected = import_dir(dir.path(), &ImportOptions::default()).unwrap_err();
    assert!(expected.problems.len() >= 3);

    let r = app.client.post(app.url("/api/trials")).multipart(trial_form(&files)).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 422);
    let body: Value = r.json().await.unwrap();
    assert_error(&body, "invalid_trial");
    assert_eq!(body["error"]["problems"], serde_json::to_value(&expected.problems).unwrap());

    // A form without a manifest, a file the manifest needs left out.
    let mut no_manifest = files.clone();
    no_manifest.remove("trial.toml");
    let r = app.client.post(app.url("/api/trials")).multipart(trial_form(&no_manifest)).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 422);
    let body: Value = r.json().await.unwrap();
    assert_eq!(body["error"]["problems"][0]["file"], "manifest");
    let mut missing = trial_files(&bundled_dir());
    missing.remove("joints.csv");
    let r = app.client.post(app.url("/api/trials")).multipart(trial_form(&missing)).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 422);
    let body: Value = r.json().await.unwrap();
    assert!(body["error"]["problems"].as_array().unwrap().iter().any(|p| p["file"] == "joints.csv"), "{body}");
    // A manifest that names a path outside the trial: only a key, never read from disk.
    let mut escaping = trial_files(&bundled_dir());
    let manifest =
        String::from_utf8(escaping["trial.toml"].clone()).unwrap().replace("\"imu.csv\"", "\"../../etc/passwd\"");
    escaping.insert("trial.toml".into(), manifest.into_bytes());
    let r = app.client.post(app.url("/api/trials")).multipart(trial_form(&escaping)).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 422);
    let body: Value = r.json().await.unwrap();
    assert!(
        body["error"]["problems"]
            .as_array()
            .unwrap()
            .iter()
            .any(|p| p["file"] == "../../etc/passwd" && p["message"].as_str().unwrap().contains("no uploaded file")),
        "{body}"
    );
    // The JSON form with a wrong type: the field is named.
    let (status, body) = app.post_json("/api/trials", &json!({"manifest": {}, "tables": 3})).await;
    assert_eq!(status, 422);
    assert_eq!(body["error"]["problems"][0]["field"], "tables", "{body}");
    assert_eq!(counts(&app).await, (0, 0), "a rejected trial left something behind");
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wrong_content_type_too_large_malformed_and_unknown() {
    let app = spawn_app_with(|c| c.max_body_bytes = 1024 * 1024).await;
    // 415
    for path in ["/api/trials", "/api/studies"] {
        let r = app.client.post(app.url(path)).header("content-type", "text/plain").body("hello").send().await.unwrap();
        assert_eq!(r.status().as_u16(), 415, "{path}");
        assert_error(&r.json().await.unwrap(), "unsupported_media_type");
        let r = app.client.post(app.url(path)).body("hello").send().await.unwrap();
        assert_eq!(r.status().as_u16(), 415, "{path} without a content type");
    }
    // 413, declared: a Content-Length over the 1 MiB limit is refused from the headers alone,
    // for multipart and for JSON. A raw exchange that sends only the headers makes this
    // deterministic: an HTTP client still writing the body when the server answers and
    // closes may see a broken pipe instead of the response.
    for content_type in ["multipart/form-data; boundary=kftune", "application/json"] {
        for path in ["/api/trials", "/api/studies"] {
            let head = format!("Content-Type: {content_type}\r\nContent-Length: {}\r\n", 2 * 1024 * 1024);
            let (status, body) = raw_exchange(&app, path, &head, b"").await;
            assert_eq!(status, 413, "{path} {content_type}: {body}");
            assert_error(&body, "payload_too_large");
            assert!(body["error"]["message"].as_str().unwrap().contains("1048576"), "{body}");
        }
    }
    // 413, streamed: a chunked body with no declared length is cut off at the limit. Sending
    // exactly one byte too many (and no final chunk) leaves nothing unread on the server.
    let over = 1024 * 1024 + 1;
    let mut chunk = format!("{over:x}\r\n").into_bytes();
    chunk.extend(std::iter::repeat_n(b' ', over));
    chunk.extend(b"\r\n");
    let head = "Content-Type: application/json\r\nTransfer-Encoding: chunked\r\n";
    let (status, body) = raw_exchange(&app, "/api/studies", head, &chunk).await;
    assert_eq!(status, 413, "{body}");
    assert_error(&body, "payload_too_large");
    // The same limit seen from an ordinary client sending the whole bundled trial.
    let r = app.client.post(app.url("/api/trials")).multipart(trial_form(&trial_files(&bundled_dir()))).send().await;
    match r {
        Ok(r) => {
            assert_eq!(r.status().as_u16(), 413);
            assert_error(&r.json().await.unwrap(), "payload_too_large");
        }
        // The server may answer 413 and close before the client finished sending.
        Err(e) => assert!(e.is_request() || e.is_body(), "{e}"),
    }
    // 400: not JSON.
    let r = app
        .client
        .post(app.url("/api/studies"))
        .header("content-type", "application/json")
        .body("{\"trials\": [1,")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 400);
    assert_error(&r.json().await.unwrap(), "bad_request");
    // 404: unknown ids and paths, and ids that are not numbers.
    for path in [
        "/api/trials/7",
        "/api/trials/abc",
        "/api/studies/7",
        "/api/studies/7/events",
        "/api/studies/7/results",
        "/api/studies/7/statistics",
        "/api/studies/7/parameters",
        "/api/studies/7/traces?filter=local&calibration=cal1",
        "/api/nothing/here",
    ] {
        let (status, body) = app.get_json(path).await;
        assert_eq!(status, 404, "{path}");
        assert_error(&body, "not_found");
    }
    let r = app.client.delete(app.url("/api/trials/7")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 404);
    let (status, body) = app.post_json("/api/studies/7/cancel", &json!({})).await;
    assert_eq!(status, 404);
    assert_error(&body, "not_found");
    // 405 in the same shape.
    let r = app.client.put(app.url("/api/trials")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 405);
    assert_error(&r.json().await.unwrap(), "method_not_allowed");
    // 400 for a bad query.
    let (status, body) = app.get_json("/api/parameters?trial=abc").await;
    assert_eq!(status, 400);
    assert_error(&body, "bad_request");
    let (status, _) = app.get_json("/api/parameters?filter=kalman").await;
    assert_eq!(status, 400);
    assert_eq!(counts(&app).await, (0, 0));
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_invalid_study_names_the_field_and_stores_nothing() {
    let app = spawn_app().await;
    let trial = app.submit_bundled().await;
    let cases = [
        (json!({"trials": [trial], "population": 2}), "ga.population"),
        (json!({"trials": [trial], "filters": ["kalman"]}), "filters[0]"),
        (json!({"trials": [trial], "calibrations": ["cal9"]}), "calibrations"),
        (json!({"trials": [trial], "filters": []}), "filters"),
        (json!({"trials": [trial + 100]}), "trials[0]"),
        (json!({"trials": []}), "trials"),
        (json!({"filters": ["local"]}), "trials"),
        (json!({"trials": [trial], "config": {"ga": {"population": "many"}}}), "config.ga.population"),
        (json!({"trials": [trial], "config": {"protocol": {"trim_s": -1.0}}}), "protocol.trim_s"),
        (json!({"trials": [trial], "protocol": {"trim_s": 25.0}}), "protocol (trials[0] synthetic-walk-seed-2016)"),
        (json!({"trials": [trial], "seed": -3}), "seed"),
        (json!({"trials": [trial], "colour": "blue"}), "colour"),
    ];
    for (body, field) in cases {
        let (status, response) = app.post_json("/api/studies", &body).await;
        assert_eq!(status, 422, "{body} → {response}");
        assert_error(&response, "invalid_study");
        let fields: Vec<&str> =
            response["error"]["problems"].as_array().unwrap().iter().map(|p| p["field"].as_str().unwrap()).collect();
        assert!(fields.contains(&field), "{body}: expected field {field}, got {fields:?}");
    }
    assert_eq!(counts(&app).await, (1, 0), "a rejected study left something behind");
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_token_is_required_off_loopback_and_checked_on_every_request_but_healthz() {
    // Off loopback without a token: refused.
    let dir = tempfile::tempdir().unwrap();
    let mut config = test_config(dir.path());
    config.bind = "0.0.0.0:0".parse().unwrap();
    let refused = api::start(config.clone()).await;
    assert!(matches!(refused, Err(api::server::StartError::TokenRequired(_))));
    config.token = Some(String::new());
    assert!(matches!(api::start(config.clone()).await, Err(api::server::StartError::EmptyToken)));

    // With a token: open only to it.
    config.token = Some("s3cret-token".into());
    let app = start_on(dir, config).await;
    let port = app.handle.as_ref().unwrap().addr.port();
    let base = format!("http://127.0.0.1:{port}");
    let client = reqwest::Client::new();
    let r = client.get(format!("{base}/healthz")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 200);
    for auth in
        [None, Some("Bearer wrong"), Some("Bearer s3cret-toke"), Some("Basic s3cret-token"), Some("s3cret-token")]
    {
        for path in ["/api/trials", "/api/openapi.json", "/api/nothing"] {
            let mut request = client.get(format!("{base}{path}"));
            if let Some(a) = auth {
                request = request.header("authorization", a);
            }
            let r = request.send().await.unwrap();
            assert_eq!(r.status().as_u16(), 401, "{auth:?} {path}");
            assert_eq!(r.headers()["www-authenticate"], "Bearer");
            assert_error(&r.json().await.unwrap(), "unauthorized");
        }
    }
    let r = client.post(format!("{base}/api/trials")).multipart(trial_form(&trial_files(&bundled_dir()))).send().await;
    // Rejected before the body is read; the client may see the 401 or a closed connection.
    if let Ok(r) = r {
        assert_eq!(r.status().as_u16(), 401);
    }
    // A new client: the pooled connection of the refused upload may be closed under it.
    let client = reqwest::Client::new();
    let r = client.get(format!("{base}/api/trials")).bearer_auth("s3cret-token").send().await.unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert_eq!(r.json::<Value>().await.unwrap(), json!([]));
    app.shutdown().await;
}
