//! The PostgreSQL backend: many processes (API servers, workers) on one database, chosen by
//! a `postgres://` or `postgresql://` URL. Migrations live in `migrations/postgres/`.
//!
//! Transactions run at READ COMMITTED, so every check-then-write takes row locks in one
//! order — the `jobs` row first, then `studies` — which is what makes two workers' writes
//! serialise as SQLite's `BEGIN IMMEDIATE` does: the fence (`holds_lease`) locks the job row
//! (`FOR UPDATE`, or `FOR SHARE` for the per-generation saves), so a claim of an expired
//! lease cannot commit between a worker's fence check and its write. A claim skips job rows
//! another transaction has locked (`FOR UPDATE SKIP LOCKED`) instead of queueing behind them.
//! JSON documents are TEXT, so they come back byte for byte. Commits are durable
//! (PostgreSQL's default `synchronous_commit = on`).

use std::str::FromStr;
use std::time::Duration;

use sqlx::PgPool;
use sqlx::postgres::{PgConnectOptions, PgPoolOptions};

use super::claims::ClaimSteps;
use super::queue;
use super::rows::{ga_run_record, study_record, trial_record};
use super::*;

/// PostgreSQL storage.
#[derive(Clone)]
pub struct PgStore {
    pool: PgPool,
}

/// The `meta` row `/healthz` rewrites to learn whether the database can be written.
const WRITE_PROBE_KEY: &str = "health_write_probe";

type PgTx<'c> = sqlx::Transaction<'c, sqlx::Postgres>;

impl PgStore {
    /// Connect to `url`, e.g. `postgres://user@host:5432/kftune` (the database must exist).
    pub async fn connect(url: &str) -> StoreResult<Self> {
        let options = PgConnectOptions::from_str(url)?;
        let pool = PgPoolOptions::new()
            .max_connections(8)
            .acquire_timeout(Duration::from_secs(10))
            .connect_with(options)
            .await?;
        Ok(Self { pool })
    }

    /// The pool, for tests that inspect the database.
    pub fn pool(&self) -> &PgPool {
        &self.pool
    }
}

/// A study row with its progress derived from its GA runs, as the SQLite backend computes
/// it (PostgreSQL's `sum` of BIGINT is NUMERIC, hence the cast).
const STUDY_COLUMNS: &str = "s.id, s.config, s.state, s.cancel_requested, s.ga_runs_total, s.generations_total, \
     s.error, s.name, s.notes, s.created_at, s.updated_at, s.started_at, s.finished_at, \
     (SELECT count(*) FROM ga_runs g WHERE g.study_id = s.id AND g.status = 'done') AS ga_runs_done, \
     (SELECT coalesce(sum(CASE WHEN g.status = 'done' THEN s.generations_total / greatest(s.ga_runs_total, 1) \
         ELSE least(coalesce(g.generation, 0), s.generations_total / greatest(s.ga_runs_total, 1)) END), 0)::bigint \
         FROM ga_runs g WHERE g.study_id = s.id) AS generations_done, \
     (SELECT string_agg(t.trial_id::text, ',' ORDER BY t.position) FROM study_trials t WHERE t.study_id = s.id) AS trial_ids";

async fn fetch_study<'e, E: sqlx::PgExecutor<'e>>(executor: E, id: i64) -> StoreResult<Option<StudyRecord>> {
    let sql = format!("SELECT {STUDY_COLUMNS} FROM studies s WHERE s.id = $1");
    sqlx::query(&sql).bind(id).fetch_optional(executor).await?.as_ref().map(study_record).transpose()
}

async fn insert_trial_row(tx: &mut PgTx<'_>, trial: &NewTrial, now: i64) -> StoreResult<i64> {
    Ok(sqlx::query_scalar(
        "INSERT INTO trials (name, source, created_at, summary, trial) VALUES ($1, $2, $3, $4, $5) RETURNING id",
    )
    .bind(&trial.name)
    .bind(&trial.source)
    .bind(now)
    .bind(trial.summary.to_string())
    .bind(&trial.trial_json)
    .fetch_one(&mut **tx)
    .await?)
}

/// Whether trial `id` exists; locks it against deletion until the transaction ends.
async fn lock_trial(tx: &mut PgTx<'_>, id: i64, lock: &str) -> StoreResult<bool> {
    let sql = format!("SELECT id FROM trials WHERE id = $1 {lock}");
    let found: Option<i64> = sqlx::query_scalar(&sql).bind(id).fetch_optional(&mut **tx).await?;
    Ok(found.is_some())
}

/// The row lock a fence takes on what it checks, until the transaction ends.
#[derive(Clone, Copy)]
enum Lock {
    /// For writes of the unit's data (saves): a takeover cannot commit meanwhile.
    Share,
    /// For writes of the lease itself (renewal, giving back).
    Update,
}

/// Whether `claim` still holds its unit now (the fence of every job-side write), locking the
/// lease row (a run's in `run_leases`, an assembly's in `jobs`).
async fn holds(tx: &mut PgTx<'_>, claim: &Claim, now_ms: i64, lock: Lock) -> StoreResult<bool> {
    let held: Option<i64> = match claim.unit {
        Unit::Run(run) => {
            let lock = match lock {
                Lock::Share => "FOR SHARE OF l",
                Lock::Update => "FOR UPDATE OF l",
            };
            sqlx::query_scalar(&format!("{} {lock}", queue::FENCE_RUN))
                .bind(claim.study_id)
                .bind(run)
                .bind(&claim.worker)
                .bind(claim.token)
                .bind(now_ms)
                .fetch_optional(&mut **tx)
                .await?
        }
        Unit::Assembly => {
            sqlx::query_scalar(&format!("{} FOR UPDATE", queue::FENCE_ASSEMBLY))
                .bind(claim.study_id)
                .bind(&claim.worker)
                .bind(claim.token)
                .bind(now_ms)
                .fetch_optional(&mut **tx)
                .await?
        }
    };
    Ok(held.is_some())
}

/// Lock study `id`'s job row (first, in every transaction that takes it).
async fn lock_job(tx: &mut PgTx<'_>, id: i64) -> StoreResult<()> {
    sqlx::query("SELECT 1 FROM jobs WHERE study_id = $1 FOR UPDATE").bind(id).execute(&mut **tx).await?;
    Ok(())
}

/// Announce a change of study `id` to the processes listening (delivered at commit).
async fn notify(tx: &mut PgTx<'_>, id: i64) -> StoreResult<()> {
    sqlx::query("SELECT pg_notify($1, $2)").bind(CHANGES_CHANNEL).bind(id.to_string()).execute(&mut **tx).await?;
    Ok(())
}

/// A claimed study is running. Its own transaction, after the claim's: a claim holds a lease
/// row, and the study row is locked only after job rows (see `delete_study`).
async fn mark_running(pool: &PgPool, id: i64, now_ms: i64) -> StoreResult<()> {
    let mut tx = pool.begin().await?;
    let changed = sqlx::query(queue::MARK_RUNNING).bind(now_ms).bind(id).execute(&mut *tx).await?;
    if changed.rows_affected() > 0 {
        notify(&mut tx, id).await?;
    }
    tx.commit().await?;
    Ok(())
}

/// Give `claim`'s unit back if it still holds it ([`ClaimSteps::give_back_held`]); `None` for a
/// release.
async fn give_back(
    pool: &PgPool,
    claim: &Claim,
    now_ms: i64,
    retry: Option<&RetryPolicy>,
) -> StoreResult<Option<Retried>> {
    let study_id = claim.study_id;
    let mut tx = pool.begin().await?;
    // The job row's lock also serialises the study's backoff: one unit starts it.
    lock_job(&mut tx, study_id).await?;
    if !holds(&mut tx, claim, now_ms, Lock::Update).await? {
        return Ok(Some(Retried::LeaseLost));
    }
    let gave = tx.give_back_held(claim, now_ms, retry).await?;
    if gave.freed {
        if gave.idle {
            notify(&mut tx, study_id).await?;
        }
        tx.commit().await?;
    }
    Ok(gave.retried)
}

#[async_trait::async_trait]
impl Store for PgStore {
    async fn migrate(&self) -> StoreResult<()> {
        sqlx::migrate!("../migrations/postgres").run(&self.pool).await?;
        Ok(())
    }

    async fn ping(&self) -> StoreResult<()> {
        sqlx::query("SELECT 1").execute(&self.pool).await?;
        Ok(())
    }

    async fn probe_write(&self) -> StoreResult<()> {
        sqlx::query(
            "INSERT INTO meta (key, value) VALUES ($1, $2) ON CONFLICT (key) DO UPDATE SET value = excluded.value",
        )
        .bind(WRITE_PROBE_KEY)
        .bind(crate::now_ms().to_string())
        .execute(&self.pool)
        .await?;
        Ok(())
    }

    async fn insert_trial(&self, trial: NewTrial) -> StoreResult<TrialRecord> {
        let now = crate::now_ms();
        let mut tx = self.pool.begin().await?;
        let id = insert_trial_row(&mut tx, &trial, now).await?;
        tx.commit().await?;
        Ok(TrialRecord { id, name: trial.name, source: trial.source, created_at: now, summary: trial.summary })
    }

    async fn insert_trial_once(&self, once_key: &str, trial: NewTrial) -> StoreResult<Option<TrialRecord>> {
        let now = crate::now_ms();
        let mut tx = self.pool.begin().await?;
        // Taking the marker first makes a second process's insert wait for this transaction
        // and then find the marker set (ON CONFLICT after the first commits).
        let taken: Option<String> = sqlx::query_scalar(
            "INSERT INTO meta (key, value) VALUES ($1, '') ON CONFLICT (key) DO NOTHING RETURNING key",
        )
        .bind(once_key)
        .fetch_optional(&mut *tx)
        .await?;
        if taken.is_none() {
            return Ok(None);
        }
        let id = insert_trial_row(&mut tx, &trial, now).await?;
        sqlx::query("UPDATE meta SET value = $1 WHERE key = $2")
            .bind(id.to_string())
            .bind(once_key)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(Some(TrialRecord { id, name: trial.name, source: trial.source, created_at: now, summary: trial.summary }))
    }

    async fn list_trials(&self, page: Page) -> StoreResult<Paged<TrialRecord>> {
        let rows = sqlx::query(
            "SELECT id, name, source, created_at, summary, (SELECT COUNT(*) FROM trials) AS total \
             FROM trials ORDER BY id LIMIT $1 OFFSET $2",
        )
        .bind(page.sql_limit())
        .bind(page.sql_offset())
        .fetch_all(&self.pool)
        .await?;
        paged(rows, trial_record, sqlx::query_scalar("SELECT COUNT(*) FROM trials").fetch_one(&self.pool)).await
    }

    async fn get_trial(&self, id: i64) -> StoreResult<Option<TrialRecord>> {
        sqlx::query("SELECT id, name, source, created_at, summary FROM trials WHERE id = $1")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?
            .as_ref()
            .map(trial_record)
            .transpose()
    }

    async fn trial_data(&self, id: i64) -> StoreResult<Option<String>> {
        Ok(sqlx::query_scalar("SELECT trial FROM trials WHERE id = $1").bind(id).fetch_optional(&self.pool).await?)
    }

    async fn delete_trial(&self, id: i64) -> StoreResult<DeleteTrialOutcome> {
        let mut tx = self.pool.begin().await?;
        // FOR UPDATE waits for a study being created on this trial (it holds FOR KEY SHARE).
        if !lock_trial(&mut tx, id, "FOR UPDATE").await? {
            return Ok(DeleteTrialOutcome::NotFound);
        }
        let users: Vec<i64> =
            sqlx::query_scalar("SELECT DISTINCT study_id FROM study_trials WHERE trial_id = $1 ORDER BY study_id")
                .bind(id)
                .fetch_all(&mut *tx)
                .await?;
        if !users.is_empty() {
            return Ok(DeleteTrialOutcome::InUse(users));
        }
        sqlx::query("DELETE FROM trials WHERE id = $1").bind(id).execute(&mut *tx).await?;
        tx.commit().await?;
        Ok(DeleteTrialOutcome::Deleted)
    }

    async fn create_study(&self, study: NewStudy) -> StoreResult<CreateStudyOutcome> {
        let now = crate::now_ms();
        let mut tx = self.pool.begin().await?;
        for (position, id) in study.trial_ids.iter().enumerate() {
            if !lock_trial(&mut tx, *id, "FOR KEY SHARE").await? {
                return Ok(CreateStudyOutcome::UnknownTrial { position, id: *id });
            }
        }
        let runs_total = study.runs.len() as i64;
        let study_id: i64 = sqlx::query_scalar(
            "INSERT INTO studies (config, state, ga_runs_total, generations_total, created_at, updated_at, name, notes) \
             VALUES ($1, 'queued', $2, $3, $4, $5, $6, $7) RETURNING id",
        )
        .bind(&study.config_json)
        .bind(runs_total)
        .bind(runs_total * study.generations_per_run)
        .bind(now)
        .bind(now)
        .bind(&study.text.name)
        .bind(&study.text.notes)
        .fetch_one(&mut *tx)
        .await?;
        for (position, id) in study.trial_ids.iter().enumerate() {
            sqlx::query("INSERT INTO study_trials (study_id, position, trial_id) VALUES ($1, $2, $3)")
                .bind(study_id)
                .bind(position as i64)
                .bind(id)
                .execute(&mut *tx)
                .await?;
        }
        for run in &study.runs {
            sqlx::query(
                "INSERT INTO ga_runs (study_id, run_index, trial_index, filter, calibration, start_point, status, updated_at) \
                 VALUES ($1, $2, $3, $4, $5, $6, 'pending', $7)",
            )
            .bind(study_id)
            .bind(run.run_index)
            .bind(run.trial_index)
            .bind(&run.filter)
            .bind(&run.calibration)
            .bind(run.start_point)
            .bind(now)
            .execute(&mut *tx)
            .await?;
            sqlx::query(queue::INSERT_RUN_LEASE).bind(study_id).bind(run.run_index).execute(&mut *tx).await?;
        }
        sqlx::query("INSERT INTO jobs (study_id, enqueued_at) VALUES ($1, $2)")
            .bind(study_id)
            .bind(now)
            .execute(&mut *tx)
            .await?;
        let record = fetch_study(&mut *tx, study_id).await?.expect("the study was just inserted");
        tx.commit().await?;
        Ok(CreateStudyOutcome::Created(Box::new(record)))
    }

    async fn list_studies(&self, page: Page) -> StoreResult<Paged<StudyRecord>> {
        let sql = format!(
            "SELECT {STUDY_COLUMNS}, (SELECT COUNT(*) FROM studies) AS total FROM studies s ORDER BY s.id LIMIT $1 OFFSET $2"
        );
        let rows = sqlx::query(&sql).bind(page.sql_limit()).bind(page.sql_offset()).fetch_all(&self.pool).await?;
        paged(rows, study_record, sqlx::query_scalar("SELECT COUNT(*) FROM studies").fetch_one(&self.pool)).await
    }

    async fn get_study(&self, id: i64) -> StoreResult<Option<StudyRecord>> {
        fetch_study(&self.pool, id).await
    }

    async fn set_study_text(&self, id: i64, text: &StudyText, now_ms: i64) -> StoreResult<Option<StudyRecord>> {
        let updated = sqlx::query("UPDATE studies SET name = $1, notes = $2, updated_at = $3 WHERE id = $4")
            .bind(&text.name)
            .bind(&text.notes)
            .bind(now_ms)
            .bind(id)
            .execute(&self.pool)
            .await?;
        if updated.rows_affected() == 0 {
            return Ok(None);
        }
        fetch_study(&self.pool, id).await
    }

    async fn study_result(&self, id: i64) -> StoreResult<Option<String>> {
        Ok(sqlx::query_scalar("SELECT result FROM studies WHERE id = $1 AND state = 'completed'")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?
            .flatten())
    }

    async fn ga_runs(&self, study_id: i64, with_documents: bool) -> StoreResult<Vec<GaRunRecord>> {
        let documents =
            if with_documents { "ga_state, result" } else { "NULL::text AS ga_state, NULL::text AS result" };
        let sql = format!(
            "SELECT run_index, trial_index, filter, calibration, start_point, status, generation, attempts, \
             resumed_from, updated_at, {documents} FROM ga_runs WHERE study_id = $1 ORDER BY run_index"
        );
        sqlx::query(&sql).bind(study_id).fetch_all(&self.pool).await?.iter().map(ga_run_record).collect()
    }

    async fn request_cancel(&self, id: i64, now_ms: i64) -> StoreResult<CancelOutcome> {
        let mut tx = self.pool.begin().await?;
        // Lock order: the job row, then the study row (as claims and fenced writes do).
        let lease: Option<(Option<String>, i64)> =
            sqlx::query_as("SELECT lease_owner, lease_expires_at FROM jobs WHERE study_id = $1 FOR UPDATE")
                .bind(id)
                .fetch_optional(&mut *tx)
                .await?;
        let exists: Option<i64> = sqlx::query_scalar("SELECT id FROM studies WHERE id = $1 FOR UPDATE")
            .bind(id)
            .fetch_optional(&mut *tx)
            .await?;
        if exists.is_none() {
            return Ok(CancelOutcome::NotFound);
        }
        let study = fetch_study(&mut *tx, id).await?.expect("the study row is locked");
        if study.state.is_terminal() {
            return Ok(CancelOutcome::AlreadyFinished(study));
        }
        // A queued study nobody holds is cancelled here and now; one a worker holds (or
        // whose lease merely expired) is flagged, and its worker stops it.
        let in_flight: i64 = sqlx::query_scalar(queue::IN_FLIGHT).bind(id).bind(now_ms).fetch_one(&mut *tx).await?;
        let held = lease.is_some() && in_flight > 0;
        if !held {
            sqlx::query(
                "UPDATE studies SET state = 'cancelled', cancel_requested = 1, updated_at = $1, finished_at = $1 WHERE id = $2",
            )
            .bind(now_ms)
            .bind(id)
            .execute(&mut *tx)
            .await?;
            sqlx::query("DELETE FROM jobs WHERE study_id = $1").bind(id).execute(&mut *tx).await?;
        } else {
            sqlx::query("UPDATE studies SET cancel_requested = 1, updated_at = $1 WHERE id = $2")
                .bind(now_ms)
                .bind(id)
                .execute(&mut *tx)
                .await?;
        }
        let study = fetch_study(&mut *tx, id).await?.expect("the study exists in this transaction");
        notify(&mut tx, id).await?;
        tx.commit().await?;
        Ok(if held { CancelOutcome::Requested(study) } else { CancelOutcome::Cancelled(study) })
    }

    async fn delete_study(&self, id: i64) -> StoreResult<bool> {
        let mut tx = self.pool.begin().await?;
        // Lock order: the job row, then the run leases (in run order, as saves take them),
        // then the cascade.
        lock_job(&mut tx, id).await?;
        sqlx::query("SELECT 1 FROM run_leases WHERE study_id = $1 ORDER BY run_index FOR UPDATE")
            .bind(id)
            .execute(&mut *tx)
            .await?;
        let deleted = sqlx::query("DELETE FROM studies WHERE id = $1").bind(id).execute(&mut *tx).await?;
        tx.commit().await?;
        Ok(deleted.rows_affected() == 1)
    }

    async fn claim_work(&self, worker: &str, now_ms: i64, lease_ms: i64) -> StoreResult<Option<ClaimedWork>> {
        self.settle_cancelled(now_ms).await?;
        let mut tx = self.pool.begin().await?;
        let locks = ("FOR UPDATE OF j SKIP LOCKED", "FOR UPDATE OF l SKIP LOCKED");
        let Some(claim) = tx.claim_next(worker, now_ms, lease_ms, locks).await? else {
            return Ok(None);
        };
        let work = tx.claimed_work(claim).await?;
        tx.commit().await?;
        mark_running(&self.pool, work.claim.study_id, now_ms).await?;
        Ok(Some(work))
    }

    async fn take_back(&self, worker: &str, now_ms: i64, lease_ms: i64) -> StoreResult<Vec<ClaimedWork>> {
        let mut tx = self.pool.begin().await?;
        let works = tx.take_back_held(worker, now_ms, lease_ms).await?;
        tx.commit().await?;
        for work in &works {
            mark_running(&self.pool, work.claim.study_id, now_ms).await?;
        }
        Ok(works)
    }

    async fn heartbeat(&self, claim: &Claim, now_ms: i64, lease_ms: i64) -> StoreResult<Heartbeat> {
        let mut tx = self.pool.begin().await?;
        if !holds(&mut tx, claim, now_ms, Lock::Update).await? {
            return Ok(Heartbeat::LeaseLost);
        }
        let cancel = tx.renew_held(claim, now_ms, lease_ms).await?;
        tx.commit().await?;
        Ok(Heartbeat::Renewed { cancel_requested: cancel })
    }

    async fn start_run(&self, claim: &Claim, resumed_from: Option<i64>, now_ms: i64) -> StoreResult<Fenced> {
        let Unit::Run(run) = claim.unit else { return Ok(Fenced::LeaseLost) };
        let mut tx = self.pool.begin().await?;
        if !holds(&mut tx, claim, now_ms, Lock::Share).await? {
            return Ok(Fenced::LeaseLost);
        }
        sqlx::query(queue::START_RUN)
            .bind(resumed_from)
            .bind(now_ms)
            .bind(claim.study_id)
            .bind(run)
            .execute(&mut *tx)
            .await?;
        notify(&mut tx, claim.study_id).await?;
        tx.commit().await?;
        Ok(Fenced::Written)
    }

    // One transaction (one commit) for the batch, each save fenced by a share lock on its
    // run's lease: a takeover's claim cannot commit until this batch has. Saves are taken in
    // (study, run) order, the order in which every transaction locks lease rows.
    async fn save_generations(&self, saves: &[GenerationSave], now_ms: i64) -> StoreResult<Vec<Fenced>> {
        let mut order: Vec<usize> = (0..saves.len()).collect();
        order.sort_by_key(|&i| (saves[i].claim.study_id, saves[i].claim.unit_index()));
        let mut out = vec![Fenced::LeaseLost; saves.len()];
        let mut studies: Vec<i64> = Vec::new();
        let mut tx = self.pool.begin().await?;
        for i in order {
            let save = &saves[i];
            let Unit::Run(run) = save.claim.unit else { continue };
            if !holds(&mut tx, &save.claim, now_ms, Lock::Share).await? {
                continue;
            }
            let done = sqlx::query(queue::SAVE_GENERATION)
                .bind(save.generation)
                .bind(&save.ga_state_json)
                .bind(now_ms)
                .bind(save.claim.study_id)
                .bind(run)
                .execute(&mut *tx)
                .await?;
            if done.rows_affected() == 1 {
                out[i] = Fenced::Written;
                if studies.last() != Some(&save.claim.study_id) {
                    studies.push(save.claim.study_id);
                }
            }
        }
        for &id in &studies {
            notify(&mut tx, id).await?;
        }
        tx.commit().await?;
        Ok(out)
    }

    async fn finish_run(&self, claim: &Claim, result_json: &str, now_ms: i64) -> StoreResult<Fenced> {
        let Unit::Run(run) = claim.unit else { return Ok(Fenced::LeaseLost) };
        let mut tx = self.pool.begin().await?;
        if !holds(&mut tx, claim, now_ms, Lock::Update).await? {
            return Ok(Fenced::LeaseLost);
        }
        if !tx.finish_held(claim.study_id, run, result_json, now_ms).await? {
            return Ok(Fenced::LeaseLost);
        }
        notify(&mut tx, claim.study_id).await?;
        tx.commit().await?;
        Ok(Fenced::Written)
    }

    async fn end_job(&self, claim: &Claim, end: JobEnd, now_ms: i64) -> StoreResult<Fenced> {
        if matches!(end, JobEnd::Completed { .. }) && claim.unit != Unit::Assembly {
            return Ok(Fenced::LeaseLost);
        }
        let study_id = claim.study_id;
        let mut tx = self.pool.begin().await?;
        // Lock order: the job row, then the lease (for a run's claim), then the study.
        lock_job(&mut tx, study_id).await?;
        if !holds(&mut tx, claim, now_ms, Lock::Share).await? {
            return Ok(Fenced::LeaseLost);
        }
        tx.record_end(study_id, end, now_ms).await?;
        notify(&mut tx, study_id).await?;
        tx.commit().await?;
        Ok(Fenced::Written)
    }

    async fn release(&self, claim: &Claim, now_ms: i64) -> StoreResult<()> {
        give_back(&self.pool, claim, now_ms, None).await.map(|_| ())
    }

    async fn retry(&self, claim: &Claim, now_ms: i64, policy: &RetryPolicy) -> StoreResult<Retried> {
        Ok(give_back(&self.pool, claim, now_ms, Some(policy)).await?.unwrap_or(Retried::LeaseLost))
    }

    async fn settle_cancelled(&self, now_ms: i64) -> StoreResult<Vec<i64>> {
        // A read first: row locks only when there is something to settle.
        let idle: Vec<i64> = sqlx::query_scalar(queue::CANCELLED_IDLE).bind(now_ms).fetch_all(&self.pool).await?;
        if idle.is_empty() {
            return Ok(idle);
        }
        let mut tx = self.pool.begin().await?;
        let sql = format!("{} FOR UPDATE OF j SKIP LOCKED", queue::CANCELLED_IDLE);
        let idle: Vec<i64> = sqlx::query_scalar(&sql).bind(now_ms).fetch_all(&mut *tx).await?;
        for &id in &idle {
            sqlx::query(queue::SET_CANCELLED).bind(now_ms).bind(id).execute(&mut *tx).await?;
            sqlx::query(queue::DEQUEUE).bind(id).execute(&mut *tx).await?;
            notify(&mut tx, id).await?;
        }
        tx.commit().await?;
        Ok(idle)
    }

    async fn watch_changes(&self) -> StoreResult<Option<tokio::sync::mpsc::UnboundedReceiver<i64>>> {
        let mut listener = sqlx::postgres::PgListener::connect_with(&self.pool).await?;
        listener.listen(CHANGES_CHANNEL).await?;
        let (sender, receiver) = tokio::sync::mpsc::unbounded_channel();
        tokio::spawn(async move {
            loop {
                match listener.recv().await {
                    Ok(n) => {
                        let Ok(id) = n.payload().parse::<i64>() else { continue };
                        if sender.send(id).is_err() {
                            break; // nobody listens any more
                        }
                    }
                    // The listener reconnects at its next recv; notifications meanwhile are
                    // lost, which the readers' polling covers.
                    Err(e) => {
                        tracing::warn!(error = %e, "listening for study changes failed; reconnecting");
                        tokio::time::sleep(Duration::from_secs(1)).await;
                    }
                }
            }
        });
        Ok(Some(receiver))
    }

    async fn parameters(&self, query: &ParameterQuery, page: Page) -> StoreResult<Paged<ParameterRow>> {
        // The filters as $1 … $5 (bound in this order by `matching_parameters`), then the page.
        const MATCHING: &str = "FROM parameter_sets \
             WHERE ($1::text IS NULL OR filter = $1) AND ($2::text IS NULL OR calibration = $2) \
               AND ($3::bigint IS NULL OR trial_id = $3) AND ($4::bigint IS NULL OR study_id = $4) \
               AND ($5::text IS NULL OR segments::jsonb @> jsonb_build_array($5::text))";
        let page_sql = format!(
            "SELECT study_id, run_index, trial_id, trial_name, filter, calibration, start_point, training_rmse_deg, \
             segments, parameter_set, (SELECT COUNT(*) {MATCHING}) AS total {MATCHING} \
             ORDER BY study_id, run_index LIMIT $6 OFFSET $7"
        );
        let count_sql = format!("SELECT COUNT(*) {MATCHING}");
        matching_parameters(&self.pool, &page_sql, &count_sql, query, page).await
    }
}
