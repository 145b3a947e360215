//! The backend-independent bookkeeping of claims: claiming the next unit, what a claim
//! comes with, taking back a restarted worker's claims, and giving a claim back (with the
//! storage-failure backoff's arithmetic). The steps run on a connection of either backend
//! (the queue's SQL is one text for both, [`super::queue`]); each backend wraps them in its
//! own transaction, with its own locking (the row-lock clauses PostgreSQL appends, the job
//! row it locks first), fences, and change notifications.

use sqlx::{ColumnIndex, Database, Decode, Encode, Executor, IntoArguments, Type};

use super::rows::{Columns, ga_run_record};
use super::{Claim, ClaimedWork, JobEnd, Retried, RetryPolicy, StoreResult, Unit, queue};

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

/// What [`ClaimSteps::give_back_held`] did.
pub(crate) struct GaveBack {
    /// After a storage failure, what became of the study ([`backoff`]); None for a release.
    pub retried: Option<Retried>,
    /// The unit was freed (not `Exhausted`): the caller commits.
    pub freed: bool,
    /// Nothing of the study is in flight any more: it was set `queued`, or `cancelled` (and
    /// dequeued) if that was asked for.
    pub idle: bool,
}

/// The steps of claiming and giving back that both backends run alike, on one of their
/// transactions (inside their own locks and fences).
pub(crate) trait ClaimSteps {
    /// The next free unit (an assembly first, else a run, as [`super::Store::claim_work`]
    /// says), claimed for `worker` until `now_ms + lease_ms`. `locks` (for the assembly's
    /// and the run's candidate query) are appended to the candidates' queries: PostgreSQL's
    /// row locks, empty on SQLite.
    async fn claim_next(
        &mut self,
        worker: &str,
        now_ms: i64,
        lease_ms: i64,
        locks: (&str, &str),
    ) -> StoreResult<Option<Claim>>;

    /// What a worker needs to run the unit it just claimed: the study's configuration,
    /// trials and retry count, and the run's row with its saved GA state.
    async fn claimed_work(&mut self, claim: Claim) -> StoreResult<ClaimedWork>;

    /// Renew, with new tokens, every claim `worker` holds (see [`super::Store::take_back`]),
    /// with what each needs, in [`taken_back`]'s order.
    async fn take_back_held(&mut self, worker: &str, now_ms: i64, lease_ms: i64) -> StoreResult<Vec<ClaimedWork>>;

    /// Give back a claim the caller has fenced (it still holds its unit): claimable at once
    /// (`retry` None), or, after a storage failure, when the study's backoff ends
    /// ([`backoff`]; a study out of retries is left as it is, the unit still held). A study
    /// left with nothing in flight is `queued` again, or `cancelled` if that was asked for.
    async fn give_back_held(
        &mut self,
        claim: &Claim,
        now_ms: i64,
        retry: Option<&RetryPolicy>,
    ) -> StoreResult<GaveBack>;

    /// Renew a fenced claim's lease until `now_ms + lease_ms`; whether a cancel was asked for.
    async fn renew_held(&mut self, claim: &Claim, now_ms: i64, lease_ms: i64) -> StoreResult<bool>;

    /// Record run `run`'s result (status `done`) and free its lease; false (nothing
    /// written) when the run was done already.
    async fn finish_held(&mut self, study_id: i64, run: i64, result_json: &str, now_ms: i64) -> StoreResult<bool>;

    /// Record how a study ended (its result and parameter rows, or its error) and remove it
    /// from the queue.
    async fn record_end(&mut self, study_id: i64, end: JobEnd, now_ms: i64) -> StoreResult<()>;
}

// The queue's SQL is one text for both backends, so the steps are too: what a backend
// needs for them, both sqlx backends have.
impl<DB> ClaimSteps for sqlx::Transaction<'_, DB>
where
    DB: Database,
    for<'c> &'c mut DB::Connection: Executor<'c, Database = DB>,
    for<'q> DB::Arguments<'q>: IntoArguments<'q, DB>,
    i64: for<'q> Encode<'q, DB> + for<'r> Decode<'r, DB> + Type<DB>,
    f64: for<'q> Encode<'q, DB> + Type<DB>,
    String: for<'q> Encode<'q, DB> + for<'r> Decode<'r, DB> + Type<DB>,
    for<'q> &'q str: Encode<'q, DB> + Type<DB>,
    usize: ColumnIndex<DB::Row>,
    DB::Row: Columns,
{
    async fn claim_next(
        &mut self,
        worker: &str,
        now_ms: i64,
        lease_ms: i64,
        (assembly_lock, run_lock): (&str, &str),
    ) -> StoreResult<Option<Claim>> {
        let sql = format!("{} {assembly_lock}", queue::ASSEMBLY_CANDIDATE);
        let assembly: Option<i64> = sqlx::query_scalar(&sql).bind(now_ms).fetch_optional(&mut **self).await?;
        let claim = |study_id, unit, token| Claim { study_id, unit, worker: worker.to_string(), token };
        if let Some(study_id) = assembly {
            let (token, _): (i64, i64) = sqlx::query_as(queue::CLAIM_ASSEMBLY)
                .bind(worker)
                .bind(now_ms + lease_ms)
                .bind(now_ms)
                .bind(study_id)
                .fetch_one(&mut **self)
                .await?;
            return Ok(Some(claim(study_id, Unit::Assembly, token)));
        }
        let sql = format!("{} {run_lock}", queue::RUN_CANDIDATE);
        let run: Option<(i64, i64)> = sqlx::query_as(&sql).bind(now_ms).fetch_optional(&mut **self).await?;
        let Some((study_id, run_index)) = run else {
            return Ok(None);
        };
        let token: i64 = sqlx::query_scalar(queue::CLAIM_RUN)
            .bind(worker)
            .bind(now_ms + lease_ms)
            .bind(now_ms)
            .bind(study_id)
            .bind(run_index)
            .fetch_one(&mut **self)
            .await?;
        Ok(Some(claim(study_id, Unit::Run(run_index), token)))
    }

    async fn claimed_work(&mut self, claim: Claim) -> StoreResult<ClaimedWork> {
        let (config_json, retries): (String, i64) =
            sqlx::query_as(queue::CLAIMED_STUDY).bind(claim.study_id).fetch_one(&mut **self).await?;
        let trial_ids: Vec<i64> =
            sqlx::query_scalar(queue::TRIAL_IDS).bind(claim.study_id).fetch_all(&mut **self).await?;
        let run = match claim.unit {
            Unit::Run(run) => {
                let sql = format!(
                    "SELECT {}, ga_state, result FROM ga_runs WHERE study_id = $1 AND run_index = $2",
                    queue::RUN_COLUMNS
                );
                let row = sqlx::query(&sql).bind(claim.study_id).bind(run).fetch_one(&mut **self).await?;
                Some(ga_run_record(&row)?)
            }
            Unit::Assembly => None,
        };
        Ok(ClaimedWork { claim, config_json, trial_ids, run, retries })
    }

    async fn take_back_held(&mut self, worker: &str, now_ms: i64, lease_ms: i64) -> StoreResult<Vec<ClaimedWork>> {
        // Job rows before run leases (PostgreSQL's lock order).
        let assemblies: Vec<(i64, i64)> = sqlx::query_as(queue::TAKE_BACK_ASSEMBLIES)
            .bind(worker)
            .bind(now_ms + lease_ms)
            .bind(now_ms)
            .fetch_all(&mut **self)
            .await?;
        let runs: Vec<(i64, i64, i64)> = sqlx::query_as(queue::TAKE_BACK_RUNS)
            .bind(worker)
            .bind(now_ms + lease_ms)
            .bind(now_ms)
            .fetch_all(&mut **self)
            .await?;
        let mut out = Vec::new();
        for claim in taken_back(worker, assemblies, runs) {
            out.push(self.claimed_work(claim).await?);
        }
        Ok(out)
    }

    async fn give_back_held(
        &mut self,
        claim: &Claim,
        now_ms: i64,
        retry: Option<&RetryPolicy>,
    ) -> StoreResult<GaveBack> {
        let study_id = claim.study_id;
        let retried = match retry {
            Some(policy) => {
                let (retries, retry_at): (i64, i64) =
                    sqlx::query_as(queue::RETRY_STATE).bind(study_id).fetch_one(&mut **self).await?;
                Some(backoff(policy, retries, retry_at, now_ms))
            }
            None => None,
        };
        let free_from = match retried {
            None => 0,
            Some(Retried::Joined { until_ms }) => until_ms,
            Some(Retried::Scheduled { retry, until_ms }) => {
                let set = sqlx::query(queue::SET_BACKOFF).bind(retry).bind(until_ms).bind(study_id);
                set.execute(&mut **self).await?;
                until_ms
            }
            Some(Retried::Exhausted { .. } | Retried::LeaseLost) => {
                return Ok(GaveBack { retried, freed: false, idle: false });
            }
        };
        match claim.unit {
            Unit::Run(run) => sqlx::query(queue::FREE_RUN).bind(free_from).bind(study_id).bind(run),
            Unit::Assembly => sqlx::query(queue::FREE_ASSEMBLY).bind(free_from).bind(study_id),
        }
        .execute(&mut **self)
        .await?;
        let in_flight: i64 =
            sqlx::query_scalar(queue::IN_FLIGHT).bind(study_id).bind(now_ms).fetch_one(&mut **self).await?;
        let idle = in_flight == 0;
        if idle {
            let cancel: i64 = sqlx::query_scalar(queue::CANCEL_FLAG).bind(study_id).fetch_one(&mut **self).await?;
            if cancel != 0 {
                sqlx::query(queue::SET_CANCELLED).bind(now_ms).bind(study_id).execute(&mut **self).await?;
                sqlx::query(queue::DEQUEUE).bind(study_id).execute(&mut **self).await?;
            } else {
                sqlx::query(queue::SET_QUEUED).bind(now_ms).bind(study_id).execute(&mut **self).await?;
            }
        }
        Ok(GaveBack { retried, freed: true, idle })
    }

    async fn renew_held(&mut self, claim: &Claim, now_ms: i64, lease_ms: i64) -> StoreResult<bool> {
        let (study_id, until) = (claim.study_id, now_ms + lease_ms);
        match claim.unit {
            Unit::Run(run) => sqlx::query(queue::RENEW_RUN).bind(until).bind(now_ms).bind(study_id).bind(run),
            Unit::Assembly => sqlx::query(queue::RENEW_ASSEMBLY).bind(until).bind(now_ms).bind(study_id),
        }
        .execute(&mut **self)
        .await?;
        let cancel: i64 = sqlx::query_scalar(queue::CANCEL_FLAG).bind(study_id).fetch_one(&mut **self).await?;
        Ok(cancel != 0)
    }

    async fn finish_held(&mut self, study_id: i64, run: i64, result_json: &str, now_ms: i64) -> StoreResult<bool> {
        let done: Option<i64> = sqlx::query_scalar(queue::FINISH_RUN)
            .bind(result_json)
            .bind(now_ms)
            .bind(study_id)
            .bind(run)
            .fetch_optional(&mut **self)
            .await?;
        if done.is_none() {
            return Ok(false);
        }
        sqlx::query(queue::FREE_RUN).bind(0_i64).bind(study_id).bind(run).execute(&mut **self).await?;
        Ok(true)
    }

    async fn record_end(&mut self, study_id: i64, end: JobEnd, now_ms: i64) -> StoreResult<()> {
        match end {
            JobEnd::Completed { result_json, parameter_sets } => {
                sqlx::query(queue::SET_COMPLETED)
                    .bind(result_json)
                    .bind(now_ms)
                    .bind(study_id)
                    .execute(&mut **self)
                    .await?;
                for p in parameter_sets {
                    sqlx::query(queue::INSERT_PARAMETER_SET)
                        .bind(study_id)
                        .bind(p.run_index)
                        .bind(p.trial_id)
                        .bind(p.trial_name)
                        .bind(p.filter)
                        .bind(p.calibration)
                        .bind(p.start_point)
                        .bind(p.training_rmse_deg)
                        .bind(serde_json::to_string(&p.segments).expect("a list of names serialises"))
                        .bind(p.parameter_set.to_string())
                        .execute(&mut **self)
                        .await?;
                }
            }
            JobEnd::Failed { error } => {
                sqlx::query(queue::SET_FAILED).bind(error).bind(now_ms).bind(study_id).execute(&mut **self).await?;
            }
        }
        sqlx::query(queue::DEQUEUE).bind(study_id).execute(&mut **self).await?;
        Ok(())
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
