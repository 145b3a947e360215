//! Storage behind one interface with two backends, chosen by the database URL's scheme
//! ([`connect`]): SQLite (the default, one process) and PostgreSQL (many processes on one
//! database), without touching the handlers or the job runner.
//!
//! The [`Store`] trait speaks in the service's own records; JSON columns hold the
//! optimizer's serde types (`Trial`, `StudyConfig`, `GaState`, `GaRunResult`,
//! `StudyResult`), which round-trip exactly (serde_json's `float_roundtrip`). Every write
//! that must be atomic is one method, so each backend can make it one transaction.
//!
//! Job-side writes are *fenced* by the lease: they take the worker's id and change nothing
//! (returning [`Fenced::LeaseLost`]) when another worker has taken the job over, so a
//! worker that stalled past its lease cannot overwrite its successor's progress.

mod claims;
pub mod postgres;
mod queue;
mod rows;
pub mod sqlite;

use std::sync::Arc;

use serde::{Deserialize, Serialize};
use serde_json::Value;

pub use postgres::PgStore;
pub use sqlite::{SqliteStore, SyncMode};

/// Whether `url` names a PostgreSQL database (`postgres://` or `postgresql://`).
pub fn is_postgres_url(url: &str) -> bool {
    url.starts_with("postgres://") || url.starts_with("postgresql://")
}

/// Open the backend `url` names: PostgreSQL for `postgres://…` / `postgresql://…`, SQLite
/// otherwise (`sqlite://PATH`, `sqlite::memory:`). `sync` applies to SQLite only
/// (PostgreSQL commits are durable by its own setting).
pub async fn connect(url: &str, sync: SyncMode) -> StoreResult<Arc<dyn Store>> {
    Ok(if is_postgres_url(url) {
        Arc::new(PgStore::connect(url).await?)
    } else {
        Arc::new(SqliteStore::connect_with(url, sync).await?)
    })
}

/// A storage failure (the database, or a stored document that no longer parses). The
/// message includes the driver's text, so the driver's error is not also its `source`
/// (a report printing the chain would repeat it).
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("database: {0}")]
    Database(sqlx::Error),
    #[error("migrations: {0}")]
    Migrate(sqlx::migrate::MigrateError),
    #[error("stored document does not parse: {0}")]
    Corrupt(String),
}

impl From<sqlx::Error> for StoreError {
    fn from(e: sqlx::Error) -> Self {
        StoreError::Database(e)
    }
}

impl From<sqlx::migrate::MigrateError> for StoreError {
    fn from(e: sqlx::migrate::MigrateError) -> Self {
        StoreError::Migrate(e)
    }
}

pub type StoreResult<T> = Result<T, StoreError>;

/// Study states (SPEC §9): the only values of `studies.state`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum StudyState {
    Queued,
    Running,
    Completed,
    Failed,
    Cancelled,
}

impl StudyState {
    pub fn as_str(self) -> &'static str {
        match self {
            StudyState::Queued => "queued",
            StudyState::Running => "running",
            StudyState::Completed => "completed",
            StudyState::Failed => "failed",
            StudyState::Cancelled => "cancelled",
        }
    }

    pub fn parse(s: &str) -> StoreResult<Self> {
        Ok(match s {
            "queued" => StudyState::Queued,
            "running" => StudyState::Running,
            "completed" => StudyState::Completed,
            "failed" => StudyState::Failed,
            "cancelled" => StudyState::Cancelled,
            other => return Err(StoreError::Corrupt(format!("unknown study state {other:?}"))),
        })
    }

    /// Whether the study will not change any more.
    pub fn is_terminal(self) -> bool {
        matches!(self, StudyState::Completed | StudyState::Failed | StudyState::Cancelled)
    }
}

/// GA-run states: `pending` (not started or interrupted before its first save), `running`
/// (has a saved state to resume from), `done` (has its result; never recomputed).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum RunStatus {
    Pending,
    Running,
    Done,
}

impl RunStatus {
    pub fn as_str(self) -> &'static str {
        match self {
            RunStatus::Pending => "pending",
            RunStatus::Running => "running",
            RunStatus::Done => "done",
        }
    }

    pub fn parse(s: &str) -> StoreResult<Self> {
        Ok(match s {
            "pending" => RunStatus::Pending,
            "running" => RunStatus::Running,
            "done" => RunStatus::Done,
            other => return Err(StoreError::Corrupt(format!("unknown GA-run status {other:?}"))),
        })
    }
}

/// A trial as listed (without its data).
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct TrialRecord {
    pub id: i64,
    pub name: String,
    /// `upload` or `bundled`.
    pub source: String,
    /// Unix milliseconds.
    pub created_at: i64,
    /// Samples, rate, duration, segments, joints, calibrations, metadata.
    #[schema(value_type = Object)]
    pub summary: Value,
}

/// A trial to insert: its summary and the serialised, validated `Trial`.
pub struct NewTrial {
    pub name: String,
    pub source: String,
    pub summary: Value,
    pub trial_json: String,
}

/// How a study is getting on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Progress {
    pub ga_runs_done: i64,
    pub ga_runs_total: i64,
    /// Generations computed over all GA runs (a finished run counts its whole budget).
    pub generations_done: i64,
    pub generations_total: i64,
}

/// A study as listed (without its result).
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct StudyRecord {
    pub id: i64,
    pub state: StudyState,
    pub trial_ids: Vec<i64>,
    #[schema(value_type = Object)]
    pub config: Value,
    pub progress: Progress,
    /// Why the study failed (state `failed`).
    pub error: Option<String>,
    /// The user's name for the study (set at submission, editable).
    pub name: Option<String>,
    /// The user's notes on the study (set at submission, editable).
    pub notes: Option<String>,
    /// A cancel was asked for and the study has not stopped yet.
    pub cancel_requested: bool,
    pub created_at: i64,
    pub updated_at: i64,
    pub started_at: Option<i64>,
    pub finished_at: Option<i64>,
}

/// One GA run to create with a study.
#[derive(Clone, Debug)]
pub struct NewGaRun {
    pub run_index: i64,
    pub trial_index: i64,
    pub filter: String,
    pub calibration: String,
    pub start_point: i64,
}

/// A study's free text: its name and notes (no part of the computation).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct StudyText {
    pub name: Option<String>,
    pub notes: Option<String>,
}

/// A study to insert (queued, with its GA runs pending and its job enqueued).
pub struct NewStudy {
    pub config_json: String,
    pub text: StudyText,
    pub trial_ids: Vec<i64>,
    pub runs: Vec<NewGaRun>,
    pub generations_per_run: i64,
}

/// Why a study could not be created.
#[derive(Debug)]
pub enum CreateStudyOutcome {
    Created(Box<StudyRecord>),
    /// A trial id that does not exist (deleted meanwhile): its position in the request.
    UnknownTrial {
        position: usize,
        id: i64,
    },
}

/// One GA run's stored state.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct GaRunRecord {
    pub run_index: i64,
    pub trial_index: i64,
    pub filter: String,
    pub calibration: String,
    pub start_point: i64,
    pub status: RunStatus,
    /// The generation of the saved GA state (0 = the initial population).
    pub generation: Option<i64>,
    /// How many times a worker started or resumed this run.
    pub attempts: i64,
    /// The generation the latest attempt resumed from (absent for a fresh start).
    pub resumed_from: Option<i64>,
    pub updated_at: i64,
    /// The saved `GaState` (JSON), when the job runner asks for it.
    #[serde(skip)]
    pub ga_state: Option<String>,
    /// The `GaRunResult` (JSON) of a done run, when the job runner asks for it.
    #[serde(skip)]
    pub result: Option<String>,
}

/// What `DELETE /api/trials/{id}` found.
#[derive(Debug)]
pub enum DeleteTrialOutcome {
    Deleted,
    NotFound,
    /// Studies that use the trial (deletion refused).
    InUse(Vec<i64>),
}

/// What a cancel request found.
#[derive(Debug)]
pub enum CancelOutcome {
    NotFound,
    /// Queued: cancelled at once, nothing ran.
    Cancelled(StudyRecord),
    /// Running: the worker will stop at the end of the generation in flight.
    Requested(StudyRecord),
    /// Already completed, failed or cancelled.
    AlreadyFinished(StudyRecord),
}

/// What a claim is for: one GA run of a study, or the study's final assembly (validation,
/// Table 1, statistics), which becomes claimable once every run is done.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Unit {
    Run(i64),
    Assembly,
}

/// A claim a worker holds. Every write made under it is *fenced*: it changes nothing when
/// the claim's `token` (the unit's claim count) is no longer the unit's, its lease has
/// expired, or the study has left the queue.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Claim {
    pub study_id: i64,
    pub unit: Unit,
    pub worker: String,
    /// The fencing token: how many times the unit has been claimed, this claim included.
    pub token: i64,
}

impl Claim {
    /// The unit's place in its study: the run index, -1 for the assembly.
    pub fn unit_index(&self) -> i64 {
        match self.unit {
            Unit::Run(run) => run,
            Unit::Assembly => -1,
        }
    }
}

/// A unit of work a worker has claimed, with what it needs to run it.
#[derive(Clone, Debug)]
pub struct ClaimedWork {
    pub claim: Claim,
    pub config_json: String,
    pub trial_ids: Vec<i64>,
    /// The run's stored row with its saved GA state (for a run claim).
    pub run: Option<GaRunRecord>,
    /// How many times the study was retried after a storage failure (backoffs, not units).
    pub retries: i64,
}

impl ClaimedWork {
    /// How many times the unit has been claimed, this claim included (> 1 after a restart).
    pub fn claims(&self) -> i64 {
        self.claim.token
    }
}

/// The result of a fenced write.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fenced {
    /// Written (and committed).
    Written,
    /// The claim is gone (expired and taken, the run already done, or the study finished or
    /// deleted): nothing written.
    LeaseLost,
}

/// What a heartbeat learned.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Heartbeat {
    Renewed { cancel_requested: bool },
    LeaseLost,
}

/// How a study ended, as a worker records it (completion needs the assembly claim; any
/// claim of the study may fail it).
#[derive(Clone, Debug)]
pub enum JobEnd {
    /// The StudyResult JSON and the parameter rows for cross-study queries.
    Completed {
        result_json: String,
        parameter_sets: Vec<ParameterRow>,
    },
    Failed {
        error: String,
    },
}

/// How a study's storage failures are retried (the job runner's policy, applied by the
/// store in the transaction that gives the failed unit back).
#[derive(Clone, Copy, Debug)]
pub struct RetryPolicy {
    /// Retries (backoffs) before the study fails.
    pub max_retries: i64,
    /// The backoff before retry `retries + 1`.
    pub delay: fn(i64) -> std::time::Duration,
}

/// What giving a unit back after a storage failure did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Retried {
    /// The study's retry `retry` begins: none of its units is claimable before `until_ms`.
    Scheduled { retry: i64, until_ms: i64 },
    /// The study was already in backoff (the same failure, seen by another of its units):
    /// the unit is claimable with the others at `until_ms`, and no retry is counted.
    Joined { until_ms: i64 },
    /// The study has had all its retries: nothing written, the claim still held (its
    /// worker fails the study).
    Exhausted { retries: i64 },
    /// The claim is gone: nothing written.
    LeaseLost,
}

/// The PostgreSQL channel a study's changes are announced on (payload: the study id), so
/// that an API process streams the progress of runs other processes compute.
pub const CHANGES_CHANNEL: &str = "kftune_studies";

/// A tuned parameter set of a completed study.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ParameterRow {
    pub study_id: i64,
    pub run_index: i64,
    pub trial_id: i64,
    pub trial_name: String,
    pub filter: String,
    pub calibration: String,
    pub start_point: i64,
    pub training_rmse_deg: f64,
    /// The trial's segments, in the order of the per-segment parameters.
    pub segments: Vec<String>,
    /// The `ParameterSet` of the study result (filter, calibration, start,
    /// training_rmse_deg, values, at_bounds, stop, generations, evaluations).
    #[schema(value_type = Object)]
    pub parameter_set: Value,
}

/// Filters of `GET /api/parameters` (all optional).
#[derive(Clone, Debug, Default)]
pub struct ParameterQuery {
    pub filter: Option<String>,
    pub calibration: Option<String>,
    pub trial_id: Option<i64>,
    pub study_id: Option<i64>,
    /// Only rows whose trial has this segment.
    pub segment: Option<String>,
}

/// One GA run's state after one of its generations, saved under the run's claim.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GenerationSave {
    pub claim: Claim,
    pub generation: i64,
    pub ga_state_json: String,
}

/// A page of a list: at most `limit` items, from the `offset`-th (0-based), in the list's
/// order (each list's order is total — by unique keys — so consecutive pages cover it once).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Page {
    pub limit: usize,
    pub offset: usize,
}

impl Page {
    /// The whole list.
    pub const ALL: Page = Page { limit: usize::MAX, offset: 0 };

    /// `LIMIT`, as SQL takes it (a limit beyond `i64::MAX` is no limit).
    fn sql_limit(self) -> i64 {
        i64::try_from(self.limit).unwrap_or(i64::MAX)
    }

    /// `OFFSET`, as SQL takes it.
    fn sql_offset(self) -> i64 {
        i64::try_from(self.offset).unwrap_or(i64::MAX)
    }
}

/// One page of a list and the length of the whole list.
#[derive(Debug)]
pub struct Paged<T> {
    pub items: Vec<T>,
    pub total: usize,
}

/// A page from the rows of one statement that selected the page (`LIMIT`/`OFFSET`) and, in
/// the column `total`, the length of the whole list (a scalar `COUNT(*)` subquery, so the
/// two agree). An empty page has no row to carry the total: `count_apart` counts it then.
async fn paged<R, T>(
    rows: Vec<R>,
    record: impl Fn(&R) -> StoreResult<T>,
    count_apart: impl std::future::Future<Output = Result<i64, sqlx::Error>>,
) -> StoreResult<Paged<T>>
where
    R: sqlx::Row,
    for<'a> &'a str: sqlx::ColumnIndex<R>,
    for<'r> i64: sqlx::Decode<'r, R::Database> + sqlx::Type<R::Database>,
{
    let total = match rows.first() {
        Some(row) => row.try_get::<i64, _>("total")?,
        None => count_apart.await?,
    };
    let items = rows.iter().map(record).collect::<StoreResult<Vec<T>>>()?;
    let total = usize::try_from(total).map_err(|_| StoreError::Corrupt(format!("a list of {total} items")))?;
    Ok(Paged { items, total })
}

/// The page of parameter rows of either backend: `page_sql` selects the page (the filters
/// bound as parameters 1 to 5 — filter, calibration, trial, study, segment — then limit and
/// offset, with the match count as `total`), `count_sql` counts the matches (filters only)
/// for an empty page.
async fn matching_parameters<DB>(
    pool: &sqlx::Pool<DB>,
    page_sql: &str,
    count_sql: &str,
    query: &ParameterQuery,
    page: Page,
) -> StoreResult<Paged<ParameterRow>>
where
    DB: sqlx::Database,
    for<'q> DB::Arguments<'q>: sqlx::IntoArguments<'q, DB>,
    for<'c> &'c sqlx::Pool<DB>: sqlx::Executor<'c, Database = DB>,
    for<'q> Option<String>: sqlx::Encode<'q, DB> + sqlx::Type<DB>,
    for<'q> Option<i64>: sqlx::Encode<'q, DB> + sqlx::Type<DB>,
    for<'q> i64: sqlx::Encode<'q, DB> + sqlx::Type<DB>,
    for<'r> i64: sqlx::Decode<'r, DB>,
    for<'r> f64: sqlx::Decode<'r, DB> + sqlx::Type<DB>,
    for<'r> String: sqlx::Decode<'r, DB> + sqlx::Type<DB>,
    for<'a> &'a str: sqlx::ColumnIndex<DB::Row>,
    usize: sqlx::ColumnIndex<DB::Row>,
{
    let bound = |sql| {
        sqlx::query::<DB>(sql)
            .bind(query.filter.clone())
            .bind(query.calibration.clone())
            .bind(query.trial_id)
            .bind(query.study_id)
            .bind(query.segment.clone())
    };
    let rows = bound(page_sql).bind(page.sql_limit()).bind(page.sql_offset()).fetch_all(pool).await?;
    let count = async { sqlx::Row::try_get::<i64, _>(&bound(count_sql).fetch_one(pool).await?, 0) };
    paged(rows, self::rows::parameter_row, count).await
}

/// The service's storage.
#[async_trait::async_trait]
pub trait Store: Send + Sync + 'static {
    /// Apply pending migrations.
    async fn migrate(&self) -> StoreResult<()>;
    /// Whether the database answers (for `/healthz`).
    async fn ping(&self) -> StoreResult<()>;
    /// Whether the database can be written: one small committed write (for `/healthz`).
    async fn probe_write(&self) -> StoreResult<()>;

    async fn insert_trial(&self, trial: NewTrial) -> StoreResult<TrialRecord>;
    /// Insert `trial` unless the marker `once_key` is already set, and set it, in one
    /// transaction (so the bundled trial is loaded once per database, even if two processes
    /// start together, and not again after a user deleted it).
    async fn insert_trial_once(&self, once_key: &str, trial: NewTrial) -> StoreResult<Option<TrialRecord>>;
    /// Page `page` of the trials, oldest (lowest id) first, and how many there are.
    async fn list_trials(&self, page: Page) -> StoreResult<Paged<TrialRecord>>;
    async fn get_trial(&self, id: i64) -> StoreResult<Option<TrialRecord>>;
    /// The stored `Trial` JSON.
    async fn trial_data(&self, id: i64) -> StoreResult<Option<String>>;
    async fn delete_trial(&self, id: i64) -> StoreResult<DeleteTrialOutcome>;

    /// Insert a queued study, its GA runs and its job, in one transaction that also checks
    /// that every trial still exists.
    async fn create_study(&self, study: NewStudy) -> StoreResult<CreateStudyOutcome>;
    /// Page `page` of the studies, oldest (lowest id) first, and how many there are.
    async fn list_studies(&self, page: Page) -> StoreResult<Paged<StudyRecord>>;
    async fn get_study(&self, id: i64) -> StoreResult<Option<StudyRecord>>;
    /// Replace a study's name and notes; the updated record, or None when there is no such study.
    async fn set_study_text(&self, id: i64, text: &StudyText, now_ms: i64) -> StoreResult<Option<StudyRecord>>;
    /// The StudyResult JSON of a completed study.
    async fn study_result(&self, id: i64) -> StoreResult<Option<String>>;
    /// GA runs of a study; `with_documents` also loads the saved state and result.
    async fn ga_runs(&self, study_id: i64, with_documents: bool) -> StoreResult<Vec<GaRunRecord>>;
    async fn request_cancel(&self, id: i64, now_ms: i64) -> StoreResult<CancelOutcome>;
    /// Delete a study with its GA runs, job, parameter rows and result, in one transaction;
    /// whether it existed. A worker still running it loses its lease with the job row, so
    /// its fenced writes change nothing after this.
    async fn delete_study(&self, id: i64) -> StoreResult<bool>;

    /// Claim, for `lease_ms`, one unit of work whose lease is free or expired: an assembly
    /// of a study whose runs are all done (oldest study first), else a GA run, fairly — of
    /// the study with the fewest runs in flight, then the oldest study, then its lowest run.
    /// Also settles cancelled studies whose workers have all stopped ([`Store::settle_cancelled`]).
    async fn claim_work(&self, worker: &str, now_ms: i64, lease_ms: i64) -> StoreResult<Option<ClaimedWork>>;
    /// Take back, with new tokens and leases, every claim `worker` holds (a restarted worker's
    /// claims from before it died: at once, not after their leases). A worker id must be
    /// used by one process at a time.
    async fn take_back(&self, worker: &str, now_ms: i64, lease_ms: i64) -> StoreResult<Vec<ClaimedWork>>;
    /// Renew a claim's lease; whether a cancel was asked for.
    async fn heartbeat(&self, claim: &Claim, now_ms: i64, lease_ms: i64) -> StoreResult<Heartbeat>;
    /// A GA run starts or resumes (`resumed_from` = the generation of its saved state).
    async fn start_run(&self, claim: &Claim, resumed_from: Option<i64>, now_ms: i64) -> StoreResult<Fenced>;
    /// Save a run's GA state after a generation (durable when this returns).
    async fn save_generation(
        &self,
        claim: &Claim,
        generation: i64,
        ga_state_json: &str,
        now_ms: i64,
    ) -> StoreResult<Fenced> {
        let save = GenerationSave { claim: claim.clone(), generation, ga_state_json: ga_state_json.to_string() };
        Ok(self.save_generations(std::slice::from_ref(&save), now_ms).await?[0])
    }
    /// Save the GA states of several runs (of any studies) in one durable commit (group
    /// commit: one disk flush for every run that finished a generation meanwhile). Each save
    /// is fenced by its own claim; the results are in the order of `saves`.
    async fn save_generations(&self, saves: &[GenerationSave], now_ms: i64) -> StoreResult<Vec<Fenced>>;
    /// Record a run's result (status `done`) and free its claim.
    async fn finish_run(&self, claim: &Claim, result_json: &str, now_ms: i64) -> StoreResult<Fenced>;
    /// End a study: record the outcome, remove it from the queue. `Completed` needs the
    /// assembly claim.
    async fn end_job(&self, claim: &Claim, end: JobEnd, now_ms: i64) -> StoreResult<Fenced>;
    /// Give a claim back (graceful shutdown, a cancel): claimable at once. A study none of
    /// whose units is claimed any more is `queued` again — or `cancelled`, if that was asked.
    async fn release(&self, claim: &Claim, now_ms: i64) -> StoreResult<()>;
    /// Give a claim back after a storage failure, by `policy` ([`Retried`]): the study's first
    /// unit back starts its backoff (its retry count one higher; none of its units claimable
    /// until the backoff ends), units back during the backoff join it uncounted, and a study
    /// out of retries is left to its worker to fail.
    async fn retry(&self, claim: &Claim, now_ms: i64, policy: &RetryPolicy) -> StoreResult<Retried>;
    /// Mark `cancelled` every study whose cancel was asked for and none of whose units is
    /// claimed any more (its workers stopped or died); their ids.
    async fn settle_cancelled(&self, now_ms: i64) -> StoreResult<Vec<i64>>;
    /// Ids of studies changed by any process, as they change (PostgreSQL's LISTEN/NOTIFY);
    /// `None` where the backend has no such feed (SQLite: readers poll).
    async fn watch_changes(&self) -> StoreResult<Option<tokio::sync::mpsc::UnboundedReceiver<i64>>> {
        Ok(None)
    }

    /// Page `page` of the parameter rows `query` matches, by study then GA run, and how many match.
    async fn parameters(&self, query: &ParameterQuery, page: Page) -> StoreResult<Paged<ParameterRow>>;
}
