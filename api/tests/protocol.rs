//! The study protocol through the API (issues 11 and 17): protocol numbers are checked before
//! anything is laid out (the requests that once killed the server or produced wrong windows
//! are 422s), the protocol fields of the study request, short trials judged against the
//! study's protocol, default filters that follow the trial, and a study of several short
//! passes with the same numbers as in-process.

mod common;

use std::path::Path;

use common::*;
use optimizer::ga::Cancellation;
use optimizer::simulate::{SimulationConfig, simulate};
use optimizer::study::{Study, StudyOverrides, Trim};
use optimizer::trial::import::{ImportOptions, import_dir};
use serde_json::{Value, json};

fn fields(response: &Value) -> Vec<String> {
    response["error"]["problems"]
        .as_array()
        .map(|ps| ps.iter().map(|p| p["field"].as_str().unwrap_or_default().to_string()).collect())
        .unwrap_or_default()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_protocol_requests_of_issue_17_are_422s_and_the_server_lives_on() {
    let app = spawn_app().await;
    let trial = app.submit_bundled().await;
    let cases = [
        // 17.1: a 40 GB window list, once an abort.
        (
            json!({"protocol": {"start_count": 1_000_000_000u64, "start_spacing_s": 0, "window_s": 2}}),
            "protocol.start_count",
        ),
        // 17.2: once a worker panic (overflow) …
        (json!({"protocol": {"start_spacing_s": 1.8446744073709552e17}}), "protocol.start_spacing_s"),
        // … and once a completed study with windows outside their halves.
        (json!({"protocol": {"start_spacing_s": 1e300, "window_s": 2}}), "protocol.start_spacing_s"),
        (json!({"protocol": {"trim_s": 1e300}}), "protocol.trim_s"),
        (json!({"protocol": {"window_s": 1e300}}), "protocol.window_s"),
        (json!({"protocol": {"trim_percent": 50}}), "protocol.trim_percent"),
        // The flat fields are checked the same way.
        (json!({"starts": 1_000_000_000u64}), "protocol.start_count"),
        (json!({"starts": 0}), "protocol.start_count"),
        (json!({"spacing": 1e300}), "protocol.start_spacing_s"),
        (json!({"window": -2.0}), "protocol.window_s"),
        (json!({"trim": "60%"}), "protocol.trim_percent"),
        (json!({"trim": "ten"}), "trim"),
        // Numbers that pass on their own but do not fit the trial.
        (json!({"starts": 100}), "protocol (trials[0] synthetic-walk-seed-2016)"),
    ];
    for (mut body, field) in cases {
        body["trials"] = json!([trial]);
        let (status, response) = app.post_json("/api/studies", &body).await;
        assert_eq!(status, 422, "{body} → {response}");
        assert_eq!(response["error"]["code"], "invalid_study", "{response}");
        assert!(fields(&response).iter().any(|f| f == field), "{body}: expected {field}, got {response}");
        let (status, _) = app.get_json("/healthz").await;
        assert_eq!(status, 200, "the server died on {body}");
    }
    let (_, studies) = app.get_json("/api/studies").await;
    assert_eq!(studies.as_array().unwrap().len(), 0, "a refused study was stored");
    app.shutdown().await;
}

/// Simulate a short pass (no joints) and return its files, named after the seed.
fn short_pass(dir: &Path, seed: u64, seconds: f64) -> std::collections::BTreeMap<String, Vec<u8>> {
    let mut config = SimulationConfig::new(seed);
    config.duration_s = seconds;
    let mut trial = simulate(&config);
    trial.drop_joints();
    let out = dir.join(format!("pass{seed}"));
    trial.write(&out).unwrap();
    trial_files(&out)
}

async fn upload(app: &TestApp, files: &std::collections::BTreeMap<String, Vec<u8>>) -> i64 {
    let r = app.client.post(app.url("/api/trials")).multipart(trial_form(files)).send().await.unwrap();
    let status = r.status().as_u16();
    let body: Value = r.json().await.unwrap();
    assert_eq!(status, 201, "{body}");
    body["id"].as_i64().unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn short_passes_upload_and_tune_as_subjects_with_the_numbers_of_an_in_process_study() {
    let app = spawn_app().await;
    let tmp = tempfile::tempdir().unwrap();
    let files: Vec<_> = (31..34).map(|seed| short_pass(tmp.path(), seed, 12.0)).collect();
    // 12 s passes upload (import checks only that a trial holds data).
    let mut ids = Vec::new();
    for f in &files {
        ids.push(upload(&app, f).await);
    }
    // Each trial says which filters it supports and why not, judged when read (the study
    // form greys out the rest): no joints here, so neither Markovian filter.
    let (_, trial) = app.get_json(&format!("/api/trials/{}", ids[0])).await;
    let filters = trial["summary"]["filters"].as_array().expect("summary.filters");
    assert_eq!(filters.len(), optimizer::filters::FilterKind::ALL.len(), "{trial}");
    for f in filters {
        let markovian = f["name"].as_str().unwrap().starts_with("markovian");
        assert_eq!(f["supported"], json!(!markovian), "{f}");
        if markovian {
            assert_eq!(f["reason"], json!("the Markovian filter needs joint sensors and the trial has none"), "{f}");
        } else {
            assert!(f["reason"].is_null(), "{f}");
        }
    }
    let (_, listed) = app.get_json("/api/trials").await;
    let listed = listed.as_array().unwrap().iter().find(|t| t["id"] == json!(ids[0])).expect("listed");
    assert_eq!(listed["summary"]["filters"], trial["summary"]["filters"]);

    // The default protocol does not fit them: refused at study creation, naming each trial.
    let (status, response) = app.post_json("/api/studies", &json!({"trials": ids})).await;
    assert_eq!(status, 422, "{response}");
    let f = fields(&response);
    assert!(f.iter().filter(|f| f.starts_with("protocol (trials[")).count() == 3, "{response}");
    // The same trial twice: refused (two subjects would share every GA stream).
    let (status, response) = app.post_json("/api/studies", &json!({"trials": [ids[0], ids[0]], "trim": 1})).await;
    assert_eq!(status, 422, "{response}");
    assert!(fields(&response).contains(&"trials[1]".to_string()), "{response}");

    let body = json!({"trials": ids, "trim": "8%", "starts": 2, "window": 3, "calibrations": ["cal1"],
                      "population": 8, "generations": 2, "seed": 4});
    let id = app.start_study(&body).await;
    assert_eq!(app.wait_finished(id).await, "completed");
    let (_, result) = app.get_json(&format!("/api/studies/{id}/result")).await;
    // Default filters, following the trials: no joints → no Markovian, with the note.
    assert_eq!(result["config"]["filters"], json!(["local", "matricial", "complementary"]));
    assert!(
        result["notes"]
            .as_array()
            .unwrap()
            .iter()
            .any(|n| n.as_str().unwrap().contains("Markovian filter is not in this study")),
        "{}",
        result["notes"]
    );
    assert_eq!(result["trials"].as_array().unwrap().len(), 3);

    // The same overrides applied in-process, to the same trials, give the same document.
    let overrides = StudyOverrides {
        trim: Some(Trim::Percent(8.0)),
        starts: Some(2),
        window: Some(3.0),
        calibrations: Some(vec!["cal1".into()]),
        population: Some(8),
        generations: Some(2),
        seed: Some(4),
        ..StudyOverrides::default()
    };
    let trials = (31..34)
        .map(|seed| import_dir(&tmp.path().join(format!("pass{seed}")), &ImportOptions::default()).unwrap())
        .collect();
    let study = Study::new(trials, overrides.applied_to(None)).unwrap();
    let expected = study.run_all(&|_| {}, &Cancellation::new()).unwrap();
    assert_eq!(result, serde_json::to_value(expected).unwrap());
    app.shutdown().await;
}
