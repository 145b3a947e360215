//! The study protocol's time layout (SPEC §7): trim, halves, start points and windows.
//!
//! Only index arithmetic lives here, so that import can tell whether a trial is long enough
//! for a protocol before anything is stored; the study itself is in [`crate::study`].

use serde::{Deserialize, Serialize};

/// Which half of the trimmed trial.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Half {
    /// The first half: GA runs tune on its windows.
    Optimisation,
    /// The second half: tuned parameters are validated on its windows.
    Validation,
}

/// The protocol's timing, all configurable (defaults are the paper's).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Protocol {
    /// Seconds discarded at the start and at the end of the trial (10).
    pub trim_s: f64,
    /// Start points per half (6).
    pub start_count: usize,
    /// Seconds between consecutive start points (1).
    pub start_spacing_s: f64,
    /// Window length in seconds; `None` means half − (start_count − 1)·spacing, so the last
    /// window ends at the end of its half (15 s for the paper's 20 s halves).
    pub window_s: Option<f64>,
    /// The shortest window accepted, seconds (2).
    pub min_window_s: f64,
}

impl Default for Protocol {
    fn default() -> Self {
        Self { trim_s: 10.0, start_count: 6, start_spacing_s: 1.0, window_s: None, min_window_s: 2.0 }
    }
}

/// One window: samples `start..end` of the trial, inside `half_start..half_end`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Window {
    pub half: Half,
    /// Index of the start point within its half, 0-based.
    pub start_point: usize,
    /// First sample of the half (where a `warm` filter starts).
    pub half_start: usize,
    /// First sample of the window (where a `cold` filter starts, and scoring begins).
    pub start: usize,
    /// One past the last sample of the window.
    pub end: usize,
}

impl Window {
    pub fn len(&self) -> usize {
        self.end - self.start
    }
    pub fn is_empty(&self) -> bool {
        self.end == self.start
    }
}

/// The resolved layout of a protocol on a trial of `n` samples at `fs`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Layout {
    pub window_samples: usize,
    pub optimisation: Vec<Window>,
    pub validation: Vec<Window>,
}

impl Protocol {
    /// Check the settings themselves (field name, message).
    pub fn check(&self) -> Vec<(String, String)> {
        let mut out = Vec::new();
        let finite_nonneg = |x: f64| x.is_finite() && x >= 0.0;
        if !finite_nonneg(self.trim_s) {
            out.push(("protocol.trim_s".into(), format!("expected a finite number ≥ 0, found {}", self.trim_s)));
        }
        if self.start_count == 0 {
            out.push(("protocol.start_count".into(), "expected at least 1 start point".into()));
        }
        if !finite_nonneg(self.start_spacing_s) {
            out.push((
                "protocol.start_spacing_s".into(),
                format!("expected a finite number ≥ 0, found {}", self.start_spacing_s),
            ));
        }
        if let Some(w) = self.window_s
            && !(w.is_finite() && w > 0.0)
        {
            out.push(("protocol.window_s".into(), format!("expected a positive number, found {w}")));
        }
        if !(self.min_window_s.is_finite() && self.min_window_s > 0.0) {
            out.push((
                "protocol.min_window_s".into(),
                format!("expected a positive number, found {}", self.min_window_s),
            ));
        }
        out
    }

    /// The shortest trial (seconds) this protocol can be applied to.
    pub fn min_duration_s(&self) -> f64 {
        let spread = self.start_spacing_s * (self.start_count.saturating_sub(1)) as f64;
        let window = self.window_s.unwrap_or(self.min_window_s).max(self.min_window_s);
        2.0 * self.trim_s + 2.0 * (spread + window)
    }

    /// Lay the protocol out on a trial of `n` samples at `fs` Hz, or say why it does not fit.
    pub fn layout(&self, n: usize, fs: f64) -> Result<Layout, String> {
        if let Some((field, msg)) = self.check().into_iter().next() {
            return Err(format!("{field}: {msg}"));
        }
        let to_samples = |s: f64| (s * fs).round() as usize;
        let trim = to_samples(self.trim_s);
        let usable = n.saturating_sub(2 * trim);
        let half = usable / 2;
        let spacing = to_samples(self.start_spacing_s);
        let spread = spacing * (self.start_count - 1);
        let window = match self.window_s {
            Some(w) => to_samples(w),
            None => half.saturating_sub(spread),
        };
        let duration = n as f64 / fs;
        if window < to_samples(self.min_window_s) || spread + window > half || window == 0 {
            return Err(format!(
                "the trial is {duration:.1} s long; the protocol (trim {} s at each end, {} start points {} s apart, windows of {}) needs at least {:.1} s",
                self.trim_s,
                self.start_count,
                self.start_spacing_s,
                self.window_s.map_or_else(
                    || format!(
                        "half − {} s, at least {} s",
                        self.start_spacing_s * (self.start_count - 1) as f64,
                        self.min_window_s
                    ),
                    |w| format!("{w} s")
                ),
                self.min_duration_s()
            ));
        }
        let make = |h: Half, half_start: usize| {
            (0..self.start_count)
                .map(|p| Window {
                    half: h,
                    start_point: p,
                    half_start,
                    start: half_start + p * spacing,
                    end: half_start + p * spacing + window,
                })
                .collect::<Vec<_>>()
        };
        Ok(Layout {
            window_samples: window,
            optimisation: make(Half::Optimisation, trim),
            validation: make(Half::Validation, trim + half),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_layout_on_a_60_s_trial_at_50_hz() {
        let l = Protocol::default().layout(3000, 50.0).unwrap();
        assert_eq!(l.window_samples, 750);
        assert_eq!(l.optimisation.len(), 6);
        assert_eq!(l.optimisation[0].start, 500);
        assert_eq!(l.optimisation[5].start, 750);
        assert_eq!(l.optimisation[5].end, 1500);
        assert_eq!(l.validation[0].start, 1500);
        assert_eq!(l.validation[5].end, 2500);
        assert!(l.validation.iter().all(|w| w.half_start == 1500));
    }

    #[test]
    fn too_short_trials_are_refused_with_the_needed_length() {
        let p = Protocol::default();
        assert_eq!(p.min_duration_s(), 34.0);
        let e = p.layout(50 * 30, 50.0).unwrap_err();
        assert!(e.contains("30.0 s long") && e.contains("34.0 s"), "{e}");
        assert!(p.layout(50 * 34, 50.0).is_ok());
    }
}
