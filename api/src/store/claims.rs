//! The backend-independent bookkeeping of claims: the order of the claims a restarted worker
//! takes back, and what giving a claim back after a storage failure does to its study (the
//! retry policy's arithmetic). Each backend runs its own SQL around these.

use super::{Claim, Retried, RetryPolicy, Unit};

/// The claims `take_back` renewed — assemblies as `(study, token)`, runs as `(study, run,
/// token)` — in one order: by study, then assembly before runs, then run.
pub(crate) fn taken_back(worker: &str, assemblies: Vec<(i64, i64)>, runs: Vec<(i64, i64, i64)>) -> Vec<Claim> {
    let claim = |study_id, unit, token| Claim { study_id, unit, worker: worker.to_string(), token };
    let mut claims: Vec<Claim> = assemblies
        .into_iter()
        .map(|(study, token)| claim(study, Unit::Assembly, token))
        .chain(runs.into_iter().map(|(study, run, token)| claim(study, Unit::Run(run), token)))
        .collect();
    claims.sort_by_key(|c| (c.study_id, c.unit_index()));
    claims
}

/// What a unit given back after a storage failure at `now_ms` does to its study, which has
/// been retried `retries` times and is in backoff until `retry_at` (in the past: none).
///
/// One failing disk fails every unit of a study in flight at once (a worker holds several,
/// and a group commit fails all of its saves together), so the retry count is the study's,
/// counted once per backoff: the first unit back starts the backoff, and units that come
/// back while it lasts join it uncounted. Counting each unit instead exhausted the retries
/// of a study with more units in flight than `max_retries` in one outage.
pub(crate) fn backoff(policy: &RetryPolicy, retries: i64, retry_at: i64, now_ms: i64) -> Retried {
    if retry_at > now_ms {
        Retried::Joined { until_ms: retry_at }
    } else if retries >= policy.max_retries {
        Retried::Exhausted { retries }
    } else {
        let delay_ms = i64::try_from((policy.delay)(retries).as_millis()).unwrap_or(i64::MAX);
        Retried::Scheduled { retry: retries + 1, until_ms: now_ms.saturating_add(delay_ms) }
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;

    fn policy() -> RetryPolicy {
        RetryPolicy { max_retries: 2, delay: |retries| Duration::from_secs(1 << retries) }
    }

    #[test]
    fn one_backoff_counts_once_and_the_last_retry_is_the_policys() {
        let p = policy();
        assert_eq!(backoff(&p, 0, 0, 1_000), Retried::Scheduled { retry: 1, until_ms: 2_000 });
        // The same outage seen by another unit before the backoff ends.
        assert_eq!(backoff(&p, 1, 2_000, 1_999), Retried::Joined { until_ms: 2_000 });
        // A failure after the backoff is a new one, with the doubled delay.
        assert_eq!(backoff(&p, 1, 2_000, 2_000), Retried::Scheduled { retry: 2, until_ms: 4_000 });
        assert_eq!(backoff(&p, 2, 4_000, 5_000), Retried::Exhausted { retries: 2 });
        // Joining never exhausts: the outage was already counted.
        assert_eq!(backoff(&p, 2, 6_000, 5_000), Retried::Joined { until_ms: 6_000 });
    }
}
