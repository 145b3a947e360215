//! The `kftune` command line (SPEC §13 — a contract: scripts depend on it).

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod cli;

#[derive(Parser)]
#[command(
    name = "kftune",
    version,
    about = "Tune and benchmark Kalman filters for sagittal-plane segment angles from IMUs"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the HTTP service and dashboard (SQLite in the working directory, bundled trial loaded on first start).
    Serve(cli::serve::ServeArgs),
    /// Run queued studies from a database (no HTTP), beside `kftune serve --no-worker` or more workers.
    Worker(cli::worker::WorkerArgs),
    /// Run a whole study offline on a trial directory and print Table 1.
    Tune(cli::tune::TuneArgs),
    /// Write a synthetic trial made by the simulator.
    Simulate(cli::simulate::SimulateArgs),
    /// Check a trial directory; print every problem (exit 1) or a one-line summary (exit 0).
    Validate(cli::validate::ValidateArgs),
    /// Measure filter evaluations per second.
    Bench(cli::bench::BenchArgs),
    /// Repeated-measures ANOVA of a long-format CSV table.
    Anova(cli::anova::AnovaArgs),
    /// Fit a calibration file from a calibration session (ferraris, turntable, multipose, temperature).
    Calibrate(cli::calibrate::CalibrateArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Serve(a) => cli::serve::run(a),
        Command::Worker(a) => cli::worker::run(a),
        Command::Tune(a) => cli::tune::run(a),
        Command::Simulate(a) => cli::simulate::run(a),
        Command::Validate(a) => cli::validate::run(a),
        Command::Bench(a) => cli::bench::run(a),
        Command::Anova(a) => cli::anova::run(a),
        Command::Calibrate(a) => cli::calibrate::run(a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
