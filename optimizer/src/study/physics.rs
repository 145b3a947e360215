//! What a trial's own rest says about the noise parameters (SPEC §16, data-seeded search).
//!
//! Where a segment's IMU lies still — small rate, rate and accelerometer angle steady, ‖a‖
//! near g over [`REST_WINDOW_S`] — its signals are sensor noise on top of a constant. From
//! those stretches, per segment:
//!
//! - **σ²g** (deg²/s, the gyro's angle random walk): the Allan variance of the rate at the
//!   sample period, AVAR(T) = ½⟨(ω_{k+1} − ω_k)²⟩, equals σ²_ω for white rate noise, and the
//!   filter's continuous model needs σ²g = σ²_ω · T. Differencing cancels a constant bias and
//!   most slow motion. For n differences the estimate's relative standard error is √(3/n)
//!   (the squared differences of white noise are correlated at lag one).
//! - **σ²a** (deg², the accelerometer angle's noise at rest): ½⟨(θa_{k+1} − θa_k)²⟩, the same
//!   estimator on θa.
//! - **ζ** (m/s²): the [`ZETA_QUANTILE`] quantile of ρ = |‖a‖ − g| at rest — the gate a still
//!   sensor passes.
//! - **the Allan deviation** of the rate at τ = T, 2T, 4T, … as far as the rest stretches
//!   allow (overlapping estimator, pooled over stretches).
//! - **bias**: the mean rate at rest (the calibration's residual bias) and, only when the
//!   longest rest reaches [`BIAS_MIN_REST_S`], σ²bg as the rate random walk K² left in the
//!   Allan variance at the longest τ once the white part N²/τ is taken out
//!   (AVAR(τ) = N²/τ + K²τ/3). Shorter rests cannot separate bias drift from white noise, so
//!   σ²bg and τg are then *not estimable* and the result says so; τg never is from rests of
//!   a walking trial.
//!
//! These are properties of the sensor at rest; during gait the tuned variances also absorb
//! model error (scale, 3-D motion, accelerations), so they are a starting point for the
//! search, not its answer: with `seed_from_data` a quarter of each GA run's initial population
//! ([`SEEDED_FRACTION`]) starts at the estimates (jittered in gene space), the rest at random.

use std::fmt::Write;
use std::ops::Range;

use serde::{Deserialize, Serialize};

use crate::ga::FilterSpace;
use crate::inputs::{FilterInputs, SegmentInputs};
use crate::numeric::SeededRng;

/// Length of the sliding window a rest is judged over, seconds.
pub const REST_WINDOW_S: f64 = 0.5;
/// At rest |ω| stays below this (deg/s): noise plus a calibration's residual bias.
pub const REST_MAX_RATE_DEG_S: f64 = 5.0;
/// At rest the rate's standard deviation over the window stays below this (deg/s).
pub const REST_MAX_RATE_SD_DEG_S: f64 = 1.0;
/// At rest ρ = |‖a‖ − g| stays below this (m/s²).
pub const REST_MAX_RHO: f64 = 0.3;
/// At rest θa's standard deviation over the window stays below this (degrees).
pub const REST_MAX_ANGLE_SD_DEG: f64 = 0.5;
/// The shortest longest-rest from which bias drift (σ²bg) is estimated, seconds.
pub const BIAS_MIN_REST_S: f64 = 20.0;
/// ζ is this quantile of ρ at rest.
pub const ZETA_QUANTILE: f64 = 0.99;
/// The fraction of a GA run's initial population that starts at the estimates.
pub const SEEDED_FRACTION: f64 = 0.25;
/// Standard deviation of the jitter around an estimate, in gene units (a tenth of the range:
/// about one decade of σ²g).
pub const SEED_JITTER: f64 = 0.1;

/// The Allan deviation of the rate at one averaging time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct AllanPoint {
    pub tau_s: f64,
    pub adev_deg_s: f64,
    /// Overlapping differences the estimate averages.
    pub terms: usize,
}

/// What one segment's rest in one trial under one calibration says.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct SegmentPhysics {
    pub trial: String,
    pub calibration: String,
    pub segment: String,
    /// Rest stretches found and their total and longest length.
    pub rest_stretches: usize,
    pub rest_s: f64,
    pub longest_rest_s: f64,
    /// Gyro angle random walk, deg²/s, with its relative standard error.
    pub sigma2_g: Option<f64>,
    pub sigma2_g_rel_se: Option<f64>,
    /// Accelerometer angle noise at rest, deg², with its relative standard error.
    pub sigma2_a: Option<f64>,
    pub sigma2_a_rel_se: Option<f64>,
    /// The gate a still sensor passes, m/s².
    pub zeta: Option<f64>,
    /// Mean rate at rest (the residual bias), deg/s.
    pub bias_deg_s: Option<f64>,
    /// Bias drift as a rate random walk, deg²/s³ — only from rests of [`BIAS_MIN_REST_S`].
    pub sigma2_bg: Option<f64>,
    pub allan: Vec<AllanPoint>,
    /// What could not be estimated, and why.
    pub notes: Vec<String>,
}

/// The maximal stretches (sample ranges) where a segment is at rest.
pub fn rest_stretches(segment: &SegmentInputs, dt: f64) -> Vec<Range<usize>> {
    let n = segment.rate_deg_s.len();
    let w = ((REST_WINDOW_S / dt).round() as usize).max(3);
    if n < w {
        return Vec::new();
    }
    let sd = |x: &[f64]| {
        let m = x.iter().sum::<f64>() / x.len() as f64;
        (x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (x.len() - 1) as f64).sqrt()
    };
    let mut covered = vec![false; n];
    for k in 0..=n - w {
        let rate = &segment.rate_deg_s[k..k + w];
        let angle = &segment.accel_angle_deg[k..k + w];
        let rho = &segment.reliability[k..k + w];
        let still = rate.iter().all(|r| r.abs() <= REST_MAX_RATE_DEG_S)
            && rho.iter().all(|r| *r <= REST_MAX_RHO)
            && sd(rate) <= REST_MAX_RATE_SD_DEG_S
            && sd(angle) <= REST_MAX_ANGLE_SD_DEG;
        if still {
            covered[k..k + w].iter_mut().for_each(|c| *c = true);
        }
    }
    let mut out = Vec::new();
    let mut start = None;
    for (k, c) in covered.iter().chain(std::iter::once(&false)).enumerate() {
        match (c, start) {
            (true, None) => start = Some(k),
            (false, Some(s)) => {
                out.push(s..k);
                start = None;
            }
            _ => {}
        }
    }
    out
}

/// The overlapping Allan variance of `x` (a rate, or any signal) at cluster size `m`, pooled
/// over `stretches`: ½ · mean over every stretch and k of (x̄_{k+m..k+2m} − x̄_{k..k+m})², with
/// the number of terms. `None` when no stretch holds 2m samples.
pub fn allan_variance(stretches: &[&[f64]], m: usize) -> Option<(f64, usize)> {
    assert!(m >= 1, "a cluster holds at least one sample");
    let (mut sum, mut terms) = (0.0, 0usize);
    for x in stretches {
        if x.len() < 2 * m {
            continue;
        }
        let mut prefix = Vec::with_capacity(x.len() + 1);
        prefix.push(0.0);
        for v in x.iter() {
            prefix.push(prefix.last().copied().unwrap_or(0.0) + v);
        }
        for k in 0..=x.len() - 2 * m {
            let a = (prefix[k + m] - prefix[k]) / m as f64;
            let b = (prefix[k + 2 * m] - prefix[k + m]) / m as f64;
            sum += (b - a) * (b - a);
            terms += 1;
        }
    }
    (terms > 0).then(|| (0.5 * sum / terms as f64, terms))
}

/// The white-noise variance of `x` from its first differences, AVAR at m = 1, with the
/// estimate's relative standard error √(3/n) for white noise.
pub fn white_variance(stretches: &[&[f64]]) -> Option<(f64, f64)> {
    allan_variance(stretches, 1).map(|(v, n)| (v, (3.0 / n as f64).sqrt()))
}

/// The `q` quantile (linear interpolation) of `values`; `None` when empty.
fn quantile(values: &mut [f64], q: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    let pos = q * (values.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    Some(values[lo] + (values[hi] - values[lo]) * (pos - lo as f64))
}

/// The estimates for every segment of one trial's inputs under one calibration.
pub fn estimate(inputs: &FilterInputs, trial: &str, calibration: &str) -> Vec<SegmentPhysics> {
    inputs.segments.iter().map(|s| estimate_segment(s, inputs.dt, trial, calibration)).collect()
}

fn estimate_segment(segment: &SegmentInputs, dt: f64, trial: &str, calibration: &str) -> SegmentPhysics {
    let stretches = rest_stretches(segment, dt);
    let lengths: Vec<usize> = stretches.iter().map(|r| r.len()).collect();
    let longest = lengths.iter().copied().max().unwrap_or(0);
    let rates: Vec<&[f64]> = stretches.iter().map(|r| &segment.rate_deg_s[r.clone()]).collect();
    let angles: Vec<&[f64]> = stretches.iter().map(|r| &segment.accel_angle_deg[r.clone()]).collect();
    let mut rho: Vec<f64> = stretches.iter().flat_map(|r| segment.reliability[r.clone()].iter().copied()).collect();
    let mut notes = Vec::new();
    let white = white_variance(&rates);
    let angle = white_variance(&angles);
    let mut allan = Vec::new();
    let mut m = 1;
    while let Some((v, terms)) = allan_variance(&rates, m) {
        allan.push(AllanPoint { tau_s: m as f64 * dt, adev_deg_s: v.sqrt(), terms });
        m *= 2;
    }
    let rest_samples: usize = lengths.iter().sum();
    let bias = (rest_samples > 0).then(|| rates.iter().flat_map(|r| r.iter()).sum::<f64>() / rest_samples as f64);
    let longest_s = longest as f64 * dt;
    // The bias term is read at the longest τ that still spans about eight clusters.
    let bias_point = allan.iter().rev().find(|a| a.tau_s <= longest_s / 8.0);
    let sigma2_bg = match (white, bias_point) {
        _ if stretches.is_empty() => None,
        _ if longest_s < BIAS_MIN_REST_S => {
            notes.push(format!(
                "σ²bg and τg not estimable: the longest rest is {longest_s:.1} s, bias drift needs rests of {BIAS_MIN_REST_S} s"
            ));
            None
        }
        (Some((n2, _)), Some(last)) => {
            // AVAR(τ) = N²/τ + K²τ/3 with N² = AVAR(T)·T.
            let tau = last.tau_s;
            let k2 = 3.0 * (last.adev_deg_s * last.adev_deg_s - n2 * dt / tau) / tau;
            if k2 > 0.0 {
                notes.push("τg not estimable from rests: σ²bg is the rate random walk of the bias".into());
                Some(k2)
            } else {
                notes.push(format!("no bias drift above the white noise up to τ = {tau:.1} s"));
                None
            }
        }
        _ => None,
    };
    if stretches.is_empty() {
        notes.push(format!(
            "no rest of {REST_WINDOW_S} s found (|ω| ≤ {REST_MAX_RATE_DEG_S} deg/s, ρ ≤ {REST_MAX_RHO} m/s², steady rate and θa): nothing estimable"
        ));
    }
    SegmentPhysics {
        trial: trial.into(),
        calibration: calibration.into(),
        segment: segment.name.clone(),
        rest_stretches: stretches.len(),
        rest_s: rest_samples as f64 * dt,
        longest_rest_s: longest_s,
        sigma2_g: white.map(|(v, _)| v * dt),
        sigma2_g_rel_se: white.map(|(_, se)| se),
        sigma2_a: angle.map(|(v, _)| v),
        sigma2_a_rel_se: angle.map(|(_, se)| se),
        zeta: quantile(&mut rho, ZETA_QUANTILE),
        bias_deg_s: bias,
        sigma2_bg,
        allan,
        notes,
    }
}

/// The steady-state gain of a scalar random walk with process variance `q` per step and
/// measurement variance `r`: the complementary filter's κ for the same model.
pub fn steady_state_gain(q: f64, r: f64) -> f64 {
    let p = 0.5 * (q + (q * q + 4.0 * q * r).sqrt());
    p / (p + r)
}

/// The median over trials of one estimate of a segment (the estimates of a multi-trial run).
fn median_of(estimates: &[&SegmentPhysics], value: impl Fn(&SegmentPhysics) -> Option<f64>) -> Option<f64> {
    let mut v: Vec<f64> = estimates.iter().filter_map(|e| value(e)).filter(|x| x.is_finite() && *x > 0.0).collect();
    quantile(&mut v, 0.5)
}

/// The value the estimates give for parameter `name` of `space` (`segment.kind` or a
/// filter-wide name), if any. `physics[i]` holds segment i's estimates of every trial.
fn estimate_for(name: &str, space: &FilterSpace, physics: &[Vec<&SegmentPhysics>], dt: f64) -> Option<f64> {
    let (segment, kind) = name.rsplit_once('.').unwrap_or(("", name));
    let Some(i) = space.segments.iter().position(|s| s == segment) else {
        // The Markovian filter's one ζ gates the most reliable IMU: the widest rest gate.
        return (name == "zeta")
            .then(|| {
                physics
                    .iter()
                    .filter_map(|e| median_of(e, |p| p.zeta))
                    .fold(None, |m: Option<f64>, z| Some(m.map_or(z, |m| m.max(z))))
            })
            .flatten();
    };
    let e = &physics[i];
    match kind {
        "sigma2_g" => median_of(e, |p| p.sigma2_g),
        "sigma2_a" => median_of(e, |p| p.sigma2_a),
        "sigma2_bg" => median_of(e, |p| p.sigma2_bg),
        "zeta" => median_of(e, |p| p.zeta),
        "kappa" => {
            let (g, a) = (median_of(e, |p| p.sigma2_g)?, median_of(e, |p| p.sigma2_a)?);
            Some(steady_state_gain(g * dt, a))
        }
        _ => None,
    }
}

/// The data-seeded part of a GA run's initial population: `count` gene vectors whose genes
/// with an estimate start at it (plus a normal jitter of [`SEED_JITTER`], clamped to the
/// bounds) and whose other genes are uniform. `physics` holds every trial's estimates of the
/// run's calibration. Empty when nothing was estimated.
pub fn seed_population(
    space: &FilterSpace,
    physics: &[&SegmentPhysics],
    dt: f64,
    count: usize,
    rng: &mut SeededRng,
) -> Vec<Vec<f64>> {
    let per_segment: Vec<Vec<&SegmentPhysics>> =
        space.segments.iter().map(|s| physics.iter().copied().filter(|p| &p.segment == s).collect()).collect();
    let centres: Vec<Option<f64>> = space
        .space
        .parameters
        .iter()
        .map(|p| estimate_for(&p.name, space, &per_segment, dt).map(|v| p.encode(v)))
        .collect();
    if centres.iter().all(Option::is_none) {
        return Vec::new();
    }
    (0..count)
        .map(|_| {
            centres
                .iter()
                .map(|c| match c {
                    Some(g) => (g + SEED_JITTER * rng.normal()).clamp(0.0, 1.0),
                    None => rng.uniform(),
                })
                .collect()
        })
        .collect()
}

/// How many of a population of `population` are data-seeded.
pub fn seeded_count(population: usize) -> usize {
    (population as f64 * SEEDED_FRACTION).round() as usize
}

/// The estimates as a text table (one line per trial × calibration × segment).
pub fn to_text(physics: &[SegmentPhysics]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "What the rests say (data-seeded search: σ²g, σ²a and ζ at rest; ± relative standard error)");
    let _ = writeln!(
        s,
        "{:<22} {:<8} {:>6} {:>8} {:>18} {:>18} {:>8} {:>9} {:>10}",
        "trial × calibration",
        "segment",
        "rests",
        "longest",
        "σ²g (deg²/s)",
        "σ²a (deg²)",
        "ζ (m/s²)",
        "bias °/s",
        "σ²bg"
    );
    let opt = |v: Option<f64>, se: Option<f64>| match (v, se) {
        (Some(v), Some(se)) => format!("{v:.2e} ±{:.0}%", 100.0 * se),
        (Some(v), None) => format!("{v:.3}"),
        _ => "—".into(),
    };
    for p in physics {
        let _ = writeln!(
            s,
            "{:<22} {:<8} {:>6} {:>7.1}s {:>18} {:>18} {:>8} {:>9} {:>10}",
            format!("{} {}", p.trial, p.calibration),
            p.segment,
            p.rest_stretches,
            p.longest_rest_s,
            opt(p.sigma2_g, p.sigma2_g_rel_se),
            opt(p.sigma2_a, p.sigma2_a_rel_se),
            opt(p.zeta, None),
            opt(p.bias_deg_s, None),
            p.sigma2_bg.map_or("n/e".into(), |v| format!("{v:.1e}")),
        );
    }
    let mut notes: Vec<&String> = physics.iter().flat_map(|p| &p.notes).collect();
    notes.sort();
    notes.dedup();
    for n in notes {
        let _ = writeln!(s, "  {n}");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn normal_series(n: usize, sd: f64, rng: &mut SeededRng) -> Vec<f64> {
        (0..n).map(|_| sd * rng.normal()).collect()
    }

    #[test]
    fn white_noise_variance_is_recovered_within_its_standard_error() {
        // σ = 0.2 deg/s rate noise over 40 stretches of 250 samples: n = 9 960 differences,
        // relative standard error √(3/n) ≈ 1.7 %; allow four of them.
        let mut rng = SeededRng::new(7, 0);
        let sd = 0.2;
        let series: Vec<Vec<f64>> = (0..40).map(|_| normal_series(250, sd, &mut rng)).collect();
        let slices: Vec<&[f64]> = series.iter().map(|v| v.as_slice()).collect();
        let (var, se) = white_variance(&slices).unwrap();
        assert!((se - (3.0f64 / 9960.0).sqrt()).abs() < 1e-12);
        assert!((var / (sd * sd) - 1.0).abs() < 4.0 * se, "{var} against {}", sd * sd);
        // A constant offset (a bias) and a slow ramp change it by far less than the noise.
        let shifted: Vec<Vec<f64>> =
            series.iter().map(|v| v.iter().enumerate().map(|(k, x)| x + 1.5 + 1e-3 * k as f64).collect()).collect();
        let slices: Vec<&[f64]> = shifted.iter().map(|v| v.as_slice()).collect();
        let (shifted_var, _) = white_variance(&slices).unwrap();
        assert!((shifted_var / var - 1.0).abs() < 1e-3);
    }

    #[test]
    fn the_relative_standard_error_is_what_repeated_estimates_scatter_by() {
        // 300 estimates from 400 samples each: their relative sd should be √(3/399) ≈ 8.7 %,
        // known to about 4 % of itself (the sd of an sd from 300 draws, ≈ 1/√(2·300)).
        let mut rng = SeededRng::new(11, 0);
        let estimates: Vec<f64> = (0..300)
            .map(|_| {
                let x = normal_series(400, 1.0, &mut rng);
                white_variance(&[&x]).unwrap().0
            })
            .collect();
        let (mean, sd) = crate::study::result::mean_sd(&estimates);
        let predicted = (3.0f64 / 399.0).sqrt();
        assert!((mean - 1.0).abs() < 4.0 * predicted / 300f64.sqrt(), "{mean}");
        assert!((sd / predicted - 1.0).abs() < 4.0 / (2.0f64 * 300.0).sqrt(), "{sd} against {predicted}");
    }

    #[test]
    fn allan_variance_of_white_noise_falls_as_one_over_tau_and_of_a_random_walk_rises_as_tau_over_three() {
        let mut rng = SeededRng::new(3, 0);
        let sd = 0.5;
        let white = normal_series(200_000, sd, &mut rng);
        for m in [1usize, 4, 16, 64] {
            let (v, _) = allan_variance(&[&white], m).unwrap();
            // Closed form σ²/m; the estimate's relative sd grows with m (fewer independent
            // clusters, ≈ √(1/(n/m))·O(1)), so the tolerance is 5·√(2m/n).
            let tolerance = 5.0 * (2.0 * m as f64 / white.len() as f64).sqrt();
            assert!((v / (sd * sd / m as f64) - 1.0).abs() < tolerance, "m = {m}: {v}");
        }
        // A discrete random walk with step variance q: AVAR(m) = q(2m² + 1)/(6m), i.e. K²τ/3
        // for large m with K² = q/T. Averaged over 400 independent walks, each estimate's
        // scatter measured from the walks themselves.
        let q: f64 = 0.01;
        for m in [1usize, 8, 32] {
            let estimates: Vec<f64> = (0..400)
                .map(|_| {
                    let mut x = 0.0;
                    let walk: Vec<f64> = (0..512)
                        .map(|_| {
                            x += q.sqrt() * rng.normal();
                            x
                        })
                        .collect();
                    allan_variance(&[&walk], m).unwrap().0
                })
                .collect();
            let (mean, sd) = crate::study::result::mean_sd(&estimates);
            let closed = q * (2.0 * (m * m) as f64 + 1.0) / (6.0 * m as f64);
            assert!((mean - closed).abs() < 4.0 * sd / 20.0, "m = {m}: {mean} against {closed} (sd {sd})");
        }
    }

    fn still_segment(n: usize, rate_sd: f64, angle_sd: f64, rng: &mut SeededRng) -> SegmentInputs {
        SegmentInputs {
            name: "shank".into(),
            accel_angle_deg: (0..n).map(|_| 12.0 + angle_sd * rng.normal()).collect(),
            rate_deg_s: (0..n).map(|_| 0.4 + rate_sd * rng.normal()).collect(),
            integrated_deg: vec![0.0; n],
            reliability: (0..n).map(|_| (0.02 * rng.normal()).abs()).collect(),
            reference_deg: vec![0.0; n],
        }
    }

    #[test]
    fn rests_are_found_between_movements_and_their_noise_estimated() {
        let mut rng = SeededRng::new(5, 0);
        let dt = 0.01;
        let mut s = still_segment(3000, 0.3, 0.1, &mut rng);
        // Movement (a 60 deg/s swing with 3 m/s² of ρ) in samples 1000–1500.
        for k in 1000..1500 {
            s.rate_deg_s[k] += 60.0 * ((k as f64) * 0.05).sin();
            s.reliability[k] += 3.0;
        }
        let rests = rest_stretches(&s, dt);
        assert_eq!(rests, [0..1000, 1500..3000]);
        let p =
            &estimate(&FilterInputs { dt, config: Default::default(), segments: vec![s], joints: vec![] }, "t", "c")[0];
        let se = p.sigma2_g_rel_se.unwrap();
        assert!((p.sigma2_g.unwrap() / (0.09 * dt) - 1.0).abs() < 4.0 * se, "{p:?}");
        assert!((p.sigma2_a.unwrap() / 0.01 - 1.0).abs() < 4.0 * p.sigma2_a_rel_se.unwrap(), "{p:?}");
        assert!((p.bias_deg_s.unwrap() - 0.4).abs() < 4.0 * 0.3 / 2500f64.sqrt());
        // |0.02 N(0,1)|'s 99th percentile is 0.02 · 2.576.
        assert!((p.zeta.unwrap() / (0.02 * 2.576) - 1.0).abs() < 0.15, "{p:?}");
        // 15 s of rest at most: bias drift is not estimable, and the result says so.
        assert!(p.sigma2_bg.is_none() && p.notes.iter().any(|n| n.contains("not estimable")), "{p:?}");
    }

    #[test]
    fn bias_drift_is_estimated_from_a_long_rest() {
        // 200 s at 50 Hz: white rate noise N² = 0.01²·… plus a bias random walk with K² = 1e-3.
        let mut rng = SeededRng::new(9, 0);
        let dt: f64 = 0.02;
        let n = 10_000;
        let mut s = still_segment(n, 0.05, 0.1, &mut rng);
        let k2: f64 = 1e-3;
        let mut b: f64 = 0.0;
        for r in s.rate_deg_s.iter_mut() {
            b += (k2 * dt).sqrt() * rng.normal();
            *r = 0.05 * rng.normal() + b.clamp(-4.0, 4.0);
        }
        let p =
            &estimate(&FilterInputs { dt, config: Default::default(), segments: vec![s], joints: vec![] }, "t", "c")[0];
        let est = p.sigma2_bg.expect("a 200 s rest resolves bias drift");
        // One walk's Allan variance at τ = 20 s rests on about ten clusters: within a factor of 3.
        assert!(est > k2 / 3.0 && est < 3.0 * k2, "{est}");
    }

    #[test]
    fn a_segment_that_never_rests_has_no_estimates_and_says_so() {
        let mut rng = SeededRng::new(2, 0);
        let mut s = still_segment(1000, 0.3, 0.1, &mut rng);
        s.rate_deg_s.iter_mut().enumerate().for_each(|(k, r)| *r += 80.0 * (k as f64 * 0.1).sin());
        let p = &estimate(
            &FilterInputs { dt: 0.02, config: Default::default(), segments: vec![s], joints: vec![] },
            "t",
            "c",
        )[0];
        assert_eq!((p.rest_stretches, p.sigma2_g, p.zeta), (0, None, None));
        assert!(p.notes[0].contains("no rest"), "{p:?}");
    }

    #[test]
    fn the_steady_state_gain_solves_the_riccati_equation() {
        let (q, r) = (0.003, 0.5);
        let k = steady_state_gain(q, r);
        // P⁻ = P⁺ + q with P⁺ = (1 − K)P⁻ and K = P⁻/(P⁻ + r).
        let p = k * r / (1.0 - k);
        assert!(((1.0 - k) * p + q - p).abs() < 1e-15);
    }
}
