//! The SQLite backend: one database file (or `sqlite::memory:` for tests), WAL journal,
//! a busy timeout, and write transactions that take the write lock up front
//! (`BEGIN IMMEDIATE`), so two writers never both read and then fail to upgrade.
//!
//! Durability: WAL with `synchronous = FULL` by default, so a committed write — in
//! particular the GA state saved after each generation — survives a process kill and a power
//! cut. [`SyncMode::Normal`] skips the fsync per commit: still safe against a killed process
//! (the WAL is in the OS's hands), but an OS crash or power cut may roll back the last
//! commits (never corrupt the database). It makes per-generation saves about four times
//! cheaper.

use std::str::FromStr;
use std::time::Duration;

use sqlx::SqlitePool;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};

use super::claims::ClaimSteps;
use super::queue;
use super::rows::{ga_run_record, study_record, trial_record};
use super::*;

/// SQLite storage.
#[derive(Clone)]
pub struct SqliteStore {
    pool: SqlitePool,
}

const BEGIN_WRITE: &str = "BEGIN IMMEDIATE";

/// The `meta` row `/healthz` rewrites to learn whether the database can be written.
const WRITE_PROBE_KEY: &str = "health_write_probe";

/// How hard a commit waits for the disk (SQLite's `synchronous` in WAL mode).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum SyncMode {
    /// fsync at every commit: durable against power loss.
    #[default]
    Full,
    /// fsync at checkpoints only: durable against a process crash, not an OS crash.
    Normal,
}

impl SqliteStore {
    /// Open (creating the file if missing) `url`, e.g. `sqlite://kftune.sqlite` or
    /// `sqlite::memory:`.
    pub async fn connect(url: &str) -> StoreResult<Self> {
        Self::connect_with(url, SyncMode::Full).await
    }

    /// [`SqliteStore::connect`] with a chosen commit durability.
    pub async fn connect_with(url: &str, sync: SyncMode) -> StoreResult<Self> {
        let in_memory = url.contains(":memory:") || url.contains("mode=memory");
        let mut options = SqliteConnectOptions::from_str(url)?
            .create_if_missing(true)
            .foreign_keys(true)
            .busy_timeout(Duration::from_secs(10));
        if !in_memory {
            let synchronous = match sync {
                SyncMode::Full => SqliteSynchronous::Full,
                SyncMode::Normal => SqliteSynchronous::Normal,
            };
            options = options.journal_mode(SqliteJournalMode::Wal).synchronous(synchronous);
        }
        // An in-memory database lives in its connection: keep exactly one, forever.
        let pool = if in_memory {
            SqlitePoolOptions::new()
                .max_connections(1)
                .min_connections(1)
                .idle_timeout(None)
                .max_lifetime(None)
                .connect_with(options)
                .await?
        } else {
            SqlitePoolOptions::new()
                .max_connections(8)
                // A failed write (a full disk, an I/O error) can make SQLite roll the
                // transaction back by itself; sqlx's own ROLLBACK then fails and leaves the
                // connection counting an open transaction, so every later `begin` on it
                // would fail ("begin_with at non-zero transaction depth"). Such a
                // connection is closed instead of going back to the pool. The ping first
                // waits for the rollback sqlx queued when the transaction was dropped.
                .after_release(|conn, _| {
                    Box::pin(async move {
                        use sqlx::Connection;
                        conn.ping().await?;
                        Ok(!conn.is_in_transaction())
                    })
                })
                .connect_with(options)
                .await?
        };
        Ok(Self { pool })
    }

    /// The pool, for tests that inspect the database.
    pub fn pool(&self) -> &SqlitePool {
        &self.pool
    }
}

/// A study row with its progress derived from its GA runs (a done run counts its whole
/// generation budget, as `Study::run_all` reports it).
const STUDY_COLUMNS: &str = "s.id, s.config, s.state, s.cancel_requested, s.ga_runs_total, s.generations_total, \
     s.error, s.name, s.notes, s.created_at, s.updated_at, s.started_at, s.finished_at, \
     (SELECT count(*) FROM ga_runs g WHERE g.study_id = s.id AND g.status = 'done') AS ga_runs_done, \
     (SELECT coalesce(sum(CASE WHEN g.status = 'done' THEN s.generations_total / max(s.ga_runs_total, 1) \
         ELSE min(coalesce(g.generation, 0), s.generations_total / max(s.ga_runs_total, 1)) END), 0) \
         FROM ga_runs g WHERE g.study_id = s.id) AS generations_done, \
     (SELECT group_concat(trial_id, ',') FROM (SELECT trial_id FROM study_trials t WHERE t.study_id = s.id ORDER BY position)) AS trial_ids";

async fn fetch_study<'e, E: sqlx::SqliteExecutor<'e>>(executor: E, id: i64) -> StoreResult<Option<StudyRecord>> {
    let sql = format!("SELECT {STUDY_COLUMNS} FROM studies s WHERE s.id = ?");
    sqlx::query(&sql).bind(id).fetch_optional(executor).await?.as_ref().map(study_record).transpose()
}

/// Insert a validated trial's row; its id.
async fn insert_trial_row(
    tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>,
    trial: &NewTrial,
    now: i64,
) -> StoreResult<i64> {
    Ok(sqlx::query_scalar(
        "INSERT INTO trials (name, source, created_at, summary, trial) VALUES (?, ?, ?, ?, ?) RETURNING id",
    )
    .bind(&trial.name)
    .bind(&trial.source)
    .bind(now)
    .bind(trial.summary.to_string())
    .bind(&trial.trial_json)
    .fetch_one(&mut **tx)
    .await?)
}

/// Whether trial `id` exists.
async fn trial_exists(tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>, id: i64) -> StoreResult<bool> {
    let found: Option<i64> =
        sqlx::query_scalar("SELECT id FROM trials WHERE id = ?").bind(id).fetch_optional(&mut **tx).await?;
    Ok(found.is_some())
}

type SqliteTx<'c> = sqlx::Transaction<'c, sqlx::Sqlite>;

/// Whether `claim` still holds its unit now (the fence of every job-side write).
async fn holds(tx: &mut SqliteTx<'_>, claim: &Claim, now_ms: i64) -> StoreResult<bool> {
    let held: Option<i64> = match claim.unit {
        Unit::Run(run) => {
            sqlx::query_scalar(queue::FENCE_RUN)
                .bind(claim.study_id)
                .bind(run)
                .bind(&claim.worker)
                .bind(claim.token)
                .bind(now_ms)
                .fetch_optional(&mut **tx)
                .await?
        }
        Unit::Assembly => {
            sqlx::query_scalar(queue::FENCE_ASSEMBLY)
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

/// What a worker needs to run the unit it just claimed; marks the study running.
async fn claimed_and_running(tx: &mut SqliteTx<'_>, claim: Claim, now_ms: i64) -> StoreResult<ClaimedWork> {
    sqlx::query(queue::MARK_RUNNING).bind(now_ms).bind(claim.study_id).execute(&mut **tx).await?;
    tx.claimed_work(claim).await
}

/// Give `claim`'s unit back if it still holds it ([`ClaimSteps::give_back_held`]); `None` for a
/// release.
async fn give_back(
    pool: &SqlitePool,
    claim: &Claim,
    now_ms: i64,
    retry: Option<&RetryPolicy>,
) -> StoreResult<Option<Retried>> {
    let mut tx = pool.begin_with(BEGIN_WRITE).await?;
    if !holds(&mut tx, claim, now_ms).await? {
        return Ok(Some(Retried::LeaseLost));
    }
    let gave = tx.give_back_held(claim, now_ms, retry).await?;
    if gave.freed {
        tx.commit().await?;
    }
    Ok(gave.retried)
}

#[async_trait::async_trait]
impl Store for SqliteStore {
    async fn migrate(&self) -> StoreResult<()> {
        sqlx::migrate!("../migrations").run(&self.pool).await?;
        Ok(())
    }

    async fn ping(&self) -> StoreResult<()> {
        sqlx::query("SELECT 1").execute(&self.pool).await?;
        Ok(())
    }

    async fn probe_write(&self) -> StoreResult<()> {
        let mut tx = self.pool.begin_with(BEGIN_WRITE).await?;
        sqlx::query(
            "INSERT INTO meta (key, value) VALUES (?, ?) ON CONFLICT (key) DO UPDATE SET value = excluded.value",
        )
        .bind(WRITE_PROBE_KEY)
        .bind(crate::now_ms().to_string())
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(())
    }

    async fn insert_trial(&self, trial: NewTrial) -> StoreResult<TrialRecord> {
        let now = crate::now_ms();
        let mut tx = self.pool.begin_with(BEGIN_WRITE).await?;
        let id = insert_trial_row(&mut tx, &trial, now).await?;
        tx.commit().await?;
        Ok(TrialRecord { id, name: trial.name, source: trial.source, created_at: now, summary: trial.summary })
    }

    async fn insert_trial_once(&self, once_key: &str, trial: NewTrial) -> StoreResult<Option<TrialRecord>> {
        let now = crate::now_ms();
        let mut tx = self.pool.begin_with(BEGIN_WRITE).await?;
        let set: Option<String> =
            sqlx::query_scalar("SELECT value FROM meta WHERE key = ?").bind(once_key).fetch_optional(&mut *tx).await?;
        if set.is_some() {
            return Ok(None);
        }
        let id = insert_trial_row(&mut tx, &trial, now).await?;
        sqlx::query("INSERT INTO meta (key, value) VALUES (?, ?)")
            .bind(once_key)
            .bind(id.to_string())
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(Some(TrialRecord { id, name: trial.name, source: trial.source, created_at: now, summary: trial.summary }))
    }

    async fn list_trials(&self, page: Page) -> StoreResult<Paged<TrialRecord>> {
        let rows = sqlx::query(
            "SELECT id, name, source, created_at, summary, (SELECT COUNT(*) FROM trials) AS total \
             FROM trials ORDER BY id LIMIT ? OFFSET ?",
        )
        .bind(page.sql_limit())
        .bind(page.sql_offset())
        .fetch_all(&self.pool)
        .await?;
        paged(rows, trial_record, sqlx::query_scalar("SELECT COUNT(*) FROM trials").fetch_one(&self.pool)).await
    }

    async fn get_trial(&self, id: i64) -> StoreResult<Option<TrialRecord>> {
        sqlx::query("SELECT id, name, source, created_at, summary FROM trials WHERE id = ?")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?
            .as_ref()
            .map(trial_record)
            .transpose()
    }

    async fn trial_data(&self, id: i64) -> StoreResult<Option<String>> {
        Ok(sqlx::query_scalar("SELECT trial FROM trials WHERE id = ?").bind(id).fetch_optional(&self.pool).await?)
    }

    async fn delete_trial(&self, id: i64) -> StoreResult<DeleteTrialOutcome> {
        let mut tx = self.pool.begin_with(BEGIN_WRITE).await?;
        if !trial_exists(&mut tx, id).await? {
            return Ok(DeleteTrialOutcome::NotFound);
        }
        let users: Vec<i64> =
            sqlx::query_scalar("SELECT DISTINCT study_id FROM study_trials WHERE trial_id = ? ORDER BY study_id")
                .bind(id)
                .fetch_all(&mut *tx)
                .await?;
        if !users.is_empty() {
            return Ok(DeleteTrialOutcome::InUse(users));
        }
        sqlx::query("DELETE FROM trials WHERE id = ?").bind(id).execute(&mut *tx).await?;
        tx.commit().await?;
        Ok(DeleteTrialOutcome::Deleted)
    }

    async fn create_study(&self, study: NewStudy) -> StoreResult<CreateStudyOutcome> {
        let now = crate::now_ms();
        let mut tx = self.pool.begin_with(BEGIN_WRITE).await?;
        for (position, id) in study.trial_ids.iter().enumerate() {
            if !trial_exists(&mut tx, *id).await? {
                return Ok(CreateStudyOutcome::UnknownTrial { position, id: *id });
            }
        }
        let runs_total = study.runs.len() as i64;
        let study_id: i64 = sqlx::query_scalar(
            "INSERT INTO studies (config, state, ga_runs_total, generations_total, created_at, updated_at, name, notes) \
             VALUES (?, 'queued', ?, ?, ?, ?, ?, ?) RETURNING id",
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
            sqlx::query("INSERT INTO study_trials (study_id, position, trial_id) VALUES (?, ?, ?)")
                .bind(study_id)
                .bind(position as i64)
                .bind(id)
                .execute(&mut *tx)
                .await?;
        }
        for run in &study.runs {
            sqlx::query(
                "INSERT INTO ga_runs (study_id, run_index, trial_index, filter, calibration, start_point, status, updated_at) \
                 VALUES (?, ?, ?, ?, ?, ?, 'pending', ?)",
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
        sqlx::query("INSERT INTO jobs (study_id, enqueued_at) VALUES (?, ?)")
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
            "SELECT {STUDY_COLUMNS}, (SELECT COUNT(*) FROM studies) AS total FROM studies s ORDER BY s.id LIMIT ? OFFSET ?"
        );
        let rows = sqlx::query(&sql).bind(page.sql_limit()).bind(page.sql_offset()).fetch_all(&self.pool).await?;
        paged(rows, study_record, sqlx::query_scalar("SELECT COUNT(*) FROM studies").fetch_one(&self.pool)).await
    }

    async fn get_study(&self, id: i64) -> StoreResult<Option<StudyRecord>> {
        fetch_study(&self.pool, id).await
    }

    async fn set_study_text(&self, id: i64, text: &StudyText, now_ms: i64) -> StoreResult<Option<StudyRecord>> {
        let updated = sqlx::query("UPDATE studies SET name = ?, notes = ?, updated_at = ? WHERE id = ?")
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
        Ok(sqlx::query_scalar("SELECT result FROM studies WHERE id = ? AND state = 'completed'")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?
            .flatten())
    }

    async fn ga_runs(&self, study_id: i64, with_documents: bool) -> StoreResult<Vec<GaRunRecord>> {
        let documents = if with_documents { "ga_state, result" } else { "NULL AS ga_state, NULL AS result" };
        let sql = format!(
            "SELECT run_index, trial_index, filter, calibration, start_point, status, generation, attempts, \
             resumed_from, updated_at, {documents} FROM ga_runs WHERE study_id = ? ORDER BY run_index"
        );
        sqlx::query(&sql).bind(study_id).fetch_all(&self.pool).await?.iter().map(ga_run_record).collect()
    }

    async fn request_cancel(&self, id: i64, now_ms: i64) -> StoreResult<CancelOutcome> {
        let mut tx = self.pool.begin_with(BEGIN_WRITE).await?;
        let Some(study) = fetch_study(&mut *tx, id).await? else {
            return Ok(CancelOutcome::NotFound);
        };
        if study.state.is_terminal() {
            return Ok(CancelOutcome::AlreadyFinished(study));
        }
        // A queued study nobody holds is cancelled here and now; one a worker holds (or
        // whose lease merely expired) is flagged, and its worker stops it.
        let in_flight: i64 = sqlx::query_scalar(queue::IN_FLIGHT).bind(id).bind(now_ms).fetch_one(&mut *tx).await?;
        let outcome_is_immediate = in_flight == 0;
        if outcome_is_immediate {
            sqlx::query(
                "UPDATE studies SET state = 'cancelled', cancel_requested = 1, updated_at = ?, finished_at = ? WHERE id = ?",
            )
            .bind(now_ms)
            .bind(now_ms)
            .bind(id)
            .execute(&mut *tx)
            .await?;
            sqlx::query("DELETE FROM jobs WHERE study_id = ?").bind(id).execute(&mut *tx).await?;
        } else {
            sqlx::query("UPDATE studies SET cancel_requested = 1, updated_at = ? WHERE id = ?")
                .bind(now_ms)
                .bind(id)
                .execute(&mut *tx)
                .await?;
        }
        let study = fetch_study(&mut *tx, id).await?.expect("the study exists in this transaction");
        tx.commit().await?;
        Ok(if outcome_is_immediate { CancelOutcome::Cancelled(study) } else { CancelOutcome::Requested(study) })
    }

    async fn delete_study(&self, id: i64) -> StoreResult<bool> {
        let mut tx = self.pool.begin_with(BEGIN_WRITE).await?;
        // ga_runs, jobs, study_trials and parameter_sets go with it (ON DELETE CASCADE).
        let deleted = sqlx::query("DELETE FROM studies WHERE id = ?").bind(id).execute(&mut *tx).await?;
        tx.commit().await?;
        Ok(deleted.rows_affected() == 1)
    }

    async fn claim_work(&self, worker: &str, now_ms: i64, lease_ms: i64) -> StoreResult<Option<ClaimedWork>> {
        self.settle_cancelled(now_ms).await?;
        let mut tx = self.pool.begin_with(BEGIN_WRITE).await?;
        let Some(claim) = tx.claim_next(worker, now_ms, lease_ms, ("", "")).await? else {
            return Ok(None);
        };
        let work = claimed_and_running(&mut tx, claim, now_ms).await?;
        tx.commit().await?;
        Ok(Some(work))
    }

    async fn take_back(&self, worker: &str, now_ms: i64, lease_ms: i64) -> StoreResult<Vec<ClaimedWork>> {
        let mut tx = self.pool.begin_with(BEGIN_WRITE).await?;
        let works = tx.take_back_held(worker, now_ms, lease_ms).await?;
        for work in &works {
            sqlx::query(queue::MARK_RUNNING).bind(now_ms).bind(work.claim.study_id).execute(&mut *tx).await?;
        }
        tx.commit().await?;
        Ok(works)
    }

    async fn heartbeat(&self, claim: &Claim, now_ms: i64, lease_ms: i64) -> StoreResult<Heartbeat> {
        let mut tx = self.pool.begin_with(BEGIN_WRITE).await?;
        if !holds(&mut tx, claim, now_ms).await? {
            return Ok(Heartbeat::LeaseLost);
        }
        let cancel = tx.renew_held(claim, now_ms, lease_ms).await?;
        tx.commit().await?;
        Ok(Heartbeat::Renewed { cancel_requested: cancel })
    }

    async fn start_run(&self, claim: &Claim, resumed_from: Option<i64>, now_ms: i64) -> StoreResult<Fenced> {
        let Unit::Run(run) = claim.unit else { return Ok(Fenced::LeaseLost) };
        let mut tx = self.pool.begin_with(BEGIN_WRITE).await?;
        if !holds(&mut tx, claim, now_ms).await? {
            return Ok(Fenced::LeaseLost);
        }
        sqlx::query(queue::START_RUN)
            .bind(resumed_from)
            .bind(now_ms)
            .bind(claim.study_id)
            .bind(run)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(Fenced::Written)
    }

    // One transaction for the batch (one flush). It runs after every generation of every GA
    // run, so each save is two small statements.
    async fn save_generations(&self, saves: &[GenerationSave], now_ms: i64) -> StoreResult<Vec<Fenced>> {
        let mut tx = self.pool.begin_with(BEGIN_WRITE).await?;
        let mut out = Vec::with_capacity(saves.len());
        for save in saves {
            let Unit::Run(run) = save.claim.unit else {
                out.push(Fenced::LeaseLost);
                continue;
            };
            if !holds(&mut tx, &save.claim, now_ms).await? {
                out.push(Fenced::LeaseLost);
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
            out.push(if done.rows_affected() == 1 { Fenced::Written } else { Fenced::LeaseLost });
        }
        tx.commit().await?;
        Ok(out)
    }

    async fn finish_run(&self, claim: &Claim, result_json: &str, now_ms: i64) -> StoreResult<Fenced> {
        let Unit::Run(run) = claim.unit else { return Ok(Fenced::LeaseLost) };
        let mut tx = self.pool.begin_with(BEGIN_WRITE).await?;
        if !holds(&mut tx, claim, now_ms).await? {
            return Ok(Fenced::LeaseLost);
        }
        if !tx.finish_held(claim.study_id, run, result_json, now_ms).await? {
            return Ok(Fenced::LeaseLost);
        }
        tx.commit().await?;
        Ok(Fenced::Written)
    }

    async fn end_job(&self, claim: &Claim, end: JobEnd, now_ms: i64) -> StoreResult<Fenced> {
        if matches!(end, JobEnd::Completed { .. }) && claim.unit != Unit::Assembly {
            return Ok(Fenced::LeaseLost);
        }
        let mut tx = self.pool.begin_with(BEGIN_WRITE).await?;
        if !holds(&mut tx, claim, now_ms).await? {
            return Ok(Fenced::LeaseLost);
        }
        let study_id = claim.study_id;
        tx.record_end(study_id, end, now_ms).await?;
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
        // A read first: the write lock only when there is something to settle.
        let idle: Vec<i64> = sqlx::query_scalar(queue::CANCELLED_IDLE).bind(now_ms).fetch_all(&self.pool).await?;
        if idle.is_empty() {
            return Ok(idle);
        }
        let mut tx = self.pool.begin_with(BEGIN_WRITE).await?;
        let idle: Vec<i64> = sqlx::query_scalar(queue::CANCELLED_IDLE).bind(now_ms).fetch_all(&mut *tx).await?;
        for &id in &idle {
            sqlx::query(queue::SET_CANCELLED).bind(now_ms).bind(id).execute(&mut *tx).await?;
            sqlx::query(queue::DEQUEUE).bind(id).execute(&mut *tx).await?;
        }
        tx.commit().await?;
        Ok(idle)
    }

    async fn parameters(&self, query: &ParameterQuery, page: Page) -> StoreResult<Paged<ParameterRow>> {
        // The filters as ?1 … ?5 (bound in this order by `matching_parameters`), then the page.
        const MATCHING: &str = "FROM parameter_sets \
             WHERE (?1 IS NULL OR filter = ?1) AND (?2 IS NULL OR calibration = ?2) AND (?3 IS NULL OR trial_id = ?3) \
               AND (?4 IS NULL OR study_id = ?4) \
               AND (?5 IS NULL OR EXISTS (SELECT 1 FROM json_each(segments) WHERE json_each.value = ?5))";
        let page_sql = format!(
            "SELECT study_id, run_index, trial_id, trial_name, filter, calibration, start_point, training_rmse_deg, \
             segments, parameter_set, (SELECT COUNT(*) {MATCHING}) AS total {MATCHING} \
             ORDER BY study_id, run_index LIMIT ?6 OFFSET ?7"
        );
        let count_sql = format!("SELECT COUNT(*) {MATCHING}");
        matching_parameters(&self.pool, &page_sql, &count_sql, query, page).await
    }
}
