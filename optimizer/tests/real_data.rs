//! The Local filter on real recordings (the filters issue, item 4): with physically motivated
//! parameters it must beat the gyro-only and the accelerometer-only estimates on
//!
//! * `gaitmap-walk` — one IMU on each shoe, foot pitch from heel and toe markers, scored on the
//!   straight walking bouts (the turn strides excluded), per foot;
//! * `broad-02` — one rigid body turned slowly by hand, its inclination about the IMU's x axis
//!   from the optical orientation, scored while it moves and that axis stays near horizontal.
//!
//! The recordings are read in place from `<shared>/data/` (see `common::real`); without them
//! each test prints why it skips and passes. Mappings, alignment and evaluation design are
//! explained where they are built and in `docs/real-data.md`; run
//! `cargo test -p kftune-optimizer --test real_data -- --nocapture` to see the figures.

mod common;

use common::real::{self, BroadTrial, GaitmapFoot, GaitmapWalk, Loaded, Side, Stride};
use optimizer::filters::{
    Baseline, ComplementarySegment, Conventions, FilterKind, FilterParams, GatedSegmentModel, LpSegmentModel,
    PreparedInputs, Run, SegmentImu6, SegmentModel, evaluate, evaluate_baseline,
};
use optimizer::ga::space::Bounds;
use optimizer::ga::{Cancellation, FilterProblem, FilterSpace, GaConfig, GeneticAlgorithm, NoObserver};
use optimizer::inputs::{
    FilterInputs, InputConfig, SegmentInputs, accel_angle_deg, integrate_trapezoidal, reliability,
};
use optimizer::numeric::{CubicSpline, SeededRng};
use optimizer::trial::{SagittalMapping, SignedAxis};
use statrs::statistics::{Data, Median};

/// g of the reliability test (the product's default).
const GRAVITY: f64 = 9.81;

/// A sample belongs to a rest when the gyroscope norm is below this (deg/s). Both IMUs read
/// below 1 deg/s on a table; a standing subject sways at a few deg/s, which leaves the
/// accelerometer angle intact; the first step exceeds 20 deg/s within 0.1 s.
const STILL_RATE_DEG_S: f64 = 5.0;

// ----------------------------------------------------------------------------------------
// Shared helpers
// ----------------------------------------------------------------------------------------

fn load_or_skip<T>(test: &str, name: &str, read: impl FnOnce(&std::path::Path) -> Result<T, String>) -> Option<T> {
    match real::load(name, read) {
        Loaded::Present(data) => Some(data),
        Loaded::Absent(missing) => {
            println!("SKIPPED {test}: {} — nothing was checked", missing.0);
            None
        }
    }
}

fn mean(xs: impl IntoIterator<Item = f64>) -> f64 {
    let (sum, n) = xs.into_iter().fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    sum / n as f64
}

fn std_dev(xs: &[f64]) -> f64 {
    let m = mean(xs.iter().copied());
    mean(xs.iter().map(|x| (x - m) * (x - m))).sqrt()
}

/// ρ over a rest: print its median and 95th percentile, and check that at least 95 % of the
/// still samples pass the gate ζ. `label` prefixes the lines (the foot, or nothing).
fn assert_rest_passes_gate(label: &str, rest_rho: &[f64], zeta: f64) {
    let passing = rest_rho.iter().filter(|&&r| r <= zeta).count() as f64 / rest_rho.len() as f64;
    println!(
        "  {label}ρ at rest: median {:.3}, 95th percentile {:.3} m/s²; {:.1} % of still samples pass ζ",
        percentile(rest_rho, 0.5),
        percentile(rest_rho, 0.95),
        100.0 * passing
    );
    assert!(passing >= 0.95, "{label}only {:.1} % of still samples pass ζ", 100.0 * passing);
}

/// The `q`-quantile (nearest rank) of `xs`.
fn percentile(xs: &[f64], q: f64) -> f64 {
    let mut sorted = xs.to_vec();
    sorted.sort_by(f64::total_cmp);
    sorted[((q * (sorted.len() - 1) as f64).round() as usize).min(sorted.len() - 1)]
}

fn median(xs: Vec<f64>) -> f64 {
    Data::new(xs).median()
}

fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let (ma, mb) = (mean(a.iter().copied()), mean(b.iter().copied()));
    let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = a.iter().map(|x| (x - ma) * (x - ma)).sum();
    let vb: f64 = b.iter().map(|y| (y - mb) * (y - mb)).sum();
    cov / (va * vb).sqrt()
}

/// An angle difference brought into (−180°, 180°].
fn wrap_deg(x: f64) -> f64 {
    let y = x.rem_euclid(360.0);
    if y > 180.0 { y - 360.0 } else { y }
}

/// A sequence of angles made continuous: each sample moves by the wrapped difference from the
/// previous one. Valid when consecutive samples differ by less than 180° (at 285 Hz a
/// 400 deg/s rotation moves 1.4° per sample).
fn unwrap_deg(xs: &[f64]) -> Vec<f64> {
    let mut out = Vec::with_capacity(xs.len());
    for (k, &x) in xs.iter().enumerate() {
        out.push(if k == 0 { x } else { out[k - 1] + wrap_deg(x - xs[k - 1]) });
    }
    out
}

/// The gyroscope norm of sample `k`.
fn gyro_norm(gyr: &[Vec<f64>; 3], k: usize) -> f64 {
    (gyr[0][k] * gyr[0][k] + gyr[1][k] * gyr[1][k] + gyr[2][k] * gyr[2][k]).sqrt()
}

/// How many of `samples`, in the order given, are still before the first moving one.
fn still_run(gyr_deg_s: &[Vec<f64>; 3], samples: impl Iterator<Item = usize>) -> usize {
    samples.take_while(|&k| gyro_norm(gyr_deg_s, k) < STILL_RATE_DEG_S).count()
}

fn sample(v: &[Vec<f64>; 3], k: usize) -> [f64; 3] {
    [v[0][k], v[1][k], v[2][k]]
}

/// The steady-state gain of a random-walk angle observed at every step: the Kalman filter of
/// `x[k+1] = x[k] + w`, `var w = σ²g·T`, `z = x + v`, `var v = σ²a`. The complementary
/// filter is given this κ, so it is the Local filter's noise model with a frozen gain and no
/// bias state.
fn steady_state_gain(sigma2_g: f64, sigma2_a: f64, dt: f64) -> f64 {
    let q = sigma2_g * dt;
    let prior = 0.5 * (q + (q * q + 4.0 * q * sigma2_a).sqrt());
    prior / (prior + sigma2_a)
}

/// One segment's Local-filter model at a sample time, and the complementary filter that
/// shares its noise model.
#[derive(Clone, Copy, Debug)]
struct LocalModel {
    local: GatedSegmentModel,
    dt: f64,
}

impl LocalModel {
    fn local(&self) -> FilterParams {
        FilterParams::Local { segments: vec![self.local], p_theta: None }
    }

    fn kappa(&self) -> f64 {
        steady_state_gain(self.local.model.sigma2_g, self.local.model.sigma2_a, self.dt)
    }

    fn complementary(&self) -> FilterParams {
        FilterParams::Complementary {
            segments: vec![ComplementarySegment { kappa: self.kappa(), zeta: self.local.zeta }],
        }
    }
}

/// The four estimates' RMSE over one scored stretch.
#[derive(Clone, Copy, Debug)]
struct Comparison {
    local: f64,
    complementary: f64,
    gyro_only: f64,
    accel_only: f64,
    /// The untuned vqf baseline (6-D VQF, default parameters, started at the run's start).
    vqf: f64,
    /// Fraction of scored samples whose Local update used the accelerometer.
    local_accel_fraction: f64,
    samples: usize,
}

impl Comparison {
    fn measure(data: &PreparedInputs, model: &LocalModel, run: Run) -> Self {
        let conv = Conventions::default();
        let local = evaluate(data, &model.local(), &conv, run);
        Self {
            local: local.mean_rmse_deg,
            complementary: evaluate(data, &model.complementary(), &conv, run).mean_rmse_deg,
            gyro_only: evaluate_baseline(data, Baseline::GyroOnly, run).mean_rmse_deg,
            accel_only: evaluate_baseline(data, Baseline::AccelOnly, run).mean_rmse_deg,
            vqf: evaluate_baseline(data, Baseline::Vqf, run).mean_rmse_deg,
            local_accel_fraction: local.accel_fraction,
            samples: run.scored_len(),
        }
    }

    /// The RMSE over the union of several stretches (each weighted by its samples).
    fn pooled(parts: &[Comparison]) -> Self {
        let n: usize = parts.iter().map(|p| p.samples).sum();
        let pool =
            |f: fn(&Comparison) -> f64| pooled_rmse(&parts.iter().map(|p| (f(p), p.samples)).collect::<Vec<_>>());
        Self {
            local: pool(|c| c.local),
            complementary: pool(|c| c.complementary),
            gyro_only: pool(|c| c.gyro_only),
            accel_only: pool(|c| c.accel_only),
            vqf: pool(|c| c.vqf),
            local_accel_fraction: parts.iter().map(|p| p.local_accel_fraction * p.samples as f64).sum::<f64>()
                / n as f64,
            samples: n,
        }
    }

    fn print(&self, label: &str, rate_hz: f64) {
        println!(
            "  {label:<44} {:>6.1} s   local {:>6.2}   complementary {:>6.2}   gyro-only {:>6.2}   accel-only {:>6.2}   \
             vqf {:>6.2}   (local accel use {:>4.1} %)",
            self.samples as f64 / rate_hz,
            self.local,
            self.complementary,
            self.gyro_only,
            self.accel_only,
            self.vqf,
            100.0 * self.local_accel_fraction
        );
    }

    /// The Local filter must beat both baselines; the message carries the margins.
    fn assert_local_beats_baselines(&self, label: &str) {
        assert!(
            self.local < self.gyro_only && self.local < self.accel_only,
            "{label}: Local {:.2}° does not beat gyro-only {:.2}° and accel-only {:.2}°",
            self.local,
            self.gyro_only,
            self.accel_only
        );
    }
}

/// Tune the Local filter on `run` with a short GA, seeded with the physical parameters (so
/// the tuned fit is at least as good on `run`).
fn tune_local(data: &PreparedInputs, run: Run, start: &LocalModel, seed: u64) -> LocalModel {
    let space = FilterSpace::new(FilterKind::Local, &["segment".to_string()], &[], &Bounds::default(), false);
    let problem = FilterProblem { data, space: &space, conventions: Conventions::default(), run };
    let ga = GeneticAlgorithm::new(GaConfig { population: 32, generations: 30, ..GaConfig::default() });
    let state = ga.init(&problem, SeededRng::new(seed, 0), &[space.genes(&start.local())]);
    let outcome = ga.run(&problem, state, &mut NoObserver, &Cancellation::new());
    match space.params(&outcome.state.best_genes) {
        FilterParams::Local { segments, .. } => LocalModel { local: segments[0], dt: start.dt },
        other => unreachable!("a Local space decodes to Local parameters, got {other:?}"),
    }
}

/// The `lp-local` filter GA-tuned like [`tune_local`], started from the Local model with
/// VQF's τ_lp = 3 s and σ²_lp = 1 deg².
fn tune_lp_local(data: &PreparedInputs, run: Run, start: &LocalModel, seed: u64) -> FilterParams {
    let space = FilterSpace::new(FilterKind::LpLocal, &["segment".to_string()], &[], &Bounds::default(), false);
    let problem = FilterProblem { data, space: &space, conventions: Conventions::default(), run };
    let ga = GeneticAlgorithm::new(GaConfig { population: 32, generations: 30, ..GaConfig::default() });
    let seed_params = FilterParams::LpLocal {
        segments: vec![LpSegmentModel {
            model: start.local.model,
            zeta: start.local.zeta,
            tau_lp: 3.0,
            sigma2_lp: 1.0,
        }],
        p_theta: None,
    };
    let state = ga.init(&problem, SeededRng::new(seed, 0), &[space.genes(&seed_params)]);
    let outcome = ga.run(&problem, state, &mut NoObserver, &Cancellation::new());
    space.params(&outcome.state.best_genes)
}

/// A value with three significant digits, in scientific notation when very small or large.
fn significant(x: f64) -> String {
    let magnitude = x.abs();
    if magnitude != 0.0 && !(1e-2..1e4).contains(&magnitude) {
        return format!("{x:.2e}");
    }
    let decimals = if magnitude == 0.0 { 0 } else { (2 - magnitude.log10().floor() as i32).max(0) as usize };
    format!("{x:.decimals$}")
}

fn describe(model: &GatedSegmentModel) -> String {
    let m = model.model;
    format!(
        "σ²g {} deg²/s, σ²bg {} deg²/s³, τg {} s, σ²a {} deg², ζ {} m/s²",
        significant(m.sigma2_g),
        significant(m.sigma2_bg),
        significant(m.tau_g),
        significant(m.sigma2_a),
        significant(model.zeta)
    )
}

// ----------------------------------------------------------------------------------------
// gaitmap-walk: foot pitch per side
// ----------------------------------------------------------------------------------------

/// The shoe sensors' sagittal mapping. In the gaitmap sensor frame x points to the toes, y to
/// the left and z up out of the shoe (the same on both feet). Pitching the toe up by θ turns
/// the sensor about −y, so the sagittal rate is −gyr_y; a still sensor then reads the upward
/// specific force g·(sin θ, ·, cos θ), so θa = atan2(acc_x, acc_z): sin axis +x, cos axis +z.
/// `gaitmap_mapping_agrees_with_the_markers` checks the gyro sign against the marker pitch
/// rate and z against gravity and the turn; the accelerometer signs follow from those (a walk
/// holds no slow pitched pose that would test them directly).
const FOOT_MAPPING: SagittalMapping = SagittalMapping {
    gyro_axis: SignedAxis::new(1, true),
    accel_cos_axis: SignedAxis::new(2, false),
    accel_sin_axis: SignedAxis::new(0, false),
};

/// The physical model of a shoe IMU during level walking (204.8 Hz). Nothing here is fitted
/// to the marker reference:
/// * σ²g = 1.5 deg²/s: the gyro's own noise (0.3 deg/s rms at 204.8 Hz, ≈4e-4 deg²/s) is
///   negligible beside the model error of integrating one body axis through 3-D foot motion.
///   Between two mid-stances the foot is flat on level ground, so the integral of −gyr_y over
///   a stride is itself an error, printed by `gaitmap_mapping_agrees_with_the_markers`:
///   −5.5° ± 1.3° (left) and −5.5° ± 1.2° (right) per ≈1.07 s stride. Its scatter is an angle
///   random walk of σ²g ≈ 1.25²/1.07 ≈ 1.5 deg²/s.
/// * σ²bg = 0.5 deg²/s³, τg = 100 s: the mean of that error is an apparent bias of ≈5 deg/s,
///   constant over a 15 s bout. A Gauss–Markov bias with τg = 100 s and stationary standard
///   deviation 5 deg/s has σ²bg = 2·5²/τg = 0.5.
/// * ζ = 0.2 m/s²: at rest ρ is sensor noise of ≈0.05 m/s² plus the norm's calibration offset
///   of up to 0.04 m/s², with 95th percentiles of 0.10 (left) and 0.07 m/s² (right); 0.2
///   passes nearly every still sample (≥ 98.8 %).
/// * σ²a = 10 deg²: the angle noise at rest is only 0.3° (0.1 deg²), but the gate is no proof of
///   stillness. A perpendicular acceleration a⊥ changes ‖a‖ only by a⊥²/(2g), so ρ ≤ ζ admits
///   up to √(2gζ) ≈ 2 m/s², an angle error up to ≈11°; and in swing ‖a‖ crosses g, letting
///   single wild samples through. A ≈3° standard deviation (a third of that bound) keeps one
///   such sample from moving the estimate much while the ≈50 still samples of a mid-stance
///   still pull it in (time constant ≈0.2 s).
const FOOT_MODEL: GatedSegmentModel = GatedSegmentModel {
    model: SegmentModel { sigma2_g: 1.5, sigma2_bg: 0.5, tau_g: 100.0, sigma2_a: 10.0 },
    zeta: 0.2,
};

/// A stride whose foot heading (heel→toe direction in the horizontal plane, from the markers)
/// changes by more than this between its two mid-stances is part of the turn. Straight strides
/// change it by at most 12° (the first stride out of the turn), turn strides by 29–166°.
const TURN_HEADING_CHANGE_DEG: f64 = 20.0;

/// One foot, mapped, resampled and aligned.
struct FootSetup {
    side: Side,
    data: PreparedInputs,
    /// Marker pitch on the IMU clock before alignment, degrees.
    marker_pitch_deg: Vec<f64>,
    /// Mean θa − marker pitch over the standing start: the sensor's mounting pitch.
    mounting_offset_deg: f64,
    /// Standard deviation of θa − marker pitch over the standing start.
    mounting_offset_sd_deg: f64,
    /// The same mean over the standing end, as a check of the alignment.
    end_offset_deg: f64,
    /// Still samples at the start and the end.
    still_start: std::ops::Range<usize>,
    still_end: std::ops::Range<usize>,
    /// Each stride with its heading change, degrees.
    heading_changes: Vec<(Stride, f64)>,
    /// Maximal runs of consecutive straight strides.
    bouts: Vec<Vec<Stride>>,
}

impl FootSetup {
    fn new(walk: &GaitmapWalk, foot: &GaitmapFoot, mapping: &SagittalMapping) -> Self {
        let n = foot.acc[0].len();
        let dt = 1.0 / walk.imu_rate_hz;
        let frames = foot.toe_mm[0].len();
        let dx = |j: usize| foot.toe_mm[0][j] - foot.heel_mm[0][j];
        let dy = |j: usize| foot.toe_mm[1][j] - foot.heel_mm[1][j];
        let dz = |j: usize| foot.toe_mm[2][j] - foot.heel_mm[2][j];
        // Foot pitch from the markers, toe up positive (the heel marker is FCC).
        let pitch_100hz: Vec<f64> = (0..frames).map(|j| dz(j).atan2(dx(j).hypot(dy(j))).to_degrees()).collect();
        let heading_100hz: Vec<f64> = (0..frames).map(|j| dy(j).atan2(dx(j)).to_degrees()).collect();
        // The streams are synchronised and start together: resample the pitch to the IMU clock
        // with the not-a-knot cubic spline the product's import uses.
        let frame_times: Vec<f64> = (0..frames).map(|j| j as f64 / walk.mocap_rate_hz).collect();
        let imu_times: Vec<f64> = (0..n).map(|k| k as f64 * dt).collect();
        let marker_pitch_deg = CubicSpline::new(&frame_times, &pitch_100hz).eval_sorted(&imu_times);
        // The last IMU samples lie past the last marker frame; nothing there is scored.
        let covered = imu_times.iter().take_while(|&&t| t <= frame_times[frames - 1]).count();

        let acc = |k: usize| sample(&foot.acc, k);
        let accel_deg: Vec<f64> = (0..n).map(|k| accel_angle_deg(acc(k), mapping)).collect();
        let rate_deg_s: Vec<f64> = (0..n).map(|k| mapping.gyro_axis.pick(sample(&foot.gyr, k))).collect();
        let rho: Vec<f64> = (0..n).map(|k| reliability(acc(k), GRAVITY)).collect();

        // Static alignment: the sensor sits on the shoe with a constant pitch relative to the
        // heel→toe marker line (the paper likewise aligned its sagittal references post hoc).
        // While the subject stands still at the start θa is the sensor's true pitch, so
        // mean(θa − marker pitch) there is that mounting offset; it is added to the reference,
        // making the reference the sensor's pitch. The standing end checks it.
        let still_start = 0..still_run(&foot.gyr, 0..n);
        let still_end = (covered - still_run(&foot.gyr, (0..covered).rev()))..covered;
        let offsets = |r: &std::ops::Range<usize>| -> Vec<f64> {
            r.clone().map(|k| accel_deg[k] - marker_pitch_deg[k]).collect()
        };
        let start_offsets = offsets(&still_start);
        let mounting_offset_deg = mean(start_offsets.iter().copied());
        let end_offset_deg = mean(offsets(&still_end));
        let reference_deg: Vec<f64> = marker_pitch_deg.iter().map(|p| p + mounting_offset_deg).collect();

        // Turn strides: heading change between the two mid-stances (foot flat, so the heading
        // is well defined there).
        let frame_of = |k: usize| ((k as f64 * dt * walk.mocap_rate_hz).round() as usize).min(frames - 1);
        let heading_changes: Vec<(Stride, f64)> = foot
            .strides
            .iter()
            .map(|s| (*s, wrap_deg(heading_100hz[frame_of(s.end)] - heading_100hz[frame_of(s.start)])))
            .collect();
        let mut bouts: Vec<Vec<Stride>> = Vec::new();
        for &(stride, change) in &heading_changes {
            if change.abs() > TURN_HEADING_CHANGE_DEG {
                continue;
            }
            match bouts.last_mut() {
                Some(bout) if bout.last().is_some_and(|last| last.end == stride.start) => bout.push(stride),
                _ => bouts.push(vec![stride]),
            }
        }
        assert!(bouts.iter().flatten().all(|s| s.end < covered), "every scored stride lies within the marker data");

        let inputs = FilterInputs {
            dt,
            config: InputConfig::default(),
            segments: vec![SegmentInputs {
                name: format!("{} foot", foot.side.name()),
                accel_angle_deg: accel_deg,
                integrated_deg: integrate_trapezoidal(&rate_deg_s, dt),
                rate_deg_s,
                reliability: rho,
                reference_deg,
            }],
            joints: vec![],
        };
        // The 6-D signals for the vqf baseline, mapped by the same axes.
        let imu6 = SegmentImu6 { acc: foot.acc.clone(), gyr_deg_s: foot.gyr.clone(), mapping: *mapping };
        Self {
            side: foot.side,
            data: PreparedInputs::new(inputs).with_imu6(vec![imu6]),
            marker_pitch_deg,
            mounting_offset_deg,
            mounting_offset_sd_deg: std_dev(&start_offsets),
            end_offset_deg,
            still_start,
            still_end,
            heading_changes,
            bouts,
        }
    }

    fn segment(&self) -> &SegmentInputs {
        &self.data.inputs.segments[0]
    }

    /// A bout's run: the filter starts at its first mid-stance (foot flat, so θa is a good
    /// initial angle) and is scored over all its strides.
    fn bout_run(bout: &[Stride]) -> Run {
        Run::cold(bout[0].start, bout[bout.len() - 1].end)
    }

    fn straight_samples(&self) -> impl Iterator<Item = usize> + '_ {
        self.bouts.iter().flatten().flat_map(|s| s.start..s.end)
    }
}

fn gaitmap_feet(test: &str) -> Option<(GaitmapWalk, Vec<FootSetup>)> {
    let walk = load_or_skip(test, "gaitmap-walk", real::read_gaitmap)?;
    let feet = walk.feet.iter().map(|f| FootSetup::new(&walk, f, &FOOT_MAPPING)).collect();
    Some((walk, feet))
}

fn stride_ids(bout: &[Stride]) -> String {
    format!("strides {}–{}", bout[0].id, bout[bout.len() - 1].id)
}

#[test]
fn gaitmap_mapping_agrees_with_the_markers() {
    let Some((walk, feet)) = gaitmap_feet("gaitmap_mapping_agrees_with_the_markers") else { return };
    let dt = 1.0 / walk.imu_rate_hz;
    println!("gaitmap-walk: mapping and alignment checks");
    for foot in &feet {
        let seg = foot.segment();
        let side = foot.side.name();
        // The standing start is long enough and truly still.
        let rest_s = foot.still_start.len() as f64 * dt;
        assert!(rest_s >= 0.4, "{side}: only {rest_s:.2} s of standing at the start");
        let rest_rho: Vec<f64> = foot.still_start.clone().map(|k| seg.reliability[k]).collect();
        assert_rest_passes_gate(&format!("{side}: "), &rest_rho, FOOT_MODEL.zeta);
        // The mounting offset is constant: the standing end gives the same value.
        println!(
            "  {side}: standing start {rest_s:.2} s, mounting offset θa − marker pitch {:+.2}° (sd {:.2}°); \
             standing end ({:.2} s) {:+.2}°",
            foot.mounting_offset_deg,
            foot.mounting_offset_sd_deg,
            foot.still_end.len() as f64 * dt,
            foot.end_offset_deg
        );
        assert!(foot.mounting_offset_sd_deg < 0.5, "{side}: θa − pitch varies at rest");
        assert!(foot.still_end.len() as f64 * dt >= 0.4, "{side}: no standing end to check the alignment");
        assert!(
            (foot.end_offset_deg - foot.mounting_offset_deg).abs() < 0.5,
            "{side}: mounting offset {:.2}° at the start but {:.2}° at the end",
            foot.mounting_offset_deg,
            foot.end_offset_deg
        );

        // Gyro axis and sign: over the straight strides −gyr_y follows the marker pitch rate.
        let samples: Vec<usize> = foot.straight_samples().collect();
        let pitch_rate: Vec<f64> = samples
            .iter()
            .map(|&k| (foot.marker_pitch_deg[k + 1] - foot.marker_pitch_deg[k - 1]) / (2.0 * dt))
            .collect();
        let rate: Vec<f64> = samples.iter().map(|&k| seg.rate_deg_s[k]).collect();
        let r = correlation(&rate, &pitch_rate);
        let gain =
            rate.iter().zip(&pitch_rate).map(|(w, p)| w * p).sum::<f64>() / rate.iter().map(|w| w * w).sum::<f64>();
        println!("  {side}: corr(−gyr_y, marker pitch rate) = {r:.3}, marker rate / gyro rate = {gain:.3}");
        assert!(r > 0.95, "{side}: the sagittal rate does not follow the marker pitch (r = {r:.3})");

        // The model error behind σ²g and σ²bg (FOOT_MODEL): the foot is flat at both ends of a
        // stride, so its −gyr_y integral should be zero.
        let stride_integrals: Vec<f64> =
            foot.bouts.iter().flatten().map(|s| seg.integrated_deg[s.end] - seg.integrated_deg[s.start]).collect();
        println!(
            "  {side}: ∫−gyr_y over a straight stride {:+.2}° ± {:.2}° (mean ± sd of {})",
            mean(stride_integrals.iter().copied()),
            std_dev(&stride_integrals),
            stride_integrals.len()
        );

        // Accelerometer axes and signs. Walking holds no slow pitched pose (every gated sample
        // is a flat mid-stance or a swing sample where ‖a‖ crosses g), so the signs are
        // inferred: z is up (a still sensor reads +g on z); z also turns with the marker
        // heading through the turn; the frame is right-handed and toe-up is a turn about −y
        // (checked above), so +x points to the toes and a toe-up pitch θ reads acc_x = g·sin θ.
        let foot_data = walk.feet.iter().find(|f| f.side == foot.side).unwrap();
        let rest_z = mean(foot.still_start.clone().map(|k| foot_data.acc[2][k]));
        assert!(rest_z > 0.95 * GRAVITY, "{side}: z is not up at rest (acc_z = {rest_z:.2} m/s²)");
        for (stride, change) in foot.heading_changes.iter().filter(|(_, c)| c.abs() > TURN_HEADING_CHANGE_DEG) {
            let yaw: f64 = (stride.start..stride.end).map(|k| foot_data.gyr[2][k] * dt).sum();
            println!("  {side}: turn stride {}: marker heading {change:+.0}°, ∫gyr_z {yaw:+.0}°", stride.id);
            assert!(yaw * change > 0.0, "{side}: gyr_z turns against the marker heading in stride {}", stride.id);
        }
        let gated: Vec<usize> = samples.iter().copied().filter(|&k| seg.reliability[k] <= FOOT_MODEL.zeta).collect();
        let ours = median(gated.iter().map(|&k| (seg.accel_angle_deg[k] - seg.reference_deg[k]).abs()).collect());
        println!("  {side}: median |θa − reference| over {} gated straight-stride samples: {ours:.2}°", gated.len());
        assert!(ours < 1.5, "{side}: θa disagrees with the reference by {ours:.2}° at gated samples");
    }
}

#[test]
fn gaitmap_local_filter_beats_gyro_only_and_accel_only_on_straight_bouts() {
    let Some((walk, feet)) = gaitmap_feet("gaitmap_local_filter_beats_gyro_only_and_accel_only_on_straight_bouts")
    else {
        return;
    };
    let model = LocalModel { local: FOOT_MODEL, dt: 1.0 / walk.imu_rate_hz };
    println!("gaitmap-walk: RMSE (deg) against the aligned marker pitch, one cold-started run per straight bout");
    println!("  parameters: {}; complementary κ = {:.4}", describe(&FOOT_MODEL), model.kappa());
    for foot in &feet {
        let turns: Vec<String> = foot
            .heading_changes
            .iter()
            .filter(|(_, c)| c.abs() > TURN_HEADING_CHANGE_DEG)
            .map(|(s, c)| format!("{} ({c:+.0}°)", s.id))
            .collect();
        println!("  {} foot — turn strides excluded: {}", foot.side.name(), turns.join(", "));
        assert!(
            !turns.is_empty() && foot.bouts.len() == 2,
            "{}: expected one turn between two straight bouts",
            foot.side.name()
        );
        let mut parts = Vec::new();
        for (b, bout) in foot.bouts.iter().enumerate() {
            let c = Comparison::measure(&foot.data, &model, FootSetup::bout_run(bout));
            c.print(&format!("bout {} ({}, {} strides)", b + 1, stride_ids(bout), bout.len()), walk.imu_rate_hz);
            c.assert_local_beats_baselines(&format!("{} bout {}", foot.side.name(), b + 1));
            parts.push(c);
        }
        let all = Comparison::pooled(&parts);
        all.print(&format!("{} foot, both bouts", foot.side.name()), walk.imu_rate_hz);
        all.assert_local_beats_baselines(&format!("{} foot", foot.side.name()));
    }
}

/// Gated samples whose accelerometer angle is off the reference by more than this are "wild":
/// the foot is swinging and ‖a‖ happens to cross g.
const WILD_ACCEL_ERROR_DEG: f64 = 20.0;

#[test]
fn gaitmap_per_stride_runs() {
    // The data README's design: every straight stride on its own, started cold at its first
    // mid-stance. The gyro angle then drifts for one stride only, which makes gyro-only a much
    // stronger baseline than over a bout. The statistic is the median stride RMSE (as the
    // README reports it). The pooled RMSE is printed too: with the argued σ²a it favours
    // gyro-only on both feet, for the reason diagnosed (and checked) below.
    let Some((walk, feet)) = gaitmap_feet("gaitmap_per_stride_runs") else { return };
    let model = LocalModel { local: FOOT_MODEL, dt: 1.0 / walk.imu_rate_hz };
    println!("gaitmap-walk: per-stride runs, median over straight strides of the stride RMSE (deg)");
    for foot in &feet {
        let side = foot.side.name();
        let per_stride: Vec<Comparison> = foot
            .bouts
            .iter()
            .flatten()
            .map(|s| Comparison::measure(&foot.data, &model, Run::cold(s.start, s.end)))
            .collect();
        let med = |f: fn(&Comparison) -> f64| median(per_stride.iter().map(f).collect());
        let medians = Comparison {
            local: med(|c| c.local),
            complementary: med(|c| c.complementary),
            gyro_only: med(|c| c.gyro_only),
            accel_only: med(|c| c.accel_only),
            vqf: med(|c| c.vqf),
            local_accel_fraction: med(|c| c.local_accel_fraction),
            samples: per_stride.iter().map(|c| c.samples).sum(),
        };
        medians.print(&format!("{side} foot, median of {} strides", per_stride.len()), walk.imu_rate_hz);
        medians.assert_local_beats_baselines(&format!("{side} foot, median stride"));
        let pooled = Comparison::pooled(&per_stride);
        pooled.print(&format!("{side} foot, pooled over the strides"), walk.imu_rate_hz);
        let better = per_stride.iter().filter(|c| c.local < c.gyro_only).count();
        // Diagnosis of the strides the Local filter loses: the gate ρ ≤ ζ also passes swing
        // samples where ‖a‖ crosses g, whose θa is tens of degrees off; with σ²a = 10 deg² and
        // the swing's grown P_θθ one of them moves the estimate by a good part of its error.
        let seg = foot.segment();
        let gated: Vec<usize> = foot.straight_samples().filter(|&k| seg.reliability[k] <= FOOT_MODEL.zeta).collect();
        let errors: Vec<f64> = gated.iter().map(|&k| seg.accel_angle_deg[k] - seg.reference_deg[k]).collect();
        let wild = errors.iter().filter(|e| e.abs() > WILD_ACCEL_ERROR_DEG).count();
        let gated_variance = mean(errors.iter().map(|e| e * e));
        println!(
            "    Local beats gyro-only on {better} of {} strides; of {} gated samples {wild} ({:.1} %) have |θa − reference| > \
             {WILD_ACCEL_ERROR_DEG}°; mean square θa error at gated samples {gated_variance:.0} deg² (σ²a assumed 10)",
            per_stride.len(),
            gated.len(),
            100.0 * wild as f64 / gated.len() as f64
        );
        assert!(wild > 0, "{side}: the explanation above assumes wild gated samples");
        // The diagnosis tested: give the filter the accelerometer error it really meets at gated
        // samples (measured against the reference, so this is a check, not a tuning).
        let mut informed = model;
        informed.local.model.sigma2_a = gated_variance;
        let informed_pooled = Comparison::pooled(
            &foot
                .bouts
                .iter()
                .flatten()
                .map(|s| Comparison::measure(&foot.data, &informed, Run::cold(s.start, s.end)))
                .collect::<Vec<_>>(),
        );
        informed_pooled.print(&format!("{side} foot, pooled, σ²a = {gated_variance:.0} deg²"), walk.imu_rate_hz);
        informed_pooled.assert_local_beats_baselines(&format!("{side} foot, per-stride runs with the measured σ²a"));
    }
}

#[test]
fn gaitmap_parameter_sensitivity_and_ga_validation() {
    let Some((walk, feet)) = gaitmap_feet("gaitmap_parameter_sensitivity_and_ga_validation") else { return };
    let dt = 1.0 / walk.imu_rate_hz;
    let base = LocalModel { local: FOOT_MODEL, dt };
    let pooled = |model: &LocalModel| -> Vec<Comparison> {
        feet.iter()
            .map(|f| {
                Comparison::pooled(
                    &f.bouts
                        .iter()
                        .map(|b| Comparison::measure(&f.data, model, FootSetup::bout_run(b)))
                        .collect::<Vec<_>>(),
                )
            })
            .collect()
    };
    // The claim must not hinge on the exact values: scale σ²g and σ²a by 10 each way.
    println!("gaitmap-walk: Local RMSE (deg, left / right, both bouts) with σ²g and σ²a scaled");
    for g in [0.1, 1.0, 10.0] {
        let row: Vec<String> = [0.1, 1.0, 10.0]
            .iter()
            .map(|&a| {
                let mut m = base;
                m.local.model.sigma2_g *= g;
                m.local.model.sigma2_a *= a;
                let c = pooled(&m);
                for (foot, c) in feet.iter().zip(&c) {
                    c.assert_local_beats_baselines(&format!("{} foot, σ²g×{g}, σ²a×{a}", foot.side.name()));
                }
                format!("σ²a×{a:<4} {:>5.2} / {:>5.2}", c[0].local, c[1].local)
            })
            .collect();
        println!("  σ²g×{g:<4} {}", row.join("   "));
    }
    // A short GA on the left foot's first bout, validated on the other three bouts.
    let left = feet.iter().find(|f| f.side == Side::Left).unwrap();
    let train = FootSetup::bout_run(&left.bouts[0]);
    let tuned = tune_local(&left.data, train, &base, 7);
    let lp = tune_lp_local(&left.data, train, &base, 7);
    println!("  GA-tuned on left bout 1: {}", describe(&tuned.local));
    let train_physical = Comparison::measure(&left.data, &base, train);
    let train_tuned = Comparison::measure(&left.data, &tuned, train);
    println!("    training bout: physical {:.2}, tuned {:.2}", train_physical.local, train_tuned.local);
    for foot in &feet {
        for (b, bout) in foot.bouts.iter().enumerate() {
            if foot.side == Side::Left && b == 0 {
                continue;
            }
            let run = FootSetup::bout_run(bout);
            let (physical, tuned) =
                (Comparison::measure(&foot.data, &base, run), Comparison::measure(&foot.data, &tuned, run));
            println!(
                "    validation, {} bout {}: physical {:.2}, tuned {:.2} (gyro-only {:.2}, accel-only {:.2}, vqf {:.2})",
                foot.side.name(),
                b + 1,
                physical.local,
                tuned.local,
                tuned.gyro_only,
                tuned.accel_only,
                tuned.vqf
            );
            tuned.assert_local_beats_baselines(&format!("tuned, {} bout {}", foot.side.name(), b + 1));
            let lp_rmse = evaluate(&foot.data, &lp, &Conventions::default(), run).mean_rmse_deg;
            println!(
                "      lp-local tuned: {lp_rmse:.2} (÷ vqf {:.2}; Local tuned ÷ vqf {:.2})",
                lp_rmse / tuned.vqf,
                tuned.local / tuned.vqf
            );
            assert!(lp_rmse < tuned.gyro_only && lp_rmse < tuned.accel_only, "lp-local beats the raw angles");
        }
    }
}

// ----------------------------------------------------------------------------------------
// broad-02: inclination about the IMU's x axis
// ----------------------------------------------------------------------------------------

/// BROAD's IMU: the body turns mostly about IMU x, so the sagittal angle is the inclination
/// about x, θ = atan2(u_y, u_z) with u the upward unit vector in the IMU frame. A still IMU
/// reads the specific force g·u, so θa = atan2(acc_y, acc_z) (sin axis +y, cos axis +z); for a
/// turn about x, d/dt atan2(u_y, u_z) = +ω_x, so the rate is +gyr_x. Checked in
/// `broad_mapping_agrees_with_the_optical_reference`.
const BROAD_MAPPING: SagittalMapping = SagittalMapping {
    gyro_axis: SignedAxis::new(0, false),
    accel_cos_axis: SignedAxis::new(2, false),
    accel_sin_axis: SignedAxis::new(1, false),
};

/// The physical model of the BROAD IMU turned slowly by hand (285.7 Hz), again not fitted to
/// the reference:
/// * σ²g = 0.1 deg²/s: the gyro noise (0.1 deg/s rms, ≈4e-5 deg²/s) is negligible; the model
///   error is the out-of-plane term: d/dt atan2(u_y, u_z) = ω_x − tan(e)(ω_y sin θ + ω_z cos θ)
///   with e the x axis's elevation. With e ≈ 3° and off-axis rates of ≈15 deg/s that is
///   ≈0.8 deg/s, decorrelating within ≈0.1 s as the body turns: 2·0.8²·0.1 ≈ 0.1 deg²/s.
/// * σ²bg = 2e-4 deg²/s³, τg = 1000 s: the bias is removed at rest (below) and the two rests
///   agree to 0.005 deg/s; a stationary 0.3 deg/s allowance over τg = 1000 s gives 2·0.3²/1000.
/// * ζ = 0.2 m/s²: the same rule as for the shoes; ρ at rest has a 95th percentile of
///   0.14 m/s² here, and 99.4 % of still samples pass.
/// * σ²a = 1 deg²: the angle noise at rest is 0.27° (0.075 deg²); turning at ≈100 deg/s on a
///   lever of ≈0.1 m adds up to ≈0.3 m/s² of centripetal acceleration (≈1.7°), less on the
///   slower stretches: a 1° standard deviation.
const BROAD_MODEL: GatedSegmentModel = GatedSegmentModel {
    model: SegmentModel { sigma2_g: 0.1, sigma2_bg: 2e-4, tau_g: 1000.0, sigma2_a: 1.0 },
    zeta: 0.2,
};

/// The part of the movement that is scored ends where the IMU's x axis first rises more than
/// this from horizontal: beyond it the inclination about x is no longer the rotation about x
/// (the term tan(e) above grows without bound; the recording later holds x within 2° of
/// vertical, where the angle is undefined).
const BROAD_MAX_AXIS_ELEVATION_DEG: f64 = 15.0;

/// BROAD trial 02, mapped, de-biased and aligned over its longest unoccluded stretch.
struct BroadSetup {
    rate_hz: f64,
    data: PreparedInputs,
    /// First sample of the stretch in the file.
    first: usize,
    /// Samples of the stretch (relative to `first`).
    still_start: std::ops::Range<usize>,
    still_end: std::ops::Range<usize>,
    movement: std::ops::Range<usize>,
    /// End of the scored part of the movement.
    planar_end: usize,
    /// Gyro bias removed (mean over the first rest), deg/s.
    gyro_bias_deg_s: [f64; 3],
    mounting_offset_deg: f64,
    mounting_offset_sd_deg: f64,
    end_offset_deg: f64,
    /// Elevation of the IMU's x axis above horizontal, degrees.
    axis_elevation_deg: Vec<f64>,
    /// Optical inclination about x before alignment, unwrapped, degrees.
    optical_deg: Vec<f64>,
}

impl BroadSetup {
    fn new(trial: &BroadTrial) -> Self {
        let rate_hz = trial.rate_hz();
        let dt = 1.0 / rate_hz;
        // NaN marks occlusion. The filter must never see NaN, and here only the reference has
        // any, so the inputs are cut to the longest stretch without occlusion; the movement lies
        // inside it (checked).
        let valid: Vec<bool> = trial.opt_quat.iter().map(|q| q.iter().all(|v| v.is_finite())).collect();
        let (mut best, mut start) = (0..0, None);
        for k in 0..=valid.len() {
            match (valid.get(k).copied().unwrap_or(false), start) {
                (true, None) => start = Some(k),
                (false, Some(s)) => {
                    if k - s > best.len() {
                        best = s..k;
                    }
                    start = None;
                }
                _ => {}
            }
        }
        let (first, n) = (best.start, best.len());
        let moving: Vec<usize> = (0..trial.len()).filter(|&k| trial.movement[k]).collect();
        assert!(
            !moving.is_empty()
                && moving[0] >= best.start
                && moving[moving.len() - 1] < best.end
                && moving.len() == moving[moving.len() - 1] + 1 - moving[0],
            "the movement must be one stretch without occlusion"
        );
        let movement = (moving[0] - first)..(moving[moving.len() - 1] + 1 - first);

        let gyr_deg: [Vec<f64>; 3] =
            std::array::from_fn(|a| trial.gyr[a][first..first + n].iter().map(|w| w.to_degrees()).collect());
        let acc = |k: usize| sample(&trial.acc, first + k);
        // The rests before and after the movement (the body lies still on the table).
        let still_start = 0..still_run(&gyr_deg, 0..movement.start);
        let still_end = (n - still_run(&gyr_deg, (movement.end..n).rev()))..n;
        // BROAD's gyro data keep the sensor's bias (≈0.2 deg/s about x); a user calibrates it
        // away at rest, so gyro-only is not handicapped by a bias any rest would reveal.
        let gyro_bias_deg_s: [f64; 3] = std::array::from_fn(|a| mean(still_start.clone().map(|k| gyr_deg[a][k])));
        let rate_deg_s: Vec<f64> = (0..n)
            .map(|k| {
                let unbiased: [f64; 3] = std::array::from_fn(|a| gyr_deg[a][k] - gyro_bias_deg_s[a]);
                BROAD_MAPPING.gyro_axis.pick(unbiased)
            })
            .collect();

        // The optical quaternion maps IMU-frame vectors to East-North-Up, so the upward unit
        // vector in the IMU frame is Rᵀ·e_up, the third row of R.
        let up: Vec<[f64; 3]> = (0..n)
            .map(|k| {
                let [w, x, y, z] = trial.opt_quat[first + k];
                let norm = (w * w + x * x + y * y + z * z).sqrt();
                let (w, x, y, z) = (w / norm, x / norm, y / norm, z / norm);
                [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)]
            })
            .collect();
        let axis_elevation_deg: Vec<f64> = up.iter().map(|u| u[0].clamp(-1.0, 1.0).asin().to_degrees()).collect();
        // The body turns through ±180° about x several times; both angles are unwrapped along
        // time so that a full turn is +360°, not a jump (the filters do not wrap innovations).
        let optical_deg = unwrap_deg(&up.iter().map(|u| u[1].atan2(u[2]).to_degrees()).collect::<Vec<_>>());
        let accel_deg = unwrap_deg(&(0..n).map(|k| accel_angle_deg(acc(k), &BROAD_MAPPING)).collect::<Vec<_>>());

        // Static alignment as for gaitmap: the constant offset between the optical body frame
        // and the accelerometer (mounting, and the optical frame's vertical) is mean(θa − θ_opt)
        // over the first rest; the later rest checks it.
        let offsets =
            |r: &std::ops::Range<usize>| -> Vec<f64> { r.clone().map(|k| accel_deg[k] - optical_deg[k]).collect() };
        let start_offsets = offsets(&still_start);
        let mounting_offset_deg = mean(start_offsets.iter().copied());
        let end_offset_deg = mean(offsets(&still_end));
        let reference_deg: Vec<f64> = optical_deg.iter().map(|r| r + mounting_offset_deg).collect();

        let planar_end = movement
            .clone()
            .find(|&k| axis_elevation_deg[k].abs() > BROAD_MAX_AXIS_ELEVATION_DEG)
            .unwrap_or(movement.end);

        let inputs = FilterInputs {
            dt,
            config: InputConfig::default(),
            segments: vec![SegmentInputs {
                name: "imu x".into(),
                accel_angle_deg: accel_deg,
                integrated_deg: integrate_trapezoidal(&rate_deg_s, dt),
                rate_deg_s,
                reliability: (0..n).map(|k| reliability(acc(k), GRAVITY)).collect(),
                reference_deg,
            }],
            joints: vec![],
        };
        assert!(
            inputs.segments[0].accel_angle_deg.iter().chain(&inputs.segments[0].reference_deg).all(|v| v.is_finite()),
            "no NaN reaches the filter inputs"
        );
        // The 6-D signals for the vqf baseline: the same rest-calibrated gyro on all axes.
        let imu6 = SegmentImu6 {
            acc: std::array::from_fn(|a| trial.acc[a][first..first + n].to_vec()),
            gyr_deg_s: std::array::from_fn(|a| gyr_deg[a].iter().map(|w| w - gyro_bias_deg_s[a]).collect()),
            mapping: BROAD_MAPPING,
        };
        Self {
            rate_hz,
            data: PreparedInputs::new(inputs).with_imu6(vec![imu6]),
            first,
            still_start,
            still_end,
            movement,
            planar_end,
            gyro_bias_deg_s,
            mounting_offset_deg,
            mounting_offset_sd_deg: std_dev(&start_offsets),
            end_offset_deg,
            axis_elevation_deg,
            optical_deg,
        }
    }

    fn segment(&self) -> &SegmentInputs {
        &self.data.inputs.segments[0]
    }

    fn seconds(&self, k: usize) -> f64 {
        (self.first + k) as f64 / self.rate_hz
    }
}

fn broad(test: &str) -> Option<BroadSetup> {
    load_or_skip(test, "broad-02", real::read_broad).map(|t| BroadSetup::new(&t))
}

#[test]
fn broad_mapping_agrees_with_the_optical_reference() {
    let Some(b) = broad("broad_mapping_agrees_with_the_optical_reference") else { return };
    let seg = b.segment();
    let dt = 1.0 / b.rate_hz;
    println!("broad-02: mapping and alignment checks");
    println!(
        "  unoccluded stretch {:.2}–{:.2} s; rests {:.1} s before and {:.1} s after the movement ({:.2}–{:.2} s)",
        b.seconds(0),
        b.seconds(seg.rate_deg_s.len() - 1),
        b.still_start.len() as f64 * dt,
        b.still_end.len() as f64 * dt,
        b.seconds(b.movement.start),
        b.seconds(b.movement.end - 1)
    );
    println!(
        "  gyro bias removed: ({:+.3}, {:+.3}, {:+.3}) deg/s; mounting offset θa − θ_opt {:+.3}° (sd {:.3}°), after the \
         movement {:+.3}°",
        b.gyro_bias_deg_s[0],
        b.gyro_bias_deg_s[1],
        b.gyro_bias_deg_s[2],
        b.mounting_offset_deg,
        b.mounting_offset_sd_deg,
        b.end_offset_deg
    );
    assert!(b.still_start.len() as f64 * dt > 10.0 && b.still_end.len() as f64 * dt > 10.0, "both rests are long");
    assert!((b.end_offset_deg - b.mounting_offset_deg).abs() < 0.3, "the alignment holds after the movement");
    let rest_rho: Vec<f64> = b.still_start.clone().map(|k| seg.reliability[k]).collect();
    assert_rest_passes_gate("", &rest_rho, BROAD_MODEL.zeta);

    // Over the scored movement the x rate follows the optical inclination rate and θa agrees
    // with the reference where the gate passes.
    let scored = b.movement.start..b.planar_end;
    let optical_rate: Vec<f64> =
        scored.clone().map(|k| (b.optical_deg[k + 1] - b.optical_deg[k - 1]) / (2.0 * dt)).collect();
    let rate: Vec<f64> = scored.clone().map(|k| seg.rate_deg_s[k]).collect();
    let r = correlation(&rate, &optical_rate);
    let gated: Vec<f64> = scored
        .clone()
        .filter(|&k| seg.reliability[k] <= BROAD_MODEL.zeta)
        .map(|k| (seg.accel_angle_deg[k] - seg.reference_deg[k]).abs())
        .collect();
    let gated_count = gated.len();
    let agreement = median(gated);
    println!(
        "  scored movement: corr(gyr_x, optical rate) = {r:.3}; median |θa − reference| over {gated_count} gated samples \
         {agreement:.2}°"
    );
    assert!(r > 0.98, "the x rate does not follow the optical inclination (r = {r:.3})");
    assert!(agreement < 2.0, "θa disagrees with the reference by {agreement:.2}° where gated");
    // Why the movement is cut: later the x axis stands nearly vertical.
    let later = b.planar_end..b.movement.end;
    let max_later = later.clone().map(|k| b.axis_elevation_deg[k].abs()).fold(0.0, f64::max);
    let max_scored = scored.clone().map(|k| b.axis_elevation_deg[k].abs()).fold(0.0, f64::max);
    println!(
        "  x-axis elevation: at most {max_scored:.1}° while scored ({:.1}–{:.1} s); up to {max_later:.1}° afterwards",
        b.seconds(scored.start),
        b.seconds(scored.end)
    );
    assert!(later.is_empty() || max_later > 60.0, "the unscored movement is not the degenerate part");
}

#[test]
fn broad_local_filter_beats_gyro_only_and_accel_only_while_moving() {
    let Some(b) = broad("broad_local_filter_beats_gyro_only_and_accel_only_while_moving") else { return };
    let model = LocalModel { local: BROAD_MODEL, dt: 1.0 / b.rate_hz };
    println!("broad-02: RMSE (deg) against the aligned optical inclination about x");
    println!("  parameters: {}; complementary κ = {:.4}", describe(&BROAD_MODEL), model.kappa());
    let label = format!("movement {:.1}–{:.1} s, cold start", b.seconds(b.movement.start), b.seconds(b.planar_end));
    let cold = Comparison::measure(&b.data, &model, Run::cold(b.movement.start, b.planar_end));
    cold.print(&label, b.rate_hz);
    cold.assert_local_beats_baselines(&label);
    // Warm: the filter (and the gyro angle) start at the beginning of the first rest, as a
    // system switched on before the movement; the same samples are scored.
    let warm_run = Run { init: 0, score_start: b.movement.start, end: b.planar_end };
    let warm = Comparison::measure(&b.data, &model, warm_run);
    let label = format!("same, warm from {:.1} s", b.seconds(0));
    warm.print(&label, b.rate_hz);
    warm.assert_local_beats_baselines(&label);
}

#[test]
fn broad_parameter_sensitivity_and_ga_validation() {
    let Some(b) = broad("broad_parameter_sensitivity_and_ga_validation") else { return };
    let base = LocalModel { local: BROAD_MODEL, dt: 1.0 / b.rate_hz };
    let run = Run::cold(b.movement.start, b.planar_end);
    println!("broad-02: Local RMSE (deg, cold) with σ²g and σ²a scaled");
    for g in [0.1, 1.0, 10.0] {
        let row: Vec<String> = [0.1, 1.0, 10.0]
            .iter()
            .map(|&a| {
                let mut m = base;
                m.local.model.sigma2_g *= g;
                m.local.model.sigma2_a *= a;
                let c = Comparison::measure(&b.data, &m, run);
                c.assert_local_beats_baselines(&format!("σ²g×{g}, σ²a×{a}"));
                format!("σ²a×{a:<4} {:>5.2}", c.local)
            })
            .collect();
        println!("  σ²g×{g:<4} {}", row.join("   "));
    }
    // Tune on the first half of the scored movement, validate on the second (each cold).
    let mid = (b.movement.start + b.planar_end) / 2;
    let (train, validation) = (Run::cold(b.movement.start, mid), Run::cold(mid, b.planar_end));
    let tuned = tune_local(&b.data, train, &base, 11);
    let lp = tune_lp_local(&b.data, train, &base, 11);
    println!("  GA-tuned on the first half: {}", describe(&tuned.local));
    for (name, r) in [("training half", train), ("validation half", validation)] {
        let (physical, tuned) = (Comparison::measure(&b.data, &base, r), Comparison::measure(&b.data, &tuned, r));
        println!(
            "    {name}: physical {:.2}, tuned {:.2} (gyro-only {:.2}, accel-only {:.2}, vqf {:.2})",
            physical.local, tuned.local, tuned.gyro_only, tuned.accel_only, tuned.vqf
        );
        tuned.assert_local_beats_baselines(&format!("tuned, {name}"));
        let lp_rmse = evaluate(&b.data, &lp, &Conventions::default(), r).mean_rmse_deg;
        println!(
            "      lp-local tuned: {lp_rmse:.2} (÷ vqf {:.2}; Local tuned ÷ vqf {:.2})",
            lp_rmse / tuned.vqf,
            tuned.local / tuned.vqf
        );
        assert!(lp_rmse < tuned.gyro_only && lp_rmse < tuned.accel_only, "lp-local beats the raw angles");
    }
}

#[test]
fn the_shared_directory_lookup_reports_absence() {
    // What a fresh clone sees: the override (or the default) points nowhere, so the tests skip.
    let nowhere = std::env::temp_dir().join("kftune-no-shared-directory-here");
    assert!(!nowhere.exists());
    let missing = real::resolve_shared_dir(Some(&nowhere)).unwrap_err();
    assert!(missing.0.contains(real::SHARED_DIR_VARIABLE) && missing.0.contains("not a directory"), "{}", missing.0);
}

#[test]
fn a_missing_data_set_skips_unless_required() {
    let nowhere = std::env::temp_dir().join("kftune-no-shared-directory-here");
    let read = |_: &std::path::Path| -> Result<(), String> { panic!("nothing should be read") };
    assert!(matches!(real::load_from(Some(&nowhere), false, "broad-02", read), Loaded::Absent(_)));
    let required = std::panic::catch_unwind(|| real::load_from(Some(&nowhere), true, "broad-02", read));
    let message = required.err().and_then(|p| p.downcast::<String>().ok()).expect("a required data set panics");
    assert!(message.contains(real::REQUIRE_SHARED_VARIABLE) && message.contains("broad-02"), "{message}");
    for (value, expected) in [(None, false), (Some(""), false), (Some("0"), false), (Some("1"), true)] {
        assert_eq!(real::shared_data_required(value.map(std::ffi::OsStr::new)), expected, "{value:?}");
    }
}

// ----------------------------------------------------------------------------------------
// Tuning stability on the recordings (issue 12.1 and issue 13's cold and warm ratios)
// ----------------------------------------------------------------------------------------

/// One recording's tuning problem: the stretch the GA tunes on (cold, and the same scored
/// samples warm for `tune_init same`) and the stretches the tuned filter is validated on,
/// each cold and warm.
struct TuningCase<'a> {
    name: &'static str,
    train: &'a PreparedInputs,
    train_cold: Run,
    train_warm: Run,
    /// (inputs, cold run, warm run) of each validation stretch.
    validations: Vec<(&'a PreparedInputs, Run, Run)>,
    /// What each validation stretch is.
    labels: Vec<String>,
    /// What the training recording's rests say (`study::physics`), for data seeding.
    physics: Vec<optimizer::study::physics::SegmentPhysics>,
}

/// How a filter is tuned in the stability measurement.
#[derive(Clone, Copy, Debug, PartialEq)]
enum TuningVariant {
    /// The product's defaults for one window: one GA, unseeded, tuned cold.
    Default,
    /// Part of the initial population seeded from the recording's rests (`seed_from_data`).
    DataSeeded,
    /// The best training cost of three GA runs (`--restarts 3`); restart 0 is `Default`'s run.
    Restarts3,
    /// Tuned on the training stretch started warm (`--tune-init same`).
    TunedWarm,
}

impl TuningVariant {
    const ALL: [TuningVariant; 4] =
        [TuningVariant::Default, TuningVariant::DataSeeded, TuningVariant::Restarts3, TuningVariant::TunedWarm];

    fn name(self) -> &'static str {
        match self {
            TuningVariant::Default => "default",
            TuningVariant::DataSeeded => "data-seeded",
            TuningVariant::Restarts3 => "restarts 3",
            TuningVariant::TunedWarm => "tuned warm",
        }
    }
}

/// The RMSE over the union of several scored stretches, each weighted by its samples.
fn pooled_rmse(parts: &[(f64, usize)]) -> f64 {
    let n: usize = parts.iter().map(|p| p.1).sum();
    (parts.iter().map(|(r, k)| r * r * *k as f64).sum::<f64>() / n as f64).sqrt()
}

/// One tuned filter's figures: training RMSE and pooled validation RMSE, cold and warm, and
/// the warm RMSE of each validation stretch.
#[derive(Clone, Debug)]
struct TunedFigures {
    train: f64,
    cold: f64,
    warm: f64,
    warm_parts: Vec<f64>,
}

/// Tune `kind` on `case` by `variant` with GA `config` and `seed`, and score it. Checks that
/// the GA's best cost is the tuned filter's training RMSE (the cost the GA reports is what
/// the filter scores) and that restarts keep the lowest training cost.
fn tune_and_score(
    case: &TuningCase,
    kind: FilterKind,
    variant: TuningVariant,
    config: &GaConfig,
    seed: u64,
) -> TunedFigures {
    let conv = Conventions::default();
    let data = case.train;
    let segments: Vec<String> = data.inputs.segments.iter().map(|s| s.name.clone()).collect();
    let space = FilterSpace::new(kind, &segments, &[], &Bounds::default(), false);
    let run = if variant == TuningVariant::TunedWarm { case.train_warm } else { case.train_cold };
    let problem = FilterProblem { data, space: &space, conventions: conv, run };
    let ga = GeneticAlgorithm::new(config.clone());
    let rng = |restart: usize| SeededRng::derived(seed, &["real data", case.name, kind.name(), &restart.to_string()]);
    let initial = match variant {
        TuningVariant::DataSeeded => {
            let refs: Vec<_> = case.physics.iter().collect();
            let mut seeds_rng = SeededRng::derived(seed, &["real data seeds", case.name, kind.name()]);
            let count = optimizer::study::physics::seeded_count(config.population);
            let seeds =
                optimizer::study::physics::seed_population(&space, &refs, data.inputs.dt, count, &mut seeds_rng);
            assert!(!seeds.is_empty(), "{}: the rests estimate nothing for {}", case.name, kind.name());
            seeds
        }
        _ => Vec::new(),
    };
    let restarts = if variant == TuningVariant::Restarts3 { 3 } else { 1 };
    let outcomes: Vec<_> = (0..restarts)
        .map(|r| ga.run(&problem, ga.init(&problem, rng(r), &initial), &mut NoObserver, &Cancellation::new()).state)
        .collect();
    let best = outcomes.iter().min_by(|a, b| a.best_cost.total_cmp(&b.best_cost)).expect("one run at least");
    assert!(outcomes.iter().all(|o| best.best_cost <= o.best_cost), "the kept restart has the lowest training cost");
    let params = space.params(&best.best_genes);
    let tuned_on = evaluate(data, &params, &conv, run).mean_rmse_deg;
    let train =
        if run == case.train_cold { tuned_on } else { evaluate(data, &params, &conv, case.train_cold).mean_rmse_deg };
    assert!(
        (tuned_on - best.best_cost).abs() <= 1e-9 * best.best_cost.max(1.0),
        "{} {}: the GA's best cost {} is not the filter's training RMSE {tuned_on}",
        case.name,
        kind.name(),
        best.best_cost
    );
    let score = |warm: bool| case.validate(warm, |d, r| evaluate(d, &params, &conv, r).mean_rmse_deg);
    let warm_parts = score(true);
    let figures = TunedFigures {
        train,
        cold: pooled_rmse(&score(false)),
        warm: pooled_rmse(&warm_parts),
        warm_parts: warm_parts.iter().map(|p| p.0).collect(),
    };
    assert!(
        [figures.train, figures.cold, figures.warm].iter().all(|x| x.is_finite() && *x >= 0.0),
        "{} {}: {figures:?}",
        case.name,
        kind.name()
    );
    figures
}

impl TuningCase<'_> {
    /// `rmse` of each validation stretch, cold or warm, with its scored samples.
    fn validate(&self, warm: bool, rmse: impl Fn(&PreparedInputs, Run) -> f64) -> Vec<(f64, usize)> {
        self.validations
            .iter()
            .map(|(d, cold, w)| {
                let r = if warm { *w } else { *cold };
                (rmse(d, r), r.scored_len())
            })
            .collect()
    }

    /// vqf's validation RMSE on each stretch, cold or warm.
    fn vqf_validation(&self, warm: bool) -> Vec<(f64, usize)> {
        self.validate(warm, |d, r| evaluate_baseline(d, Baseline::Vqf, r).mean_rmse_deg)
    }
}

/// Every filter a one-segment recording without joint sensors supports (`--filters all`
/// on such a trial): not the Markovian filter (no joints) nor the Matricial one (one IMU).
fn one_segment_filters() -> Vec<FilterKind> {
    FilterKind::ALL.into_iter().filter(|k| k.supports(1, 0)).collect()
}

fn spread(xs: &[f64]) -> f64 {
    xs.iter().copied().fold(f64::NEG_INFINITY, f64::max) - xs.iter().copied().fold(f64::INFINITY, f64::min)
}

/// Measure every filter × variant over `seeds` on `case` and print the table: training and
/// validation RMSE (means over seeds), the seed spread (max − min) and the ratio to vqf.
fn measure_tuning(
    case: &TuningCase,
    filters: &[FilterKind],
    variants: &[TuningVariant],
    config: &GaConfig,
    seeds: &[u64],
) {
    let (vqf_cold, vqf_warm_parts) = (pooled_rmse(&case.vqf_validation(false)), case.vqf_validation(true));
    let vqf_warm = pooled_rmse(&vqf_warm_parts);
    println!("{}", optimizer::study::physics::to_text(&case.physics));
    println!(
        "{}: GA population {} × {} generations, seeds {:?}; validation pooled over {} stretch(es); vqf validates at {vqf_cold:.3} \
         cold, {vqf_warm:.3} warm",
        case.name,
        config.population,
        config.generations,
        seeds,
        case.validations.len()
    );
    let stretches: Vec<String> =
        case.labels.iter().zip(&vqf_warm_parts).map(|(l, (v, _))| format!("{l} (vqf warm {v:.2})")).collect();
    println!("  validation stretches: {}", stretches.join(" / "));
    println!(
        "  {:<17} {:<12} {:>7} {:>7} {:>7} {:>8} {:>7} {:>8} {:>7} {:>7} {:>7}   warm per stretch",
        "filter", "variant", "train", "t.sprd", "cold", "c.sprd", "warm", "w.sprd", "gap", "c÷vqf", "w÷vqf"
    );
    for &kind in filters {
        for &variant in variants {
            let figures: Vec<TunedFigures> =
                seeds.iter().map(|&s| tune_and_score(case, kind, variant, config, s)).collect();
            let col = |f: fn(&TunedFigures) -> f64| figures.iter().map(f).collect::<Vec<f64>>();
            let (train, cold, warm) = (col(|f| f.train), col(|f| f.cold), col(|f| f.warm));
            let (mt, mc, mw) = (mean(train.iter().copied()), mean(cold.iter().copied()), mean(warm.iter().copied()));
            let warm_parts: Vec<String> = (0..case.validations.len())
                .map(|i| format!("{:.2}", mean(figures.iter().map(|f| f.warm_parts[i]))))
                .collect();
            println!(
                "  {:<17} {:<12} {mt:>7.3} {:>7.3} {mc:>7.3} {:>8.3} {mw:>7.3} {:>8.3} {:>7.3} {:>7.2} {:>7.2}   {}",
                kind.name(),
                variant.name(),
                spread(&train),
                spread(&cold),
                spread(&warm),
                mc - mt,
                mc / vqf_cold,
                mw / vqf_warm,
                warm_parts.join(" / ")
            );
        }
    }
}

/// The gaitmap case: tuned on the left foot's first bout, validated on the other three
/// bouts. Warm runs start at the recording's first sample (the subject standing still).
fn gaitmap_case(feet: &[FootSetup]) -> TuningCase<'_> {
    let left = feet.iter().find(|f| f.side == Side::Left).expect("a left foot");
    let train_cold = FootSetup::bout_run(&left.bouts[0]);
    let warm = |r: Run| Run { init: 0, ..r };
    let (validations, labels) = feet
        .iter()
        .flat_map(|f| {
            f.bouts.iter().enumerate().filter(move |(b, _)| !(f.side == Side::Left && *b == 0)).map(move |(b, bout)| {
                let cold = FootSetup::bout_run(bout);
                ((&f.data, cold, warm(cold)), format!("{} bout {}", f.side.name(), b + 1))
            })
        })
        .unzip();
    TuningCase {
        name: "gaitmap-walk",
        train: &left.data,
        train_cold,
        train_warm: warm(train_cold),
        validations,
        labels,
        physics: optimizer::study::physics::estimate(&left.data.inputs, "gaitmap-walk", "as recorded"),
    }
}

/// The broad-02 case: tuned on the first half of the scored movement, validated on the
/// second. Warm runs start at the beginning of the first rest (4.4 s).
fn broad_case(b: &BroadSetup) -> TuningCase<'_> {
    let mid = (b.movement.start + b.planar_end) / 2;
    let (train_cold, validation) = (Run::cold(b.movement.start, mid), Run::cold(mid, b.planar_end));
    TuningCase {
        name: "broad-02",
        train: &b.data,
        train_cold,
        train_warm: Run { init: 0, ..train_cold },
        validations: vec![(&b.data, validation, Run { init: 0, ..validation })],
        labels: vec!["second half".into()],
        physics: optimizer::study::physics::estimate(&b.data.inputs, "broad-02", "as recorded"),
    }
}

/// The measurement itself, with the product's GA defaults, every IMU-only filter, every
/// variant and seeds 1–5 (several minutes in release; the figures are in docs/real-data.md):
/// `cargo test --release -p kftune-optimizer --test real_data -- --ignored --nocapture tuning_stability`.
#[test]
#[ignore = "a measurement of several minutes; run it with --ignored (docs/real-data.md)"]
fn tuning_stability_on_the_recordings() {
    let seeds = [1, 2, 3, 4, 5];
    let config = GaConfig::default();
    if let Some((_, feet)) = gaitmap_feet("tuning_stability_on_the_recordings") {
        measure_tuning(&gaitmap_case(&feet), &one_segment_filters(), &TuningVariant::ALL, &config, &seeds);
    }
    if let Some(b) = broad("tuning_stability_on_the_recordings") {
        measure_tuning(&broad_case(&b), &one_segment_filters(), &TuningVariant::ALL, &config, &seeds);
    }
}

/// The same measurement's code on a small GA, so that it is exercised (and its checks run)
/// on every test run.
#[test]
fn tuning_stability_measurement_runs_on_a_small_ga() {
    let config = GaConfig { population: 16, generations: 6, ..GaConfig::default() };
    let filters = [FilterKind::Local, FilterKind::LpLocalRts, FilterKind::ComplementaryPi];
    if let Some((_, feet)) = gaitmap_feet("tuning_stability_measurement_runs_on_a_small_ga") {
        measure_tuning(&gaitmap_case(&feet), &filters, &TuningVariant::ALL, &config, &[1, 2]);
    }
    if let Some(b) = broad("tuning_stability_measurement_runs_on_a_small_ga") {
        measure_tuning(&broad_case(&b), &filters, &TuningVariant::ALL, &config, &[1]);
    }
}
