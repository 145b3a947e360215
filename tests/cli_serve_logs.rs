//! `kftune serve --log-format json` writes one JSON object a line on stderr; the text log
//! has no ANSI colour when stderr is not a terminal.

use std::io::{BufRead, BufReader, Read};
use std::process::{Command, Stdio};

/// Start `kftune serve` with `flags`, make two requests (one a 404), stop it; its stderr.
fn serve_log(flags: &[&str]) -> String {
    let dir = tempfile::tempdir().unwrap();
    let database = format!("sqlite://{}", dir.path().join("kftune.sqlite").display());
    let mut child = Command::new(env!("CARGO_BIN_EXE_kftune"))
        .args(["serve", "--bind", "127.0.0.1:0", "--no-bundled", "--database", &database])
        .args(flags)
        .env_remove("RUST_LOG")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
    let base = line.trim().rsplit(' ').next().unwrap().to_string();
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    runtime.block_on(async {
        let client = reqwest::Client::new();
        assert_eq!(client.get(format!("{base}/healthz")).send().await.unwrap().status(), 200);
        assert_eq!(client.get(format!("{base}/api/nothing")).send().await.unwrap().status(), 404);
    });
    // The log is unbuffered: what was written is there when the process is stopped.
    child.kill().unwrap();
    child.wait().unwrap();
    let mut log = String::new();
    child.stderr.take().unwrap().read_to_string(&mut log).unwrap();
    log
}

#[test]
fn json_logs_are_one_object_a_line() {
    let log = serve_log(&["--log-format", "json"]);
    let lines: Vec<&str> = log.lines().filter(|l| !l.trim().is_empty()).collect();
    assert!(lines.len() >= 3, "{log}");
    for line in &lines {
        let value: serde_json::Value = serde_json::from_str(line).unwrap_or_else(|e| panic!("not JSON ({e}): {line}"));
        assert!(value["level"].is_string() && value["timestamp"].is_string(), "{line}");
    }
    assert!(
        lines.iter().any(|l| l.contains("/api/nothing") && l.contains("request")),
        "a request's log names its path: {log}"
    );
}

#[test]
fn text_logs_have_no_colour_off_a_terminal() {
    let log = serve_log(&[]);
    assert!(log.contains("serving"), "{log}");
    assert!(!log.contains('\u{1b}'), "ANSI escapes in a piped log: {log:?}");
}
