//! Estimated marginal means with confidence intervals, and Bonferroni-corrected pairwise
//! comparisons of factor levels (overall, and within each level of another factor).
//!
//! In a fully within design every subject has a value in every cell, so a subject's marginal
//! mean for a level (or a combination of levels) is the plain average of its cells with that
//! level. Means, standard errors and paired comparisons are all computed on these per-subject
//! marginal means: the estimate is their mean over subjects, the standard error their
//! SD/√n, and intervals use t(n − 1). This is what SPSS's EMMEANS gives for such a design.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::design::{RmDesign, cell_multi_index, cell_number};
use super::distributions::{t_quantile, t_two_sided_p};
use super::error::StatsError;
use super::rm_anova::effect_name;

/// The estimated marginal mean of one cell of an effect.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct CellMean {
    /// The level of each of the effect's factors, in the effect's factor order.
    pub levels: Vec<String>,
    pub mean: f64,
    pub standard_error: f64,
    pub ci_lower: f64,
    pub ci_upper: f64,
}

/// Estimated marginal means of every cell of one effect (C order over its factors).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct EffectMeans {
    pub effect: String,
    pub factors: Vec<String>,
    /// Degrees of freedom of the t quantile of the intervals (n − 1).
    pub df: usize,
    pub confidence_level: f64,
    pub cells: Vec<CellMean>,
}

/// A paired comparison of two levels of a factor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct PairwiseComparison {
    pub level_i: String,
    pub level_j: String,
    /// Mean over subjects of (marginal mean at level i − marginal mean at level j).
    pub mean_difference: f64,
    pub standard_error: f64,
    pub t: f64,
    pub df: usize,
    pub p_unadjusted: f64,
    /// min(1, p × comparisons in the family).
    pub p_bonferroni: f64,
    /// Bonferroni-adjusted interval for the difference: t quantile at 1 − α/(2m) for m
    /// comparisons, so the family's intervals hold jointly at the confidence level.
    pub ci_lower: f64,
    pub ci_upper: f64,
}

/// The level of another factor a family of simple comparisons is restricted to.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct WithinLevel {
    pub factor: String,
    pub level: String,
}

/// One family of pairwise comparisons, the unit of the Bonferroni correction.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct PairwiseFamily {
    /// The factor whose levels are compared.
    pub factor: String,
    /// For simple comparisons, the level of the other factor they are made at.
    pub within: Option<WithinLevel>,
    /// A sentence naming the family, e.g. "pairwise comparisons of levels of `filter`,
    /// 3 comparisons, Bonferroni".
    pub family: String,
    /// Number of comparisons m the p-values were multiplied by.
    pub family_size: usize,
    pub adjustment: String,
    pub confidence_level: f64,
    pub comparisons: Vec<PairwiseComparison>,
}

/// Each subject's mean over the cells of every combination of levels of the factors at
/// `subset` (in the given order): a `subjects × ∏ levels` matrix, C order over `subset`.
pub(crate) fn subject_marginal_means(design: &RmDesign, subset: &[usize]) -> DMatrix<f64> {
    let counts = design.level_counts();
    let subset_counts: Vec<usize> = subset.iter().map(|&f| counts[f]).collect();
    let subset_cells: usize = subset_counts.iter().product();
    let mut sums = DMatrix::zeros(design.n_subjects(), subset_cells);
    for cell in 0..design.n_cells() {
        let index = cell_multi_index(cell, &counts);
        let sub_index: Vec<usize> = subset.iter().map(|&f| index[f]).collect();
        let target = cell_number(&sub_index, &subset_counts);
        let mut column = sums.column_mut(target);
        column += design.data().column(cell);
    }
    sums / (design.n_cells() / subset_cells) as f64
}

fn mean_and_standard_error(values: impl ExactSizeIterator<Item = f64> + Clone) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.clone().sum::<f64>() / n;
    let variance = values.map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, (variance / n).sqrt())
}

fn check_confidence(level: f64) -> Result<(), StatsError> {
    if level > 0.0 && level < 1.0 { Ok(()) } else { Err(StatsError::InvalidConfidenceLevel { level }) }
}

/// Estimated marginal means of the effect made of the factors at positions `effect`.
pub fn marginal_means(design: &RmDesign, effect: &[usize], confidence_level: f64) -> Result<EffectMeans, StatsError> {
    check_confidence(confidence_level)?;
    let marginals = subject_marginal_means(design, effect);
    let df = design.n_subjects() - 1;
    let t = t_quantile(0.5 + confidence_level / 2.0, df as f64);
    let counts: Vec<usize> = effect.iter().map(|&f| design.level_counts()[f]).collect();
    let cells = (0..marginals.ncols())
        .map(|c| {
            let (mean, standard_error) = mean_and_standard_error(marginals.column(c).iter().copied());
            let levels = cell_multi_index(c, &counts)
                .iter()
                .zip(effect)
                .map(|(&l, &f)| design.factors()[f].levels[l].clone())
                .collect();
            CellMean {
                levels,
                mean,
                standard_error,
                ci_lower: mean - t * standard_error,
                ci_upper: mean + t * standard_error,
            }
        })
        .collect();
    Ok(EffectMeans {
        effect: effect_name(design, effect),
        factors: effect.iter().map(|&f| design.factors()[f].name.clone()).collect(),
        df,
        confidence_level,
        cells,
    })
}

/// Paired comparisons of all pairs of columns of `marginals` (one column per level).
fn compare_levels(marginals: &DMatrix<f64>, labels: &[String], confidence_level: f64) -> Vec<PairwiseComparison> {
    let n = marginals.nrows();
    let df = n - 1;
    let m = labels.len() * (labels.len() - 1) / 2;
    let t_crit = t_quantile(1.0 - (1.0 - confidence_level) / (2.0 * m as f64), df as f64);
    let mut comparisons = Vec::with_capacity(m);
    for i in 0..labels.len() {
        for j in i + 1..labels.len() {
            let differences = (0..n).map(|s| marginals[(s, i)] - marginals[(s, j)]);
            let (mean_difference, standard_error) = mean_and_standard_error(differences);
            let t = mean_difference / standard_error;
            // 0/0 when the two levels are identical for every subject: no difference at all.
            let t = if t.is_nan() && mean_difference == 0.0 { 0.0 } else { t };
            let p_unadjusted = t_two_sided_p(t, df as f64);
            comparisons.push(PairwiseComparison {
                level_i: labels[i].clone(),
                level_j: labels[j].clone(),
                mean_difference,
                standard_error,
                t,
                df,
                p_unadjusted,
                p_bonferroni: (p_unadjusted * m as f64).min(1.0),
                ci_lower: mean_difference - t_crit * standard_error,
                ci_upper: mean_difference + t_crit * standard_error,
            });
        }
    }
    comparisons
}

/// Pairwise comparisons of all levels of `factor` (paired t tests on the subjects' marginal
/// means), Bonferroni-corrected over the L(L − 1)/2 comparisons of the factor.
pub fn pairwise_comparisons(
    design: &RmDesign,
    factor: &str,
    confidence_level: f64,
) -> Result<PairwiseFamily, StatsError> {
    check_confidence(confidence_level)?;
    let f = design.factor_index(factor)?;
    let labels = &design.factors()[f].levels;
    let comparisons = compare_levels(&subject_marginal_means(design, &[f]), labels, confidence_level);
    let m = comparisons.len();
    Ok(PairwiseFamily {
        factor: factor.to_string(),
        within: None,
        family: format!("pairwise comparisons of levels of `{factor}`, {m} comparison{}, Bonferroni", plural(m)),
        family_size: m,
        adjustment: "bonferroni".into(),
        confidence_level,
        comparisons,
    })
}

/// Simple comparisons: pairwise comparisons of the levels of `factor` within each level of
/// `within`, averaging over any other factors. Each level of `within` is its own family
/// (the correction multiplies by L(L − 1)/2, not by that times the levels of `within`), as
/// SPSS does for `/EMMEANS TABLES(A*B) COMPARE(A) ADJ(BONFERRONI)`.
pub fn simple_pairwise_comparisons(
    design: &RmDesign,
    factor: &str,
    within: &str,
    confidence_level: f64,
) -> Result<Vec<PairwiseFamily>, StatsError> {
    check_confidence(confidence_level)?;
    let f = design.factor_index(factor)?;
    let w = design.factor_index(within)?;
    if f == w {
        return Err(StatsError::SameFactor { factor: factor.to_string() });
    }
    let labels = &design.factors()[f].levels;
    let both = subject_marginal_means(design, &[f, w]);
    let within_levels = &design.factors()[w].levels;
    let families = within_levels
        .iter()
        .enumerate()
        .map(|(wl, within_label)| {
            // Columns of `both` are C order over (factor, within): level l of `factor` at
            // this level of `within` is column l·L_within + wl.
            let columns: Vec<usize> = (0..labels.len()).map(|l| l * within_levels.len() + wl).collect();
            let marginals = both.select_columns(&columns);
            let comparisons = compare_levels(&marginals, labels, confidence_level);
            let m = comparisons.len();
            PairwiseFamily {
                factor: factor.to_string(),
                within: Some(WithinLevel { factor: within.to_string(), level: within_label.clone() }),
                family: format!(
                    "pairwise comparisons of levels of `{factor}` at {within} = {within_label}, {m} comparison{}, Bonferroni",
                    plural(m)
                ),
                family_size: m,
                adjustment: "bonferroni".into(),
                confidence_level,
                comparisons,
            }
        })
        .collect();
    Ok(families)
}

fn plural(n: usize) -> &'static str {
    if n == 1 { "" } else { "s" }
}
