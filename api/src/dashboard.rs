//! The dashboard (SPEC §10): one page at `/` and its assets at `/assets/…`, embedded in the
//! binary at compile time (also in debug builds), so the service needs neither the source
//! tree nor the network to show it. The page is plain ES modules and a vendored Chart.js;
//! there is no build step. It reads everything through the JSON API, with the API token when
//! one is set, so the static files themselves carry no data and need no token.

use axum::extract::Path;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use rust_embed::RustEmbed;

use crate::error::ApiError;

#[derive(RustEmbed)]
#[folder = "assets/"]
struct Assets;

/// Scripts, styles and images only from the service itself: a dashboard that tried to load
/// anything from elsewhere (a CDN) would fail visibly here rather than work only online.
const CONTENT_SECURITY_POLICY: &str = "default-src 'self'; img-src 'self' data: blob:; style-src 'self' 'unsafe-inline'; object-src 'none'; base-uri 'none'; frame-ancestors 'none'";

/// `GET /`: the page.
pub async fn index(headers: HeaderMap) -> Response {
    serve("index.html", &headers)
}

/// `GET /assets/{*path}`: a script, style sheet or vendored library.
pub async fn asset(Path(path): Path<String>, headers: HeaderMap) -> Response {
    serve(&path, &headers)
}

fn serve(path: &str, request: &HeaderMap) -> Response {
    let Some(file) = Assets::get(path) else {
        return ApiError::NotFound(format!("no dashboard asset {path:?}")).into_response();
    };
    // Revalidate every time (the assets change with the binary), answering 304 when unchanged.
    let etag: String = std::iter::once("\"".to_string())
        .chain(file.metadata.sha256_hash()[..16].iter().map(|b| format!("{b:02x}")))
        .chain(std::iter::once("\"".to_string()))
        .collect();
    let mut response = if request.get(header::IF_NONE_MATCH).and_then(|v| v.to_str().ok()) == Some(etag.as_str()) {
        StatusCode::NOT_MODIFIED.into_response()
    } else {
        (StatusCode::OK, file.data.into_owned()).into_response()
    };
    let headers = response.headers_mut();
    if let Ok(v) = HeaderValue::from_str(file.metadata.mimetype()) {
        headers.insert(header::CONTENT_TYPE, v);
    }
    if let Ok(v) = HeaderValue::from_str(&etag) {
        headers.insert(header::ETAG, v);
    }
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    headers.insert(header::X_CONTENT_TYPE_OPTIONS, HeaderValue::from_static("nosniff"));
    headers.insert(header::CONTENT_SECURITY_POLICY, HeaderValue::from_static(CONTENT_SECURITY_POLICY));
    response
}

/// Whether a path is part of the dashboard's static files (served without a token).
pub fn is_static_path(path: &str) -> bool {
    path == "/" || path.starts_with("/assets/")
}

/// Every embedded asset's path (for tests and the docs).
pub fn asset_paths() -> Vec<String> {
    Assets::iter().map(|p| p.into_owned()).collect()
}
