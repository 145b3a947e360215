//! A fresh PostgreSQL database per test, dropped when the handle is (even when the test
//! panics). The server is `KFTUNE_POSTGRES_URL` (default the local trust-auth one); without a
//! reachable server a test skips its PostgreSQL part with a message, unless
//! `KFTUNE_REQUIRE_POSTGRES=1` (CI), which makes that a failure.

use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

use sqlx::{Connection, Executor, PgConnection};

const DEFAULT_SERVER: &str = "postgres://postgres@127.0.0.1:5432/postgres";

/// The maintenance database URL tests create their databases from.
pub fn server_url() -> String {
    std::env::var("KFTUNE_POSTGRES_URL").unwrap_or_else(|_| DEFAULT_SERVER.to_string())
}

fn required() -> bool {
    std::env::var("KFTUNE_REQUIRE_POSTGRES").is_ok_and(|v| v == "1")
}

/// `base` with its database name replaced by `name`.
pub fn with_database(base: &str, name: &str) -> String {
    let (without_query, query) = base.split_once('?').map_or((base, None), |(b, q)| (b, Some(q)));
    let root = match without_query.rfind('/') {
        Some(i) if i > "postgres://".len() => &without_query[..i],
        _ => without_query,
    };
    match query {
        Some(q) => format!("{root}/{name}?{q}"),
        None => format!("{root}/{name}"),
    }
}

/// A database of its own for one test.
pub struct PgTestDb {
    pub url: String,
    name: String,
    server: String,
}

impl PgTestDb {
    /// Create a fresh, empty database; `None` (after saying why on stderr) when no server
    /// answers and `KFTUNE_REQUIRE_POSTGRES` is not `1`.
    pub async fn create(test: &str) -> Option<PgTestDb> {
        static SEQ: AtomicU32 = AtomicU32::new(0);
        let server = server_url();
        let mut admin = match tokio::time::timeout(Duration::from_secs(5), PgConnection::connect(&server)).await {
            Ok(Ok(c)) => c,
            Ok(Err(e)) => return unreachable_server(test, &server, &e.to_string()),
            Err(_) => return unreachable_server(test, &server, "no answer within 5 s"),
        };
        let name = format!("kftune_test_{}_{}", std::process::id(), SEQ.fetch_add(1, Ordering::Relaxed));
        admin.execute(format!("DROP DATABASE IF EXISTS {name} WITH (FORCE)").as_str()).await.unwrap();
        admin.execute(format!("CREATE DATABASE {name}").as_str()).await.unwrap();
        admin.close().await.ok();
        Some(PgTestDb { url: with_database(&server, &name), name, server })
    }
}

fn unreachable_server(test: &str, server: &str, why: &str) -> Option<PgTestDb> {
    assert!(!required(), "{test}: PostgreSQL at {server} is required (KFTUNE_REQUIRE_POSTGRES=1) but: {why}");
    // Straight to stderr, past the test harness's capture, so that a passing run shows it.
    use std::io::Write;
    let _ = writeln!(
        std::io::stderr(),
        "SKIPPED the PostgreSQL part of {test}: no server at {server} ({why}); \
         set KFTUNE_POSTGRES_URL, or KFTUNE_REQUIRE_POSTGRES=1 to fail instead"
    );
    None
}

impl Drop for PgTestDb {
    // Drop runs inside the test's runtime, which cannot be blocked on; a thread with a
    // runtime of its own drops the database (FORCE ends the test pool's connections).
    fn drop(&mut self) {
        let (server, name) = (self.server.clone(), self.name.clone());
        let dropped = std::thread::spawn(move || {
            let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
            runtime.block_on(async {
                let mut admin = PgConnection::connect(&server).await?;
                admin.execute(format!("DROP DATABASE IF EXISTS {name} WITH (FORCE)").as_str()).await?;
                admin.close().await
            })?;
            Ok::<(), Box<dyn std::error::Error + Send + Sync>>(())
        })
        .join();
        match dropped {
            Ok(Ok(())) => {}
            Ok(Err(e)) => eprintln!("could not drop test database {}: {e}", self.name),
            Err(_) => eprintln!("could not drop test database {}: the dropping thread panicked", self.name),
        }
    }
}
