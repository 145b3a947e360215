//! The study settings `kftune tune` and `kftune validate` share: `--config FILE` and the
//! protocol flags of SPEC §13, turned into one [`StudyOverrides`] applied by the same
//! function the API uses.

use std::path::{Path, PathBuf};

use anyhow::Context;
use optimizer::protocol::Protocol;
use optimizer::study::{ConfigProblem, StudyConfig, StudyOverrides, Trim};

/// `--config` and the protocol flags.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct ProtocolFlags {
    /// A study configuration (JSON, the `config` object of a result); flags override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[arg(long, value_name = "SECONDS|PERCENT%", help = super::tune::with_default(
        "Discarded at each end of the trial: seconds (`2`) or a percentage of its duration (`10%`)",
        &format!("{} s", Protocol::default().trim_s)))]
    pub trim: Option<Trim>,
    #[arg(long, value_name = "N", help = super::tune::with_default("Start points per half", &Protocol::default().start_count.to_string()))]
    pub starts: Option<usize>,
    #[arg(long, value_name = "SECONDS", help = super::tune::with_default(
        "Seconds between consecutive start points", &Protocol::default().start_spacing_s.to_string()))]
    pub spacing: Option<f64>,
    #[arg(long, value_name = "SECONDS", help = super::tune::with_default("Window length in seconds", "the half minus the starts' spread"))]
    pub window: Option<f64>,
}

impl ProtocolFlags {
    /// Whether any protocol setting was given (a config file or a flag).
    pub fn any(&self) -> bool {
        self.config.is_some()
            || self.trim.is_some()
            || self.starts.is_some()
            || self.spacing.is_some()
            || self.window.is_some()
    }

    /// The protocol part of the overrides.
    pub fn overrides(&self) -> StudyOverrides {
        StudyOverrides {
            trim: self.trim,
            starts: self.starts,
            spacing: self.spacing,
            window: self.window,
            ..StudyOverrides::default()
        }
    }

    /// The `--config` file, or the defaults.
    pub fn base(&self) -> anyhow::Result<StudyConfig> {
        self.config.as_deref().map_or_else(|| Ok(StudyConfig::default()), read_config)
    }
}

/// Read a study configuration file.
pub fn read_config(path: &Path) -> anyhow::Result<StudyConfig> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} (--config) is not a study configuration", path.display()))
}

/// One line per problem, naming the flag that sets the field where there is one.
pub fn problem_lines(problems: &[ConfigProblem]) -> Vec<String> {
    problems
        .iter()
        .map(|p| match StudyOverrides::flag_for(&p.field) {
            Some(flag) => format!("{} ({flag}): {}", p.field, p.message),
            None => p.to_string(),
        })
        .collect()
}
