//! The study protocol's time layout (SPEC §7): trim, halves, start points and windows.
//!
//! Only index arithmetic lives here, so that import can tell whether a trial is long enough
//! for a protocol before anything is stored; the study itself is in [`crate::study`].

use serde::{Deserialize, Serialize};

/// Which half of the trimmed trial.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Half {
    /// The first half: GA runs tune on its windows.
    Optimisation,
    /// The second half: tuned parameters are validated on its windows.
    Validation,
}

/// The largest number of start points per half a protocol may ask for. The paper uses 6;
/// every start point is a GA run per filter × calibration × trial, so this bounds the work
/// and the storage one request can cause.
pub const MAX_START_COUNT: usize = 100;

/// The largest duration (seconds) any protocol setting may have: a day. Real trials last
/// minutes; the bound keeps every seconds → samples product far from overflow.
pub const MAX_SECONDS: f64 = 86_400.0;

/// The protocol's timing, all configurable (defaults are the paper's).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields, default)]
pub struct Protocol {
    /// Seconds discarded at the start and at the end of the trial (10).
    pub trim_s: f64,
    /// Percent of the trial's duration discarded at each end instead of `trim_s` (0 ≤ p < 50);
    /// `None` uses `trim_s`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub trim_percent: Option<f64>,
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
        Self {
            trim_s: 10.0,
            trim_percent: None,
            start_count: 6,
            start_spacing_s: 1.0,
            window_s: None,
            min_window_s: 2.0,
        }
    }
}

/// One window: samples `start..end` of the trial, inside `half_start..half_end`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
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
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Layout {
    pub window_samples: usize,
    pub optimisation: Vec<Window>,
    pub validation: Vec<Window>,
}

impl Layout {
    /// Whether every window is non-empty and lies inside its half, the halves are
    /// `trim..trim + half` and `trim + half..trim + 2·half` of a trial of `n` samples, and
    /// no optimisation window reaches into the validation half. Returns what is wrong.
    pub fn check_inside_halves(&self, n: usize) -> Result<(), String> {
        let (Some(o), Some(v)) = (self.optimisation.first(), self.validation.first()) else {
            return Err("a layout needs windows in both halves".into());
        };
        let half =
            v.half_start.checked_sub(o.half_start).ok_or("the validation half starts before the optimisation half")?;
        let end = v.half_start.checked_add(half).ok_or("the validation half ends beyond usize")?;
        if end > n {
            return Err(format!("the validation half ends at sample {end}, beyond the trial's {n}"));
        }
        for (windows, half_start, kind) in
            [(&self.optimisation, o.half_start, Half::Optimisation), (&self.validation, v.half_start, Half::Validation)]
        {
            for w in windows {
                let inside = w.half == kind
                    && w.half_start == half_start
                    && half_start <= w.start
                    && w.start < w.end
                    && w.end <= half_start + half
                    && w.len() == self.window_samples;
                if !inside {
                    return Err(format!(
                        "window {w:?} is not a {}-sample window inside its half {half_start}..{}",
                        self.window_samples,
                        half_start + half
                    ));
                }
            }
        }
        Ok(())
    }
}

/// `seconds · fs` rounded to whole samples, or `None` when that does not fit a sample index.
fn to_samples(seconds: f64, fs: f64) -> Option<usize> {
    let x = (seconds * fs).round();
    // 2^52: exact in f64, and far below usize::MAX on 64-bit targets, so sums of a few such
    // counts are checked, not wrapped.
    (x.is_finite() && (0.0..=4_503_599_627_370_496.0).contains(&x)).then_some(x as usize)
}

impl Protocol {
    /// Check the settings themselves (field name, message): every number finite, within
    /// [`MAX_SECONDS`] / [`MAX_START_COUNT`], so laying the protocol out can neither overflow
    /// nor allocate without bound.
    pub fn check(&self) -> Vec<(String, String)> {
        let mut out = Vec::new();
        let mut seconds = |field: &str, x: f64, positive: bool| {
            let ok = x.is_finite() && x <= MAX_SECONDS && if positive { x > 0.0 } else { x >= 0.0 };
            if !ok {
                let lower = if positive { "> 0" } else { "≥ 0" };
                out.push((
                    format!("protocol.{field}"),
                    format!("expected seconds {lower} and ≤ {MAX_SECONDS}, found {x}"),
                ));
            }
        };
        seconds("trim_s", self.trim_s, false);
        seconds("start_spacing_s", self.start_spacing_s, false);
        if let Some(w) = self.window_s {
            seconds("window_s", w, true);
        }
        seconds("min_window_s", self.min_window_s, true);
        if let Some(p) = self.trim_percent
            && !(p.is_finite() && (0.0..50.0).contains(&p))
        {
            out.push(("protocol.trim_percent".into(), format!("expected a percentage ≥ 0 and < 50, found {p}")));
        }
        if !(1..=MAX_START_COUNT).contains(&self.start_count) {
            out.push((
                "protocol.start_count".into(),
                format!("expected 1 to {MAX_START_COUNT} start points, found {}", self.start_count),
            ));
        }
        out
    }

    /// The trim, in words, for messages.
    fn trim_text(&self) -> String {
        match self.trim_percent {
            Some(p) => format!("{p}%"),
            None => format!("{} s", self.trim_s),
        }
    }

    /// The shortest trial (seconds) this protocol can be applied to (up to rounding to samples).
    pub fn min_duration_s(&self) -> f64 {
        let spread = self.start_spacing_s * (self.start_count.saturating_sub(1)) as f64;
        let window = self.window_s.unwrap_or(self.min_window_s).max(self.min_window_s);
        let halves = 2.0 * (spread + window);
        match self.trim_percent {
            Some(p) => halves / (1.0 - 2.0 * p / 100.0),
            None => 2.0 * self.trim_s + halves,
        }
    }

    /// Lay the protocol out on a trial of `n` samples at `fs` Hz, or say why it does not fit.
    /// Every window lies inside its half (asserted: a window outside would silently score
    /// the wrong samples).
    pub fn layout(&self, n: usize, fs: f64) -> Result<Layout, String> {
        if let Some((field, msg)) = self.check().into_iter().next() {
            return Err(format!("{field}: {msg}"));
        }
        if !(fs.is_finite() && fs > 0.0) {
            return Err(format!("expected a positive sample rate, found {fs} Hz"));
        }
        let duration = n as f64 / fs;
        let too_short = || {
            format!(
                "the trial is {duration:.1} s long; the protocol (trim {} at each end, {} start points {} s apart, windows of {}) needs at least {:.1} s",
                self.trim_text(),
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
            )
        };
        let too_long = |what: &str| format!("{what} at {fs} Hz does not fit a sample count");
        let trim = match self.trim_percent {
            Some(p) => to_samples(duration * p / 100.0, fs).ok_or_else(|| too_long("the trim"))?,
            None => to_samples(self.trim_s, fs).ok_or_else(|| too_long("the trim"))?,
        };
        let spacing = to_samples(self.start_spacing_s, fs).ok_or_else(|| too_long("the start spacing"))?;
        let min_window = to_samples(self.min_window_s, fs).ok_or_else(|| too_long("the shortest window"))?;
        let usable = n.checked_sub(trim.checked_mul(2).ok_or_else(too_short)?).ok_or_else(too_short)?;
        let half = usable / 2;
        let spread = spacing.checked_mul(self.start_count - 1).ok_or_else(too_short)?;
        let window = match self.window_s {
            Some(w) => to_samples(w, fs).ok_or_else(|| too_long("the window"))?,
            None => half.checked_sub(spread).ok_or_else(too_short)?,
        };
        let fits = spread.checked_add(window).is_some_and(|needed| needed <= half);
        if window == 0 || window < min_window || !fits {
            return Err(too_short());
        }
        // From here on nothing overflows: every index is at most trim + 2·half ≤ n.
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
        let layout = Layout {
            window_samples: window,
            optimisation: make(Half::Optimisation, trim),
            validation: make(Half::Validation, trim + half),
        };
        if let Err(e) = layout.check_inside_halves(n) {
            panic!("protocol layout invariant broken for {self:?} on {n} samples at {fs} Hz: {e}");
        }
        Ok(layout)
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

    #[test]
    fn the_requests_of_issue_17_are_refused_before_any_layout() {
        let huge =
            Protocol { start_count: 1_000_000_000, start_spacing_s: 0.0, window_s: Some(2.0), ..Protocol::default() };
        let problems = huge.check();
        assert!(problems.iter().any(|(f, m)| f == "protocol.start_count" && m.contains("1000000000")), "{problems:?}");
        for spacing in [1.8446744073709552e17, 1e300] {
            let p = Protocol { start_spacing_s: spacing, window_s: Some(2.0), ..Protocol::default() };
            let problems = p.check();
            assert!(problems.iter().any(|(f, _)| f == "protocol.start_spacing_s"), "{problems:?}");
            assert!(p.layout(50 * 3600, 50.0).is_err());
        }
    }

    #[test]
    fn a_huge_sample_rate_is_refused_not_wrapped() {
        let e = Protocol::default().layout(3000, 1e300).unwrap_err();
        assert!(e.contains("does not fit"), "{e}");
    }

    #[test]
    fn a_percentage_trim_is_a_fraction_of_the_trial_at_each_end() {
        // 22 s at 100 Hz, 10 % → 2.2 s = 220 samples each end; halves of 880 samples.
        let p = Protocol { trim_percent: Some(10.0), start_count: 3, ..Protocol::default() };
        let l = p.layout(2200, 100.0).unwrap();
        assert_eq!(l.optimisation[0].half_start, 220);
        assert_eq!(l.validation[0].half_start, 220 + 880);
        assert_eq!(l.window_samples, 880 - 2 * 100);
        l.check_inside_halves(2200).unwrap();
        // min_duration_s inverts the layout: just long enough fits, a little shorter does not.
        let p = Protocol { trim_percent: Some(10.0), start_count: 3, window_s: Some(4.0), ..Protocol::default() };
        assert!((p.min_duration_s() - 15.0).abs() < 1e-9, "{}", p.min_duration_s());
        assert!(p.layout(1500, 100.0).is_ok());
        assert!(p.layout(1490, 100.0).is_err());
    }

    #[test]
    fn a_short_trial_fits_a_short_protocol() {
        // 22 s, trim 2 s, 3 starts 1 s apart: halves of 9 s, windows of 7 s.
        let p = Protocol { trim_s: 2.0, start_count: 3, ..Protocol::default() };
        let l = p.layout(22 * 50, 50.0).unwrap();
        assert_eq!((l.window_samples, l.optimisation.len()), (350, 3));
        assert_eq!(l.optimisation[2].end, 100 + 450);
        assert_eq!(l.validation[2].end, 100 + 900);
    }

    fn seconds() -> impl proptest::strategy::Strategy<Value = f64> {
        use proptest::prelude::*;
        prop_oneof![
            4 => 0.0..40.0f64,
            1 => any::<f64>(),
            1 => Just(1.8446744073709552e17),
            1 => Just(1e300),
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => Just(-1.0),
            1 => Just(MAX_SECONDS),
        ]
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(2000))]
        /// Arbitrary protocol numbers on arbitrary trials: either problems, or windows inside
        /// their halves — never a panic, never an optimisation window in the validation half.
        #[test]
        fn arbitrary_protocols_give_problems_or_windows_inside_their_halves(
            trim_s in seconds(),
            trim_percent in proptest::option::of(proptest::prop_oneof![0.0..60.0f64, proptest::prelude::any::<f64>()]),
            start_count in proptest::prop_oneof![0usize..12, proptest::prelude::any::<usize>()],
            start_spacing_s in seconds(),
            window_s in proptest::option::of(seconds()),
            min_window_s in seconds(),
            n in proptest::prop_oneof![0usize..20_000, proptest::prelude::any::<usize>()],
            fs in proptest::prop_oneof![1.0..2000.0f64, proptest::prelude::any::<f64>()],
        ) {
            let p = Protocol { trim_s, trim_percent, start_count, start_spacing_s, window_s, min_window_s };
            let problems = p.check();
            match p.layout(n, fs) {
                Err(e) => proptest::prop_assert!(!e.is_empty()),
                Ok(l) => {
                    proptest::prop_assert!(problems.is_empty(), "{problems:?}");
                    proptest::prop_assert!(l.check_inside_halves(n).is_ok());
                    proptest::prop_assert_eq!(l.optimisation.len(), start_count);
                    proptest::prop_assert_eq!(l.validation.len(), start_count);
                    let last = l.optimisation[start_count - 1];
                    proptest::prop_assert!(last.end <= l.validation[0].half_start);
                    proptest::prop_assert!(l.window_samples as f64 >= (min_window_s * fs).round());
                }
            }
        }
    }
}
