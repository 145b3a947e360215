//! The study's repeated-measures ANOVA (SPEC §8.2–8.3).
//!
//! Design: within factors calibration (pooled by protocol group by default, as the paper
//! did, or one level per calibration), filter and segment; the dependent variable is the
//! validation RMSE. With one trial, the subjects are the optimisation × validation start
//! combinations (36 by default) — not independent samples, which every display says. With
//! several trials, the subjects are the trials (each trial's value is the mean over its
//! combinations): the sound design the single-trial paper could not use. A factor with a
//! single level (one calibration group, say) is left out of the design and named in a note.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::config::CalibrationFactor;
use super::result::{EvaluationRecord, TrialSummary};
use crate::filters::FilterKind;
use crate::stats::{LongRow, RmAnova, RmAnovaOptions, RmDesign, SINGLE_TRIAL_SUBJECTS_NOTE, rm_anova};

/// What the statistics were computed on, and the analysis (or why there is none).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct StudyStatistics {
    /// `"combinations"` (single trial) or `"trials"`.
    pub subjects: String,
    pub calibration_factor: CalibrationFactor,
    /// Factors in the design, in order.
    pub factors: Vec<String>,
    pub filters: Vec<FilterKind>,
    pub anova: Option<RmAnova>,
    /// Why `anova` is missing, if it is.
    pub unavailable: Option<String>,
    pub notes: Vec<String>,
}

impl StudyStatistics {
    /// The SPSS-like report, or the reason there is none.
    pub fn to_text(&self) -> String {
        match (&self.anova, &self.unavailable) {
            (Some(a), _) => a.to_text(),
            (None, Some(why)) => format!("No repeated-measures ANOVA: {why}\n"),
            (None, None) => String::new(),
        }
    }
}

/// One cell of a study's ANOVA: a subject's mean validation RMSE under one calibration
/// level, filter and segment. The cells are the long table the ANOVA is computed from, so
/// `kftune anova` run on them (as CSV) reproduces the study's statistics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AnovaCell {
    /// A combination `o{opt}-v{val}` (1-based) for one trial, the trial's name for several.
    pub subject: String,
    /// The calibration level: its protocol group (`by_group`) or the calibration itself.
    pub calibration: String,
    pub filter: String,
    pub segment: String,
    /// Mean over the evaluations in the cell (the calibrations of a group, a trial's
    /// combinations).
    pub rmse_deg: f64,
}

/// The ANOVA cells of a study's validation evaluations, in order of first appearance.
pub fn anova_cells(
    evaluations: &[EvaluationRecord],
    trials: &[TrialSummary],
    filters: &[FilterKind],
    calibration_factor: CalibrationFactor,
) -> Vec<AnovaCell> {
    let by_trials = trials.len() > 1;
    let group_of: BTreeMap<&str, &str> = trials[0].calibrations.iter().map(|(c, g)| (c.as_str(), g.as_str())).collect();
    let level_of = |cal: &str| -> String {
        match calibration_factor {
            CalibrationFactor::ByGroup => group_of.get(cal).map(|g| g.to_string()).unwrap_or_else(|| cal.to_string()),
            CalibrationFactor::AllLevels => cal.to_string(),
        }
    };
    // (subject, calibration level, filter, segment) → RMSE values to average.
    let mut cells: BTreeMap<(String, String, String, String), Vec<f64>> = BTreeMap::new();
    let mut order: Vec<(String, String, String, String)> = Vec::new();
    for e in evaluations.iter().filter(|e| filters.contains(&e.filter)) {
        let subject = if by_trials { e.trial.clone() } else { format!("o{}-v{}", e.opt_start + 1, e.val_start + 1) };
        let key = (subject, level_of(&e.calibration), e.filter.name().to_string(), e.segment.clone());
        if !cells.contains_key(&key) {
            order.push(key.clone());
        }
        cells.entry(key).or_default().push(e.rmse_deg);
    }
    order
        .into_iter()
        .map(|k| {
            let values = &cells[&k];
            let rmse_deg = values.iter().sum::<f64>() / values.len() as f64;
            let (subject, calibration, filter, segment) = k;
            AnovaCell { subject, calibration, filter, segment, rmse_deg }
        })
        .collect()
}

/// Compute the statistics of a study's validation evaluations.
pub fn study_statistics(
    evaluations: &[EvaluationRecord],
    trials: &[TrialSummary],
    filters: &[FilterKind],
    calibration_factor: CalibrationFactor,
) -> StudyStatistics {
    let by_trials = trials.len() > 1;
    let mut notes = Vec::new();
    let table = anova_cells(evaluations, trials, filters, calibration_factor);
    let count = |pick: fn(&AnovaCell) -> &String| {
        let mut v: Vec<&String> = Vec::new();
        for k in &table {
            if !v.contains(&pick(k)) {
                v.push(pick(k));
            }
        }
        v.len()
    };
    let levels = [
        ("calibration", count(|k| &k.calibration)),
        ("filter", count(|k| &k.filter)),
        ("segment", count(|k| &k.segment)),
    ];
    let kept: Vec<usize> = (0..3).filter(|&i| levels[i].1 > 1).collect();
    for (name, n) in levels.iter().filter(|(_, n)| *n <= 1) {
        notes.push(format!("The factor {name} has {n} level(s) in this study and is left out of the design."));
    }
    let factor_names: Vec<String> = kept.iter().map(|&i| levels[i].0.to_string()).collect();
    if by_trials {
        notes.push(format!("Subjects are the {} trials; each value is the mean RMSE over a trial's optimisation × validation combinations.", trials.len()));
    } else {
        notes.push(SINGLE_TRIAL_SUBJECTS_NOTE.to_string());
    }
    if calibration_factor == CalibrationFactor::ByGroup {
        notes.push(
            "Calibrations are pooled by protocol group: each level is the mean over the group's calibrations.".into(),
        );
    }
    let mut result = StudyStatistics {
        subjects: if by_trials { "trials" } else { "combinations" }.into(),
        calibration_factor,
        factors: factor_names.clone(),
        filters: filters.to_vec(),
        anova: None,
        unavailable: None,
        notes: notes.clone(),
    };
    if factor_names.is_empty() {
        result.unavailable = Some("every factor has a single level".into());
        return result;
    }
    let rows: Vec<LongRow> = table
        .iter()
        .map(|k| {
            let levels_all = [k.calibration.clone(), k.filter.clone(), k.segment.clone()];
            LongRow::new(k.subject.clone(), kept.iter().map(|&i| levels_all[i].clone()), k.rmse_deg)
        })
        .collect();
    let design = match RmDesign::from_long(&factor_names, &rows) {
        Ok(d) => d,
        Err(e) => {
            result.unavailable = Some(e.to_string());
            return result;
        }
    };
    if design.n_subjects() < 2 {
        result.unavailable = Some(format!("{} subject(s); at least 2 are needed", design.n_subjects()));
        return result;
    }
    let options = RmAnovaOptions { notes, ..RmAnovaOptions::default() };
    match rm_anova(&design, &options) {
        Ok(a) => result.anova = Some(a),
        Err(e) => result.unavailable = Some(e.to_string()),
    }
    result
}
