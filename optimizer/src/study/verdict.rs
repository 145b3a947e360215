//! How sure a study's verdict is (SPEC §16): training vs validation RMSE per filter ×
//! calibration, the spread between restarts, and percentile-bootstrap confidence intervals of
//! each mean and of each pairwise filter and calibration difference, saying which are
//! resolved at 95%.
//!
//! The bootstrap resamples what varies between repetitions of the protocol: within one
//! trial, the optimisation windows (each a GA run's training data; one for a pooled run) and
//! the validation windows, independently; across trials, the trials. Differences are paired
//! (one resample serves every filter × calibration), so a shared hard window does not widen
//! them. The windows overlap one recording, so even these intervals are optimistic for a
//! new subject: only trials are independent samples.

use serde::{Deserialize, Serialize};

use super::{GaRunResult, Study};
use crate::numeric::SeededRng;

use super::result::ParameterSet;

/// Bootstrap replicates per study.
pub const BOOTSTRAP_REPLICATES: usize = 2000;

/// One filter × calibration.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct VerdictRow {
    pub filter: String,
    pub calibration: String,
    /// Mean training cost of the kept GA runs (mean RMSE on the windows they were fitted to).
    pub training_rmse_deg: f64,
    /// Mean validation RMSE (Table 1's mean row).
    pub validation_rmse_deg: f64,
    /// Validation − training: how much of the fit was the windows' own.
    pub gap_deg: f64,
    /// 95% bootstrap interval of the validation mean.
    pub ci_low_deg: f64,
    pub ci_high_deg: f64,
    pub restarts: usize,
    /// Mean over units of work of the range (max − min) of the restarts' training costs.
    pub restart_training_spread_deg: f64,
    /// Range over restarts of the mean validation RMSE had every unit kept that restart.
    pub restart_validation_spread_deg: f64,
}

/// A paired difference `a − b` of validation means.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Difference {
    /// `filter` (two filters, one calibration) or `calibration` (two calibrations, one filter).
    pub kind: String,
    /// The calibration (for `filter`) or the filter (for `calibration`) held fixed.
    pub within: String,
    pub a: String,
    pub b: String,
    pub difference_deg: f64,
    pub ci_low_deg: f64,
    pub ci_high_deg: f64,
    /// The 95% interval excludes 0.
    pub resolved: bool,
}

/// The verdict's uncertainty.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Verdict {
    /// `window` (optimisation and validation windows of one trial) or `trial`.
    pub bootstrap_unit: String,
    pub replicates: usize,
    pub confidence: f64,
    pub rows: Vec<VerdictRow>,
    pub differences: Vec<Difference>,
}

/// The kept runs' mean validation RMSE of one filter × calibration, by trial: a matrix
/// `[optimisation start][validation start]`.
type Cells = Vec<Vec<Vec<f64>>>;

/// The 2.5% and 97.5% percentiles (linear interpolation) of `x`.
fn interval(mut x: Vec<f64>, confidence: f64) -> (f64, f64) {
    x.sort_by(f64::total_cmp);
    let q = |p: f64| {
        let h = p * (x.len() - 1) as f64;
        let (i, f) = (h.floor() as usize, h - h.floor());
        if i + 1 < x.len() { x[i] + f * (x[i + 1] - x[i]) } else { x[i] }
    };
    let tail = (1.0 - confidence) / 2.0;
    (q(tail), q(1.0 - tail))
}

/// A bootstrap resample: per trial, the optimisation and validation rows chosen, and the
/// trials chosen.
struct Resample {
    trials: Vec<usize>,
    rows: Vec<(Vec<usize>, Vec<usize>)>,
}

impl Resample {
    fn draw(rng: &mut SeededRng, shape: &[(usize, usize)], by_trial: bool) -> Self {
        let n = shape.len();
        let trials = if by_trial { (0..n).map(|_| rng.below(n)).collect() } else { (0..n).collect() };
        let rows = shape
            .iter()
            .map(|&(o, v)| {
                if by_trial {
                    ((0..o).collect(), (0..v).collect())
                } else {
                    ((0..o).map(|_| rng.below(o)).collect(), (0..v).map(|_| rng.below(v)).collect())
                }
            })
            .collect();
        Self { trials, rows }
    }

    fn mean(&self, cells: &Cells) -> f64 {
        let per_trial = |t: usize| {
            let (os, vs) = &self.rows[t];
            os.iter().map(|&o| vs.iter().map(|&v| cells[t][o][v]).sum::<f64>() / vs.len() as f64).sum::<f64>()
                / os.len() as f64
        };
        self.trials.iter().map(|&t| per_trial(t)).sum::<f64>() / self.trials.len() as f64
    }
}

/// The verdict of a study from its runs (in run order), their parameter sets (same order),
/// and every run's validation `(trial, validation start, mean RMSE)`.
pub(super) fn verdict(
    study: &Study,
    runs: &[GaRunResult],
    parameters: &[ParameterSet],
    run_validation: &[Vec<(usize, usize, f64)>],
) -> Verdict {
    let trials = study.trials.len();
    let confidence = 0.95;
    let by_trial = trials > 1;
    let mut combos: Vec<(String, String)> = Vec::new();
    for f in &study.config.filters {
        for c in study.calibrations() {
            combos.push((f.name().to_string(), c.clone()));
        }
    }
    let shape: Vec<(usize, usize)> = (0..trials)
        .map(|t| {
            let o = if runs.iter().any(|r| r.spec.pooled) { 1 } else { study.layout(t).optimisation.len() };
            (o, study.layout(t).validation.len())
        })
        .collect();
    let mut cells: Vec<Cells> = Vec::new();
    let mut rows = Vec::new();
    for (filter, calibration) in &combos {
        let of_combo: Vec<usize> = (0..runs.len())
            .filter(|&i| runs[i].spec.filter.name() == filter && &runs[i].spec.calibration == calibration)
            .collect();
        let mut m: Cells = shape.iter().map(|&(o, v)| vec![vec![f64::NAN; v]; o]).collect();
        let mut training = Vec::new();
        for &i in of_combo.iter().filter(|&&i| parameters[i].kept) {
            training.push(parameters[i].training_rmse_deg);
            for &(t, v, rmse) in &run_validation[i] {
                m[t][runs[i].spec.start][v] = rmse;
            }
        }
        let restarts = study.config.restarts.max(1);
        // Training range within each unit, averaged; validation mean of each restart.
        let mut ranges = Vec::new();
        let mut units: std::collections::BTreeMap<(usize, usize), Vec<f64>> = Default::default();
        let mut by_restart = vec![Vec::new(); restarts];
        for &i in &of_combo {
            let s = &runs[i].spec;
            units.entry((s.trial, s.start)).or_default().push(parameters[i].training_rmse_deg);
            by_restart[s.restart.min(restarts - 1)].extend(run_validation[i].iter().map(|x| x.2));
        }
        for costs in units.values() {
            let (lo, hi) = costs.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &c| (a.min(c), b.max(c)));
            ranges.push(hi - lo);
        }
        let restart_means: Vec<f64> = by_restart.iter().map(|v| v.iter().sum::<f64>() / v.len() as f64).collect();
        let (lo, hi) = restart_means.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &c| (a.min(c), b.max(c)));
        let all = Resample {
            trials: (0..trials).collect(),
            rows: shape.iter().map(|&(o, v)| ((0..o).collect(), (0..v).collect())).collect(),
        };
        let validation = all.mean(&m);
        let training_mean = training.iter().sum::<f64>() / training.len() as f64;
        rows.push(VerdictRow {
            filter: filter.clone(),
            calibration: calibration.clone(),
            training_rmse_deg: training_mean,
            validation_rmse_deg: validation,
            gap_deg: validation - training_mean,
            ci_low_deg: f64::NAN,
            ci_high_deg: f64::NAN,
            restarts,
            restart_training_spread_deg: ranges.iter().sum::<f64>() / ranges.len() as f64,
            restart_validation_spread_deg: if restarts > 1 { hi - lo } else { 0.0 },
        });
        cells.push(m);
    }
    // Pairs: filters within a calibration, calibrations within a filter.
    let mut pairs: Vec<(String, String, usize, usize)> = Vec::new();
    for (i, (fa, ca)) in combos.iter().enumerate() {
        for (j, (fb, cb)) in combos.iter().enumerate().skip(i + 1) {
            if ca == cb {
                pairs.push(("filter".into(), ca.clone(), i, j));
            } else if fa == fb {
                pairs.push(("calibration".into(), fa.clone(), i, j));
            }
        }
    }
    let mut rng = SeededRng::derived(study.config.seed, &["verdict bootstrap"]);
    let mut means = vec![Vec::with_capacity(BOOTSTRAP_REPLICATES); combos.len()];
    let mut diffs = vec![Vec::with_capacity(BOOTSTRAP_REPLICATES); pairs.len()];
    for _ in 0..BOOTSTRAP_REPLICATES {
        let r = Resample::draw(&mut rng, &shape, by_trial);
        let m: Vec<f64> = cells.iter().map(|c| r.mean(c)).collect();
        for (k, &(_, _, i, j)) in pairs.iter().enumerate() {
            diffs[k].push(m[i] - m[j]);
        }
        for (k, x) in m.into_iter().enumerate() {
            means[k].push(x);
        }
    }
    for (row, sample) in rows.iter_mut().zip(means) {
        (row.ci_low_deg, row.ci_high_deg) = interval(sample, confidence);
    }
    let differences = pairs
        .into_iter()
        .zip(diffs)
        .map(|((kind, within, i, j), sample)| {
            let (lo, hi) = interval(sample, confidence);
            let label = |k: usize| if kind == "filter" { combos[k].0.clone() } else { combos[k].1.clone() };
            Difference {
                kind: kind.clone(),
                within,
                a: label(i),
                b: label(j),
                difference_deg: rows[i].validation_rmse_deg - rows[j].validation_rmse_deg,
                ci_low_deg: lo,
                ci_high_deg: hi,
                resolved: lo > 0.0 || hi < 0.0,
            }
        })
        .collect();
    Verdict {
        bootstrap_unit: if by_trial { "trial" } else { "window" }.into(),
        replicates: BOOTSTRAP_REPLICATES,
        confidence,
        rows,
        differences,
    }
}

impl Verdict {
    /// The verdict as text, for the CLI beside Table 1.
    pub fn to_text(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let pct = (self.confidence * 100.0).round();
        let _ = writeln!(
            s,
            "Verdict (bootstrap over {}s, {} replicates, {pct}% intervals)",
            self.bootstrap_unit, self.replicates
        );
        let _ = writeln!(
            s,
            "{:<22} {:>9} {:>9} {:>7} {:>17} {:>8} {:>8}",
            "filter × calibration", "training", "valid.", "gap", "95% CI", "rst.tr", "rst.val"
        );
        for r in &self.rows {
            let _ = writeln!(
                s,
                "{:<22} {:>9.3} {:>9.3} {:>7.3} {:>17} {:>8.3} {:>8.3}",
                format!("{} {}", r.filter, r.calibration),
                r.training_rmse_deg,
                r.validation_rmse_deg,
                r.gap_deg,
                format!("[{:.3}, {:.3}]", r.ci_low_deg, r.ci_high_deg),
                r.restart_training_spread_deg,
                r.restart_validation_spread_deg
            );
        }
        let resolved = self.differences.iter().filter(|d| d.resolved).count();
        let _ = writeln!(s, "Pairwise differences: {resolved} of {} resolved at {pct}%", self.differences.len());
        for d in &self.differences {
            let _ = writeln!(
                s,
                "  {:<11} {:<12} {:>12} − {:<12} {:>7.3} [{:.3}, {:.3}] {}",
                d.kind,
                d.within,
                d.a,
                d.b,
                d.difference_deg,
                d.ci_low_deg,
                d.ci_high_deg,
                if d.resolved { "resolved" } else { "not resolved" }
            );
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentile_interval_interpolates_like_numpy_linear() {
        // numpy.percentile(range(11), [2.5, 97.5]) = [0.25, 9.75]
        let (lo, hi) = interval((0..11).map(f64::from).collect(), 0.95);
        assert!((lo - 0.25).abs() < 1e-12 && (hi - 9.75).abs() < 1e-12, "{lo} {hi}");
    }

    #[test]
    fn the_identity_resample_gives_the_plain_mean_and_resamples_stay_within_the_cells() {
        let cells: Cells = vec![vec![vec![1.0, 2.0, 3.0], vec![4.0, 5.0, 6.0]]];
        let all = Resample { trials: vec![0], rows: vec![(vec![0, 1], vec![0, 1, 2])] };
        assert_eq!(all.mean(&cells), 3.5);
        let mut rng = SeededRng::new(7, 0);
        for _ in 0..200 {
            let m = Resample::draw(&mut rng, &[(2, 3)], false).mean(&cells);
            assert!((1.0..=6.0).contains(&m), "{m}");
        }
    }
}
