//! Studies as durable jobs.
//!
//! A [`JobRunner`] (one per process) claims a queued study — or one whose lease expired
//! because its worker died — from the `jobs` table, renews the lease by heartbeat, and runs
//! the study's unfinished GA runs on a dedicated rayon pool (never on the async runtime).
//!
//! Durability: after every generation of every GA run, the observer writes the whole
//! `GaState` and the study's progress in one transaction and *waits for the commit* before
//! the GA computes the next generation, so a crash loses at most the generation in flight.
//! A finished run's result is written the same way and is never recomputed. When a worker
//! claims a study again (restart, or another worker after the lease expired), runs that are
//! done are read back, runs with a saved state resume from it (the GA resumes exactly), and
//! runs never started start fresh from their seed-derived stream — so the study finishes
//! with exactly the numbers of an uninterrupted run. When every run is done the study is
//! assembled (validation, Table 1, statistics) and stored with its result.
//!
//! Storage failures (a full disk, an I/O error) are taken to be transient: the worker gives
//! the job back, to be claimed again after a backoff ([`retry_delay`]), and resumes from
//! the last saved generation; after [`MAX_STORAGE_RETRIES`] retries in a row the study
//! fails. A problem with the study itself (its stored documents, its set-up) fails it at once.
//!
//! Stopping: a user's cancel, a lost lease and a shutdown all set the GA's `Cancellation`,
//! which stops each run at the end of the generation in flight (whose state is saved).
//! Then a cancelled study is marked `cancelled`; on shutdown the lease is released so the
//! next start picks the study up at once; a worker that lost its lease writes nothing more
//! (every job-side write is fenced by the lease).

use std::collections::HashMap;
use std::panic::AssertUnwindSafe;
use std::sync::atomic::{AtomicU8, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use optimizer::ga::{Cancellation, Control, GaState};
use optimizer::study::{GaRunResult, GaRunSpec, Study, StudyConfig, StudyResult};
use optimizer::trial::Trial;
use rayon::prelude::*;
use tokio::sync::{Notify, watch};

use crate::events::{EventHub, StudyEvent};
use crate::now_ms;
use crate::store::{
    ClaimedJob, Fenced, GenerationSave, Heartbeat, JobEnd, ParameterRow, Progress, RunStatus, Store, StoreError,
    StudyState,
};

/// Timing of leases and polling.
#[derive(Clone, Copy, Debug)]
pub struct JobTiming {
    /// How long a claim lasts without a heartbeat (30 s by default). A study whose worker
    /// died is picked up by another worker (or the restarted one) after this.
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

/// Why the GA runs of a job were told to stop.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
enum StopCause {
    None = 0,
    UserCancel = 1,
    Shutdown = 2,
    LeaseLost = 3,
    Failure = 4,
}

/// The stop switch of one job: the GA's cancellation token plus the first cause.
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

/// How computing a job ended.
enum Computed {
    /// The StudyResult as JSON, and the parameter rows.
    Result(String, Vec<ParameterRow>),
    Stopped,
    Failed(JobError),
}

/// Why a job could not be computed.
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

/// How one GA run ended.
enum RunOutcome {
    Done(Box<GaRunResult>),
    Stopped,
    Failed(JobError),
}

/// How often a job is given back after a storage failure before its study fails.
pub const MAX_STORAGE_RETRIES: i64 = 5;

/// The wait before retry `retries + 1` of a job: 2 s, doubling, at most 60 s.
pub fn retry_delay(retries: i64) -> Duration {
    Duration::from_secs(2u64.saturating_mul(1 << retries.clamp(0, 5)).min(60))
}

/// GA threads per worker thread asked for. A GA thread waits for its generation's commit
/// (a disk flush, 1–4 ms here) before it computes the next, so with only one thread per core
/// the cores would idle through every flush; with several, other runs compute meanwhile and
/// their saves share the next flush (see [`GenerationWriter`]). Results do not depend on it.
pub const GA_THREADS_PER_WORKER: usize = 4;

/// Numbers the runners of this process, for their default ids.
static RUNNER_SEQ: AtomicU64 = AtomicU64::new(0);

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
    /// Stop switches of the jobs this process runs, for an immediate in-process cancel.
    running: Mutex<HashMap<i64, RunControl>>,
}

impl JobRunner {
    /// A runner whose GA runs use a pool of `threads` threads.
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
        })
    }

    /// Run under a stable identity (`kftune worker --worker-id`): a restarted worker then
    /// takes back at once the study it held when it died. One process per id at a time.
    pub fn with_worker_id(mut self, id: impl Into<String>) -> Self {
        self.worker_id = id.into();
        self
    }

    pub fn worker_id(&self) -> &str {
        &self.worker_id
    }

    /// The worker threads asked for (`--workers`).
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// A study was queued: look for work now rather than at the next poll.
    pub fn wake(&self) {
        self.wake.notify_one();
    }

    /// Stop a study this process is running at the end of its generation in flight.
    /// Returns whether this process runs it (otherwise its worker learns at its heartbeat).
    pub fn cancel_local(&self, study_id: i64) -> bool {
        let running = self.running.lock().expect("the running-jobs lock is never poisoned");
        match running.get(&study_id) {
            Some(control) => {
                control.stop(StopCause::UserCancel);
                true
            }
            None => false,
        }
    }

    /// Claim and run jobs until `shutdown` turns true.
    pub async fn run(self: Arc<Self>, mut shutdown: watch::Receiver<bool>) {
        tracing::info!(worker = %self.worker_id, threads = self.threads(), "job runner started");
        loop {
            if *shutdown.borrow() {
                break;
            }
            match self.store.claim_job(&self.worker_id, now_ms(), self.timing.lease.as_millis() as i64).await {
                Ok(Some(job)) => self.run_job(job, shutdown.clone()).await,
                Ok(None) => {
                    tokio::select! {
                        _ = self.wake.notified() => {}
                        _ = tokio::time::sleep(self.timing.poll) => {}
                        changed = shutdown.changed() => {
                            if changed.is_err() {
                                break; // the service is gone
                            }
                        }
                    }
                }
                Err(e) => {
                    tracing::error!(error = %e, "claiming a job failed");
                    tokio::time::sleep(self.timing.poll).await;
                }
            }
        }
        tracing::info!(worker = %self.worker_id, "job runner stopped");
    }

    async fn publish(&self, study_id: i64, error: Option<String>) {
        match self.store.get_study(study_id).await {
            Ok(Some(s)) => self.events.publish(StudyEvent { study_id, state: s.state, progress: s.progress, error }),
            Ok(None) => {}
            Err(e) => tracing::warn!(study_id, error = %e, "reading a study for its event failed"),
        }
    }

    async fn run_job(self: &Arc<Self>, job: ClaimedJob, mut shutdown: watch::Receiver<bool>) {
        let study_id = job.study_id;
        tracing::info!(study_id, claims = job.claims, "study claimed");
        let control = RunControl::new();
        // A shutdown that began before the heartbeat task below could see it change.
        if *shutdown.borrow() {
            control.stop(StopCause::Shutdown);
        }
        self.running.lock().expect("the running-jobs lock is never poisoned").insert(study_id, control.clone());
        // A cancel asked for while no worker held the lease (its worker had died).
        if let Ok(Some(s)) = self.store.get_study(study_id).await
            && s.cancel_requested
        {
            control.stop(StopCause::UserCancel);
        }
        self.publish(study_id, None).await;

        // The heartbeat renews the lease and relays cancel requests made through any process.
        let heartbeat = {
            let runner = Arc::clone(self);
            let control = control.clone();
            tokio::spawn(async move {
                let lease_ms = runner.timing.lease.as_millis() as i64;
                let mut tick = tokio::time::interval(runner.timing.heartbeat);
                tick.tick().await;
                let mut shutting_down = false;
                loop {
                    tokio::select! {
                        _ = tick.tick() => {}
                        // A dropped sender counts as a shutdown too. The lease is still renewed
                        // until the runs have stopped and the job is released.
                        changed = shutdown.changed(), if !shutting_down => {
                            if changed.is_err() || *shutdown.borrow() {
                                shutting_down = true;
                                control.stop(StopCause::Shutdown);
                            }
                            continue;
                        }
                    }
                    match runner.store.heartbeat(&runner.worker_id, study_id, now_ms(), lease_ms).await {
                        Ok(Heartbeat::Renewed { cancel_requested: true }) => control.stop(StopCause::UserCancel),
                        Ok(Heartbeat::Renewed { cancel_requested: false }) => {}
                        Ok(Heartbeat::LeaseLost) => {
                            tracing::warn!(study_id, "lease lost; stopping");
                            control.stop(StopCause::LeaseLost);
                            break;
                        }
                        Err(e) => tracing::warn!(study_id, error = %e, "heartbeat failed"),
                    }
                }
            })
        };

        let computed = self.compute(&job, &control).await;
        heartbeat.abort();
        self.running.lock().expect("the running-jobs lock is never poisoned").remove(&study_id);

        let now = now_ms();
        let worker = self.worker_id.as_str();
        let recorded = match computed {
            Computed::Result(result_json, parameter_sets) => {
                self.store.end_job(worker, study_id, JobEnd::Completed { result_json, parameter_sets }, now).await
            }
            Computed::Failed(JobError::Study(error)) => {
                tracing::error!(study_id, %error, "study failed");
                self.store.end_job(worker, study_id, JobEnd::Failed { error }, now).await
            }
            Computed::Failed(JobError::Storage(error)) if job.retries < MAX_STORAGE_RETRIES => {
                let delay = retry_delay(job.retries);
                tracing::warn!(study_id, %error, retry = job.retries + 1, delay_s = delay.as_secs(), "storage failed; the study will be retried");
                self.store.retry_job(worker, study_id, now, delay.as_millis() as i64).await
            }
            Computed::Failed(JobError::Storage(error)) => {
                let error = format!("{error} (storage failed {} times in a row)", job.retries + 1);
                tracing::error!(study_id, %error, "study failed");
                self.store.end_job(worker, study_id, JobEnd::Failed { error }, now).await
            }
            Computed::Stopped => match control.cause() {
                StopCause::UserCancel => self.store.end_job(worker, study_id, JobEnd::Cancelled, now).await,
                StopCause::Shutdown => self.store.release_job(worker, study_id, now).await.map(|()| Fenced::Written),
                // Another worker owns the study now; Failure was recorded as Failed above.
                StopCause::LeaseLost | StopCause::Failure | StopCause::None => Ok(Fenced::LeaseLost),
            },
        };
        match recorded {
            Ok(Fenced::Written) => {}
            Ok(Fenced::LeaseLost) => tracing::warn!(study_id, "the study's lease was lost; its new owner finishes it"),
            Err(e) => tracing::error!(study_id, error = %e, "recording the study's end failed"),
        }
        let error = self.store.get_study(study_id).await.ok().flatten().and_then(|s| s.error);
        self.publish(study_id, error).await;
        tracing::info!(study_id, "study left the worker");
    }

    /// Build the study, run its unfinished GA runs, and assemble the result.
    async fn compute(&self, job: &ClaimedJob, control: &RunControl) -> Computed {
        let steps = async {
            let study = self.set_up(job).await?;
            let (done, todo, progress) = self.saved_runs(job.study_id, &study).await?;
            match self.run_unfinished(job.study_id, &study, todo, progress, control).await? {
                Some(finished) => self.assemble(study, done.into_iter().chain(finished).collect(), job).await,
                None => Ok(Computed::Stopped),
            }
        };
        steps.await.unwrap_or_else(Computed::Failed)
    }

    /// The study of `job`: its stored configuration and trials, set up (inputs prepared) on
    /// the GA pool.
    async fn set_up(&self, job: &ClaimedJob) -> Result<Arc<Study>, JobError> {
        let config: StudyConfig = serde_json::from_str(&job.config_json)
            .map_err(|e| format!("the stored configuration does not parse: {e}"))?;
        let mut trials = Vec::new();
        for &id in &job.trial_ids {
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

    /// The stored GA runs of the study, checked against its plan: the results of the runs
    /// that are done, the runs still to do (with the state to resume from, if saved), and
    /// the progress so far.
    async fn saved_runs(&self, study_id: i64, study: &Study) -> Result<SavedRuns, JobError> {
        let stored = self
            .store
            .ga_runs(study_id, true)
            .await
            .map_err(|e| JobError::Storage(format!("reading the GA runs: {e}")))?;
        let plan = study.ga_runs();
        let matches = stored.len() == plan.len()
            && stored.iter().zip(plan).all(|(r, spec)| {
                r.run_index == spec.index as i64
                    && r.trial_index == spec.trial as i64
                    && r.filter == spec.filter.name()
                    && r.calibration == spec.calibration
                    && r.start_point == spec.start as i64
            });
        if !matches {
            return Err(JobError::Study("the stored GA runs do not match the study's plan".into()));
        }
        let progress = Arc::new(ProgressTracker {
            generations_per_run: study.config.ga.generations as i64,
            runs: Mutex::new(stored.iter().map(|r| (r.generation.unwrap_or(0), r.status == RunStatus::Done)).collect()),
        });
        let mut done: Vec<GaRunResult> = Vec::new();
        let mut todo: Vec<(GaRunSpec, Option<GaState>)> = Vec::new();
        for (record, spec) in stored.into_iter().zip(plan) {
            match (record.status, record.result, record.ga_state) {
                (RunStatus::Done, Some(result), _) => done.push(
                    serde_json::from_str(&result)
                        .map_err(|e| format!("stored result of GA run {}: {e}", spec.index))?,
                ),
                (RunStatus::Done, None, _) => {
                    return Err(format!("GA run {} is done but has no result", spec.index).into());
                }
                (_, _, Some(state)) => todo.push((
                    spec.clone(),
                    Some(
                        serde_json::from_str(&state)
                            .map_err(|e| format!("stored GA state of run {}: {e}", spec.index))?,
                    ),
                )),
                (_, _, None) => todo.push((spec.clone(), None)),
            }
        }
        if !todo.is_empty() {
            tracing::info!(study_id, done = done.len(), to_run = todo.len(), "running GA runs");
        }
        Ok((done, todo, progress))
    }

    /// Run (or resume) `todo` on the GA pool, each saving its state after every generation.
    /// Their results, or None when they were told to stop.
    async fn run_unfinished(
        &self,
        study_id: i64,
        study: &Arc<Study>,
        todo: Vec<(GaRunSpec, Option<GaState>)>,
        progress: Arc<ProgressTracker>,
        control: &RunControl,
    ) -> Result<Option<Vec<GaRunResult>>, JobError> {
        let pool = Arc::clone(&self.pool);
        let study = Arc::clone(study);
        let store = Arc::clone(&self.store);
        let events = self.events.clone();
        let worker = self.worker_id.clone();
        let run_control = control.clone();
        let handle = tokio::runtime::Handle::current();
        let writer = GenerationWriter::start(Arc::clone(&store), worker.clone(), study_id, &handle);
        let outcomes: Vec<RunOutcome> = tokio::task::spawn_blocking(move || {
            let context = RunContext {
                progress: &progress,
                study_id,
                study: &study,
                store: &store,
                events,
                worker,
                control: run_control,
                handle,
                writer,
            };
            pool.install(|| todo.into_par_iter().map(|(spec, resume)| context.run_one(&spec, resume)).collect())
        })
        .await
        .map_err(|e| format!("the GA runs panicked: {e}"))?;
        let mut finished = Vec::new();
        let mut stopped = false;
        for outcome in outcomes {
            match outcome {
                RunOutcome::Done(r) => finished.push(*r),
                RunOutcome::Stopped => stopped = true,
                RunOutcome::Failed(msg) => return Err(msg),
            }
        }
        Ok((!stopped && !control.cancel.is_cancelled()).then_some(finished))
    }

    /// Validation, Table 1, statistics and the result's serialisation (CPU work, on the GA
    /// pool), from every run's result.
    async fn assemble(
        &self,
        study: Arc<Study>,
        done: Vec<GaRunResult>,
        job: &ClaimedJob,
    ) -> Result<Computed, JobError> {
        let pool = Arc::clone(&self.pool);
        let trial_ids = job.trial_ids.clone();
        let assembled = tokio::task::spawn_blocking(move || {
            pool.install(|| {
                let result = study.assemble(done);
                let rows = parameter_rows(&study, &result, &trial_ids);
                serde_json::to_string(&result).map(|json| (json, rows))
            })
        })
        .await;
        match assembled {
            Ok(Ok((json, rows))) => Ok(Computed::Result(json, rows)),
            Ok(Err(e)) => Err(format!("serialising the result: {e}").into()),
            Err(e) => Err(format!("assembling the result panicked: {e}").into()),
        }
    }
}

/// What [`JobRunner::saved_runs`] found: results of the runs that are done, the runs to do
/// (with their saved states), and the progress.
type SavedRuns = (Vec<GaRunResult>, Vec<(GaRunSpec, Option<GaState>)>, Arc<ProgressTracker>);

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

/// The progress of the job in this process, for events: the saved generation of each GA
/// run and which are done (the database derives the same numbers from `ga_runs`).
struct ProgressTracker {
    generations_per_run: i64,
    /// Per run: (saved generation, done).
    runs: Mutex<Vec<(i64, bool)>>,
}

impl ProgressTracker {
    fn update(&self, run_index: usize, generation: i64, done: bool) -> Progress {
        let mut runs = self.runs.lock().expect("the progress lock is never poisoned");
        runs[run_index] = (generation, done);
        let per_run = self.generations_per_run;
        Progress {
            ga_runs_done: runs.iter().filter(|r| r.1).count() as i64,
            ga_runs_total: runs.len() as i64,
            generations_done: runs.iter().map(|&(g, d)| if d { per_run } else { g.min(per_run) }).sum(),
            generations_total: runs.len() as i64 * per_run,
        }
    }
}

/// What a GA run on the rayon pool needs to persist itself.
struct RunContext<'a> {
    progress: &'a ProgressTracker,
    study_id: i64,
    study: &'a Study,
    store: &'a Arc<dyn Store>,
    events: EventHub,
    worker: String,
    control: RunControl,
    handle: tokio::runtime::Handle,
    writer: GenerationWriter,
}

/// Group commit of the per-generation saves: GA threads hand their states to one writer task,
/// which commits whatever has queued up meanwhile in one transaction (one disk flush) and then
/// answers each thread. A thread still waits for its own state to be durable before it computes
/// the next generation, so a crash loses at most the generation in flight.
struct GenerationWriter {
    requests: tokio::sync::mpsc::UnboundedSender<(GenerationSave, std::sync::mpsc::SyncSender<Result<Fenced, String>>)>,
}

impl GenerationWriter {
    fn start(store: Arc<dyn Store>, worker: String, study_id: i64, handle: &tokio::runtime::Handle) -> Self {
        let (requests, mut queue) = tokio::sync::mpsc::unbounded_channel::<(
            GenerationSave,
            std::sync::mpsc::SyncSender<Result<Fenced, String>>,
        )>();
        handle.spawn(async move {
            while let Some(first) = queue.recv().await {
                let mut batch = vec![first];
                while let Ok(more) = queue.try_recv() {
                    batch.push(more);
                }
                let (saves, replies): (Vec<GenerationSave>, Vec<_>) = batch.into_iter().unzip();
                match store.save_generations(&worker, study_id, &saves, now_ms()).await {
                    Ok(fenced) => {
                        for (reply, f) in replies.into_iter().zip(fenced) {
                            let _ = reply.send(Ok(f));
                        }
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

impl RunContext<'_> {
    /// Run (or resume) one GA run, saving its state after every generation.
    fn run_one(&self, spec: &GaRunSpec, resume: Option<GaState>) -> RunOutcome {
        if self.control.cancel.is_cancelled() {
            return RunOutcome::Stopped;
        }
        let index = spec.index as i64;
        let resumed_from = resume.as_ref().map(|s| s.generation as i64);
        match self.block_on(self.store.start_run(&self.worker, self.study_id, index, resumed_from, now_ms())) {
            Ok(Fenced::Written) => {}
            Ok(Fenced::LeaseLost) => {
                self.control.stop(StopCause::LeaseLost);
                return RunOutcome::Stopped;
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
            match self.writer.save(GenerationSave { run_index: index, generation, ga_state_json: json }) {
                Ok(Fenced::Written) => {
                    last_saved = Some(generation);
                    self.progress_event(self.progress.update(spec.index, generation, false));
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
            Ok(Err(_saved_state)) => return RunOutcome::Stopped,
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
        match self.block_on(self.store.finish_run(&self.worker, self.study_id, index, &json, now_ms())) {
            Ok(Fenced::Written) => {
                self.progress_event(self.progress.update(spec.index, result.outcome_state.generation as i64, true));
                RunOutcome::Done(Box::new(result))
            }
            Ok(Fenced::LeaseLost) => {
                self.control.stop(StopCause::LeaseLost);
                RunOutcome::Stopped
            }
            Err(e) => self.fail(JobError::Storage(format!("saving the result of GA run {index}: {e}"))),
        }
    }

    fn fail(&self, error: JobError) -> RunOutcome {
        self.control.stop(StopCause::Failure);
        RunOutcome::Failed(error)
    }

    fn progress_event(&self, progress: Progress) {
        self.events.publish(StudyEvent { study_id: self.study_id, state: StudyState::Running, progress, error: None });
    }

    /// Wait on the async store from a rayon thread (which is not a runtime thread).
    fn block_on<T>(&self, f: impl std::future::Future<Output = Result<T, StoreError>>) -> Result<T, StoreError> {
        self.handle.block_on(f)
    }
}
