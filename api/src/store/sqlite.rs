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

use serde_json::Value;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{Row, SqlitePool};

use super::*;
use super::{claims, queue};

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

fn parse_json(text: &str, what: &str) -> StoreResult<Value> {
    serde_json::from_str(text).map_err(|e| StoreError::Corrupt(format!("{what}: {e}")))
}

fn trial_record(row: &sqlx::sqlite::SqliteRow) -> StoreResult<TrialRecord> {
    Ok(TrialRecord {
        id: row.try_get("id")?,
        name: row.try_get("name")?,
        source: row.try_get("source")?,
        created_at: row.try_get("created_at")?,
        summary: parse_json(&row.try_get::<String, _>("summary")?, "trial summary")?,
    })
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

fn study_record(row: &sqlx::sqlite::SqliteRow) -> StoreResult<StudyRecord> {
    let ids: Option<String> = row.try_get("trial_ids")?;
    let trial_ids = ids
        .unwrap_or_default()
        .split(',')
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<i64>().map_err(|e| StoreError::Corrupt(format!("trial id {s:?}: {e}"))))
        .collect::<StoreResult<Vec<i64>>>()?;
    Ok(StudyRecord {
        id: row.try_get("id")?,
        state: StudyState::parse(&row.try_get::<String, _>("state")?)?,
        trial_ids,
        config: parse_json(&row.try_get::<String, _>("config")?, "study config")?,
        progress: Progress {
            ga_runs_done: row.try_get("ga_runs_done")?,
            ga_runs_total: row.try_get("ga_runs_total")?,
            generations_done: row.try_get("generations_done")?,
            generations_total: row.try_get("generations_total")?,
        },
        error: row.try_get("error")?,
        name: row.try_get("name")?,
        notes: row.try_get("notes")?,
        cancel_requested: row.try_get::<i64, _>("cancel_requested")? != 0,
        created_at: row.try_get("created_at")?,
        updated_at: row.try_get("updated_at")?,
        started_at: row.try_get("started_at")?,
        finished_at: row.try_get("finished_at")?,
    })
}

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
async fn claimed_work(tx: &mut SqliteTx<'_>, claim: Claim, now_ms: i64) -> StoreResult<ClaimedWork> {
    sqlx::query(queue::MARK_RUNNING).bind(now_ms).bind(claim.study_id).execute(&mut **tx).await?;
    let (config_json, retries): (String, i64) =
        sqlx::query_as(queue::CLAIMED_STUDY).bind(claim.study_id).fetch_one(&mut **tx).await?;
    let trial_ids: Vec<i64> = sqlx::query_scalar(queue::TRIAL_IDS).bind(claim.study_id).fetch_all(&mut **tx).await?;
    let run = match claim.unit {
        Unit::Run(run) => {
            let sql = format!(
                "SELECT {}, ga_state, result FROM ga_runs WHERE study_id = $1 AND run_index = $2",
                queue::RUN_COLUMNS
            );
            let row = sqlx::query(&sql).bind(claim.study_id).bind(run).fetch_one(&mut **tx).await?;
            Some(ga_run_record(&row)?)
        }
        Unit::Assembly => None,
    };
    Ok(ClaimedWork { claim, config_json, trial_ids, run, retries })
}

/// Give `claim`'s unit back if it still holds it: claimable at once (`retry` None; the
/// answer is then `None`), or, after a storage failure, by the retry policy
/// ([`claims::backoff`]). A study left with nothing in flight is `queued` again, or
/// `cancelled` if that was asked for.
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
    let study_id = claim.study_id;
    let retried = match retry {
        Some(policy) => {
            let (retries, retry_at): (i64, i64) =
                sqlx::query_as(queue::RETRY_STATE).bind(study_id).fetch_one(&mut *tx).await?;
            Some(claims::backoff(policy, retries, retry_at, now_ms))
        }
        None => None,
    };
    let free_from = match retried {
        None => 0,
        Some(Retried::Joined { until_ms }) => until_ms,
        Some(Retried::Scheduled { retry, until_ms }) => {
            sqlx::query(queue::SET_BACKOFF).bind(retry).bind(until_ms).bind(study_id).execute(&mut *tx).await?;
            until_ms
        }
        // Still held: its worker fails the study.
        Some(outcome @ (Retried::Exhausted { .. } | Retried::LeaseLost)) => return Ok(Some(outcome)),
    };
    match claim.unit {
        Unit::Run(run) => sqlx::query(queue::FREE_RUN).bind(free_from).bind(study_id).bind(run),
        Unit::Assembly => sqlx::query(queue::FREE_ASSEMBLY).bind(free_from).bind(study_id),
    }
    .execute(&mut *tx)
    .await?;
    let in_flight: i64 = sqlx::query_scalar(queue::IN_FLIGHT).bind(study_id).bind(now_ms).fetch_one(&mut *tx).await?;
    if in_flight == 0 {
        let cancel: i64 = sqlx::query_scalar(queue::CANCEL_FLAG).bind(study_id).fetch_one(&mut *tx).await?;
        if cancel != 0 {
            sqlx::query(queue::SET_CANCELLED).bind(now_ms).bind(study_id).execute(&mut *tx).await?;
            sqlx::query(queue::DEQUEUE).bind(study_id).execute(&mut *tx).await?;
        } else {
            sqlx::query(queue::SET_QUEUED).bind(now_ms).bind(study_id).execute(&mut *tx).await?;
        }
    }
    tx.commit().await?;
    Ok(retried)
}

fn ga_run_record(row: &sqlx::sqlite::SqliteRow) -> StoreResult<GaRunRecord> {
    Ok(GaRunRecord {
        run_index: row.try_get("run_index")?,
        trial_index: row.try_get("trial_index")?,
        filter: row.try_get("filter")?,
        calibration: row.try_get("calibration")?,
        start_point: row.try_get("start_point")?,
        status: RunStatus::parse(&row.try_get::<String, _>("status")?)?,
        generation: row.try_get("generation")?,
        attempts: row.try_get("attempts")?,
        resumed_from: row.try_get("resumed_from")?,
        updated_at: row.try_get("updated_at")?,
        ga_state: row.try_get("ga_state")?,
        result: row.try_get("result")?,
    })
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

    async fn list_trials(&self) -> StoreResult<Vec<TrialRecord>> {
        sqlx::query("SELECT id, name, source, created_at, summary FROM trials ORDER BY id")
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(trial_record)
            .collect()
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
        Ok(CreateStudyOutcome::Created(record))
    }

    async fn list_studies(&self) -> StoreResult<Vec<StudyRecord>> {
        let sql = format!("SELECT {STUDY_COLUMNS} FROM studies s ORDER BY s.id");
        sqlx::query(&sql).fetch_all(&self.pool).await?.iter().map(study_record).collect()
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
        let assembly: Option<i64> =
            sqlx::query_scalar(queue::ASSEMBLY_CANDIDATE).bind(now_ms).fetch_optional(&mut *tx).await?;
        let claim = match assembly {
            Some(study_id) => {
                let (token, _): (i64, i64) = sqlx::query_as(queue::CLAIM_ASSEMBLY)
                    .bind(worker)
                    .bind(now_ms + lease_ms)
                    .bind(now_ms)
                    .bind(study_id)
                    .fetch_one(&mut *tx)
                    .await?;
                Claim { study_id, unit: Unit::Assembly, worker: worker.to_string(), token }
            }
            None => {
                let run: Option<(i64, i64)> =
                    sqlx::query_as(queue::RUN_CANDIDATE).bind(now_ms).fetch_optional(&mut *tx).await?;
                let Some((study_id, run_index)) = run else {
                    return Ok(None);
                };
                let token: i64 = sqlx::query_scalar(queue::CLAIM_RUN)
                    .bind(worker)
                    .bind(now_ms + lease_ms)
                    .bind(now_ms)
                    .bind(study_id)
                    .bind(run_index)
                    .fetch_one(&mut *tx)
                    .await?;
                Claim { study_id, unit: Unit::Run(run_index), worker: worker.to_string(), token }
            }
        };
        let work = claimed_work(&mut tx, claim, now_ms).await?;
        tx.commit().await?;
        Ok(Some(work))
    }

    async fn take_back(&self, worker: &str, now_ms: i64, lease_ms: i64) -> StoreResult<Vec<ClaimedWork>> {
        let mut tx = self.pool.begin_with(BEGIN_WRITE).await?;
        let assemblies: Vec<(i64, i64)> = sqlx::query_as(queue::TAKE_BACK_ASSEMBLIES)
            .bind(worker)
            .bind(now_ms + lease_ms)
            .bind(now_ms)
            .fetch_all(&mut *tx)
            .await?;
        let runs: Vec<(i64, i64, i64)> = sqlx::query_as(queue::TAKE_BACK_RUNS)
            .bind(worker)
            .bind(now_ms + lease_ms)
            .bind(now_ms)
            .fetch_all(&mut *tx)
            .await?;
        let claims = claims::taken_back(worker, assemblies, runs);
        let mut out = Vec::with_capacity(claims.len());
        for claim in claims {
            out.push(claimed_work(&mut tx, claim, now_ms).await?);
        }
        tx.commit().await?;
        Ok(out)
    }

    async fn heartbeat(&self, claim: &Claim, now_ms: i64, lease_ms: i64) -> StoreResult<Heartbeat> {
        let mut tx = self.pool.begin_with(BEGIN_WRITE).await?;
        if !holds(&mut tx, claim, now_ms).await? {
            return Ok(Heartbeat::LeaseLost);
        }
        let renew = match claim.unit {
            Unit::Run(run) => {
                sqlx::query(queue::RENEW_RUN).bind(now_ms + lease_ms).bind(now_ms).bind(claim.study_id).bind(run)
            }
            Unit::Assembly => {
                sqlx::query(queue::RENEW_ASSEMBLY).bind(now_ms + lease_ms).bind(now_ms).bind(claim.study_id)
            }
        };
        renew.execute(&mut *tx).await?;
        let cancel: i64 = sqlx::query_scalar(queue::CANCEL_FLAG).bind(claim.study_id).fetch_one(&mut *tx).await?;
        tx.commit().await?;
        Ok(Heartbeat::Renewed { cancel_requested: cancel != 0 })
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
        let done = sqlx::query(queue::FINISH_RUN)
            .bind(result_json)
            .bind(now_ms)
            .bind(claim.study_id)
            .bind(run)
            .execute(&mut *tx)
            .await?;
        if done.rows_affected() != 1 {
            return Ok(Fenced::LeaseLost);
        }
        sqlx::query(queue::FREE_RUN).bind(0_i64).bind(claim.study_id).bind(run).execute(&mut *tx).await?;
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
        match end {
            JobEnd::Completed { result_json, parameter_sets } => {
                sqlx::query(queue::SET_COMPLETED)
                    .bind(&result_json)
                    .bind(now_ms)
                    .bind(study_id)
                    .execute(&mut *tx)
                    .await?;
                for p in &parameter_sets {
                    sqlx::query(queue::INSERT_PARAMETER_SET)
                        .bind(study_id)
                        .bind(p.run_index)
                        .bind(p.trial_id)
                        .bind(&p.trial_name)
                        .bind(&p.filter)
                        .bind(&p.calibration)
                        .bind(p.start_point)
                        .bind(p.training_rmse_deg)
                        .bind(serde_json::to_string(&p.segments).expect("a list of names serialises"))
                        .bind(p.parameter_set.to_string())
                        .execute(&mut *tx)
                        .await?;
                }
            }
            JobEnd::Failed { error } => {
                sqlx::query(queue::SET_FAILED).bind(error).bind(now_ms).bind(study_id).execute(&mut *tx).await?;
            }
        }
        sqlx::query(queue::DEQUEUE).bind(study_id).execute(&mut *tx).await?;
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

    async fn parameters(&self, query: &ParameterQuery) -> StoreResult<Vec<ParameterRow>> {
        let rows = sqlx::query(
            "SELECT study_id, run_index, trial_id, trial_name, filter, calibration, start_point, training_rmse_deg, \
             segments, parameter_set FROM parameter_sets \
             WHERE (?1 IS NULL OR filter = ?1) AND (?2 IS NULL OR calibration = ?2) AND (?3 IS NULL OR trial_id = ?3) \
               AND (?4 IS NULL OR study_id = ?4) \
             ORDER BY study_id, run_index",
        )
        .bind(&query.filter)
        .bind(&query.calibration)
        .bind(query.trial_id)
        .bind(query.study_id)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|row| {
                Ok(ParameterRow {
                    study_id: row.try_get("study_id")?,
                    run_index: row.try_get("run_index")?,
                    trial_id: row.try_get("trial_id")?,
                    trial_name: row.try_get("trial_name")?,
                    filter: row.try_get("filter")?,
                    calibration: row.try_get("calibration")?,
                    start_point: row.try_get("start_point")?,
                    training_rmse_deg: row.try_get("training_rmse_deg")?,
                    segments: serde_json::from_str(&row.try_get::<String, _>("segments")?)
                        .map_err(|e| StoreError::Corrupt(format!("segment names: {e}")))?,
                    parameter_set: parse_json(&row.try_get::<String, _>("parameter_set")?, "parameter set")?,
                })
            })
            .collect()
    }
}
