//! The service end to end: the real server on port 0 with its own database, driven over
//! HTTP like a user would — submit the bundled trial, run small studies, follow their
//! events, read every result endpoint, and check the numbers against the CLI's path.

mod common;

use common::*;
use optimizer::filters::FilterKind;
use serde_json::{Value, json};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_study_by_api_gives_the_cli_numbers() {
    let app = spawn_app().await;
    let trial = app.submit_bundled().await;
    let (status, listed) = app.get_json("/api/trials").await;
    assert_eq!(status, 200);
    assert_eq!(listed.as_array().unwrap().len(), 1);
    assert_eq!(listed[0]["summary"]["calibrations"].as_array().unwrap().len(), 4);

    let (body, config) = small_study(trial, 5);
    let id = app.start_study(&body).await;
    let events = app.follow(id, |_, _| false).await;
    let (last, data) = events.last().unwrap();
    assert_eq!(last, "completed", "{events:?}");
    assert_eq!(data["progress"]["ga_runs_done"], 24);
    assert_eq!(data["progress"]["generations_done"], 24 * 4);
    assert!(events[..events.len() - 1].iter().all(|(name, _)| name == "progress"));
    // Progress never goes backwards.
    let done: Vec<i64> = events.iter().map(|(_, d)| d["progress"]["generations_done"].as_i64().unwrap()).collect();
    assert!(done.windows(2).all(|w| w[0] <= w[1]), "{done:?}");

    let (status, study) = app.get_json(&format!("/api/studies/{id}")).await;
    assert_eq!(status, 200);
    assert_eq!(study["state"], "completed");
    assert_eq!(study["trial_ids"], json!([trial]));

    let expected = cli_result(config);
    let (status, result) = app.get_json(&format!("/api/studies/{id}/result")).await;
    assert_eq!(status, 200);
    assert_eq!(result, expected, "the API's result differs from the CLI's");

    let (_, parameters) = app.get_json(&format!("/api/studies/{id}/parameters")).await;
    assert_eq!(parameters["parameters"], expected["parameters"]);
    assert_eq!(parameters["parameters"].as_array().unwrap().len(), 24);
    let (_, results) = app.get_json(&format!("/api/studies/{id}/results")).await;
    assert_eq!(results["results"], expected["results"]);
    assert_eq!(results["table1"], expected["table1"]);
    let (_, statistics) = app.get_json(&format!("/api/studies/{id}/statistics")).await;
    assert_eq!(statistics["statistics"], expected["statistics"]);
    assert!(statistics["statistics"]["anova"].is_object(), "{statistics}");
    let (_, evaluations) = app.get_json(&format!("/api/studies/{id}/evaluations")).await;
    assert_eq!(evaluations["evaluations"], expected["evaluations"]);
    assert_eq!(evaluations["evaluations"].as_array().unwrap().len(), 2 * 2 * 36 * 4);
    let (_, convergence) = app.get_json(&format!("/api/studies/{id}/convergence")).await;
    assert_eq!(convergence["convergence"], expected["convergence"]);

    // CSV: the same rows.
    let csv = app.client.get(app.url(&format!("/api/studies/{id}/results?format=csv"))).send().await.unwrap();
    assert_eq!(csv.status().as_u16(), 200);
    assert!(csv.headers()["content-type"].to_str().unwrap().starts_with("text/csv"));
    let text = csv.text().await.unwrap();
    let mut reader = csv::Reader::from_reader(text.as_bytes());
    let headers = reader.headers().unwrap().clone();
    assert_eq!(&headers[0], "filter");
    let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
    let expected_rows = expected["results"].as_array().unwrap();
    assert_eq!(rows.len(), expected_rows.len());
    let col = |name: &str| headers.iter().position(|h| h == name).unwrap();
    for (row, want) in rows.iter().zip(expected_rows) {
        assert_eq!(&row[col("filter")], want["filter"].as_str().unwrap());
        assert_eq!(row[col("rmse_deg_mean")].parse::<f64>().unwrap(), want["rmse_deg_mean"].as_f64().unwrap());
    }
    let evals = app
        .client
        .get(app.url(&format!("/api/studies/{id}/results?format=csv&table=evaluations")))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert_eq!(evals.lines().count(), 1 + 2 * 2 * 36 * 4);

    // Every part downloads as CSV, tidy, and `kftune anova`'s reader takes it as it is.
    let csv_of = |part: &'static str| {
        let url = app.url(&format!("/api/studies/{id}/{part}?format=csv"));
        let client = app.client.clone();
        async move {
            let response = client.get(url).send().await.unwrap();
            assert_eq!(response.status().as_u16(), 200, "{part}");
            assert!(response.headers()["content-type"].to_str().unwrap().starts_with("text/csv"), "{part}");
            response.text().await.unwrap()
        }
    };
    let anova_of = |text: &str, subject: &str, factors: &[&str]| {
        let columns = optimizer::stats::LongColumns {
            subject: subject.into(),
            factors: factors.iter().map(|f| f.to_string()).collect(),
            value: "rmse_deg".into(),
        };
        let design = optimizer::stats::read_long_csv(text.as_bytes(), &columns).unwrap();
        optimizer::stats::rm_anova(&design, &optimizer::stats::RmAnovaOptions::default()).unwrap()
    };
    // The statistics CSV is the ANOVA's own table: the same F and p come back from it.
    let statistics_csv = csv_of("statistics").await;
    let factors: Vec<&str> =
        expected["statistics"]["factors"].as_array().unwrap().iter().map(|f| f.as_str().unwrap()).collect();
    assert_eq!(factors, ["calibration", "filter", "segment"]);
    let again = anova_of(&statistics_csv, "subject", &factors);
    let stored = &expected["statistics"]["anova"]["effects"];
    assert_eq!(again.effects.len(), stored.as_array().unwrap().len());
    for (effect, want) in again.effects.iter().zip(stored.as_array().unwrap()) {
        assert_eq!(effect.effect, want["effect"].as_str().unwrap());
        let (f, want_f) = (effect.f, want["f"].as_f64().unwrap());
        assert!((f - want_f).abs() <= 1e-9 * want_f.abs().max(1.0), "{}: F {f} vs {want_f}", effect.effect);
    }
    // The evaluations CSV names each row's subject and calibration group: one row per
    // subject × filter × calibration × segment, so it is a valid long table as it is.
    let evaluations_csv = csv_of("evaluations").await;
    assert!(evaluations_csv.starts_with("trial,subject,filter,calibration,group,"), "{evaluations_csv:.200}");
    let by_calibration = anova_of(&evaluations_csv, "subject", &["filter", "calibration", "segment"]);
    assert_eq!(by_calibration.n_subjects, 36);
    // Parameters: one row per tuned value, as many as the JSON has numbers.
    let parameters_csv = csv_of("parameters").await;
    let numbers = |v: &Value| -> usize {
        fn count(v: &Value) -> usize {
            match v {
                Value::Number(_) => 1,
                Value::Array(a) => a.iter().map(count).sum(),
                Value::Object(o) => o.values().map(count).sum(),
                _ => 0,
            }
        }
        count(v)
    };
    let want_values: usize = expected["parameters"].as_array().unwrap().iter().map(|p| numbers(&p["values"])).sum();
    let mut reader = csv::Reader::from_reader(parameters_csv.as_bytes());
    let headers = reader.headers().unwrap().clone();
    let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
    assert_eq!(rows.len(), want_values);
    let col = |name: &str| headers.iter().position(|h| h == name).unwrap();
    let first = &expected["parameters"][0];
    let shank = rows
        .iter()
        .find(|r| {
            &r[col("element")] == "shank"
                && &r[col("parameter")] == "sigma2_g"
                && r[col("start")].parse::<u64>().ok() == first["start"].as_u64()
                && &r[col("filter")] == first["filter"].as_str().unwrap()
                && &r[col("calibration")] == first["calibration"].as_str().unwrap()
        })
        .expect("a shank sigma2_g row");
    let segments = expected["trials"][0]["segments"].as_array().unwrap();
    let shank_index = segments.iter().position(|s| s == "shank").unwrap();
    assert_eq!(
        shank[col("value")].parse::<f64>().unwrap(),
        first["values"]["segments"][shank_index]["sigma2_g"].as_f64().unwrap()
    );
    // Convergence: one row per run and generation (the initial population counts as one).
    let convergence_csv = csv_of("convergence").await;
    let generations: usize =
        expected["convergence"].as_array().unwrap().iter().map(|c| c["history"].as_array().unwrap().len()).sum();
    assert_eq!(convergence_csv.lines().count(), 1 + generations);
    let (status, _) = app.get_json(&format!("/api/studies/{id}/evaluations?format=xml")).await;
    assert_eq!(status, 400);

    // GA runs: all done, each computed once.
    let (_, runs) = app.get_json(&format!("/api/studies/{id}/runs")).await;
    let runs = runs.as_array().unwrap();
    assert_eq!(runs.len(), 24);
    assert!(runs.iter().all(|r| r["status"] == "done" && r["attempts"] == 1 && r["generation"] == 4));

    // Traces: one segment of one parameter set on one validation window.
    let (status, trace) = app
        .get_json(&format!(
            "/api/studies/{id}/traces?filter=markovian&calibration=cal3&segment=shank&opt_start=2&val_start=1"
        ))
        .await;
    assert_eq!(status, 200, "{trace}");
    let n = trace["time_s"].as_array().unwrap().len();
    assert_eq!(n, trace["end"].as_u64().unwrap() as usize - trace["first_sample"].as_u64().unwrap() as usize);
    let seg = &trace["segments"][0];
    assert_eq!(seg["segment"], "shank");
    for key in ["reference_deg", "estimate_deg", "gyro_only_deg", "accel_only_deg", "vqf_deg", "accel_update"] {
        assert_eq!(seg[key].as_array().unwrap().len(), n, "{key}");
    }
    // The trace's score is the stored validation's.
    let stored = expected["evaluations"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| {
            e["filter"] == "markovian"
                && e["calibration"] == "cal3"
                && e["opt_start"] == 2
                && e["val_start"] == 1
                && e["segment"] == "shank"
        })
        .unwrap();
    assert_eq!(seg["rmse_deg"], stored["rmse_deg"]);
    let (status, all) =
        app.get_json(&format!("/api/studies/{id}/traces?filter=local&calibration=cal1&window=optimisation")).await;
    assert_eq!(status, 200);
    assert_eq!(all["segments"].as_array().unwrap().len(), 4);
    let (status, _) = app.get_json(&format!("/api/studies/{id}/traces?filter=local&calibration=cal2")).await;
    assert_eq!(status, 404);

    // Cross-study parameters.
    let (_, local) = app.get_json("/api/parameters?filter=local&calibration=cal3").await;
    let local = local.as_array().unwrap();
    assert_eq!(local.len(), 6);
    assert!(local.iter().all(|p| p["filter"] == "local" && p["calibration"] == "cal3" && p["trial_id"] == trial));
    let (_, thigh) = app.get_json("/api/parameters?filter=markovian&segment=thigh").await;
    let thigh = thigh.as_array().unwrap();
    assert_eq!(thigh.len(), 12);
    let first = &thigh[0]["values"];
    assert!(first["sigma2_g"].is_f64() && first["zeta"].is_f64() && first.get("segments").is_none(), "{first}");
    let (_, none) = app.get_json("/api/parameters?segment=elbow").await;
    assert_eq!(none, json!([]));
    let (_, by_trial) = app.get_json(&format!("/api/parameters?trial={trial}")).await;
    assert_eq!(by_trial.as_array().unwrap().len(), 24);

    // A trial a study uses cannot be deleted.
    let r = app.client.delete(app.url(&format!("/api/trials/{trial}"))).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 409);
    let body: Value = r.json().await.unwrap();
    assert_eq!(body["error"]["code"], "conflict");
    // A finished study cannot be cancelled.
    let (status, body) = app.post_json(&format!("/api/studies/{id}/cancel"), &json!({})).await;
    assert_eq!(status, 409, "{body}");
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_study_interrupted_by_shutdown_resumes_with_the_same_numbers() {
    let app = spawn_app().await;
    let trial = app.submit_bundled().await;
    let body = json!({"trials": [trial], "filters": ["markovian", "matricial"], "calibrations": ["cal2", "cal4"],
                      "population": 16, "generations": 8, "seed": 9, "objective": "window"});
    let id = app.start_study(&body).await;
    let total = 24;
    // Stop once some GA runs are done but not all.
    let events = app.follow(id, |_, d| d["progress"]["ga_runs_done"].as_i64().unwrap() >= 2).await;
    let (_, at_stop) = events.last().unwrap();
    let done_before = at_stop["progress"]["ga_runs_done"].as_i64().unwrap();
    let (dir, database_url) = app.shutdown().await;

    // The study was handed back: queued, some runs done, none lost.
    let mut config = test_config(dir.path());
    config.database_url = database_url;
    let app = start_on(dir, config).await;
    let state = app.wait_finished(id).await;
    assert_eq!(state, "completed");
    let (_, runs) = app.get_json(&format!("/api/studies/{id}/runs")).await;
    let runs = runs.as_array().unwrap();
    let once = runs.iter().filter(|r| r["attempts"] == 1).count() as i64;
    assert!(done_before < total, "the study finished before it could be interrupted");
    assert!(once >= done_before, "runs done before the stop were computed again: {runs:?}");
    let (_, result) = app.get_json(&format!("/api/studies/{id}/result")).await;
    let expected_config = config_for(&[FilterKind::Markovian, FilterKind::Matricial], &["cal2", "cal4"], 16, 8, 9);
    assert_eq!(result, cli_result(expected_config));
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn twenty_concurrent_submissions_and_two_studies() {
    // All twenty in flight at once (beyond the default upload slots, they would get 503).
    let app = spawn_app_with(|c| c.max_uploads = 20).await;
    let files = trial_files(&bundled_dir());
    let submissions = (0..20).map(|_| {
        let client = app.client.clone();
        let url = app.url("/api/trials");
        let form = trial_form(&files);
        tokio::spawn(async move { client.post(url).multipart(form).send().await.unwrap().status().as_u16() })
    });
    let statuses: Vec<u16> = futures::future::join_all(submissions).await.into_iter().map(Result::unwrap).collect();
    assert!(statuses.iter().all(|&s| s == 201), "{statuses:?}");
    let (_, trials) = app.get_json("/api/trials").await;
    let ids: Vec<i64> = trials.as_array().unwrap().iter().map(|t| t["id"].as_i64().unwrap()).collect();
    assert_eq!(ids.len(), 20);

    let studies = [ids[3], ids[17]].map(|t| {
        let client = app.client.clone();
        let url = app.url("/api/studies");
        let body = json!({"trials": [t], "filters": ["local"], "calibrations": ["cal1", "cal2"],
                          "population": 12, "generations": 4, "seed": 21});
        tokio::spawn(async move {
            let r = client.post(url).json(&body).send().await.unwrap();
            assert_eq!(r.status().as_u16(), 202);
            r.json::<Value>().await.unwrap()["id"].as_i64().unwrap()
        })
    });
    let mut study_ids = Vec::new();
    for s in studies {
        study_ids.push(s.await.unwrap());
    }
    for &id in &study_ids {
        assert_eq!(app.wait_finished(id).await, "completed");
    }
    // Same trial content, configuration and seed: the same numbers.
    let (_, a) = app.get_json(&format!("/api/studies/{}/results", study_ids[0])).await;
    let (_, b) = app.get_json(&format!("/api/studies/{}/results", study_ids[1])).await;
    assert_eq!(a, b);
    let (_, listed) = app.get_json("/api/studies").await;
    assert!(listed.as_array().unwrap().iter().all(|s| s["state"] == "completed" && s["error"].is_null()));
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancel_stops_a_running_study_and_a_queued_one() {
    let app = spawn_app().await;
    let trial = app.submit_bundled().await;
    let big = json!({"trials": [trial], "filters": ["markovian"], "population": 30, "generations": 200, "seed": 1, "objective": "window"});
    let running = app.start_study(&big).await;
    // Once the first study is under way, its 24 runs fill all of the worker's claims (it has
    // 2 × 4), so a study queued now waits for a free one.
    app.follow(running, |_, d| d["progress"]["generations_done"].as_i64().unwrap() > 0).await;
    let queued = app.start_study(&big).await;
    // Cancel the queued one first: nothing ran, it is cancelled at once.
    let (status, body) = app.post_json(&format!("/api/studies/{queued}/cancel"), &json!({})).await;
    assert_eq!(status, 200, "{body}");
    assert_eq!(body["state"], "cancelled");
    // Then the running one.
    let (status, body) = app.post_json(&format!("/api/studies/{running}/cancel"), &json!({})).await;
    assert_eq!(status, 202, "{body}");
    assert_eq!(body["cancel_requested"], true);
    assert_eq!(app.wait_finished(running).await, "cancelled");
    let (_, study) = app.get_json(&format!("/api/studies/{running}")).await;
    assert_eq!(study["state"], "cancelled");
    assert!(study["progress"]["ga_runs_done"].as_i64().unwrap() < 24);
    let (status, body) = app.get_json(&format!("/api/studies/{running}/results")).await;
    assert_eq!(status, 409);
    assert_eq!(body["error"]["code"], "conflict");
    let (_, queued_study) = app.get_json(&format!("/api/studies/{queued}/runs")).await;
    assert!(queued_study.as_array().unwrap().iter().all(|r| r["attempts"] == 0));
    // What the cancelled study finished: each done run's best cost and its history.
    let (status, runs) = app.get_json(&format!("/api/studies/{running}/runs?history=true")).await;
    assert_eq!(status, 200, "{runs}");
    let done: Vec<&Value> = runs.as_array().unwrap().iter().filter(|r| r["status"] == "done").collect();
    assert_eq!(done.len() as i64, study["progress"]["ga_runs_done"].as_i64().unwrap());
    for run in &done {
        let history = run["history"].as_array().unwrap();
        assert_eq!(history.len(), 201, "a done run has generations 0..=200: {}", history.len());
        assert_eq!(run["best_cost"], history.last().unwrap()["best_cost"]);
    }
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_bundled_trial_is_loaded_once_and_the_json_form_is_accepted() {
    let app = spawn_app_with(|c| c.load_bundled = true).await;
    let (_, trials) = app.get_json("/api/trials").await;
    assert_eq!(trials.as_array().unwrap().len(), 1);
    assert_eq!(trials[0]["source"], "bundled");
    let bundled_id = trials[0]["id"].as_i64().unwrap();
    // Deleted by the user, it stays deleted across restarts.
    let r = app.client.delete(app.url(&format!("/api/trials/{bundled_id}"))).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 204);
    let (dir, url) = app.shutdown().await;
    let mut config = test_config(dir.path());
    config.database_url = url;
    config.load_bundled = true;
    let app = start_on(dir, config).await;
    let (_, trials) = app.get_json("/api/trials").await;
    assert_eq!(trials, json!([]));

    // The JSON document form of the same trial: tables as columns, calibrations inline.
    let files = trial_files(&bundled_dir());
    let manifest: toml::Value = toml::from_str(std::str::from_utf8(&files["trial.toml"]).unwrap()).unwrap();
    let mut tables = serde_json::Map::new();
    let mut calibrations = serde_json::Map::new();
    for (name, bytes) in &files {
        if name.ends_with(".csv") {
            let mut reader = csv::Reader::from_reader(bytes.as_slice());
            let headers: Vec<String> = reader.headers().unwrap().iter().map(str::to_string).collect();
            let mut columns: Vec<Vec<Value>> = vec![Vec::new(); headers.len()];
            for record in reader.records() {
                for (c, cell) in record.unwrap().iter().enumerate() {
                    columns[c].push(Value::String(cell.to_string()));
                }
            }
            let table: serde_json::Map<String, Value> =
                headers.into_iter().zip(columns).map(|(h, c)| (h, Value::Array(c))).collect();
            tables.insert(name.clone(), Value::Object(table));
        } else if name.ends_with(".json") {
            calibrations.insert(name.clone(), serde_json::from_slice(bytes).unwrap());
        }
    }
    let document = json!({"manifest": manifest, "tables": tables, "calibrations": calibrations});
    let (status, created) = app.post_json("/api/trials", &document).await;
    assert_eq!(status, 201, "{created}");
    let by_form = app.submit_bundled().await;
    let (_, form_trial) = app.get_json(&format!("/api/trials/{by_form}")).await;
    assert_eq!(created["summary"], form_trial["summary"]);
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_openapi_document_lists_every_endpoint() {
    let app = spawn_app().await;
    let (status, doc) = app.get_json("/api/openapi.json").await;
    assert_eq!(status, 200);
    assert!(doc["openapi"].as_str().unwrap().starts_with("3."));
    let paths = doc["paths"].as_object().unwrap();
    let expected = [
        ("/healthz", "get"),
        ("/api/openapi.json", "get"),
        ("/api/trials", "get"),
        ("/api/trials", "post"),
        ("/api/trials/{id}", "get"),
        ("/api/trials/{id}", "delete"),
        ("/api/studies", "get"),
        ("/api/studies", "post"),
        ("/api/studies/{id}", "get"),
        ("/api/studies/{id}/events", "get"),
        ("/api/studies/{id}/cancel", "post"),
        ("/api/studies/{id}/runs", "get"),
        ("/api/studies/{id}/result", "get"),
        ("/api/studies/{id}/parameters", "get"),
        ("/api/studies/{id}/results", "get"),
        ("/api/studies/{id}/evaluations", "get"),
        ("/api/studies/{id}/statistics", "get"),
        ("/api/studies/{id}/convergence", "get"),
        ("/api/studies/{id}/traces", "get"),
        ("/api/parameters", "get"),
        ("/api/calibrations", "post"),
    ];
    for (path, method) in expected {
        assert!(paths.get(path).and_then(|p| p.get(method)).is_some(), "{method} {path} is missing");
    }
    assert_eq!(paths.len(), 18);
    let mut operation_ids: Vec<&str> = paths
        .values()
        .flat_map(|p| p.as_object().unwrap().values())
        .map(|o| o["operationId"].as_str().unwrap())
        .collect();
    let count = operation_ids.len();
    operation_ids.sort();
    operation_ids.dedup();
    assert_eq!(operation_ids.len(), count, "operation ids repeat");
    // Every schema reference resolves.
    let schemas = doc["components"]["schemas"].as_object().unwrap();
    fn refs(v: &Value, out: &mut Vec<String>) {
        match v {
            Value::Object(m) => {
                if let Some(Value::String(r)) = m.get("$ref") {
                    out.push(r.clone());
                }
                m.values().for_each(|x| refs(x, out));
            }
            Value::Array(a) => a.iter().for_each(|x| refs(x, out)),
            _ => {}
        }
    }
    let mut all = Vec::new();
    refs(&doc, &mut all);
    for r in all {
        let name = r.strip_prefix("#/components/schemas/").unwrap();
        assert!(schemas.contains_key(name), "unresolved {r}");
    }
    for name in ["StudyResult", "ParameterSet", "ResultRow", "EvaluationRecord", "Problem", "ErrorBody"] {
        assert!(schemas.contains_key(name), "{name}");
    }
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_study_has_a_name_and_notes_and_its_runs_their_costs() {
    let app = spawn_app().await;
    let trial = app.submit_bundled().await;
    let (mut body, _) = small_study(trial, 4);
    body["name"] = json!("  bundled walk, seed 4 ");
    body["notes"] = json!("first try\nwith two calibrations");
    let id = app.start_study(&body).await;
    let (_, study) = app.get_json(&format!("/api/studies/{id}")).await;
    assert_eq!(study["name"], "bundled walk, seed 4", "trimmed");
    assert_eq!(study["notes"], "first try\nwith two calibrations");

    // Too long, or a line break in a name: refused, naming the field; nothing stored.
    let mut bad = body.clone();
    bad["name"] = json!("x".repeat(201));
    let (status, refused) = app.post_json("/api/studies", &bad).await;
    assert_eq!(status, 422, "{refused}");
    assert_eq!(refused["error"]["problems"][0]["field"], "name", "{refused}");
    let (_, listed) = app.get_json("/api/studies").await;
    assert_eq!(listed.as_array().unwrap().len(), 1);

    let patch = |body: Value| {
        let client = app.client.clone();
        let url = app.url(&format!("/api/studies/{id}"));
        async move {
            let r = client.patch(url).json(&body).send().await.unwrap();
            let status = r.status().as_u16();
            (status, r.json::<Value>().await.unwrap())
        }
    };
    let (status, renamed) = patch(json!({"name": "renamed"})).await;
    assert_eq!(status, 200, "{renamed}");
    assert_eq!(
        (renamed["name"].as_str(), renamed["notes"].as_str()),
        (Some("renamed"), Some("first try\nwith two calibrations"))
    );
    let (status, cleared) = patch(json!({"notes": ""})).await;
    assert_eq!(status, 200, "{cleared}");
    assert!(cleared["notes"].is_null() && cleared["name"] == "renamed", "{cleared}");
    let (status, refused) = patch(json!({"name": "two\nlines"})).await;
    assert_eq!((status, refused["error"]["problems"][0]["field"].as_str()), (422, Some("name")), "{refused}");
    let (status, refused) = patch(json!({"title": "x"})).await;
    assert_eq!(status, 422, "an unknown field is refused: {refused}");
    let r = app.client.patch(app.url("/api/studies/999")).json(&json!({"name": "x"})).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 404);

    // Once completed, every run's history is the one the result's convergence part has.
    assert_eq!(app.wait_finished(id).await, "completed");
    let (_, runs) = app.get_json(&format!("/api/studies/{id}/runs?history=true")).await;
    let (_, convergence) = app.get_json(&format!("/api/studies/{id}/convergence")).await;
    let convergence = convergence["convergence"].as_array().unwrap();
    let runs = runs.as_array().unwrap();
    assert_eq!(runs.len(), convergence.len());
    for run in runs {
        let same = convergence
            .iter()
            .find(|c| {
                c["filter"] == run["filter"]
                    && c["calibration"] == run["calibration"]
                    && c["start"] == run["start_point"]
            })
            .unwrap_or_else(|| panic!("no convergence record for {run}"));
        assert_eq!(run["history"], same["history"], "run {}", run["run_index"]);
    }
    let (_, plain) = app.get_json(&format!("/api/studies/{id}/runs")).await;
    assert!(plain[0].get("history").is_none(), "history only when asked: {}", plain[0]);
    let (status, _) = app.get_json(&format!("/api/studies/{id}/runs?history=maybe")).await;
    assert_eq!(status, 400);
    app.shutdown().await;
}
