//! The SQL of the work queue, one text for both backends: `$n` placeholders, which sqlx
//! binds by number on SQLite as on PostgreSQL. The PostgreSQL backend appends its row-lock
//! clauses (`FOR UPDATE … SKIP LOCKED`, `FOR SHARE`); SQLite needs none, its writers being
//! serialised by `BEGIN IMMEDIATE`.
//!
//! The units of work are a study's GA runs (`run_leases`, one row per run) and its final
//! assembly (the study's `jobs` row, claimable once every run is done). A lease is free when
//! it has no owner and `lease_expires_at` has passed (0, or the end of a retry delay), and in
//! flight while its owner's lease has not expired. Every claim adds one to the unit's
//! `claims`, its fencing token.

/// The claim's run is still its: owner, token, unexpired lease, and the study still queued
/// (`$1` study, `$2` run, `$3` worker, `$4` token, `$5` now).
pub(crate) const FENCE_RUN: &str = "SELECT l.claims FROM run_leases l JOIN jobs j ON j.study_id = l.study_id \
     WHERE l.study_id = $1 AND l.run_index = $2 AND l.lease_owner = $3 AND l.claims = $4 AND l.lease_expires_at > $5";

/// The claim's assembly is still its (`$1` study, `$2` worker, `$3` token, `$4` now).
pub(crate) const FENCE_ASSEMBLY: &str =
    "SELECT claims FROM jobs WHERE study_id = $1 AND lease_owner = $2 AND claims = $3 AND lease_expires_at > $4";

/// The oldest study whose runs are all done, whose assembly is free and which is not in a
/// storage failure's backoff (`$1` now).
pub(crate) const ASSEMBLY_CANDIDATE: &str = "SELECT j.study_id FROM jobs j JOIN studies s ON s.id = j.study_id \
     WHERE s.cancel_requested = 0 AND j.lease_expires_at <= $1 AND j.retry_at <= $1 \
       AND NOT EXISTS (SELECT 1 FROM ga_runs g WHERE g.study_id = j.study_id AND g.status <> 'done') \
     ORDER BY j.enqueued_at, j.study_id LIMIT 1";

/// The next free GA run, fairly: of the study with the fewest runs in flight, then the
/// oldest study, then its lowest run, of a study not in a storage failure's backoff (`$1` now).
pub(crate) const RUN_CANDIDATE: &str = "SELECT l.study_id, l.run_index FROM run_leases l \
     JOIN ga_runs g ON g.study_id = l.study_id AND g.run_index = l.run_index \
     JOIN jobs j ON j.study_id = l.study_id \
     JOIN studies s ON s.id = l.study_id \
     WHERE g.status <> 'done' AND s.cancel_requested = 0 AND l.lease_expires_at <= $1 AND j.retry_at <= $1 \
     ORDER BY (SELECT count(*) FROM run_leases f \
               WHERE f.study_id = l.study_id AND f.lease_owner IS NOT NULL AND f.lease_expires_at > $1), \
              j.enqueued_at, l.study_id, l.run_index \
     LIMIT 1";

/// `$1` worker, `$2` lease end, `$3` now, `$4` study: the new token and the retry count.
pub(crate) const CLAIM_ASSEMBLY: &str = "UPDATE jobs SET lease_owner = $1, lease_expires_at = $2, heartbeat_at = $3, \
     claims = claims + 1 WHERE study_id = $4 RETURNING claims, retries";

/// `$1` worker, `$2` lease end, `$3` now, `$4` study, `$5` run: the new token.
pub(crate) const CLAIM_RUN: &str = "UPDATE run_leases SET lease_owner = $1, lease_expires_at = $2, heartbeat_at = $3, \
     claims = claims + 1 WHERE study_id = $4 AND run_index = $5 RETURNING claims";

/// Every assembly `$1` holds, renewed to `$2` with new tokens (`$3` now).
pub(crate) const TAKE_BACK_ASSEMBLIES: &str = "UPDATE jobs SET lease_expires_at = $2, heartbeat_at = $3, \
     claims = claims + 1 WHERE lease_owner = $1 RETURNING study_id, claims";

/// Every unfinished run of a queued study `$1` holds, renewed to `$2` with new tokens.
pub(crate) const TAKE_BACK_RUNS: &str = "UPDATE run_leases SET lease_expires_at = $2, heartbeat_at = $3, \
     claims = claims + 1 WHERE lease_owner = $1 \
       AND EXISTS (SELECT 1 FROM jobs j WHERE j.study_id = run_leases.study_id) \
       AND EXISTS (SELECT 1 FROM ga_runs g WHERE g.study_id = run_leases.study_id \
                   AND g.run_index = run_leases.run_index AND g.status <> 'done') \
     RETURNING study_id, run_index, claims";

/// A claimed study's configuration and retry count (`$1` study).
pub(crate) const CLAIMED_STUDY: &str =
    "SELECT s.config, j.retries FROM studies s JOIN jobs j ON j.study_id = s.id WHERE s.id = $1";

pub(crate) const TRIAL_IDS: &str = "SELECT trial_id FROM study_trials WHERE study_id = $1 ORDER BY position";

/// The columns of a [`super::GaRunRecord`].
pub(crate) const RUN_COLUMNS: &str = "run_index, trial_index, filter, calibration, start_point, status, generation, \
     attempts, resumed_from, updated_at";

/// `$1` now, `$2` study.
pub(crate) const MARK_RUNNING: &str = "UPDATE studies SET state = 'running', updated_at = $1, \
     started_at = coalesce(started_at, $1) WHERE id = $2 AND state = 'queued'";

/// `$1` lease end, `$2` now, `$3` study, `$4` run.
pub(crate) const RENEW_RUN: &str =
    "UPDATE run_leases SET lease_expires_at = $1, heartbeat_at = $2 WHERE study_id = $3 AND run_index = $4";

/// `$1` lease end, `$2` now, `$3` study.
pub(crate) const RENEW_ASSEMBLY: &str = "UPDATE jobs SET lease_expires_at = $1, heartbeat_at = $2 WHERE study_id = $3";

pub(crate) const CANCEL_FLAG: &str = "SELECT cancel_requested FROM studies WHERE id = $1";

/// `$1` resumed from, `$2` now, `$3` study, `$4` run.
pub(crate) const START_RUN: &str = "UPDATE ga_runs SET attempts = attempts + 1, resumed_from = $1, updated_at = $2 \
     WHERE study_id = $3 AND run_index = $4 AND status <> 'done'";

/// `$1` generation, `$2` state, `$3` now, `$4` study, `$5` run.
pub(crate) const SAVE_GENERATION: &str = "UPDATE ga_runs SET status = 'running', generation = $1, ga_state = $2, \
     updated_at = $3 WHERE study_id = $4 AND run_index = $5 AND status <> 'done'";

/// `$1` result, `$2` now, `$3` study, `$4` run; the run, unless it was done already. The
/// final GA state is inside the result, so the separate copy goes.
pub(crate) const FINISH_RUN: &str = "UPDATE ga_runs SET status = 'done', result = $1, ga_state = NULL, \
     updated_at = $2 WHERE study_id = $3 AND run_index = $4 AND status <> 'done' RETURNING run_index";

/// Free a run's lease, claimable from `$1` (`$2` study, `$3` run).
pub(crate) const FREE_RUN: &str =
    "UPDATE run_leases SET lease_owner = NULL, lease_expires_at = $1 WHERE study_id = $2 AND run_index = $3";

/// Free an assembly's lease, claimable from `$1` (`$2` study).
pub(crate) const FREE_ASSEMBLY: &str = "UPDATE jobs SET lease_owner = NULL, lease_expires_at = $1 WHERE study_id = $2";

/// A study's storage-failure retries and the end of its backoff (`$1` study).
pub(crate) const RETRY_STATE: &str = "SELECT retries, retry_at FROM jobs WHERE study_id = $1";

/// Start a study's backoff: `$1` retries, `$2` its end, `$3` study.
pub(crate) const SET_BACKOFF: &str = "UPDATE jobs SET retries = $1, retry_at = $2 WHERE study_id = $3";

/// How many units of study `$1` are in flight at `$2`.
pub(crate) const IN_FLIGHT: &str = "SELECT (SELECT count(*) FROM run_leases l WHERE l.study_id = $1 \
         AND l.lease_owner IS NOT NULL AND l.lease_expires_at > $2) \
     + (SELECT count(*) FROM jobs j WHERE j.study_id = $1 AND j.lease_owner IS NOT NULL AND j.lease_expires_at > $2)";

/// Studies whose cancel was asked for and none of whose units is in flight at `$1`.
pub(crate) const CANCELLED_IDLE: &str = "SELECT j.study_id FROM jobs j JOIN studies s ON s.id = j.study_id \
     WHERE s.cancel_requested = 1 AND NOT (j.lease_owner IS NOT NULL AND j.lease_expires_at > $1) \
       AND NOT EXISTS (SELECT 1 FROM run_leases l WHERE l.study_id = j.study_id \
                       AND l.lease_owner IS NOT NULL AND l.lease_expires_at > $1) \
     ORDER BY j.study_id";

/// `$1` now, `$2` study.
pub(crate) const SET_CANCELLED: &str =
    "UPDATE studies SET state = 'cancelled', updated_at = $1, finished_at = $1 WHERE id = $2";

/// `$1` now, `$2` study.
pub(crate) const SET_QUEUED: &str =
    "UPDATE studies SET state = 'queued', updated_at = $1 WHERE id = $2 AND state = 'running'";

/// `$1` result, `$2` now, `$3` study.
pub(crate) const SET_COMPLETED: &str =
    "UPDATE studies SET state = 'completed', result = $1, updated_at = $2, finished_at = $2 WHERE id = $3";

/// `$1` error, `$2` now, `$3` study.
pub(crate) const SET_FAILED: &str =
    "UPDATE studies SET state = 'failed', error = $1, updated_at = $2, finished_at = $2 WHERE id = $3";

pub(crate) const INSERT_PARAMETER_SET: &str = "INSERT INTO parameter_sets (study_id, run_index, trial_id, trial_name, \
     filter, calibration, start_point, training_rmse_deg, segments, parameter_set) \
     VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10)";

pub(crate) const DEQUEUE: &str = "DELETE FROM jobs WHERE study_id = $1";

/// `$1` study, `$2` run.
pub(crate) const INSERT_RUN_LEASE: &str = "INSERT INTO run_leases (study_id, run_index) VALUES ($1, $2)";
