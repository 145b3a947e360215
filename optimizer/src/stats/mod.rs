//! Statistics of a study (SPEC §8.2–8.3): repeated-measures ANOVA for balanced, fully
//! within-subjects designs with any number of factors and levels.
//!
//! - [`RmDesign`]: the data, built from a wide matrix, from long-format rows in memory
//!   ([`RmDesign::from_long`]) or from a long-format CSV file ([`read_long_csv`]).
//! - [`rm_anova`]: everything at once ([`RmAnova`], serialisable, with a text report):
//!   per effect SS, df, MS, F, p, partial η², Mauchly's W/χ²/p (both approximations),
//!   Greenhouse–Geisser, Huynh–Feldt and lower-bound ε with corrected df and p
//!   ([`effect_tests`]); estimated marginal means with confidence intervals for every effect
//!   ([`marginal_means`]); Bonferroni-corrected pairwise comparisons per factor
//!   ([`pairwise_comparisons`]) and within each level of another factor
//!   ([`simple_pairwise_comparisons`]).
//!
//! Mauchly's p defaults to the second-order corrected approximation, which is what R's
//! `mauchly.test` and SPSS print; the plain χ² p is always reported beside it.
//! docs/statistics.md gives the formulas and the caveat that in a single-trial study the
//! optimisation × validation combinations used as subjects are not independent
//! ([`SINGLE_TRIAL_SUBJECTS_NOTE`]).

mod analysis;
mod contrasts;
mod design;
mod distributions;
mod error;
mod long_csv;
mod marginal;
mod report;
mod rm_anova;

#[cfg(test)]
mod tests;

pub use analysis::{RmAnova, RmAnovaOptions, SINGLE_TRIAL_SUBJECTS_NOTE, rm_anova};
pub use design::{Factor, LongRow, RmDesign};
pub use error::{InvalidTable, StatsError, TableProblem};
pub use long_csv::{LongColumns, read_long_csv, read_long_csv_path};
pub use marginal::{
    CellMean, EffectMeans, PairwiseComparison, PairwiseFamily, WithinLevel, marginal_means, pairwise_comparisons,
    simple_pairwise_comparisons,
};
pub use report::text_report;
pub use rm_anova::{
    CorrectedTest, EffectTest, MauchlyApproximation, MauchlyTest, effect_names, effect_tests, test_effect,
};
