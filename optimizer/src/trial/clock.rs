//! The IMU clock (SPEC §3): its time stamps are the trial's common time base, so they are
//! checked against the nominal rate, and small faults — a few dropped samples, jitter within
//! a fraction of the period T — are repaired onto the nominal clock when the manifest's
//! `imu.clock_repair` allows it. Larger faults are problems, never silently resampled.
//!
//! The nominal clock is `t₀ + k·T`, anchored at the mean offset of the stamps from their
//! ticks so that jitter of the first stamp does not shift the whole trial.

use super::manifest::ClockRepair;

/// Below this distance from its tick (as a fraction of T) a stamp is on the nominal clock:
/// decimal time stamps are never exact, and such a clock is kept as recorded.
const ON_TICK: f64 = 1e-6;

/// What to do with the IMU clock.
#[derive(Debug, PartialEq)]
pub(crate) enum ClockVerdict {
    /// The stamps are fine as recorded.
    AsRecorded,
    /// Resample every IMU column from the recorded stamps onto `grid`; `summary` says what
    /// was repaired (stored with the trial and shown by `kftune validate`).
    Repair { grid: Vec<f64>, summary: String },
    /// Faults: (sample index, message). The clock cannot be used.
    Faults(Vec<(usize, String)>),
}

/// Check (and plan the repair of) strictly increasing, finite stamps `t` (seconds) against
/// the nominal rate `fs`.
pub(crate) fn check_clock(t: &[f64], fs: f64, repair: Option<&ClockRepair>) -> ClockVerdict {
    let period = 1.0 / fs;
    let Some(limits) = repair else {
        let faults: Vec<(usize, String)> = t
            .windows(2)
            .enumerate()
            .filter(|(_, w)| ((w[1] - w[0]) - period).abs() > 0.25 * period)
            .map(|(k, w)| {
                (
                    k + 1,
                    format!(
                        "irregular time step: expected {period:.6} s (imu.sample_rate_hz = {fs}) within 25%, found a step of {:.6} s (dropped samples and jitter can be repaired: see imu.clock_repair)",
                        w[1] - w[0]
                    ),
                )
            })
            .collect();
        return if faults.is_empty() { ClockVerdict::AsRecorded } else { ClockVerdict::Faults(faults) };
    };
    let t0 = t[0];
    let ticks: Vec<f64> = t.iter().map(|&x| ((x - t0) * fs).round()).collect();
    let mut faults = Vec::new();
    for k in 1..t.len() {
        if ticks[k] <= ticks[k - 1] {
            faults.push((
                k,
                format!("two time stamps fall on one tick of the {fs} Hz clock ({} s and {} s)", t[k - 1], t[k]),
            ));
        }
    }
    let anchor = t0 + t.iter().zip(&ticks).map(|(x, k)| x - t0 - k * period).sum::<f64>() / t.len() as f64;
    let mut worst = (0.0f64, 0usize);
    for (i, (x, k)) in t.iter().zip(&ticks).enumerate() {
        let jitter = (x - anchor - k * period).abs() / period;
        if jitter > limits.max_jitter_fraction {
            faults.push((i, format!(
                "the time stamp {x} s is {jitter:.3} T from its tick of the {fs} Hz clock, beyond imu.clock_repair.max_jitter_fraction = {}",
                limits.max_jitter_fraction
            )));
        }
        if jitter > worst.0 {
            worst = (jitter, i);
        }
    }
    let last_tick = ticks[t.len() - 1];
    let dropped = last_tick - (t.len() - 1) as f64;
    // A repair may at most double the recording: the bound on what the grid allocates.
    let allowed = (limits.max_dropped_samples as f64).min(t.len() as f64);
    if dropped > allowed {
        faults.push((0, format!(
            "{dropped} samples are missing from the {fs} Hz clock, more than imu.clock_repair.max_dropped_samples = {} allows",
            limits.max_dropped_samples
        )));
    }
    if !faults.is_empty() {
        faults.sort_by_key(|f| f.0);
        return ClockVerdict::Faults(faults);
    }
    if dropped == 0.0 && worst.0 <= ON_TICK {
        return ClockVerdict::AsRecorded;
    }
    let grid: Vec<f64> = (0..=last_tick as usize).map(|k| anchor + k as f64 * period).collect();
    let summary = format!(
        "clock repaired onto the nominal {fs} Hz clock by cubic-spline resampling: {dropped} dropped sample(s) filled, largest jitter {:.3} T (sample {}, {} s); {} samples now",
        worst.0,
        worst.1 + 1,
        t[worst.1],
        grid.len()
    );
    ClockVerdict::Repair { grid, summary }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits(dropped: usize, jitter: f64) -> ClockRepair {
        ClockRepair { max_dropped_samples: dropped, max_jitter_fraction: jitter }
    }

    #[test]
    fn a_clean_clock_is_kept() {
        let t: Vec<f64> = (0..100).map(|k| 5.0 + k as f64 / 100.0).collect();
        assert_eq!(check_clock(&t, 100.0, Some(&limits(2, 0.2))), ClockVerdict::AsRecorded);
        assert_eq!(check_clock(&t, 100.0, None), ClockVerdict::AsRecorded);
    }

    #[test]
    fn one_dropped_sample_and_jitter_are_repaired_onto_the_nominal_ticks() {
        // ±1.5 ms jitter at 100 Hz (0.15 T), sample 40 dropped.
        let t: Vec<f64> = (0..100)
            .filter(|&k| k != 40)
            .map(|k| k as f64 / 100.0 + if k % 2 == 0 { 0.0015 } else { -0.0015 })
            .collect();
        let ClockVerdict::Repair { grid, summary } = check_clock(&t, 100.0, Some(&limits(1, 0.2))) else {
            panic!("expected a repair")
        };
        assert_eq!(grid.len(), 100);
        // The anchor is the mean offset: the alternating jitter averages out (99 stamps, 49
        // even ones at +1.5 ms and 50 odd ones at −1.5 ms, so −1.5 ms / 99 remains).
        let offset = -0.0015 / 99.0;
        for (k, g) in grid.iter().enumerate() {
            assert!((g - (k as f64 / 100.0 + offset)).abs() < 1e-12, "tick {k}: {g}");
        }
        assert!(summary.contains("1 dropped") && summary.contains("0.15"), "{summary}");
        // Without the allowance for a dropped sample, the same clock is refused.
        let ClockVerdict::Faults(f) = check_clock(&t, 100.0, Some(&limits(0, 0.2))) else { panic!() };
        assert!(f[0].1.contains("max_dropped_samples = 0"), "{f:?}");
        let ClockVerdict::Faults(f) = check_clock(&t, 100.0, Some(&limits(1, 0.1))) else { panic!() };
        assert!(f.iter().all(|x| x.1.contains("max_jitter_fraction = 0.1")), "{f:?}");
        let ClockVerdict::Faults(f) = check_clock(&t, 100.0, None) else { panic!() };
        assert!(f.iter().any(|x| x.1.contains("irregular time step")), "{f:?}");
    }

    #[test]
    fn a_huge_gap_is_refused_before_any_grid_is_built() {
        let t = [0.0, 0.01, 1e12];
        let ClockVerdict::Faults(f) = check_clock(&t, 100.0, Some(&limits(usize::MAX, 0.25))) else { panic!() };
        assert!(f[0].1.contains("missing"), "{f:?}");
    }
}
