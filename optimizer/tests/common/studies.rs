//! Study fixtures shared by the study and tuning tests: the bundled trial and a small,
//! fast study configuration.

use std::path::Path;

use optimizer::filters::FilterKind;
use optimizer::ga::GaConfig;
use optimizer::study::{Objective, StudyConfig};
use optimizer::trial::Trial;
use optimizer::trial::import::{ImportOptions, import_dir};

pub fn bundled() -> Trial {
    import_dir(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets/bundled-walk"), &ImportOptions::default())
        .unwrap()
}

/// `filters` × `calibrations` with a GA of 12 × 4 and seed 3, under the paper's objective
/// (one GA run per optimisation window), whose structure the study tests check; tests of
/// the pooled objective (the default) ask for it.
pub fn small(filters: &[FilterKind], calibrations: &[&str]) -> StudyConfig {
    StudyConfig {
        objective: Objective::Window,
        filters: filters.to_vec(),
        calibrations: calibrations.iter().map(|s| s.to_string()).collect(),
        ga: GaConfig { population: 12, generations: 4, ..GaConfig::default() },
        seed: 3,
        ..StudyConfig::default()
    }
}
