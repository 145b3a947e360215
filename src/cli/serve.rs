//! `kftune serve`: the HTTP service (SPEC §9, §13), SQLite in the working directory by
//! default, the bundled trial loaded on first start.

use std::net::SocketAddr;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use api::ServerConfig;
use api::jobs::JobTiming;
use api::store::SyncMode;

#[derive(clap::Args)]
pub struct ServeArgs {
    /// Database URL: `sqlite://PATH` (created if missing), `sqlite::memory:`, or
    /// `postgres://USER@HOST:PORT/DB` (an existing PostgreSQL database; migrated on start).
    #[arg(long, default_value = "sqlite://kftune.sqlite")]
    pub database: String,
    /// Address to listen on. Any non-loopback address needs an API token.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub bind: SocketAddr,
    /// Threads of the GA pool (default: all cores). Results do not depend on it.
    #[arg(long)]
    pub workers: Option<usize>,
    /// API token, then required as `Authorization: Bearer TOKEN` on every request but /healthz.
    #[arg(long, env = "KFTUNE_API_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Largest request body, MiB (at least 1).
    #[arg(long, default_value_t = 64, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
    pub max_body_mb: usize,
    /// Trial uploads processed at once; more are answered 503 with Retry-After.
    #[arg(long, default_value_t = 2, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
    pub max_uploads: usize,
    /// Connections served at once; more wait to be accepted.
    #[arg(long, default_value_t = 128, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
    pub max_connections: usize,
    /// Seconds a client has to send a request's head; an idle keep-alive connection is
    /// closed after as long.
    #[arg(long, default_value_t = 10.0)]
    pub header_timeout_seconds: f64,
    /// A host name the service answers to besides localhost, 127.0.0.1, ::1 and the bound
    /// address (without a token, requests naming any other host are refused). Repeatable.
    #[arg(long = "allow-host", value_name = "NAME")]
    pub allow_hosts: Vec<String>,
    /// Do not load the bundled trial into a new database.
    #[arg(long)]
    pub no_bundled: bool,
    /// Seconds a worker's claim on a study lasts without a heartbeat; a study whose worker
    /// died is resumed by another (or the restarted) worker after this.
    #[arg(long, default_value_t = 30.0)]
    pub lease_seconds: f64,
    /// Commit durability: `full` (an fsync per commit; a committed generation survives a
    /// power cut) or `normal` (survives a killed process, not an OS crash; faster).
    #[arg(long, value_enum, default_value_t = SyncArg::Full)]
    pub sync: SyncArg,
    /// Run no studies in this process (API only): `kftune worker` processes on the same
    /// database do the work.
    #[arg(long)]
    pub no_worker: bool,
    /// Log format on stderr: `text` (coloured only on a terminal) or `json` (one object a line).
    #[arg(long, value_enum, default_value_t = super::LogFormat::Text)]
    pub log_format: super::LogFormat,
}

/// `--sync`: SQLite commit durability.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SyncArg {
    /// An fsync per commit: a committed generation survives a power cut.
    Full,
    /// Survives a killed process, not an OS crash; faster.
    Normal,
}

impl From<SyncArg> for SyncMode {
    fn from(s: SyncArg) -> Self {
        match s {
            SyncArg::Full => SyncMode::Full,
            SyncArg::Normal => SyncMode::Normal,
        }
    }
}

pub fn run(args: ServeArgs) -> anyhow::Result<ExitCode> {
    super::init_logs(args.log_format, "info,sqlx=warn,tower_http=info");
    if !(args.lease_seconds.is_finite() && args.lease_seconds >= 0.3) {
        anyhow::bail!("--lease-seconds must be at least 0.3, found {}", args.lease_seconds);
    }
    if !(args.header_timeout_seconds.is_finite() && (0.1..=3600.0).contains(&args.header_timeout_seconds)) {
        anyhow::bail!("--header-timeout-seconds must be between 0.1 and 3600, found {}", args.header_timeout_seconds);
    }
    let mut config = ServerConfig::new(args.database);
    config.bind = args.bind;
    if let Some(w) = args.workers {
        config.workers = w.max(1);
    }
    config.token = args.token;
    config.max_body_bytes = args.max_body_mb.saturating_mul(1024 * 1024);
    config.max_uploads = args.max_uploads;
    config.allowed_hosts = args.allow_hosts;
    config.connections.max_connections = args.max_connections;
    config.connections.header_read_timeout = Duration::from_secs_f64(args.header_timeout_seconds);
    config.load_bundled = !args.no_bundled;
    config.sync = args.sync.into();
    config.run_jobs = !args.no_worker;
    config.timing = JobTiming::with_lease(Duration::from_secs_f64(args.lease_seconds));
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().context("starting tokio")?;
    runtime.block_on(async {
        let handle = api::start(config).await?;
        // Scripts and tests read the bound address (port 0 picks a free one) from here.
        println!("kftune serve listening on http://{}", handle.addr);
        use std::io::Write;
        std::io::stdout().flush().ok();
        // In the log (stderr), so that stdout keeps its one line for scripts.
        tracing::info!(dashboard = %format!("http://{}/", handle.addr), api = %format!("http://{}/api/openapi.json", handle.addr), "serving");
        handle.run_until_signal().await.context("serving")?;
        anyhow::Ok(())
    })?;
    Ok(ExitCode::SUCCESS)
}
