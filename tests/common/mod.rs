//! What the binary's end-to-end tests share: `kftune serve` as a child process.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

/// A running `kftune serve` and its base URL (read from its first line of output), killed
/// when dropped (also when the test panics).
pub struct Server {
    child: Child,
    pub base: String,
    log: PathBuf,
}

impl Server {
    /// `kftune serve` on `database`, at a free loopback port, with `extra` flags; its log is
    /// appended to `log` (a restart on the same database keeps the earlier lines).
    pub fn start(database: &Path, log: &Path, extra: &[&str]) -> Self {
        Self::start_url(&format!("sqlite://{}", database.display()), log, extra)
    }

    /// `kftune serve` on the database URL `database` (any backend).
    pub fn start_url(database: &str, log: &Path, extra: &[&str]) -> Self {
        let stderr = std::fs::OpenOptions::new().create(true).append(true).open(log).expect("server log file");
        let mut child = Command::new(env!("CARGO_BIN_EXE_kftune"))
            .args(["serve", "--bind", "127.0.0.1:0", "--workers", "2", "--database"])
            .arg(database)
            .args(extra)
            .env_remove("KFTUNE_API_TOKEN")
            .env("NO_COLOR", "1")
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .expect("kftune serve starts");
        let mut stdout = BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        stdout.read_line(&mut line).unwrap();
        // Keep draining stdout so a later line never meets a closed pipe.
        std::thread::spawn(move || std::io::copy(&mut stdout, &mut std::io::sink()));
        let base = line.trim().rsplit(' ').next().unwrap_or_default().to_string();
        let server = Self { child, base, log: log.to_path_buf() };
        assert!(server.base.starts_with("http://127.0.0.1:"), "unexpected first line {line:?}\n{}", server.log_tail());
        server
    }

    /// The end of the server's log, for failure messages.
    pub fn log_tail(&self) -> String {
        let log = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = log.lines().collect();
        format!("--- kftune serve log (last lines) ---\n{}", lines[lines.len().saturating_sub(40)..].join("\n"))
    }

    /// SIGKILL: no shutdown, no lease released, whatever was in flight is lost.
    pub fn kill(mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
