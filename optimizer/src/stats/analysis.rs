//! The complete analysis of a design in one serialisable result: effect tests with sphericity
//! corrections, estimated marginal means of every effect, pairwise and simple pairwise
//! comparisons, and the notes any display of it must carry.

use serde::{Deserialize, Serialize};

use super::contrasts::all_effects;
use super::design::{Factor, RmDesign};
use super::error::StatsError;
use super::marginal::{EffectMeans, PairwiseFamily, marginal_means, pairwise_comparisons, simple_pairwise_comparisons};
use super::rm_anova::{EffectTest, MauchlyApproximation, effect_tests};

/// The caveat for a single-trial study whose "subjects" are the optimisation × validation
/// combinations (SPEC §8.2); the study code adds it to [`RmAnovaOptions::notes`].
pub const SINGLE_TRIAL_SUBJECTS_NOTE: &str = "The subjects here are the optimisation x validation window \
combinations of a single trial. They are not independent samples: they come from one recording of one \
person and share tuned parameter sets, so p-values and intervals overstate the evidence. With several \
trials, use trials as subjects.";

/// What to compute besides the effect tests.
#[derive(Clone, Debug, PartialEq)]
pub struct RmAnovaOptions {
    /// Which approximation is reported as Mauchly's p (both are always in the result).
    pub mauchly: MauchlyApproximation,
    /// Of the marginal-mean intervals and the (Bonferroni-adjusted) comparison intervals.
    pub confidence_level: f64,
    /// Also compare each factor's levels within each level of every other factor.
    pub simple_comparisons: bool,
    /// Caveats to carry with the result and print with the report.
    pub notes: Vec<String>,
}

impl Default for RmAnovaOptions {
    fn default() -> Self {
        Self {
            mauchly: MauchlyApproximation::default(),
            confidence_level: 0.95,
            simple_comparisons: true,
            notes: Vec::new(),
        }
    }
}

/// The result of [`rm_anova`]; `--json` prints it as is.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RmAnova {
    pub factors: Vec<Factor>,
    pub subjects: Vec<String>,
    pub n_subjects: usize,
    pub mauchly_approximation: MauchlyApproximation,
    pub confidence_level: f64,
    /// Every main effect and interaction, in statsmodels' order.
    pub effects: Vec<EffectTest>,
    /// Estimated marginal means of every effect, same order as `effects`.
    pub marginal_means: Vec<EffectMeans>,
    /// One family per factor.
    pub pairwise: Vec<PairwiseFamily>,
    /// One family per (factor, other factor, level of the other factor); empty with one factor
    /// or when not asked for.
    pub simple_pairwise: Vec<PairwiseFamily>,
    pub notes: Vec<String>,
}

impl RmAnova {
    /// The test of the effect called `name` (`A`, `A:B`, …).
    pub fn effect(&self, name: &str) -> Option<&EffectTest> {
        self.effects.iter().find(|e| e.effect == name)
    }

    /// The marginal means of the effect called `name`.
    pub fn means(&self, name: &str) -> Option<&EffectMeans> {
        self.marginal_means.iter().find(|m| m.effect == name)
    }

    /// The SPSS-like text report.
    pub fn to_text(&self) -> String {
        super::report::text_report(self)
    }
}

/// Analyse a fully within-subjects design.
pub fn rm_anova(design: &RmDesign, options: &RmAnovaOptions) -> Result<RmAnova, StatsError> {
    let effects = effect_tests(design, options.mauchly);
    let marginal_means = all_effects(design.factors().len())
        .iter()
        .map(|e| marginal_means(design, e, options.confidence_level))
        .collect::<Result<Vec<_>, _>>()?;
    let names: Vec<&str> = design.factors().iter().map(|f| f.name.as_str()).collect();
    let pairwise = names
        .iter()
        .map(|f| pairwise_comparisons(design, f, options.confidence_level))
        .collect::<Result<Vec<_>, _>>()?;
    let mut simple_pairwise = Vec::new();
    if options.simple_comparisons {
        for factor in &names {
            for within in names.iter().filter(|w| *w != factor) {
                simple_pairwise.extend(simple_pairwise_comparisons(design, factor, within, options.confidence_level)?);
            }
        }
    }
    Ok(RmAnova {
        factors: design.factors().to_vec(),
        subjects: design.subjects().to_vec(),
        n_subjects: design.n_subjects(),
        mauchly_approximation: options.mauchly,
        confidence_level: options.confidence_level,
        effects,
        marginal_means,
        pairwise,
        simple_pairwise,
        notes: options.notes.clone(),
    })
}
