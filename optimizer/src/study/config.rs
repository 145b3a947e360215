//! Study configuration: what to tune, how, and with which protocol (SPEC §7, §13).

use serde::{Deserialize, Serialize};

use crate::filters::{Conventions, FilterKind};
use crate::ga::GaConfig;
use crate::ga::space::Bounds;
use crate::protocol::Protocol;

/// How each window's filter is started (SPEC §7).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "lowercase")]
pub enum Initialisation {
    /// The paper's: each window starts a fresh filter, gyro angle from the accelerometer.
    #[default]
    Cold,
    /// The filter runs from the start of its half and only the window is scored — what a
    /// controller that has been on for a while sees.
    Warm,
}

/// What one GA run's fitness is (SPEC §16).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub enum Objective {
    /// The paper's: one GA run per optimisation window, fitness = that window's mean RMSE.
    /// `--objective window --restarts 1` reproduces the paper's study.
    Window,
    /// One GA run per filter × calibration, fitness = the mean RMSE over every optimisation
    /// window of every trial: fewer parameters fitted per window, so less is learnt by heart.
    /// The default, chosen by measurement (docs/results.md, "Do the verdicts hold?"): on the
    /// bundled trial, cold, it validates best and moves least between seeds.
    #[default]
    Pooled,
}

impl Objective {
    pub fn name(self) -> &'static str {
        match self {
            Objective::Window => "window",
            Objective::Pooled => "pooled",
        }
    }
}

impl std::str::FromStr for Objective {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "window" => Ok(Objective::Window),
            "pooled" => Ok(Objective::Pooled),
            _ => Err(format!("expected window or pooled, found {s:?}")),
        }
    }
}

/// Which initialisation the GA's training windows use (SPEC §16). Validation always uses the
/// study's `initialisation`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub enum TuneInit {
    /// The study's own `initialisation`, for tuning as for validation (`--tune-init same`
    /// reproduces warm studies from before this option).
    Same,
    /// Tune on cold-started windows, whatever the validation's initialisation — the default,
    /// chosen by measurement, and for a cold study (the paper's) the same as `Same`. For a
    /// warm study the six optimisation windows of a half are one filter run scored over
    /// overlapping stretches (one start transient, one 20 s stretch to learn by heart); six
    /// cold windows are six independent starts, and the parameters tuned on them validate
    /// better warm, for every filter and seed measured (docs/results.md, "Do the verdicts
    /// hold?").
    #[default]
    Cold,
}

impl TuneInit {
    pub fn name(self) -> &'static str {
        match self {
            TuneInit::Same => "same",
            TuneInit::Cold => "cold",
        }
    }
}

/// The most restarts (GA runs from derived seeds per unit of work) a study may ask for.
pub const MAX_RESTARTS: usize = 64;

/// How calibrations enter the repeated-measures ANOVA.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum CalibrationFactor {
    /// One level per protocol group (`simplified`, `complex`, …), averaging the calibrations
    /// in each — the paper's choice.
    #[default]
    ByGroup,
    /// One level per calibration.
    AllLevels,
}

/// Statistics settings.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields, default)]
pub struct StatisticsConfig {
    pub calibration_factor: CalibrationFactor,
    /// Filters in the ANOVA; empty means the study's Kalman filters.
    pub filters: Vec<FilterKind>,
}

/// Everything that defines a study besides its trials.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields, default)]
pub struct StudyConfig {
    /// Filters to tune (default: local, matricial, markovian and the complementary peer).
    pub filters: Vec<FilterKind>,
    /// Calibrations by name; empty means all the trial carries.
    pub calibrations: Vec<String>,
    /// The seed every random draw of the study flows from.
    pub seed: u64,
    pub ga: GaConfig,
    pub protocol: Protocol,
    pub initialisation: Initialisation,
    pub conventions: Conventions,
    pub bounds: Bounds,
    /// Let the GA tune p_θ (P₀'s angle variance) too.
    pub tune_p_theta: bool,
    pub statistics: StatisticsConfig,
    /// A window whose reference (with gaps, SPEC §3) scores less than this fraction of its
    /// samples for some segment is a problem with the study, not a quietly thin score.
    pub min_scored_fraction: f64,
    /// The GA's fitness: all optimisation windows pooled (the default) or one window (the
    /// paper's).
    pub objective: Objective,
    /// GA runs per unit of work, each from its own derived seed; the best training fitness
    /// is kept and the spread between them reported. 1 = the paper's single run.
    pub restarts: usize,
    /// Start a quarter of each GA run's initial population at what the trial's rests say
    /// about σ²g, σ²a, ζ (and σ²bg, κ where estimable): `study::physics`.
    pub seed_from_data: bool,
    /// The initialisation of the GA's training windows: the study's own (`same`) or `cold`.
    pub tune_init: TuneInit,
}

impl Default for StudyConfig {
    fn default() -> Self {
        Self {
            filters: FilterKind::DEFAULT.to_vec(),
            calibrations: Vec::new(),
            seed: 1,
            ga: GaConfig::default(),
            protocol: Protocol::default(),
            initialisation: Initialisation::Cold,
            conventions: Conventions::default(),
            bounds: Bounds::default(),
            tune_p_theta: false,
            statistics: StatisticsConfig::default(),
            min_scored_fraction: 0.5,
            objective: Objective::Pooled,
            restarts: 1,
            seed_from_data: false,
            tune_init: TuneInit::Cold,
        }
    }
}

/// A problem with a study configuration, naming the field.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ConfigProblem {
    pub field: String,
    pub message: String,
}

impl std::fmt::Display for ConfigProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.field, self.message)
    }
}

impl StudyConfig {
    /// Problems with the settings on their own (the trial-dependent checks are in `Study::new`).
    pub fn check(&self) -> Vec<ConfigProblem> {
        let mut out: Vec<ConfigProblem> = Vec::new();
        let mut push = |field: &str, message: String| out.push(ConfigProblem { field: field.into(), message });
        if self.filters.is_empty() {
            push("filters", "expected at least one filter".into());
        }
        let mut seen = std::collections::BTreeSet::new();
        for f in &self.filters {
            if !seen.insert(*f) {
                push("filters", format!("{f} is listed twice"));
            }
        }
        let mut seen = std::collections::BTreeSet::new();
        for c in &self.calibrations {
            if !seen.insert(c) {
                push("calibrations", format!("{c} is listed twice"));
            }
        }
        if !(1..=MAX_RESTARTS).contains(&self.restarts) {
            push("restarts", format!("expected 1 to {MAX_RESTARTS} restarts, found {}", self.restarts));
        }
        for (f, m) in self.ga.check() {
            push(&f, m);
        }
        for (f, m) in self.protocol.check() {
            push(&f, m);
        }
        if let Err(m) = self.bounds.check() {
            let (f, m) =
                m.split_once(": ").map(|(a, b)| (a.to_string(), b.to_string())).unwrap_or(("bounds".into(), m));
            push(&f, m);
        }
        let c = &self.conventions;
        if !(c.gravity.is_finite() && c.gravity > 0.0) {
            push("conventions.gravity", format!("expected a positive number, found {}", c.gravity));
        }
        if !(c.p0.p_theta.is_finite() && c.p0.p_theta > 0.0) {
            push("conventions.p0.p_theta", format!("expected a positive number, found {}", c.p0.p_theta));
        }
        if !(c.p0.p_b.is_finite() && c.p0.p_b > 0.0) {
            push("conventions.p0.p_b", format!("expected a positive number, found {}", c.p0.p_b));
        }
        if let crate::inputs::InitialAngle::MeanOver { samples } = c.initial_angle
            && samples == 0
        {
            push("conventions.initial_angle.samples", "expected at least 1 sample".into());
        }
        if !(self.min_scored_fraction > 0.0 && self.min_scored_fraction <= 1.0) {
            push("min_scored_fraction", format!("expected a fraction in (0, 1], found {}", self.min_scored_fraction));
        }
        for f in &self.statistics.filters {
            if !self.filters.contains(f) {
                push("statistics.filters", format!("{f} is not among the study's filters"));
            }
        }
        out
    }
}
