//! The dashboard's static side: the page and every asset it loads are embedded and served
//! with their types, nothing it loads comes from another origin, a module it imports exists,
//! unchanged assets revalidate with 304, and with an API token the static files stay open
//! while the data behind them does not. (What the page does in a browser is tested by
//! `tests/dashboard_browser.rs` at the workspace root.)

mod common;

use std::collections::BTreeSet;

use common::*;

/// The local files a page or module refers to: `src="…"`, `href="…"` and `from "…"`.
fn references(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for marker in ["src=\"", "href=\"", "from \"", "import(\""] {
        let mut rest = text;
        while let Some(i) = rest.find(marker) {
            rest = &rest[i + marker.len()..];
            let end = rest.find('"').unwrap_or(0);
            out.push(rest[..end].to_string());
            rest = &rest[end..];
        }
    }
    out
}

/// Resolve `reference` against the asset path `from` (both without the leading `/assets/`).
fn resolve(from: &str, reference: &str) -> Option<String> {
    if let Some(abs) = reference.strip_prefix("/assets/") {
        return Some(abs.to_string());
    }
    if !reference.starts_with('.') {
        return None;
    }
    let mut parts: Vec<&str> = from.split('/').collect();
    parts.pop();
    for piece in reference.split('/') {
        match piece {
            "." => {}
            ".." => {
                parts.pop();
            }
            p => parts.push(p),
        }
    }
    Some(parts.join("/"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_and_every_asset_it_loads_are_served_from_the_binary() {
    let app = spawn_app().await;
    let r = app.client.get(app.url("/")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert!(r.headers()["content-type"].to_str().unwrap().starts_with("text/html"));
    let csp = r.headers()["content-security-policy"].to_str().unwrap().to_string();
    assert!(csp.contains("default-src 'self'"), "{csp}");
    let page = r.text().await.unwrap();
    assert!(page.contains("/assets/js/app.js") && page.contains("/assets/vendor/chart.umd.min.js"));

    // Walk the page and its modules: every local reference resolves to a served asset.
    let embedded: BTreeSet<String> = api::dashboard::asset_paths().into_iter().collect();
    let mut todo: Vec<(String, String)> = references(&page).into_iter().map(|r| ("index.html".into(), r)).collect();
    let mut seen = BTreeSet::new();
    while let Some((from, reference)) = todo.pop() {
        assert!(
            !reference.starts_with("http:") && !reference.starts_with("https:") && !reference.starts_with("//"),
            "{from} loads {reference} from another origin"
        );
        let Some(path) = resolve(&from, &reference) else { continue };
        if !seen.insert(path.clone()) {
            continue;
        }
        assert!(embedded.contains(&path), "{from} refers to {reference}, which is not an embedded asset");
        let r = app.client.get(app.url(&format!("/assets/{path}"))).send().await.unwrap();
        assert_eq!(r.status().as_u16(), 200, "/assets/{path}");
        let kind = r.headers()["content-type"].to_str().unwrap().to_string();
        let text = r.text().await.unwrap();
        if path.ends_with(".js") {
            assert!(kind.contains("javascript"), "{path}: {kind}");
            if !path.starts_with("vendor/") {
                todo.extend(references(&text).into_iter().map(|r| (path.clone(), r)));
            }
        } else if path.ends_with(".css") {
            assert!(kind.starts_with("text/css"), "{path}: {kind}");
        }
    }
    for module in
        ["js/app.js", "js/api.js", "js/charts.js", "js/views/table1.js", "js/views/traces.js", "js/views/anova.js"]
    {
        assert!(seen.contains(module), "{module} is not reachable from the page; reached {seen:?}");
    }
    // Every JavaScript asset is reachable (no dead files shipped).
    for path in embedded.iter().filter(|p| p.ends_with(".js")) {
        assert!(seen.contains(path), "{path} is embedded but nothing loads it");
    }
    let r = app.client.get(app.url("/assets/js/nothing.js")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 404);
    assert_eq!(r.json::<serde_json::Value>().await.unwrap()["error"]["code"], "not_found");
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unchanged_asset_revalidates_with_304() {
    let app = spawn_app().await;
    let r = app.client.get(app.url("/assets/app.css")).send().await.unwrap();
    assert_eq!(r.headers()["cache-control"], "no-cache");
    let etag = r.headers()["etag"].to_str().unwrap().to_string();
    let body = r.bytes().await.unwrap();
    assert!(!body.is_empty());
    let r = app.client.get(app.url("/assets/app.css")).header("if-none-match", &etag).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 304);
    let r = app.client.get(app.url("/assets/app.css")).header("if-none-match", "\"other\"").send().await.unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert_eq!(r.bytes().await.unwrap(), body);
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_a_token_the_static_files_are_open_and_the_data_is_not() {
    let app = spawn_app_with(|c| c.token = Some("dash-token".into())).await;
    for path in ["/", "/assets/js/app.js", "/assets/vendor/chart.umd.min.js"] {
        let r = app.client.get(app.url(path)).send().await.unwrap();
        assert_eq!(r.status().as_u16(), 200, "{path}");
    }
    for path in ["/api/trials", "/api/studies", "/api/parameters"] {
        let r = app.client.get(app.url(path)).send().await.unwrap();
        assert_eq!(r.status().as_u16(), 401, "{path}");
    }
    app.shutdown().await;
}
