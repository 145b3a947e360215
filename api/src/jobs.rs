//! Studies as durable jobs, claimed unit by unit.
//!
//! A study's units of work are its GA runs and, once every run is done, its assembly
//! (validation, Table 1, statistics). A [`JobRunner`] (one per process) keeps up to
//! [`JobRunner::slots`] claims at once: it claims a free unit ([`Store::claim_work`]: an
//! assembly first, else a run of the study with the fewest runs in flight, so a small study
//! submitted after a large one is not stuck behind it), renews each claim's lease by its own
//! heartbeat, and runs the GA on a dedicated rayon pool (never on the async runtime). Many
//! runners — threads, processes, machines — share the studies of one database this way.
//!
//! Durability: after every generation of a GA run, the observer hands the whole `GaState` to
//! the runner's one writer, which commits every state queued meanwhile in one transaction
//! (group commit), and *waits for the commit* before the GA computes the next generation,
//! so a crash loses at most the generation in flight. A finished run's result is written the
//! same way and is never recomputed. A run claimed again (restart, or another worker after
//! the lease expired) resumes from its saved state (the GA resumes exactly) or starts fresh
//! from its seed-derived stream — so the study finishes with exactly the numbers of an
//! uninterrupted run, whichever workers ran which runs. The assembly is a pure function of
//! the runs' results, so an assembly interrupted and claimed again gives the same result;
//! its completion is fenced and removes the study from the queue, so it is recorded once.
//!
//! Storage failures (a full disk, an I/O error) are taken to be transient: the worker gives
//! the unit back and the study backs off ([`retry_delay`]): none of its units is claimed
//! until the backoff ends, and then each resumes from its last saved generation. One failure
//! usually hits every unit of the study in flight at once, so the units given back during a
//! backoff join it rather than count retries of their own; after [`MAX_STORAGE_RETRIES`]
//! backoffs the study fails. A problem with the study itself (its stored documents, its set-up) fails it
//! at once.
//!
//! Stopping: a user's cancel, a lost lease and a shutdown all set the claim's
//! `Cancellation`, which stops its GA at the end of the generation in flight (whose state is
//! saved). Then the claim is given back: the study is `cancelled` once none of its units is
//! in flight any more (the store settles it), `queued` after a shutdown; a worker that lost
//! its lease writes nothing more (every job-side write is fenced by its claim's token).

use std::collections::HashMap;
use std::panic::AssertUnwindSafe;
use std::sync::atomic::{AtomicU8, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use optimizer::ga::{Cancellation, Control, GaState};
use optimizer::study::{GaRunResult, GaRunSpec, Study, StudyConfig, StudyResult};
use optimizer::trial::Trial;
use tokio::sync::{Notify, OnceCell, Semaphore, watch};

use crate::events::{EventHub, StudyEvent};
use crate::now_ms;
use crate::store::{
    Claim, ClaimedWork, Fenced, GaRunRecord, GenerationSave, Heartbeat, JobEnd, ParameterRow, Retried, RetryPolicy,
    RunStatus, Store, StoreError, Unit,
};

/// Timing of leases and polling.
#[derive(Clone, Copy, Debug)]
pub struct JobTiming {
    /// How long a claim lasts without a heartbeat (30 s by default). A unit whose worker
    /// died is picked up by another worker after this (by the restarted one at once).
    pub lease: Duration,
    /// How often a worker renews its lease (a third of the lease by default).
    pub heartbeat: Duration,
    /// How often an idle worker looks for work (it is also woken when a study is created).
    pub poll: Duration,
}

impl JobTiming {
    pub fn with_lease(lease: Duration) -> Self {
        Self { lease, heartbeat: lease / 3, poll: Duration::from_millis(500).min(lease / 2) }
    }
}

impl Default for JobTiming {
    fn default() -> Self {
        Self::with_lease(Duration::from_secs(30))
    }
}

/// Why the work on a claim was told to stop.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
enum StopCause {
    None = 0,
    UserCancel = 1,
    Shutdown = 2,
    LeaseLost = 3,
    Failure = 4,
}

/// The stop switch of one claim: the GA's cancellation token plus the first cause.
#[derive(Clone)]
struct RunControl {
    cancel: Cancellation,
    cause: Arc<AtomicU8>,
}

impl RunControl {
    fn new() -> Self {
        Self { cancel: Cancellation::new(), cause: Arc::new(AtomicU8::new(StopCause::None as u8)) }
    }

    /// Stop the runs; the first cause given is the one that counts.
    fn stop(&self, cause: StopCause) {
        let _ = self.cause.compare_exchange(StopCause::None as u8, cause as u8, Ordering::SeqCst, Ordering::SeqCst);
        self.cancel.cancel();
    }

    fn cause(&self) -> StopCause {
        match self.cause.load(Ordering::SeqCst) {
            1 => StopCause::UserCancel,
            2 => StopCause::Shutdown,
            3 => StopCause::LeaseLost,
            4 => StopCause::Failure,
            _ => StopCause::None,
        }
    }
}

/// How working on a claim ended.
enum Computed {
    /// The GA run's result is stored (or another worker's claim has it now).
    RunDone,
    /// The StudyResult as JSON, and the parameter rows.
    Assembled(String, Vec<ParameterRow>),
    Stopped,
    Failed(JobError),
}

/// Why a unit of work could not be done.
#[derive(Debug)]
enum JobError {
    /// The study itself cannot be run (its stored documents, its set-up, a panic): it fails.
    Study(String),
    /// Storage failed (a full disk, an I/O error): likely transient, so the job is retried.
    Storage(String),
}

impl From<String> for JobError {
    fn from(message: String) -> Self {
        JobError::Study(message)
    }
}

/// How often a study is retried after a storage failure before it fails. A retry is one
/// backoff of the whole study, however many of its units the failure hit.
pub const MAX_STORAGE_RETRIES: i64 = 5;

/// The retry policy of storage failures, applied by the store ([`Store::retry`]).
pub const STORAGE_RETRY: RetryPolicy = RetryPolicy { max_retries: MAX_STORAGE_RETRIES, delay: retry_delay };

/// The wait before retry `retries + 1`: 2 s, doubling, at most 60 s.
pub fn retry_delay(retries: i64) -> Duration {
    Duration::from_secs(2u64.saturating_mul(1 << retries.clamp(0, 5)).min(60))
}

/// GA threads per worker thread asked for, and claims held at once per worker thread. A GA
/// thread waits for its generation's commit (a disk flush, 1–4 ms here) before it computes
/// the next, so with only one thread per core the cores would idle through every flush;
/// with several, other runs compute meanwhile and their saves share the next flush (see
/// [`GenerationWriter`]). Results do not depend on it.
pub const GA_THREADS_PER_WORKER: usize = 4;

/// Numbers the runners of this process, for their default ids.
static RUNNER_SEQ: AtomicU64 = AtomicU64::new(0);

/// Set-up studies kept beyond those in use (preparing a study's inputs costs a little).
const SPARE_STUDIES: usize = 4;

/// The worker of one process.
pub struct JobRunner {
    store: Arc<dyn Store>,
    events: EventHub,
    pool: Arc<rayon::ThreadPool>,
    /// The worker threads asked for (the pool has [`GA_THREADS_PER_WORKER`] times as many).
    threads: usize,
    worker_id: String,
    timing: JobTiming,
    wake: Notify,
    /// Stop switches of the claims this process works on, by (study, unit index), for an
    /// immediate in-process cancel.
    running: Mutex<HashMap<(i64, i64), RunControl>>,
    /// Studies set up (inputs prepared), shared by the claims of one study.
    studies: Mutex<HashMap<i64, Arc<OnceCell<Arc<Study>>>>>,
}

impl JobRunner {
    /// A runner whose GA runs use a pool of `threads` × [`GA_THREADS_PER_WORKER`] threads.
    pub fn new(store: Arc<dyn Store>, events: EventHub, threads: usize, timing: JobTiming) -> std::io::Result<Self> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads.max(1) * GA_THREADS_PER_WORKER)
            .thread_name(|i| format!("kftune-ga-{i}"))
            .build()
            .map_err(std::io::Error::other)?;
        Ok(Self {
            store,
            events,
            pool: Arc::new(pool),
            threads: threads.max(1),
            // Unique per runner, also for two runners one process starts in the same
            // millisecond: a runner takes back claims held under its own id at once.
            worker_id: format!(
                "worker-{}-{}-{}",
                std::process::id(),
                now_ms(),
                RUNNER_SEQ.fetch_add(1, Ordering::Relaxed)
            ),
            timing,
            wake: Notify::new(),
            running: Mutex::new(HashMap::new()),
            studies: Mutex::new(HashMap::new()),
        })
    }

    /// Run under a stable identity (`kftune worker --worker-id`): a restarted worker then
    /// takes back at once the claims it held when it died. One process per id at a time.
    pub fn with_worker_id(mut self, id: impl Into<String>) -> Self {
        self.worker_id = id.into();
        self
    }

    pub fn worker_id(&self) -> &str {
        &self.worker_id
    }

    /// The worker threads asked for (`--workers`, `--threads`).
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// How many claims this runner works on at once (as many as its pool has threads).
    pub fn slots(&self) -> usize {
        self.threads * GA_THREADS_PER_WORKER
    }

    /// Work was queued or freed: look for it now rather than at the next poll.
    pub fn wake(&self) {
        self.wake.notify_one();
    }

    /// Stop the work on a study this process does at the end of its generations in flight.
    /// Returns whether this process works on it (otherwise its workers learn at their
    /// heartbeats).
    pub fn cancel_local(&self, study_id: i64) -> bool {
        let running = self.running.lock().expect("the running-claims lock is never poisoned");
        let mut found = false;
        for ((study, _), control) in running.iter() {
            if *study == study_id {
                control.stop(StopCause::UserCancel);
                found = true;
            }
        }
        found
    }

    /// Claim and work until `shutdown` turns true; then wait for the claims in flight to
    /// stop and be given back.
    pub async fn run(self: Arc<Self>, mut shutdown: watch::Receiver<bool>) {
        tracing::info!(worker = %self.worker_id, threads = self.threads(), slots = self.slots(), "job runner started");
        let writer = Arc::new(GenerationWriter::start(Arc::clone(&self.store), self.events.clone()));
        let slots = Arc::new(Semaphore::new(self.slots()));
        let mut tasks = tokio::task::JoinSet::new();
        let lease_ms = self.timing.lease.as_millis() as i64;
        // What this worker held when it died (a stable --worker-id): taken back at once.
        match self.store.take_back(&self.worker_id, now_ms(), lease_ms).await {
            Ok(works) => {
                for work in works {
                    match Arc::clone(&slots).try_acquire_owned() {
                        Ok(permit) => {
                            tracing::info!(study_id = work.claim.study_id, unit = ?work.claim.unit, "claim taken back");
                            let runner = Arc::clone(&self);
                            tasks.spawn(runner.work_on(work, shutdown.clone(), Arc::clone(&writer), permit));
                        }
                        Err(_) => {
                            if let Err(e) = self.store.release(&work.claim, now_ms()).await {
                                tracing::warn!(error = %e, "giving back a claim failed");
                            }
                        }
                    }
                }
            }
            Err(e) => tracing::error!(error = %e, "taking back this worker's claims failed"),
        }
        loop {
            if *shutdown.borrow() {
                break;
            }
            let permit = tokio::select! {
                permit = Arc::clone(&slots).acquire_owned() => permit.expect("the slots are never closed"),
                changed = shutdown.changed() => {
                    if changed.is_err() {
                        break; // the service is gone
                    }
                    continue;
                }
            };
            while tasks.try_join_next().is_some() {}
            match self.store.claim_work(&self.worker_id, now_ms(), lease_ms).await {
                Ok(Some(work)) => {
                    let runner = Arc::clone(&self);
                    tasks.spawn(runner.work_on(work, shutdown.clone(), Arc::clone(&writer), permit));
                }
                Ok(None) => {
                    drop(permit);
                    tokio::select! {
                        _ = self.wake.notified() => {}
                        _ = tokio::time::sleep(self.timing.poll) => {}
                        changed = shutdown.changed() => {
                            if changed.is_err() {
                                break;
                            }
                        }
                    }
                }
                Err(e) => {
                    drop(permit);
                    tracing::error!(error = %e, "claiming work failed");
                    tokio::time::sleep(self.timing.poll).await;
                }
            }
        }
        while tasks.join_next().await.is_some() {}
        tracing::info!(worker = %self.worker_id, "job runner stopped");
    }

    async fn publish(&self, study_id: i64, error: Option<String>) {
        publish_study(self.store.as_ref(), &self.events, study_id, error).await
    }

    /// Work on one claim: run its GA run or assemble its study, then record how it went.
    async fn work_on(
        self: Arc<Self>,
        work: ClaimedWork,
        mut shutdown: watch::Receiver<bool>,
        writer: Arc<GenerationWriter>,
        _slot: tokio::sync::OwnedSemaphorePermit,
    ) {
        let claim = work.claim.clone();
        let study_id = claim.study_id;
        let key = (study_id, claim.unit_index());
        tracing::info!(study_id, unit = ?claim.unit, claims = work.claims(), "claimed");
        let control = RunControl::new();
        // A shutdown that began before the heartbeat task below could see it change.
        if *shutdown.borrow() {
            control.stop(StopCause::Shutdown);
        }
        self.running.lock().expect("the running-claims lock is never poisoned").insert(key, control.clone());
        // A cancel asked for while no worker held the claim (its worker had died).
        if let Ok(Some(s)) = self.store.get_study(study_id).await
            && s.cancel_requested
        {
            control.stop(StopCause::UserCancel);
        }
        self.publish(study_id, None).await;

        // The heartbeat renews the lease and relays cancel requests made through any process.
        let heartbeat = {
            let runner = Arc::clone(&self);
            let control = control.clone();
            let claim = claim.clone();
            tokio::spawn(async move {
                let lease_ms = runner.timing.lease.as_millis() as i64;
                let mut tick = tokio::time::interval(runner.timing.heartbeat);
                tick.tick().await;
                let mut shutting_down = false;
                loop {
                    tokio::select! {
                        _ = tick.tick() => {}
                        // A dropped sender counts as a shutdown too. The lease is still renewed
                        // until the work has stopped and the claim is given back.
                        changed = shutdown.changed(), if !shutting_down => {
                            if changed.is_err() || *shutdown.borrow() {
                                shutting_down = true;
                                control.stop(StopCause::Shutdown);
                            }
                            continue;
                        }
                    }
                    match runner.store.heartbeat(&claim, now_ms(), lease_ms).await {
                        Ok(Heartbeat::Renewed { cancel_requested: true }) => control.stop(StopCause::UserCancel),
                        Ok(Heartbeat::Renewed { cancel_requested: false }) => {}
                        Ok(Heartbeat::LeaseLost) => {
                            tracing::warn!(study_id, unit = ?claim.unit, "lease lost; stopping");
                            control.stop(StopCause::LeaseLost);
                            break;
                        }
                        Err(e) => tracing::warn!(study_id, error = %e, "heartbeat failed"),
                    }
                }
            })
        };

        let computed = match claim.unit {
            Unit::Run(_) => self.compute_run(&work, &control, &writer).await,
            Unit::Assembly => self.compute_assembly(&work).await,
        }
        .unwrap_or_else(Computed::Failed);
        heartbeat.abort();
        self.running.lock().expect("the running-claims lock is never poisoned").remove(&key);

        let now = now_ms();
        let store = self.store.as_ref();
        let recorded = match computed {
            Computed::RunDone => Ok(Fenced::Written),
            Computed::Assembled(result_json, parameter_sets) => {
                let ended = store.end_job(&claim, JobEnd::Completed { result_json, parameter_sets }, now).await;
                if matches!(ended, Ok(Fenced::Written)) {
                    tracing::info!(study_id, "study assembled");
                }
                ended
            }
            Computed::Failed(JobError::Study(error)) => {
                tracing::error!(study_id, %error, "study failed");
                store.end_job(&claim, JobEnd::Failed { error }, now).await
            }
            Computed::Failed(JobError::Storage(error)) => match store.retry(&claim, now, &STORAGE_RETRY).await {
                Ok(Retried::Scheduled { retry, until_ms }) => {
                    let delay_ms = until_ms - now;
                    tracing::warn!(study_id, unit = ?claim.unit, %error, retry, delay_ms, "storage failed; the study will be retried");
                    Ok(Fenced::Written)
                }
                Ok(Retried::Joined { until_ms }) => {
                    let delay_ms = until_ms - now;
                    tracing::warn!(study_id, unit = ?claim.unit, %error, delay_ms, "storage failed; the unit waits for the study's retry");
                    Ok(Fenced::Written)
                }
                Ok(Retried::Exhausted { retries }) => {
                    let error = format!("{error} (storage failed again after {retries} retries)");
                    tracing::error!(study_id, %error, "study failed");
                    store.end_job(&claim, JobEnd::Failed { error }, now).await
                }
                Ok(Retried::LeaseLost) => Ok(Fenced::LeaseLost),
                Err(e) => Err(e),
            },
            Computed::Stopped => match control.cause() {
                // Given back; the study is settled as cancelled once nothing of it is in flight.
                StopCause::UserCancel | StopCause::Shutdown => {
                    store.release(&claim, now).await.map(|()| Fenced::Written)
                }
                // Another worker holds the unit now; Failure was recorded as Failed above.
                StopCause::LeaseLost | StopCause::Failure | StopCause::None => Ok(Fenced::LeaseLost),
            },
        };
        match recorded {
            Ok(Fenced::Written) => {}
            Ok(Fenced::LeaseLost) => {
                tracing::warn!(study_id, unit = ?claim.unit, "the claim was lost; its new owner carries on")
            }
            Err(e) => tracing::error!(study_id, error = %e, "recording the end of the work failed"),
        }
        let study = self.store.get_study(study_id).await.ok().flatten();
        if study.as_ref().is_none_or(|s| s.state.is_terminal()) {
            self.studies.lock().expect("the study cache lock is never poisoned").remove(&study_id);
        }
        self.publish(study_id, study.and_then(|s| s.error)).await;
        // The study's assembly (or another unit) may have become claimable.
        self.wake();
    }

    /// The study of `work`, set up once per process while its claims come and go.
    async fn study(&self, work: &ClaimedWork) -> Result<Arc<Study>, JobError> {
        let cell = {
            let mut cache = self.studies.lock().expect("the study cache lock is never poisoned");
            if !cache.contains_key(&work.claim.study_id) && cache.len() >= self.slots() + SPARE_STUDIES {
                // Keep the studies claims are using (their cell is shared beyond the cache).
                cache.retain(|_, cell| Arc::strong_count(cell) > 1);
            }
            Arc::clone(cache.entry(work.claim.study_id).or_default())
        };
        cell.get_or_try_init(|| self.set_up(work)).await.cloned()
    }

    /// A study: its stored configuration and trials, set up (inputs prepared) on the GA pool.
    async fn set_up(&self, work: &ClaimedWork) -> Result<Arc<Study>, JobError> {
        let config: StudyConfig = serde_json::from_str(&work.config_json)
            .map_err(|e| format!("the stored configuration does not parse: {e}"))?;
        let mut trials = Vec::new();
        for &id in &work.trial_ids {
            match self.store.trial_data(id).await {
                Ok(Some(json)) => trials.push(
                    serde_json::from_str::<Trial>(&json)
                        .map_err(|e| format!("stored trial {id} does not parse: {e}"))?,
                ),
                Ok(None) => return Err(format!("trial {id} is gone").into()),
                Err(e) => return Err(JobError::Storage(format!("reading trial {id}: {e}"))),
            }
        }
        let pool = Arc::clone(&self.pool);
        match tokio::task::spawn_blocking(move || pool.install(|| Study::new(trials, config))).await {
            Ok(Ok(s)) => Ok(Arc::new(s)),
            Ok(Err(e)) => Err(e.to_string().into()),
            Err(e) => Err(format!("preparing the study panicked: {e}").into()),
        }
    }

    /// Run (or resume) the claimed GA run on the pool, saving its state after every
    /// generation and its result at the end.
    async fn compute_run(
        &self,
        work: &ClaimedWork,
        control: &RunControl,
        writer: &Arc<GenerationWriter>,
    ) -> Result<Computed, JobError> {
        let study = self.study(work).await?;
        let Some(record) = work.run.clone() else {
            return Err("a run's claim came without its run".to_string().into());
        };
        let spec = plan_of(&study, &record)?.clone();
        if record.status == RunStatus::Done {
            return Ok(Computed::RunDone);
        }
        let resume: Option<GaState> = match &record.ga_state {
            Some(state) => {
                Some(serde_json::from_str(state).map_err(|e| format!("stored GA state of run {}: {e}", spec.index))?)
            }
            None => None,
        };
        let context = RunContext {
            claim: work.claim.clone(),
            study,
            store: Arc::clone(&self.store),
            control: control.clone(),
            handle: tokio::runtime::Handle::current(),
            writer: Arc::clone(writer),
        };
        let pool = Arc::clone(&self.pool);
        tokio::task::spawn_blocking(move || pool.install(|| context.run_one(&spec, resume)))
            .await
            .map_err(|e| format!("the GA run panicked: {e}").into())
    }

    /// Validation, Table 1, statistics and the result's serialisation (CPU work, on the GA
    /// pool), from every run's stored result.
    async fn compute_assembly(&self, work: &ClaimedWork) -> Result<Computed, JobError> {
        let study = self.study(work).await?;
        let stored = self
            .store
            .ga_runs(work.claim.study_id, true)
            .await
            .map_err(|e| JobError::Storage(format!("reading the GA runs: {e}")))?;
        if stored.len() != study.ga_runs().len() {
            return Err("the stored GA runs do not match the study's plan".to_string().into());
        }
        let mut done: Vec<GaRunResult> = Vec::with_capacity(stored.len());
        for record in &stored {
            plan_of(&study, record)?;
            match (record.status, &record.result) {
                (RunStatus::Done, Some(result)) => done.push(
                    serde_json::from_str(result)
                        .map_err(|e| format!("stored result of GA run {}: {e}", record.run_index))?,
                ),
                _ => return Err(format!("GA run {} is not done at assembly", record.run_index).into()),
            }
        }
        let pool = Arc::clone(&self.pool);
        let trial_ids = work.trial_ids.clone();
        let assembled = tokio::task::spawn_blocking(move || {
            pool.install(|| {
                let result = study.assemble(done);
                let rows = parameter_rows(&study, &result, &trial_ids);
                serde_json::to_string(&result).map(|json| (json, rows))
            })
        })
        .await;
        match assembled {
            Ok(Ok((json, rows))) => Ok(Computed::Assembled(json, rows)),
            Ok(Err(e)) => Err(format!("serialising the result: {e}").into()),
            Err(e) => Err(format!("assembling the result panicked: {e}").into()),
        }
    }
}

/// The planned GA run a stored one is, checked field by field.
fn plan_of<'s>(study: &'s Study, record: &GaRunRecord) -> Result<&'s GaRunSpec, JobError> {
    let spec = usize::try_from(record.run_index).ok().and_then(|i| study.ga_runs().get(i));
    match spec {
        Some(spec)
            if spec.index as i64 == record.run_index
                && spec.trial as i64 == record.trial_index
                && spec.filter.name() == record.filter
                && spec.calibration == record.calibration
                && spec.start as i64 == record.start_point =>
        {
            Ok(spec)
        }
        _ => Err(format!("stored GA run {} does not match the study's plan", record.run_index).into()),
    }
}

/// Publish study `study_id`'s stored state and progress to this process's subscribers.
pub(crate) async fn publish_study(store: &dyn Store, events: &EventHub, study_id: i64, error: Option<String>) {
    match store.get_study(study_id).await {
        Ok(Some(s)) => {
            events.publish(StudyEvent { study_id, state: s.state, progress: s.progress, error: error.or(s.error) })
        }
        Ok(None) => {}
        Err(e) => tracing::warn!(study_id, error = %e, "reading a study for its event failed"),
    }
}

/// The rows of `parameter_sets` for a completed study: `result.parameters` is in GA-run
/// order (assembly sorts by run index), so it lines up with `study.ga_runs()`.
fn parameter_rows(study: &Study, result: &StudyResult, trial_ids: &[i64]) -> Vec<ParameterRow> {
    study
        .ga_runs()
        .iter()
        .zip(&result.parameters)
        .map(|(spec, p)| ParameterRow {
            study_id: 0,
            run_index: spec.index as i64,
            trial_id: trial_ids[spec.trial],
            trial_name: p.trial.clone(),
            filter: p.filter.name().to_string(),
            calibration: p.calibration.clone(),
            start_point: p.start as i64,
            training_rmse_deg: p.training_rmse_deg,
            segments: study.trials[spec.trial].segments.iter().map(|s| s.name.clone()).collect(),
            parameter_set: serde_json::to_value(p).unwrap_or_default(),
        })
        .collect()
}

/// What a GA run on the rayon pool needs to persist itself.
struct RunContext {
    claim: Claim,
    study: Arc<Study>,
    store: Arc<dyn Store>,
    control: RunControl,
    handle: tokio::runtime::Handle,
    writer: Arc<GenerationWriter>,
}

/// A save handed to the writer, and where its answer goes.
type SaveRequest = (GenerationSave, std::sync::mpsc::SyncSender<Result<Fenced, String>>);

/// Group commit of the per-generation saves of every claim of the runner: GA threads hand
/// their states to one writer task, which commits whatever has queued up meanwhile in one
/// transaction (one disk flush) and then answers each thread. A thread still waits for its
/// own state to be durable before it computes the next generation, so a crash loses at most
/// the generation in flight. After each commit the studies saved are published as events.
struct GenerationWriter {
    requests: tokio::sync::mpsc::UnboundedSender<SaveRequest>,
}

impl GenerationWriter {
    fn start(store: Arc<dyn Store>, events: EventHub) -> Self {
        let (requests, mut queue) = tokio::sync::mpsc::unbounded_channel::<SaveRequest>();
        tokio::spawn(async move {
            while let Some(first) = queue.recv().await {
                let mut batch = vec![first];
                while let Ok(more) = queue.try_recv() {
                    batch.push(more);
                }
                let (saves, replies): (Vec<GenerationSave>, Vec<_>) = batch.into_iter().unzip();
                match store.save_generations(&saves, now_ms()).await {
                    Ok(fenced) => {
                        let mut saved: Vec<i64> = Vec::new();
                        for ((reply, f), save) in replies.into_iter().zip(fenced).zip(&saves) {
                            if f == Fenced::Written && !saved.contains(&save.claim.study_id) {
                                saved.push(save.claim.study_id);
                            }
                            let _ = reply.send(Ok(f));
                        }
                        let (store, events) = (Arc::clone(&store), events.clone());
                        tokio::spawn(async move {
                            for id in saved {
                                publish_study(store.as_ref(), &events, id, None).await;
                            }
                        });
                    }
                    Err(e) => {
                        for reply in replies {
                            let _ = reply.send(Err(e.to_string()));
                        }
                    }
                }
            }
        });
        Self { requests }
    }

    /// Save one state and wait until it is durable (called from a GA thread, not the runtime).
    fn save(&self, save: GenerationSave) -> Result<Fenced, String> {
        let (reply, answer) = std::sync::mpsc::sync_channel(1);
        self.requests.send((save, reply)).map_err(|_| "the generation writer has stopped".to_string())?;
        answer.recv().map_err(|_| "the generation writer has stopped".to_string())?
    }
}

impl RunContext {
    /// Run (or resume) the claim's GA run, saving its state after every generation.
    fn run_one(&self, spec: &GaRunSpec, resume: Option<GaState>) -> Computed {
        if self.control.cancel.is_cancelled() {
            return Computed::Stopped;
        }
        let (study_id, index) = (self.claim.study_id, spec.index as i64);
        let resumed_from = resume.as_ref().map(|s| s.generation as i64);
        match self.block_on(self.store.start_run(&self.claim, resumed_from, now_ms())) {
            Ok(Fenced::Written) => {}
            Ok(Fenced::LeaseLost) => {
                self.control.stop(StopCause::LeaseLost);
                return Computed::Stopped;
            }
            Err(e) => return self.fail(JobError::Storage(format!("recording the start of GA run {index}: {e}"))),
        }
        let mut last_saved = resumed_from;
        let mut failure: Option<JobError> = None;
        let mut observer = |state: &GaState| {
            let generation = state.generation as i64;
            // The resumed state is already stored.
            if last_saved.is_some_and(|saved| saved >= generation) {
                return Control::Continue;
            }
            let json = match serde_json::to_string(state) {
                Ok(j) => j,
                Err(e) => {
                    failure = Some(format!("serialising the GA state of run {index}: {e}").into());
                    return Control::Stop;
                }
            };
            match self.writer.save(GenerationSave { claim: self.claim.clone(), generation, ga_state_json: json }) {
                Ok(Fenced::Written) => {
                    last_saved = Some(generation);
                    Control::Continue
                }
                Ok(Fenced::LeaseLost) => {
                    self.control.stop(StopCause::LeaseLost);
                    Control::Stop
                }
                Err(e) => {
                    failure = Some(JobError::Storage(format!("saving the GA state of run {index}: {e}")));
                    Control::Stop
                }
            }
        };
        let ran = std::panic::catch_unwind(AssertUnwindSafe(|| {
            self.study.run_ga(spec, resume, &mut observer, &self.control.cancel)
        }));
        if let Some(msg) = failure {
            return self.fail(msg);
        }
        let result = match ran {
            Ok(Ok(result)) => result,
            Ok(Err(_saved_state)) => return Computed::Stopped,
            Err(panic) => {
                let msg = panic
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_else(|| "unknown panic".into());
                return self.fail(format!("GA run {index} panicked: {msg}").into());
            }
        };
        let json = match serde_json::to_string(&result) {
            Ok(j) => j,
            Err(e) => return self.fail(format!("serialising the result of GA run {index}: {e}").into()),
        };
        match self.block_on(self.store.finish_run(&self.claim, &json, now_ms())) {
            Ok(Fenced::Written) => {
                // Tests count these lines: no run may be completed twice. Logged once the result
                // is committed: a worker killed between computing and committing loses only
                // that run in flight, which another worker then computes again.
                tracing::info!(study_id, run_index = index, worker = %self.claim.worker, "GA run computed");
                Computed::RunDone
            }
            Ok(Fenced::LeaseLost) => {
                self.control.stop(StopCause::LeaseLost);
                Computed::Stopped
            }
            Err(e) => self.fail(JobError::Storage(format!("saving the result of GA run {index}: {e}"))),
        }
    }

    fn fail(&self, error: JobError) -> Computed {
        self.control.stop(StopCause::Failure);
        Computed::Failed(error)
    }

    /// Wait on the async store from a rayon thread (which is not a runtime thread).
    fn block_on<T>(&self, f: impl std::future::Future<Output = Result<T, StoreError>>) -> Result<T, StoreError> {
        self.handle.block_on(f)
    }
}
