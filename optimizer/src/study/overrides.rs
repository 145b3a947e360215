//! Study overrides: the settings a user gives on top of a base configuration — `kftune tune`
//! and `kftune validate` flags over `--config`, and the flat fields of the API's study request
//! over its `config` object (SPEC §13). One type and one [`StudyOverrides::apply`], so the
//! command line and the service cannot drift apart.

use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::config::{Initialisation, Objective, StudyConfig, TuneInit};
use crate::filters::{FilterKind, Unreliable};
use crate::protocol::Protocol;

/// How much of each end of a trial the protocol discards: `--trim 2` (seconds) or
/// `--trim 10%` (of the trial's duration); in JSON a number (seconds) or such a string.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "TrimValue", into = "TrimValue")]
pub enum Trim {
    Seconds(f64),
    Percent(f64),
}

/// The JSON forms of a [`Trim`].
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(untagged)]
enum TrimValue {
    Number(f64),
    Text(String),
}

impl TryFrom<TrimValue> for Trim {
    type Error = String;
    fn try_from(v: TrimValue) -> Result<Self, String> {
        match v {
            TrimValue::Number(s) => Ok(Trim::Seconds(s)),
            TrimValue::Text(t) => t.parse(),
        }
    }
}

impl From<Trim> for TrimValue {
    fn from(t: Trim) -> Self {
        match t {
            Trim::Seconds(s) => TrimValue::Number(s),
            Trim::Percent(p) => TrimValue::Text(format!("{p}%")),
        }
    }
}

impl FromStr for Trim {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let t = s.trim();
        let (number, percent) = match t.strip_suffix('%') {
            Some(n) => (n.trim(), true),
            None => (t.strip_suffix('s').unwrap_or(t).trim(), false),
        };
        let x: f64 = number
            .parse()
            .map_err(|_| format!("expected seconds (e.g. 2) or a percentage of the trial (e.g. 10%), found {s:?}"))?;
        Ok(if percent { Trim::Percent(x) } else { Trim::Seconds(x) })
    }
}

/// Settings that override a base [`StudyConfig`]; `None` leaves the base's value.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StudyOverrides {
    pub filters: Option<Vec<FilterKind>>,
    pub calibrations: Option<Vec<String>>,
    pub population: Option<usize>,
    pub generations: Option<usize>,
    pub seed: Option<u64>,
    pub initialisation: Option<Initialisation>,
    pub unreliable: Option<Unreliable>,
    pub tune_p_theta: Option<bool>,
    /// A whole protocol, replacing the base's (the API's `protocol` object); the single
    /// protocol fields below apply after it.
    pub protocol: Option<Protocol>,
    pub trim: Option<Trim>,
    /// Start points per half.
    pub starts: Option<usize>,
    /// Seconds between start points.
    pub spacing: Option<f64>,
    /// Window length, seconds.
    pub window: Option<f64>,
    /// The GA's fitness (SPEC §16).
    pub objective: Option<Objective>,
    /// GA runs per unit of work from derived seeds (SPEC §16).
    pub restarts: Option<usize>,
    /// Seed part of the GA's initial population from the trial's rests (SPEC §16).
    pub seed_from_data: Option<bool>,
    /// The initialisation the GA tunes with: the study's own or cold (SPEC §16).
    pub tune_init: Option<TuneInit>,
}

impl StudyOverrides {
    /// Apply every override that is set to `config`. Values are not checked here;
    /// [`StudyConfig::check`] names any bad one by its configuration field.
    pub fn apply(&self, config: &mut StudyConfig) {
        if let Some(f) = &self.filters {
            config.filters = f.clone();
        }
        if let Some(c) = &self.calibrations {
            config.calibrations = c.clone();
        }
        if let Some(p) = self.population {
            config.ga.population = p;
        }
        if let Some(g) = self.generations {
            config.ga.generations = g;
        }
        if let Some(s) = self.seed {
            config.seed = s;
        }
        if let Some(i) = self.initialisation {
            config.initialisation = i;
        }
        if let Some(u) = self.unreliable {
            config.conventions.unreliable = u;
        }
        if let Some(t) = self.tune_p_theta {
            config.tune_p_theta = t;
        }
        if let Some(p) = self.protocol {
            config.protocol = p;
        }
        match self.trim {
            Some(Trim::Seconds(s)) => {
                config.protocol.trim_s = s;
                config.protocol.trim_percent = None;
            }
            Some(Trim::Percent(p)) => config.protocol.trim_percent = Some(p),
            None => {}
        }
        if let Some(n) = self.starts {
            config.protocol.start_count = n;
        }
        if let Some(s) = self.spacing {
            config.protocol.start_spacing_s = s;
        }
        if let Some(w) = self.window {
            config.protocol.window_s = Some(w);
        }
        if let Some(o) = self.objective {
            config.objective = o;
        }
        if let Some(k) = self.restarts {
            config.restarts = k;
        }
        if let Some(d) = self.seed_from_data {
            config.seed_from_data = d;
        }
        if let Some(t) = self.tune_init {
            config.tune_init = t;
        }
    }

    /// The command-line flag that sets a configuration field (as [`StudyConfig::check`]
    /// names it), so a problem can name the flag the user typed.
    pub fn flag_for(field: &str) -> Option<&'static str> {
        Some(match field {
            "filters" => "--filters",
            "calibrations" => "--calibrations",
            "ga.population" => "--population",
            "ga.generations" => "--generations",
            "seed" => "--seed",
            "protocol.trim_s" | "protocol.trim_percent" => "--trim",
            "protocol.start_count" => "--starts",
            "protocol.start_spacing_s" => "--spacing",
            "protocol.window_s" => "--window",
            "restarts" => "--restarts",
            f if f.starts_with("protocol (") => "--trim/--starts/--spacing/--window",
            _ => return None,
        })
    }

    /// `base` (or the defaults) with these overrides applied.
    pub fn applied_to(&self, base: Option<StudyConfig>) -> StudyConfig {
        let mut config = base.unwrap_or_default();
        self.apply(&mut config);
        config
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trim_parses_seconds_and_percentages_and_names_what_it_expected() {
        assert_eq!("2".parse::<Trim>(), Ok(Trim::Seconds(2.0)));
        assert_eq!("2.5s".parse::<Trim>(), Ok(Trim::Seconds(2.5)));
        assert_eq!("10%".parse::<Trim>(), Ok(Trim::Percent(10.0)));
        assert_eq!(" 7.5 % ".parse::<Trim>(), Ok(Trim::Percent(7.5)));
        let e = "ten".parse::<Trim>().unwrap_err();
        assert!(e.contains("percentage") && e.contains("\"ten\""), "{e}");
        let json: Trim = serde_json::from_str("3").unwrap();
        assert_eq!(json, Trim::Seconds(3.0));
        let json: Trim = serde_json::from_str("\"5%\"").unwrap();
        assert_eq!(json, Trim::Percent(5.0));
        assert!(serde_json::from_str::<Trim>("true").is_err());
    }

    #[test]
    fn protocol_fields_apply_after_a_whole_protocol_and_a_seconds_trim_clears_a_percentage() {
        let mut config = StudyConfig::default();
        config.protocol.trim_percent = Some(10.0);
        let o = StudyOverrides {
            protocol: Some(Protocol { start_count: 4, ..Protocol::default() }),
            starts: Some(3),
            trim: Some(Trim::Seconds(2.0)),
            spacing: Some(0.5),
            window: Some(6.0),
            tune_p_theta: Some(false),
            ..StudyOverrides::default()
        };
        config.tune_p_theta = true;
        o.apply(&mut config);
        let p = config.protocol;
        assert_eq!(
            (p.trim_s, p.trim_percent, p.start_count, p.start_spacing_s, p.window_s),
            (2.0, None, 3, 0.5, Some(6.0))
        );
        assert!(!config.tune_p_theta, "an override can set tune_p_theta back to false");
        StudyOverrides { trim: Some(Trim::Percent(5.0)), ..StudyOverrides::default() }.apply(&mut config);
        assert_eq!((config.protocol.trim_s, config.protocol.trim_percent), (2.0, Some(5.0)));
    }
}
