//! README.md's "A short tour" and the service block below it, run as written: the commands
//! are read from the README's `sh` blocks (so this test breaks when the README changes and
//! stops being true), each runs with the built binary for `kftune`, and each must exit 0.
//!
//! What the test changes, and why — everything else runs unmodified:
//! - `cargo build …` and `alias kftune=…` are skipped: cargo built the binary this test runs.
//! - `kftune bench …` is skipped: a benchmark (minutes of timing), not a check.
//! - `kftune tune` lines without `--population`/`--generations` get `--population 8
//!   --generations 3` (the missing ones): the study is the same, only the GA is short, so
//!   the tour costs seconds in CI.
//! - `/tmp/…` paths and bare `*.csv`/`*.json` file names (`stats.csv`, `cal.json`) are
//!   redirected into a temporary directory; commands run from the repository root (so
//!   `datasets/…` and `../shared/…` resolve as in the README).
//! - `kftune serve &` is the test's own `kftune serve` on a free port with a fresh SQLite
//!   database, and `localhost:8080` in the curl lines is that port. The service block runs
//!   first: it submits study 1 and follows it to `completed`, which the tour's
//!   `curl … /api/studies/1/statistics?format=csv` line then downloads.
//! - The `calibrate` line reads ../shared/data; it is skipped with a message when that is
//!   absent, unless `KFTUNE_REQUIRE_SHARED=1`.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::Server;

/// A command of a README `sh` block: its words and the README line it starts on.
#[derive(Clone, Debug, PartialEq)]
struct Line {
    number: usize,
    words: Vec<String>,
    /// Ended with `&` (run in the background).
    background: bool,
}

impl Line {
    fn text(&self) -> String {
        self.words.join(" ")
    }

    fn is(&self, program: &str, subcommand: &str) -> bool {
        self.words.first().is_some_and(|w| w == program) && self.words.get(1).is_some_and(|w| w == subcommand)
    }
}

/// The shell words of `text`: blanks separate words, `'…'` and `"…"` quote, `#` at the start
/// of a word begins a comment, a final `&` sends the command to the background. Anything
/// else of the shell (variables, pipes, redirections, lists, substitutions) is refused, so
/// a README that starts to use it fails here instead of being run wrongly.
fn shell_words(text: &str) -> Result<(Vec<String>, bool), String> {
    let mut words = Vec::new();
    let mut word: Option<String> = None;
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            ' ' | '\t' => words.extend(word.take()),
            '#' if word.is_none() => break,
            '\'' | '"' => {
                let quoted = word.get_or_insert_with(String::new);
                loop {
                    match chars.next() {
                        Some(q) if q == c => break,
                        Some('$' | '`' | '\\') if c == '"' => return Err(format!("unsupported expansion in {text:?}")),
                        Some(other) => quoted.push(other),
                        None => return Err(format!("unterminated quote in {text:?}")),
                    }
                }
            }
            '$' | '`' | '|' | ';' | '<' | '>' | '(' | ')' | '\\' | '*' | '?' | '~' => {
                return Err(format!("unsupported shell syntax {c:?} in {text:?}"));
            }
            '&' => {
                words.extend(word.take());
                let rest: String = chars.collect();
                let rest = rest.trim();
                if !(rest.is_empty() || rest.starts_with('#')) {
                    return Err(format!("only a final & is supported, in {text:?}"));
                }
                return Ok((words, true));
            }
            other => word.get_or_insert_with(String::new).push(other),
        }
    }
    words.extend(word);
    Ok((words, false))
}

/// The commands of the `sh` block that follows `after` in `readme` (continuation lines
/// joined; comments and blank lines dropped).
fn block_commands(readme: &str, after: &str) -> Vec<Line> {
    let start = readme.find(after).unwrap_or_else(|| panic!("README.md has no {after:?}"));
    let first_line = readme[..start].lines().count();
    let mut lines = readme[start..].lines().enumerate().map(|(i, l)| (first_line + 1 + i, l));
    lines.by_ref().find(|(_, l)| l.trim() == "```sh").unwrap_or_else(|| panic!("no ```sh block after {after:?}"));
    let mut commands = Vec::new();
    let mut pending: Option<(usize, String)> = None;
    for (number, line) in lines {
        if line.trim() == "```" {
            assert!(pending.is_none(), "README.md line {number}: the block ends inside a continued command");
            return commands;
        }
        let (start, mut text) = pending.take().unwrap_or((number, String::new()));
        let trimmed = line.trim();
        if let Some(continued) = trimmed.strip_suffix('\\') {
            text.push_str(continued);
            text.push(' ');
            pending = Some((start, text));
            continue;
        }
        text.push_str(trimmed);
        let (words, background) = shell_words(&text).unwrap_or_else(|e| panic!("README.md line {start}: {e}"));
        if !words.is_empty() {
            commands.push(Line { number: start, words, background });
        }
    }
    panic!("the sh block after {after:?} does not end");
}

/// Where the test runs things and puts the tour's files.
struct Tour {
    repo: PathBuf,
    tmp: PathBuf,
    /// `host:port` of the test's server, for the curl lines.
    server: Option<String>,
}

/// What the test does with one README command.
enum Plan {
    Run(Command),
    Skip(String),
}

impl Tour {
    /// A word as the test passes it: `/tmp/…` and bare `*.csv`/`*.json` names into the
    /// temporary directory, `localhost:8080` to the test's server.
    fn word(&self, word: &str) -> String {
        if let Some(rest) = word.strip_prefix("/tmp/") {
            return self.tmp.join(rest).display().to_string();
        }
        let bare_file =
            !word.contains('/') && !word.starts_with('-') && (word.ends_with(".csv") || word.ends_with(".json"));
        if bare_file {
            return self.tmp.join(word).display().to_string();
        }
        match &self.server {
            Some(server) if word.contains("localhost:8080") => word.replace("localhost:8080", server),
            _ => word.to_string(),
        }
    }

    fn plan(&self, line: &Line) -> Plan {
        let w = &line.words;
        let program = w[0].as_str();
        if program == "cargo" && w.get(1).is_some_and(|s| s == "build") {
            return Plan::Skip("cargo built the binary this test runs".into());
        }
        if program == "alias" {
            return Plan::Skip("`kftune` is the binary cargo built for this test".into());
        }
        if line.is("kftune", "bench") {
            return Plan::Skip("a benchmark (minutes of timing), not a check".into());
        }
        let mut words: Vec<String> = w[1..].iter().map(|a| self.word(a)).collect();
        if line.is("kftune", "tune") {
            for (flag, value) in [("--population", "8"), ("--generations", "3")] {
                if !w.iter().any(|a| a == flag) {
                    words.extend([flag.to_string(), value.to_string()]);
                }
            }
        }
        if line.is("kftune", "calibrate") && w.iter().any(|a| a.starts_with("../shared/")) {
            let shared = self.repo.join("../shared/data");
            if !shared.is_dir() {
                let required = std::env::var_os("KFTUNE_REQUIRE_SHARED").is_some_and(|v| !v.is_empty() && v != "0");
                assert!(!required, "KFTUNE_REQUIRE_SHARED is set but {} is absent", shared.display());
                return Plan::Skip(format!(
                    "SKIPPED: {} is absent — the calibrate line was not checked",
                    shared.display()
                ));
            }
        }
        let mut command = match program {
            "kftune" => Command::new(env!("CARGO_BIN_EXE_kftune")),
            "curl" => {
                assert!(self.server.is_some(), "README.md line {}: a curl line needs the service running", line.number);
                Command::new("curl")
            }
            other => panic!("README.md line {}: the test does not know how to run {other:?}", line.number),
        };
        command.args(words).current_dir(&self.repo).env("NO_COLOR", "1").env_remove("KFTUNE_API_TOKEN");
        Plan::Run(command)
    }
}

/// What one command printed.
struct Ran {
    stdout: String,
}

/// Run `command` for README line `line` (at most `limit`); it must exit 0.
fn run(line: &Line, mut command: Command, tmp: &Path, limit: Duration) -> Ran {
    let out = tmp.join(format!("line-{}.stdout", line.number));
    let err = tmp.join(format!("line-{}.stderr", line.number));
    command.stdout(std::fs::File::create(&out).unwrap()).stderr(std::fs::File::create(&err).unwrap());
    command.stdin(Stdio::null());
    let started = Instant::now();
    let mut child = command.spawn().unwrap_or_else(|e| panic!("README.md line {}: cannot start it: {e}", line.number));
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if started.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("README.md line {} did not finish in {limit:?}: {}", line.number, line.text());
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let stdout = std::fs::read_to_string(&out).unwrap_or_default();
    let stderr = std::fs::read_to_string(&err).unwrap_or_default();
    assert!(
        status.success(),
        "README.md line {} ({}) exited with {status}\n--- stdout ---\n{stdout}\n--- stderr ---\n{stderr}",
        line.number,
        line.text()
    );
    println!("ran  line {:>3} in {:>5.1} s: {}", line.number, started.elapsed().as_secs_f64(), line.text());
    Ran { stdout }
}

/// `kftune anova` printed an ANOVA table with a row per factor.
fn assert_anova_table(line: &Line, stdout: &str) {
    assert!(
        stdout.contains("Tests of within-subjects effects"),
        "README.md line {}: no ANOVA table\n{stdout}",
        line.number
    );
    for (i, word) in line.words.iter().enumerate() {
        if word == "--factor" {
            let factor = &line.words[i + 1];
            assert!(
                stdout.contains(&format!("Factor {factor}:")),
                "line {}: no factor {factor}\n{stdout}",
                line.number
            );
            assert!(
                stdout.contains(&format!("Error({factor})")),
                "line {}: no error row of {factor}\n{stdout}",
                line.number
            );
        }
    }
}

const LIMIT: Duration = Duration::from_secs(600);

#[test]
fn the_readme_tour_runs_as_written_on_the_files_it_makes() {
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let readme = std::fs::read_to_string(repo.join("README.md")).unwrap();
    let tour_lines = block_commands(&readme, "## A short tour");
    let service_lines = block_commands(&readme, "The service (`kftune serve`)");
    assert!(tour_lines.len() >= 10, "the tour has {} commands: {tour_lines:?}", tour_lines.len());
    assert!(
        Command::new("curl").arg("--version").stdout(Stdio::null()).status().is_ok_and(|s| s.success()),
        "curl is not installed; the README's tour uses it"
    );
    let dir = tempfile::tempdir().unwrap();
    let tmp = dir.path().to_path_buf();

    // The service block: `kftune serve &` is the test's server; the curls run against it.
    let serve = &service_lines[0];
    assert!(
        serve.is("kftune", "serve") && serve.background,
        "the service block starts with `kftune serve &`: {serve:?}"
    );
    let server = Server::start(&tmp.join("kftune.sqlite"), &tmp.join("serve.log"), &[]);
    println!("replaced line {:>3} by `kftune serve` at {}: {}", serve.number, server.base, serve.text());
    let host = server.base.trim_start_matches("http://").replace("127.0.0.1", "localhost");
    let tour = Tour { repo: repo.clone(), tmp: tmp.clone(), server: Some(host) };
    for line in &service_lines[1..] {
        assert!(!line.background, "README.md line {}: only `kftune serve` runs in the background", line.number);
        let Plan::Run(command) = tour.plan(line) else {
            panic!("README.md line {}: nothing to skip here", line.number)
        };
        let ran = run(line, command, &tmp, LIMIT);
        let url = line.words.iter().find(|w| w.contains("localhost:8080")).map(String::as_str).unwrap_or_default();
        if url.ends_with("/api/studies") {
            let created: serde_json::Value = serde_json::from_str(&ran.stdout).unwrap_or_else(|e| {
                panic!("line {}: not JSON ({e}): {}\n{}", line.number, ran.stdout, server.log_tail())
            });
            assert_eq!(created["id"], 1, "the README's later lines use study 1: {created}");
        } else if url.ends_with("/events") {
            assert!(
                ran.stdout.contains("event: completed"),
                "line {}: the study did not complete\n{}\n{}",
                line.number,
                ran.stdout,
                server.log_tail()
            );
        } else if url.contains("format=csv") {
            let header = ran.stdout.lines().next().unwrap_or_default();
            assert!(
                header.contains(',') && ran.stdout.lines().count() > 1,
                "line {}: not a CSV table: {}",
                line.number,
                ran.stdout
            );
        }
    }

    // The tour, in order, on the files it makes itself.
    let mut skipped = Vec::new();
    for line in &tour_lines {
        assert!(!line.background, "README.md line {}: nothing in the tour runs in the background", line.number);
        match tour.plan(line) {
            Plan::Skip(why) => {
                println!("skip line {:>3} ({why}): {}", line.number, line.text());
                skipped.push(line.number);
            }
            Plan::Run(command) => {
                let ran = run(line, command, &tmp, LIMIT);
                if line.is("kftune", "anova") {
                    assert_anova_table(line, &ran.stdout);
                }
                if line.is("kftune", "tune") && line.words.iter().any(|w| w == "--json") {
                    let path = tmp.join("study.json");
                    let result: serde_json::Value =
                        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
                    assert!(result["table1"]["rows"].as_array().is_some_and(|r| !r.is_empty()), "{path:?} has Table 1");
                }
            }
        }
    }
    let anova_lines = tour_lines.iter().filter(|l| l.is("kftune", "anova")).count();
    assert!(anova_lines >= 3, "the tour's ANOVA lines: {anova_lines}");
    drop(server);
}

#[test]
fn shell_words_are_split_as_the_shell_does_or_refused() {
    let words = |t: &str| shell_words(t).unwrap();
    let strings = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    assert_eq!(words("kftune tune a  --seed 1"), (strings(&["kftune", "tune", "a", "--seed", "1"]), false));
    assert_eq!(
        words(r#"curl -H 'content-type: application/json' x -d '{"a": [1]}'"#),
        (strings(&["curl", "-H", "content-type: application/json", "x", "-d", r#"{"a": [1]}"#]), false)
    );
    assert_eq!(words("kftune serve &   # 127.0.0.1:8080"), (strings(&["kftune", "serve"]), true));
    assert_eq!(words("a b#c # comment"), (strings(&["a", "b#c"]), false));
    assert_eq!(words("--trim 10%"), (strings(&["--trim", "10%"]), false));
    for refused in ["a | b", "a > f", "echo $HOME", "a && b", "a; b", "ls *.csv", "'open", "a & b"] {
        assert!(shell_words(refused).is_err(), "{refused:?} must be refused");
    }
}

#[test]
fn a_block_joins_continued_lines_and_drops_comments() {
    let readme = "intro\n## Tour\n\n```sh\n# a comment\nkftune a \\\n  --b c\n\nkftune d\n```\n";
    let lines = block_commands(readme, "## Tour");
    let words: Vec<Vec<&str>> = lines.iter().map(|l| l.words.iter().map(String::as_str).collect()).collect();
    assert_eq!(words, vec![vec!["kftune", "a", "--b", "c"], vec!["kftune", "d"]]);
    assert_eq!(lines.iter().map(|l| l.number).collect::<Vec<_>>(), vec![6, 9], "README line numbers, 1-based");
}
