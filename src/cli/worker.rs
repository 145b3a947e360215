//! `kftune worker`: a job runner without HTTP. It claims the studies that any `kftune serve`
//! on the same database queued, under the same leases and fences as the server's own runner,
//! so several workers (and servers) share one PostgreSQL database.

use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use api::WorkerConfig;
use api::jobs::JobTiming;
use api::store::SyncMode;

#[derive(clap::Args)]
pub struct WorkerArgs {
    /// Database URL, as for `kftune serve` (e.g. `postgres://USER@HOST:PORT/DB`).
    #[arg(long)]
    pub database: String,
    /// Worker threads of the GA pool (default: all cores). Results do not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Seconds a claim lasts without a heartbeat (use the same value as the server's).
    #[arg(long, default_value_t = 30.0)]
    pub lease_seconds: f64,
    /// Commit durability of a SQLite database (`full` or `normal`), as for `kftune serve`.
    #[arg(long, default_value = "full", value_parser = super::serve::parse_sync)]
    pub sync: SyncMode,
}

pub fn run(args: WorkerArgs) -> anyhow::Result<ExitCode> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,sqlx=warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    if !(args.lease_seconds.is_finite() && args.lease_seconds >= 0.3) {
        anyhow::bail!("--lease-seconds must be at least 0.3, found {}", args.lease_seconds);
    }
    let config = WorkerConfig {
        database_url: args.database,
        threads: args
            .threads
            .unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1))
            .max(1),
        sync: args.sync,
        timing: JobTiming::with_lease(Duration::from_secs_f64(args.lease_seconds)),
    };
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().context("starting tokio")?;
    runtime.block_on(async {
        let handle = api::start_worker(config).await?;
        // Scripts and tests read the worker's id from here.
        println!("kftune worker {} running", handle.worker_id);
        use std::io::Write;
        std::io::stdout().flush().ok();
        handle.run_until_signal().await;
        anyhow::Ok(())
    })?;
    Ok(ExitCode::SUCCESS)
}
