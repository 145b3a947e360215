//! Tests of within-subjects effects: F tests for every main effect and interaction of a
//! balanced, fully within-subjects design, Mauchly's sphericity test, and the
//! Greenhouse–Geisser, Huynh–Feldt and lower-bound corrections.
//!
//! Each effect is tested on the subjects' scores on its orthonormal contrasts
//! ([`super::contrasts`]): with `Z` the `n × p` scores (p = df₁) and `S` their sample
//! covariance, SS_effect = n·‖mean(Z)‖², SS_error = (n − 1)·tr(S), df₂ = p(n − 1). Sphericity
//! is judged on `S`: Mauchly's W = det(S)/(tr(S)/p)^p, Greenhouse–Geisser ε̂ = tr(S)²/(p·tr(S²)).
//! The formulas are in docs/statistics.md.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::contrasts::{all_effects, effect_transform};
use super::design::RmDesign;
use super::distributions::{chi_square_upper_tail, f_upper_tail};

/// Which approximation gives Mauchly's p.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "kebab-case")]
pub enum MauchlyApproximation {
    /// The plain χ² approximation of −(n − 1 − (2p² + p + 2)/(6p))·ln W.
    FirstOrder,
    /// The same statistic with the second-order correction term, computed exactly as R's
    /// `mauchly.test` and `car::Anova` (hence ez and afex) do; SPSS prints a corrected p too.
    /// The default. See [`MauchlyTest::p_second_order`] for R's use of the number of cells.
    #[default]
    SecondOrder,
}

impl MauchlyApproximation {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::FirstOrder => "first-order",
            Self::SecondOrder => "second-order",
        }
    }
}

/// Mauchly's test of sphericity for one effect.
///
/// For an effect with df₁ = 1 there is one contrast, sphericity holds trivially: W = 1 and
/// `applicable` is false, with no χ² and no p (SPSS prints W = 1, df 0 and leaves Sig. blank).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct MauchlyTest {
    pub applicable: bool,
    /// `None` only when the contrast scores have no variance at all (tr S = 0). Zero when S
    /// is singular, which always happens with fewer than df₁ + 1 subjects.
    pub w: Option<f64>,
    /// The approximate χ² statistic; `None` when not applicable or when W = 0 (ln W = −∞).
    pub chi_square: Option<f64>,
    /// p(p + 1)/2 − 1 for p = df₁.
    pub df: usize,
    /// p from the plain χ²(df) approximation.
    pub p_first_order: Option<f64>,
    /// p with the second-order correction P(χ²_f > z) + ω₂·(P(χ²_{f+4} > z) − P(χ²_f > z)),
    /// as R computes it: in ω₂'s factor 2p³ + 6p² + 3p + 2, R's code puts the number of cells
    /// of the whole within design in the `3p` term (p = df₁ everywhere else). We do the same,
    /// so the value equals R's; the textbook expansion, with df₁ there too, differs in the
    /// third significant digit for df₁ ≥ 3 (never for df₁ = 2, where ω₂ = 0).
    pub p_second_order: Option<f64>,
    /// Which of the two `p` is.
    pub approximation: MauchlyApproximation,
    /// The p-value chosen by `approximation`.
    pub p: Option<f64>,
}

/// An F test with degrees of freedom multiplied by a sphericity ε.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct CorrectedTest {
    pub epsilon: f64,
    pub df1: f64,
    pub df2: f64,
    /// Mean squares of the effect and the error with the corrected df; F is unchanged.
    pub ms: f64,
    pub ms_error: f64,
    pub p: f64,
}

/// The test of one main effect or interaction.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct EffectTest {
    /// `A`, `A:B`, … (factor names joined by `:` in design order).
    pub effect: String,
    pub factors: Vec<String>,
    pub ss: f64,
    pub df1: usize,
    pub ms: f64,
    /// Sum of squares of the effect × subject interaction, the error term of this effect.
    pub ss_error: f64,
    pub df2: usize,
    pub ms_error: f64,
    pub f: f64,
    pub p: f64,
    /// SS / (SS + SS_error).
    pub partial_eta_squared: f64,
    pub mauchly: MauchlyTest,
    pub greenhouse_geisser: CorrectedTest,
    /// Huynh–Feldt with ε̃ capped at 1.
    pub huynh_feldt: CorrectedTest,
    /// Huynh–Feldt ε̃ before capping; above 1 when the data look more spherical than
    /// sphericity itself predicts. `None` when the formula's denominator n − 1 − p·ε̂ is not
    /// positive (too few subjects), where the capped ε̃ is taken as 1.
    pub huynh_feldt_epsilon_raw: Option<f64>,
    /// ε = 1/df₁, the most conservative correction.
    pub lower_bound: CorrectedTest,
}

/// Test every main effect and interaction, in statsmodels' order (see [`effect_names`]).
pub fn effect_tests(design: &RmDesign, mauchly: MauchlyApproximation) -> Vec<EffectTest> {
    all_effects(design.factors().len()).iter().map(|e| test_effect(design, e, mauchly)).collect()
}

/// The names of all effects of the design, in the order [`effect_tests`] returns them: by order
/// of interaction, then lexicographically by factor position (`A`, `B`, `C`, `A:B`, `A:C`,
/// `B:C`, `A:B:C`).
pub fn effect_names(design: &RmDesign) -> Vec<String> {
    all_effects(design.factors().len()).iter().map(|e| effect_name(design, e)).collect()
}

pub(crate) fn effect_name(design: &RmDesign, effect: &[usize]) -> String {
    effect.iter().map(|&f| design.factors()[f].name.as_str()).collect::<Vec<_>>().join(":")
}

/// Test the effect made of the factors at positions `effect` (ascending).
pub fn test_effect(design: &RmDesign, effect: &[usize], mauchly: MauchlyApproximation) -> EffectTest {
    let n = design.n_subjects();
    let transform = effect_transform(&design.level_counts(), effect);
    let scores = design.data() * transform;
    let p = scores.ncols();

    let means = scores.row_mean();
    let mut centred = scores.clone();
    for mut row in centred.row_iter_mut() {
        row -= &means;
    }
    let ss = n as f64 * means.norm_squared();
    let ss_error = centred.norm_squared();
    let covariance = centred.transpose() * &centred / (n - 1) as f64;

    let df1 = p;
    let df2 = p * (n - 1);
    let ms = ss / df1 as f64;
    let ms_error = ss_error / df2 as f64;
    let f = ms / ms_error;
    let p_value = f_upper_tail(f, df1 as f64, df2 as f64);

    let gg_epsilon = greenhouse_geisser_epsilon(&covariance);
    let hf_raw = huynh_feldt_epsilon(gg_epsilon, n, p);
    let hf_epsilon = hf_raw.map_or(1.0, |e| e.min(1.0));
    let correct = |epsilon: f64| {
        let (c1, c2) = (epsilon * df1 as f64, epsilon * df2 as f64);
        CorrectedTest { epsilon, df1: c1, df2: c2, ms: ss / c1, ms_error: ss_error / c2, p: f_upper_tail(f, c1, c2) }
    };

    EffectTest {
        effect: effect_name(design, effect),
        factors: effect.iter().map(|&i| design.factors()[i].name.clone()).collect(),
        ss,
        df1,
        ms,
        ss_error,
        df2,
        ms_error,
        f,
        p: p_value,
        partial_eta_squared: ss / (ss + ss_error),
        mauchly: mauchly_test(&covariance, n, design.n_cells(), mauchly),
        greenhouse_geisser: correct(gg_epsilon),
        huynh_feldt: correct(hf_epsilon),
        huynh_feldt_epsilon_raw: hf_raw,
        lower_bound: correct(1.0 / p as f64),
    }
}

/// Greenhouse–Geisser ε̂ = tr(S)²/(p·tr(S²)), kept inside its mathematical range [1/p, 1]
/// (rounding can step outside it by an ulp, e.g. for exactly compound-symmetric data). An
/// effect with one contrast, or with no error variance, has ε̂ = 1.
fn greenhouse_geisser_epsilon(covariance: &DMatrix<f64>) -> f64 {
    let p = covariance.nrows();
    let trace = covariance.trace();
    // tr(S²) = ‖S‖²_F for symmetric S.
    let trace_of_square = covariance.norm_squared();
    if p == 1 || trace_of_square == 0.0 {
        return 1.0;
    }
    (trace * trace / (p as f64 * trace_of_square)).clamp(1.0 / p as f64, 1.0)
}

/// Huynh–Feldt ε̃ = (n·p·ε̂ − 2)/(p·(n − 1 − p·ε̂)) for a fully within design with n subjects,
/// uncapped; `None` when the denominator is not positive.
fn huynh_feldt_epsilon(gg_epsilon: f64, n: usize, p: usize) -> Option<f64> {
    let (n, p) = (n as f64, p as f64);
    let denominator = p * (n - 1.0 - p * gg_epsilon);
    (denominator > 0.0).then(|| (n * p * gg_epsilon - 2.0) / denominator)
}

/// Eigenvalues below this fraction of the largest count as zero: S is then singular and
/// W = 0, rather than a rounding-noise determinant of 1e-40.
const SINGULAR_EIGENVALUE_RATIO: f64 = 1e-12;

/// Mauchly's test of the effect whose contrast scores have covariance `covariance`, for `n`
/// subjects in a design of `cells` cells (used only where R uses it, see
/// [`MauchlyTest::p_second_order`]).
fn mauchly_test(covariance: &DMatrix<f64>, n: usize, cells: usize, approximation: MauchlyApproximation) -> MauchlyTest {
    let p = covariance.nrows();
    let not_computed = |w| MauchlyTest {
        applicable: p > 1,
        w,
        chi_square: None,
        df: (p * (p + 1) / 2).saturating_sub(1),
        p_first_order: None,
        p_second_order: None,
        approximation,
        p: None,
    };
    if p == 1 {
        return not_computed(Some(1.0));
    }
    let eigenvalues = covariance.symmetric_eigenvalues();
    let largest = eigenvalues.max();
    if largest <= 0.0 {
        return not_computed(None);
    }
    if eigenvalues.min() <= largest * SINGULAR_EIGENVALUE_RATIO || n - 1 < p {
        return not_computed(Some(0.0));
    }
    // ln W = Σ ln λ − p·ln(mean λ), summed in logs so large p cannot overflow det(S).
    let mean = eigenvalues.sum() / p as f64;
    let ln_w: f64 = eigenvalues.iter().map(|l| (l / mean).ln()).sum();
    let w = ln_w.exp();

    let (pf, df_resid) = (p as f64, (n - 1) as f64);
    let rho = 1.0 - (2.0 * pf * pf + pf + 2.0) / (6.0 * pf * df_resid);
    // Same as −(n − 1 − (2p² + p + 2)/(6p))·ln W.
    let chi_square = -df_resid * rho * ln_w;
    let df = p * (p + 1) / 2 - 1;
    let p_first = chi_square_upper_tail(chi_square, df as f64);
    // R (stats:::mauchly.test.SSD, car's copy of it) writes `3 * p` with p the number of
    // response columns, not the effect's df; matching R is the point of this p-value.
    let r_cells = cells as f64;
    let omega2 = (pf + 2.0) * (pf - 1.0) * (pf - 2.0) * (2.0 * pf.powi(3) + 6.0 * pf * pf + 3.0 * r_cells + 2.0)
        / (288.0 * (df_resid * pf * rho).powi(2));
    let p_plus4 = chi_square_upper_tail(chi_square, df as f64 + 4.0);
    // P(χ²_{f+4} > z) ≥ P(χ²_f > z), so the correction only raises p; with very few subjects
    // ω₂ is large and the series can pass 1, which is meaningless for a probability.
    let p_second = (p_first + omega2 * (p_plus4 - p_first)).min(1.0);
    MauchlyTest {
        applicable: true,
        w: Some(w),
        chi_square: Some(chi_square),
        df,
        p_first_order: Some(p_first),
        p_second_order: Some(p_second),
        approximation,
        p: Some(match approximation {
            MauchlyApproximation::FirstOrder => p_first,
            MauchlyApproximation::SecondOrder => p_second,
        }),
    }
}
