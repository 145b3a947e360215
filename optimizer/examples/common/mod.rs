//! Argument parsing the study examples share (`tuning_stability`, `cross_init`).

use optimizer::filters::FilterKind;

/// `--seeds`: one seed (`3`) or an inclusive range (`1-5`).
pub fn seeds(v: &str) -> Result<Vec<u64>, String> {
    let (lo, hi) = v.split_once('-').unwrap_or((v, v));
    let (lo, hi): (u64, u64) =
        (lo.parse().map_err(|e| format!("--seeds: {e}"))?, hi.parse().map_err(|e| format!("--seeds: {e}"))?);
    Ok((lo..=hi).collect())
}

/// `--filters`: `all`, or filter names separated by commas.
pub fn filters(v: &str) -> Result<Vec<FilterKind>, String> {
    if v == "all" { Ok(FilterKind::ALL.to_vec()) } else { v.split(',').map(|f| f.parse()).collect() }
}
