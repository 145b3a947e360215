//! Start-up and shutdown: open the database (migrations applied), load the bundled trial
//! once, enforce the access rule, bind, and run the HTTP server and the job runner until
//! asked to stop.
//!
//! Access: bound to a loopback address the service needs no credentials; bound to any other
//! address it refuses to start without an API token, and then every request but `/healthz`
//! must carry it as `Authorization: Bearer <token>`. A token given on loopback is required
//! too. Without a token the service still answers only requests whose `Host` names it
//! (loopback names, the bound address, `allowed_hosts`) and refuses writes from other
//! origins, so a web page elsewhere can neither drive it (CSRF) nor read it through a
//! rebound DNS name.
//!
//! Shutdown (Ctrl-C, SIGTERM, or [`ServerHandle::shutdown`]): the server stops accepting
//! connections and ends event streams; the GA runs this process has claimed stop at the end
//! of their generation in flight (their state saved), and their claims are *released*, so
//! any worker picks them up at once. A process that dies instead leaves its leases to expire
//! (the `lease` of [`JobTiming`], 30 s by default) before another worker may claim its units.

use std::net::SocketAddr;
use std::sync::Arc;

use tokio::sync::watch;

use crate::events::EventHub;
use crate::jobs::{JobRunner, JobTiming};
use crate::store::{Store, SyncMode};

/// How the service is set up.
#[derive(Clone, Debug)]
pub struct ServerConfig {
    /// `sqlite://PATH` (created if missing) or `sqlite::memory:`.
    pub database_url: String,
    pub bind: SocketAddr,
    /// Threads of the GA pool.
    pub workers: usize,
    /// The API token; required to bind to a non-loopback address.
    pub token: Option<String>,
    /// Largest request body (at least 1 byte).
    pub max_body_bytes: usize,
    /// Trial uploads processed at once; more are refused with 503 and `Retry-After`.
    pub max_uploads: usize,
    /// Host names besides the loopback names and the bound address that a token-less
    /// service answers to (e.g. a name in /etc/hosts).
    pub allowed_hosts: Vec<String>,
    /// Connection limit and timeouts.
    pub connections: crate::connections::ConnectionLimits,
    /// Insert the bundled trial on the first start of a database.
    pub load_bundled: bool,
    /// Commit durability of the SQLite database.
    pub sync: SyncMode,
    pub timing: JobTiming,
    /// Run studies in this process (`false` for `kftune serve --no-worker`: an API-only
    /// process, with `kftune worker` processes on the same database doing the work).
    pub run_jobs: bool,
}

impl ServerConfig {
    /// The defaults of `kftune serve`.
    pub fn new(database_url: impl Into<String>) -> Self {
        Self {
            database_url: database_url.into(),
            bind: SocketAddr::from(([127, 0, 0, 1], 8080)),
            workers: std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
            token: None,
            max_body_bytes: 64 * 1024 * 1024,
            max_uploads: 2,
            allowed_hosts: Vec::new(),
            connections: crate::connections::ConnectionLimits::default(),
            load_bundled: true,
            sync: SyncMode::Full,
            timing: JobTiming::default(),
            run_jobs: true,
        }
    }
}

/// What the handlers read from the configuration.
#[derive(Clone, Debug)]
pub struct RuntimeConfig {
    pub token: Option<String>,
    pub max_body_bytes: usize,
    pub max_uploads: usize,
    /// The longest pause between two pieces of a request body.
    pub body_idle_timeout: std::time::Duration,
    /// Host names (lower case, without port) a token-less service answers to.
    pub allowed_hosts: Vec<String>,
}

/// Shared by every handler.
#[derive(Clone)]
pub struct AppState {
    pub store: Arc<dyn Store>,
    pub jobs: Arc<JobRunner>,
    pub events: EventHub,
    pub config: Arc<RuntimeConfig>,
    /// One permit per trial upload in progress.
    pub uploads: Arc<tokio::sync::Semaphore>,
    pub request_ids: Arc<crate::routes::RequestIds>,
    /// Turns true when the service shuts down (ends event streams).
    pub shutdown: watch::Receiver<bool>,
    /// The parsed results of recently read completed studies.
    pub(crate) results: Arc<crate::service::result_cache::ResultCache>,
}

/// Why the service did not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error(
        "refusing to listen on {0} without an API token: give --token or set KFTUNE_API_TOKEN (only loopback addresses are open without one)"
    )]
    TokenRequired(SocketAddr),
    #[error("the API token must not be empty")]
    EmptyToken,
    #[error("the request body limit must be at least 1 byte")]
    ZeroBodyLimit,
    #[error("at least one upload must be allowed at a time")]
    ZeroUploads,
    // The store error is part of the message, not a `source`: it already carries sqlx's
    // text, and a source chain would print it again under every cause.
    #[error("cannot open the database {database}: {cause}")]
    Open { database: String, cause: crate::store::StoreError },
    #[error("cannot set up the database {database}: {cause}")]
    Setup { database: String, cause: crate::store::StoreError },
    #[error("cannot listen on {0}: {1}")]
    Bind(SocketAddr, std::io::Error),
    #[error("cannot start the GA pool: {0}")]
    Pool(std::io::Error),
}

/// A running service.
pub struct ServerHandle {
    /// The address actually bound (useful with port 0).
    pub addr: SocketAddr,
    pub state: AppState,
    shutdown: watch::Sender<bool>,
    server: tokio::task::JoinHandle<std::io::Result<()>>,
    worker: tokio::task::JoinHandle<()>,
}

impl ServerHandle {
    /// Stop gracefully and wait until the server and the job runner have stopped.
    pub async fn shutdown(self) -> std::io::Result<()> {
        let _ = self.shutdown.send(true);
        let _ = self.worker.await;
        self.server.await.unwrap_or_else(|e| Err(std::io::Error::other(e)))
    }

    /// Run until Ctrl-C or SIGTERM, then stop gracefully.
    pub async fn run_until_signal(self) -> std::io::Result<()> {
        shutdown_signal().await;
        tracing::info!("shutting down");
        self.shutdown().await
    }
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {}
        _ = terminate => {}
    }
}

/// The host names a token-less service answers to: the loopback names, the bound address
/// and the configured extras, lower case.
fn allowed_hosts(bound: SocketAddr, extra: &[String]) -> Vec<String> {
    let mut hosts: Vec<String> = ["localhost", "127.0.0.1", "::1"].iter().map(|h| h.to_string()).collect();
    hosts.push(bound.ip().to_string());
    hosts.extend(extra.iter().map(|h| h.trim().to_ascii_lowercase()));
    hosts.sort();
    hosts.dedup();
    hosts
}

/// Start the service: storage, bundled trial, job runner and HTTP server.
pub async fn start(config: ServerConfig) -> Result<ServerHandle, StartError> {
    if config.token.as_deref().is_some_and(|t| t.trim().is_empty()) {
        return Err(StartError::EmptyToken);
    }
    if !config.bind.ip().is_loopback() && config.token.is_none() {
        return Err(StartError::TokenRequired(config.bind));
    }
    if config.max_body_bytes == 0 {
        return Err(StartError::ZeroBodyLimit);
    }
    if config.max_uploads == 0 {
        return Err(StartError::ZeroUploads);
    }
    let database = config.database_url.clone();
    let store = open_store(&config.database_url, config.sync).await?;
    if config.load_bundled
        && let Some(t) = crate::bundled::load_once(store.as_ref())
            .await
            .map_err(|cause| StartError::Setup { database: database.clone(), cause })?
    {
        tracing::info!(trial_id = t.id, name = %t.name, "bundled trial loaded");
    }
    let events = EventHub::default();
    // An API-only process keeps a runner for its wake-ups and cancels, with a minimal pool.
    let pool_threads = if config.run_jobs { config.workers } else { 1 };
    let jobs = Arc::new(
        JobRunner::new(Arc::clone(&store), events.clone(), pool_threads, config.timing).map_err(StartError::Pool)?,
    );
    let (shutdown_tx, shutdown_rx) = watch::channel(false);
    let listener = tokio::net::TcpListener::bind(config.bind).await.map_err(|e| StartError::Bind(config.bind, e))?;
    let addr = listener.local_addr().map_err(|e| StartError::Bind(config.bind, e))?;
    let state = AppState {
        store,
        jobs: Arc::clone(&jobs),
        events,
        config: Arc::new(RuntimeConfig {
            token: config.token.clone(),
            max_body_bytes: config.max_body_bytes,
            max_uploads: config.max_uploads,
            body_idle_timeout: config.connections.body_idle_timeout,
            allowed_hosts: allowed_hosts(addr, &config.allowed_hosts),
        }),
        uploads: Arc::new(tokio::sync::Semaphore::new(config.max_uploads)),
        request_ids: Arc::new(crate::routes::RequestIds::new()),
        shutdown: shutdown_rx.clone(),
        results: Arc::default(),
    };
    // Progress of runs other processes compute (PostgreSQL); on SQLite the event stream polls.
    match state.store.watch_changes().await {
        Ok(Some(changes)) => {
            tokio::spawn(crate::events::relay(
                Arc::clone(&state.store),
                state.events.clone(),
                changes,
                shutdown_rx.clone(),
            ));
        }
        Ok(None) => {}
        Err(e) => tracing::warn!(error = %e, "no live feed of other processes' progress; event streams poll"),
    }
    let app = crate::routes::router(state.clone());
    let server = tokio::spawn(crate::connections::serve(listener, app, config.connections, shutdown_rx.clone()));
    let worker = if config.run_jobs {
        tokio::spawn(jobs.run(shutdown_rx))
    } else {
        tracing::info!("no job runner in this process (--no-worker): studies wait for a `kftune worker`");
        tokio::spawn(async {})
    };
    tracing::info!(%addr, "listening");
    Ok(ServerHandle { addr, state, shutdown: shutdown_tx, server, worker })
}

/// Open and migrate the database `url` names.
async fn open_store(url: &str, sync: SyncMode) -> Result<Arc<dyn Store>, StartError> {
    let store = crate::store::connect(url, sync)
        .await
        .map_err(|cause| StartError::Open { database: url.to_string(), cause })?;
    store.migrate().await.map_err(|cause| StartError::Setup { database: url.to_string(), cause })?;
    Ok(store)
}

/// How a `kftune worker` is set up: the database and its GA pool, no HTTP.
#[derive(Clone, Debug)]
pub struct WorkerConfig {
    pub database_url: String,
    /// Worker threads (the GA pool has [`crate::jobs::GA_THREADS_PER_WORKER`] times as many).
    pub threads: usize,
    pub sync: SyncMode,
    pub timing: JobTiming,
    /// A stable identity; `None`: one made up for this process (pid and start time).
    pub worker_id: Option<String>,
}

/// A running job runner without HTTP.
pub struct WorkerHandle {
    pub worker_id: String,
    shutdown: watch::Sender<bool>,
    runner: tokio::task::JoinHandle<()>,
}

/// Start a job runner on `config.database_url` (migrated first), without HTTP: it claims
/// and runs the studies queued by any process on that database.
pub async fn start_worker(config: WorkerConfig) -> Result<WorkerHandle, StartError> {
    let store = open_store(&config.database_url, config.sync).await?;
    let mut jobs =
        JobRunner::new(store, EventHub::default(), config.threads.max(1), config.timing).map_err(StartError::Pool)?;
    if let Some(id) = config.worker_id {
        jobs = jobs.with_worker_id(id);
    }
    let jobs = Arc::new(jobs);
    let worker_id = jobs.worker_id().to_string();
    let (shutdown, shutdown_rx) = watch::channel(false);
    let runner = tokio::spawn(jobs.run(shutdown_rx));
    Ok(WorkerHandle { worker_id, shutdown, runner })
}

impl WorkerHandle {
    /// Stop gracefully: the study in flight is given back at the end of its generation.
    pub async fn shutdown(self) {
        let _ = self.shutdown.send(true);
        let _ = self.runner.await;
    }

    /// Run until Ctrl-C or SIGTERM, then stop gracefully.
    pub async fn run_until_signal(self) {
        shutdown_signal().await;
        tracing::info!("shutting down");
        self.shutdown().await
    }
}
