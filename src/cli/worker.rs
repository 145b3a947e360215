//! `kftune worker`: a job runner without HTTP. It claims the GA runs and assemblies of the
//! studies any `kftune serve` on the same database queued, under the same leases and fences
//! as the server's own runner, so several workers (and servers) share one PostgreSQL database.

use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use api::WorkerConfig;
use api::jobs::JobTiming;

#[derive(clap::Args)]
pub struct WorkerArgs {
    /// Database URL, as for `kftune serve` (e.g. `postgres://USER@HOST:PORT/DB`).
    #[arg(long)]
    pub database: String,
    /// Worker threads (default: all cores): the GA pool has four per thread, and the worker
    /// holds as many claims (GA runs or assemblies, of any studies) at once. Results do not
    /// depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Seconds a claim lasts without a heartbeat (use the same value as the server's).
    #[arg(long, default_value_t = 30.0)]
    pub lease_seconds: f64,
    /// Commit durability of a SQLite database (`full` or `normal`), as for `kftune serve`.
    #[arg(long, value_enum, default_value_t = super::serve::SyncArg::Full)]
    pub sync: super::serve::SyncArg,
    /// This worker's stable identity (default: host name and working directory). A worker
    /// restarted with the same id takes back the study it held at once, instead of after
    /// the lease; two processes must never share one (a lock file refuses a second on the
    /// same machine).
    #[arg(long)]
    pub worker_id: Option<String>,
    /// Log format on stderr: `text` (coloured only on a terminal) or `json` (one object a line).
    #[arg(long, value_enum, default_value_t = super::LogFormat::Text)]
    pub log_format: super::LogFormat,
}

/// `HOST:DIR`, the default identity: stable across restarts in the same place.
fn default_worker_id() -> anyhow::Result<String> {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "localhost".into());
    let dir = std::env::current_dir().context("reading the working directory")?;
    Ok(format!("{host}:{}", dir.display()))
}

/// Hold an exclusive lock on a file named after `id` in the temporary directory for as
/// long as the returned file lives, or say which id is already in use on this machine.
fn lock_worker_id(id: &str) -> anyhow::Result<std::fs::File> {
    let safe: String = id.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' { c } else { '_' }).collect();
    let hash = id.bytes().fold(0xcbf2_9ce4_8422_2325_u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3));
    let path = std::env::temp_dir().join(format!("kftune-worker-{}-{hash:016x}.lock", &safe[..safe.len().min(80)]));
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .with_context(|| format!("opening the worker lock file {}", path.display()))?;
    match file.try_lock() {
        Ok(()) => Ok(file),
        Err(std::fs::TryLockError::WouldBlock) => anyhow::bail!(
            "another kftune worker with id {id:?} runs on this machine (lock {}): give each worker its own --worker-id",
            path.display()
        ),
        Err(std::fs::TryLockError::Error(e)) => Err(e).with_context(|| format!("locking {}", path.display())),
    }
}

pub fn run(args: WorkerArgs) -> anyhow::Result<ExitCode> {
    super::init_logs(args.log_format, "info,sqlx=warn");
    if !(args.lease_seconds.is_finite() && args.lease_seconds >= 0.3) {
        anyhow::bail!("--lease-seconds must be at least 0.3, found {}", args.lease_seconds);
    }
    let worker_id = match args.worker_id {
        Some(id) if id.trim().is_empty() => anyhow::bail!("--worker-id must not be empty"),
        Some(id) => id,
        None => default_worker_id()?,
    };
    let _lock = lock_worker_id(&worker_id)?;
    let config = WorkerConfig {
        database_url: args.database,
        threads: args
            .threads
            .unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1))
            .max(1),
        sync: args.sync.into(),
        timing: JobTiming::with_lease(Duration::from_secs_f64(args.lease_seconds)),
        worker_id: Some(worker_id),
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
