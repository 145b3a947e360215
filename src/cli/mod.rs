//! One module per subcommand; each exposes its clap `Args` and `run`.

pub mod anova;
pub mod bench;
pub mod calibrate;
pub mod serve;
pub mod simulate;
pub mod study_flags;
pub mod tables;
pub mod tune;
pub mod validate;
pub mod worker;

/// How `serve` and `worker` write their log (to stderr).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// Human-readable lines; coloured only when stderr is a terminal.
    #[default]
    Text,
    /// One JSON object per line (for log collectors).
    Json,
}

/// Start the log: `RUST_LOG` if set, else `default_filter`; never ANSI colour unless stderr
/// is a terminal.
pub fn init_logs(format: LogFormat, default_filter: &str) {
    use std::io::IsTerminal;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter));
    let builder = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr);
    match format {
        LogFormat::Text => builder.with_ansi(std::io::stderr().is_terminal()).init(),
        LogFormat::Json => builder.json().with_current_span(true).init(),
    }
}
