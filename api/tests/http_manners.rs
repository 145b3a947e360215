//! HTTP manners: gzip when asked for, entity tags and 304 on a completed study's documents,
//! pagination of the lists, and SSE event ids with `Last-Event-ID` resume.

mod common;

use std::io::Read;

use common::*;
use serde_json::{Value, json};

async fn get(app: &TestApp, path: &str, headers: &[(&str, &str)]) -> reqwest::Response {
    let mut request = app.client.get(app.url(path));
    for (k, v) in headers {
        request = request.header(*k, *v);
    }
    request.send().await.unwrap()
}

fn header(r: &reqwest::Response, name: &str) -> Option<String> {
    r.headers().get(name).map(|v| v.to_str().unwrap().to_string())
}

fn gunzip(bytes: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    flate2::read::GzDecoder::new(bytes).read_to_end(&mut out).expect("the body is gzip");
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_completed_study_is_gzipped_tagged_and_revalidated() {
    let app = spawn_app().await;
    let trial = app.submit_bundled().await;
    let (body, _) = small_study(trial, 11);
    let id = app.start_study(&body).await;
    assert_eq!(app.wait_finished(id).await, "completed");

    // gzip only for a client that accepts it, and the same bytes once decoded.
    let path = format!("/api/studies/{id}/result");
    let plain = get(&app, &path, &[]).await;
    assert_eq!(plain.status(), 200);
    assert_eq!(header(&plain, "content-encoding"), None);
    let plain = plain.bytes().await.unwrap();
    let zipped = get(&app, &path, &[("accept-encoding", "gzip")]).await;
    assert_eq!(header(&zipped, "content-encoding").as_deref(), Some("gzip"));
    assert!(header(&zipped, "vary").is_some_and(|v| v.to_ascii_lowercase().contains("accept-encoding")));
    let zipped = zipped.bytes().await.unwrap();
    assert!(zipped.len() * 3 < plain.len(), "gzip of {} bytes is {} bytes", plain.len(), zipped.len());
    assert_eq!(gunzip(&zipped), plain.to_vec());
    let document: Value = serde_json::from_slice(&plain).unwrap();

    // Each part has its own tag and answers 304 to it, with or without gzip, in a list, weak or not.
    let parts = [
        ("result", "application/json"),
        ("results", "application/json"),
        ("results?format=csv", "text/csv"),
        ("results?format=csv&table=evaluations", "text/csv"),
        ("parameters", "application/json"),
        ("parameters?format=csv", "text/csv"),
        ("statistics", "application/json"),
        ("statistics?format=csv", "text/csv"),
        ("evaluations", "application/json"),
        ("evaluations?format=csv", "text/csv"),
        ("convergence", "application/json"),
        ("convergence?format=csv", "text/csv"),
    ];
    let mut tags: std::collections::BTreeMap<String, Vec<u8>> = Default::default();
    for (part, media) in parts {
        let path = format!("/api/studies/{id}/{part}");
        let first = get(&app, &path, &[("accept-encoding", "gzip")]).await;
        assert_eq!(first.status(), 200, "{path}");
        assert!(header(&first, "content-type").unwrap().starts_with(media), "{path}");
        assert_eq!(header(&first, "cache-control").as_deref(), Some("private, no-cache"), "{path}");
        let etag = header(&first, "etag").unwrap_or_else(|| panic!("{path} has no ETag"));
        let first = gunzip(&first.bytes().await.unwrap());
        // One tag, one body: two paths to the same table (`results?table=evaluations` and
        // `evaluations`, as CSV) share it; any other two parts differ.
        if let Some(body) = tags.insert(etag.clone(), first.clone()) {
            assert_eq!(body, first, "{path}: the tag {etag} is another part's too");
        }
        for sent in [etag.clone(), etag.trim_start_matches("W/").to_string(), format!("\"other\", {etag}"), "*".into()]
        {
            let again = get(&app, &path, &[("if-none-match", &sent)]).await;
            assert_eq!(again.status(), 304, "{path} with If-None-Match {sent}");
            assert_eq!(header(&again, "etag").as_deref(), Some(etag.as_str()));
            assert!(again.bytes().await.unwrap().is_empty());
        }
        let other = get(&app, &path, &[("if-none-match", "W/\"s0-0-document\"")]).await;
        assert_eq!(other.status(), 200, "{path}: another tag gets the body");
        assert_eq!(other.bytes().await.unwrap().to_vec(), first, "{path}: the same bytes every time");
    }

    assert_eq!(tags.len(), parts.len() - 1);

    // The served parts are the stored document's fields.
    let (_, results) = app.get_json(&format!("/api/studies/{id}/results")).await;
    assert_eq!(results, json!({"results": document["results"], "table1": document["table1"]}));
    let (_, evaluations) = app.get_json(&format!("/api/studies/{id}/evaluations")).await;
    assert_eq!(evaluations, json!({"evaluations": document["evaluations"], "baselines": document["baselines"]}));

    // The event stream is never compressed (each event must reach the client as it happens).
    let events = get(&app, &format!("/api/studies/{id}/events"), &[("accept-encoding", "gzip")]).await;
    assert_eq!(events.status(), 200);
    assert_eq!(header(&events, "content-encoding"), None);
    drop(events);

    // Deleted, its cached result is gone too.
    let deleted = app.client.delete(app.url(&format!("/api/studies/{id}"))).send().await.unwrap();
    assert_eq!(deleted.status(), 204);
    assert_eq!(get(&app, &path, &[]).await.status(), 404);
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lists_come_in_pages_with_bounds_checked() {
    let app = spawn_app_with(|c| c.run_jobs = false).await;
    let trial = app.submit_bundled().await;
    let (body, _) = small_study(trial, 1);
    let mut ids = Vec::new();
    for _ in 0..5 {
        ids.push(app.start_study(&body).await);
    }
    let ids_of = |v: &Value| v.as_array().unwrap().iter().map(|s| s["id"].as_i64().unwrap()).collect::<Vec<_>>();

    let all = get(&app, "/api/studies", &[]).await;
    assert_eq!(header(&all, "x-total-count").as_deref(), Some("5"));
    assert_eq!(ids_of(&all.json().await.unwrap()), ids, "without a page, every study (the dashboard's call)");
    let mut paged = Vec::new();
    for offset in [0, 2, 4, 6] {
        let r = get(&app, &format!("/api/studies?limit=2&offset={offset}"), &[]).await;
        assert_eq!(r.status(), 200);
        assert_eq!(header(&r, "x-total-count").as_deref(), Some("5"));
        let page = ids_of(&r.json().await.unwrap());
        assert!(page.len() <= 2);
        paged.extend(page);
    }
    assert_eq!(paged, ids, "pages cover the list once, in order");
    let trials = get(&app, "/api/trials?limit=1", &[]).await;
    assert_eq!(header(&trials, "x-total-count").as_deref(), Some("1"));
    assert_eq!(get(&app, "/api/parameters?limit=10&offset=3", &[]).await.status(), 200);

    for (query, names) in [
        ("limit=0", "limit"),
        ("limit=10001", "limit"),
        ("limit=abc", "limit"),
        ("offset=-1", "offset"),
        ("limit=1.5", "limit"),
        ("page=2", "page"),
    ] {
        for list in ["/api/studies", "/api/trials", "/api/parameters"] {
            let (status, error) = app.get_json(&format!("{list}?{query}")).await;
            assert_eq!(status, 400, "{list}?{query}: {error}");
            let message = error["error"]["message"].as_str().unwrap();
            assert!(message.contains(names), "{list}?{query}: {message}");
        }
    }
    app.shutdown().await;
}

/// An event id, `GENERATIONS-RUNS-STAGE`, as numbers.
fn sequence(id: &str) -> (i64, i64, u8) {
    let parts: Vec<&str> = id.split('-').collect();
    assert_eq!(parts.len(), 3, "{id}");
    (parts[0].parse().unwrap(), parts[1].parse().unwrap(), parts[2].parse().unwrap())
}

/// The events of an SSE response: (id, name, data) until the stream ends or `count` arrived.
async fn sse(response: reqwest::Response, count: usize) -> Vec<(String, String, Value)> {
    let mut seen = 0;
    read_events(response, |_| {
        seen += 1;
        seen == count
    })
    .await
    .into_iter()
    .map(|e| (e.id.expect("every event has an id"), e.name, e.data))
    .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn events_have_ids_and_resume_after_the_last_one() {
    let app = spawn_app().await;
    let trial = app.submit_bundled().await;
    let (body, _) = small_study(trial, 4);
    let id = app.start_study(&body).await;
    let path = format!("/api/studies/{id}/events");
    let all = sse(get(&app, &path, &[]).await, usize::MAX).await;
    assert_eq!(all.last().unwrap().1, "completed");
    assert!(all.len() >= 3, "{all:?}");
    let ids: Vec<_> = all.iter().map(|e| sequence(&e.0)).collect();
    assert!(ids.windows(2).all(|w| w[0] < w[1]), "ids grow: {ids:?}");
    // The id says the event's progress.
    for (id, _, data) in &all {
        let (g, r, _) = sequence(id);
        assert_eq!(
            (g, r),
            (
                data["progress"]["generations_done"].as_i64().unwrap(),
                data["progress"]["ga_runs_done"].as_i64().unwrap()
            )
        );
    }

    // The OpenAPI document declares what an id looks like, so that a schema-driven client
    // (or fuzzer) sends only ids this stream could have sent; every id sent matches it.
    let doc: Value = get(&app, "/api/openapi.json", &[]).await.json().await.unwrap();
    let header = doc["paths"]["/api/studies/{id}/events"]["get"]["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "Last-Event-ID")
        .expect("Last-Event-ID is declared")
        .clone();
    assert_eq!(header["in"], "header");
    assert_eq!(header["schema"]["pattern"], r"^(?:[0-9]{1,18}-[0-9]{1,18}-[0-2])?(?![\s\S])", "{header}");
    let matches_pattern = |id: &str| {
        let parts: Vec<&str> = id.split('-').collect();
        parts.len() == 3
            && parts[..2].iter().all(|p| (1..=18).contains(&p.len()) && p.bytes().all(|b| b.is_ascii_digit()))
            && matches!(parts[2], "0" | "1" | "2")
    };
    for (id, _, _) in &all {
        assert!(matches_pattern(id), "event id {id:?} does not match the declared pattern");
    }

    // Reconnecting after an earlier event: only what is newer — here the final event.
    let (earlier, _, _) = &all[all.len() / 2];
    let resumed = sse(get(&app, &path, &[("last-event-id", &earlier.to_string())]).await, usize::MAX).await;
    assert_eq!(
        resumed.iter().map(|e| (e.0.clone(), e.1.clone())).collect::<Vec<_>>(),
        vec![(all.last().unwrap().0.clone(), "completed".into())]
    );
    // After the final event there is nothing more: 204 stops an EventSource reconnecting.
    let last = all.last().unwrap().0.to_string();
    assert_eq!(get(&app, &path, &[("last-event-id", &last)]).await.status(), 204);
    // An empty id is none (the SSE standard's reset): the whole stream again.
    let again = sse(get(&app, &path, &[("last-event-id", "")]).await, usize::MAX).await;
    assert_eq!(again.last().unwrap().1, "completed");
    // What is not an id is refused, `null` included (the document's pattern rules these out,
    // and a fuzzer checks the server agrees).
    for bad in ["yesterday", "null", "1-2-3", "1-2-1-0"] {
        let r = get(&app, &path, &[("last-event-id", bad)]).await;
        let (status, error) = (r.status().as_u16(), r.json::<Value>().await.unwrap());
        assert_eq!(status, 400, "{bad:?}");
        assert!(error["error"]["message"].as_str().unwrap().contains("Last-Event-ID"), "{error}");
    }
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_resumed_stream_skips_the_status_the_client_has() {
    let app = spawn_app_with(|c| c.run_jobs = false).await;
    let trial = app.submit_bundled().await;
    let (body, _) = small_study(trial, 2);
    let id = app.start_study(&body).await;
    let path = format!("/api/studies/{id}/events");
    let first = sse(get(&app, &path, &[]).await, 1).await;
    assert_eq!(first[0].1, "progress");
    assert_eq!(first[0].2["state"], "queued");
    // Resumed after the queued status, the stream waits for the next change: the cancel.
    let resumed = get(&app, &path, &[("last-event-id", &first[0].0)]).await;
    assert_eq!(resumed.status(), 200);
    let (status, _) = app.post_json(&format!("/api/studies/{id}/cancel"), &json!({})).await;
    assert_eq!(status, 200);
    let events = sse(resumed, usize::MAX).await;
    assert_eq!(events.len(), 1, "{events:?}");
    assert_eq!(events[0].1, "cancelled");
    assert!(sequence(&events[0].0) > sequence(&first[0].0));
    app.shutdown().await;
}
