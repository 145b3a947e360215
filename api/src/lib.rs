//! kftune's HTTP service (SPEC §9): trials in, studies run as durable jobs, results and
//! statistics out, everything stored in SQLite.
//!
//! * [`routes`] — the axum handlers, one module per resource, and the OpenAPI document;
//! * `service` — what each request does, behind the handlers (one module per resource);
//! * [`store`] — the [`store::Store`] interface and its SQLite backend;
//! * [`jobs`] — the worker that claims queued studies and runs their GA runs on a dedicated
//!   rayon pool, persisting the GA state after every generation;
//! * [`events`] — live progress for SSE subscribers;
//! * [`error`] — the one error type and JSON shape;
//! * [`bundled`] — the bundled trial, embedded in the binary;
//! * [`dashboard`] — the dashboard page and its assets, embedded in the binary;
//! * [`connections`] — accepting connections: the connection limit, header-read timeout,
//!   graceful shutdown;
//! * [`server`] — configuration, start-up (migrations, bundled trial, access rules) and
//!   graceful shutdown.

pub mod bundled;
pub mod connections;
pub mod dashboard;
pub mod error;
pub mod events;
pub mod jobs;
pub mod routes;
pub mod server;
pub(crate) mod service;
pub mod store;

pub use server::{AppState, ServerConfig, ServerHandle, WorkerConfig, WorkerHandle, start, start_worker};
pub use service::results::csv_files;

/// Now, in unix milliseconds (the time unit of every stored timestamp).
pub fn now_ms() -> i64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_millis() as i64).unwrap_or(0)
}
