//! Studies: plan and queue a study (checked against its trials with the worker's own
//! checks), list, status, GA-run states, cancel, and the stream of its progress events.

use std::time::Duration;

use futures::Stream;
use optimizer::ga::GenerationRecord;
use optimizer::study::{Study, StudyConfig};
use serde::{Deserialize, Serialize};
use tokio::sync::broadcast::error::RecvError;

use crate::error::ApiError;
use crate::events::StudyEvent;
use crate::server::AppState;
use crate::store::{CancelOutcome, CreateStudyOutcome, GaRunRecord, NewGaRun, NewStudy, StudyRecord, StudyText};

fn config_problems(problems: Vec<optimizer::study::ConfigProblem>) -> ApiError {
    ApiError::invalid_study(problems.into_iter().map(|p| (p.field, p.message)))
}

/// The longest study name and notes, in characters.
const MAX_NAME_CHARS: usize = 200;
const MAX_NOTES_CHARS: usize = 10_000;

/// A change of a study's name and notes as asked: `None` keeps a field, an empty (or
/// blank) string clears it.
#[derive(Clone, Debug, Default)]
pub(crate) struct StudyTextChange {
    pub name: Option<String>,
    pub notes: Option<String>,
}

impl StudyTextChange {
    /// `current` with this change applied, or the problems (field, message) of the new text.
    fn applied_to(self, current: StudyText) -> Result<StudyText, ApiError> {
        let mut problems = Vec::new();
        let mut field = |name: &str, value: Option<String>, old: Option<String>, max: usize, one_line: bool| {
            let Some(value) = value else { return old };
            let value = value.trim();
            if value.chars().count() > max {
                problems.push((name.to_string(), format!("at most {max} characters, found {}", value.chars().count())));
            } else if value.chars().any(|c| c.is_control() && !(c == '\n' || c == '\t') || one_line && c == '\n') {
                let what = if one_line { "line breaks or control characters" } else { "control characters" };
                problems.push((name.to_string(), format!("must not contain {what}")));
            }
            (!value.is_empty()).then(|| value.to_string())
        };
        let name = field("name", self.name, current.name, MAX_NAME_CHARS, true);
        let notes = field("notes", self.notes, current.notes, MAX_NOTES_CHARS, false);
        if problems.is_empty() { Ok(StudyText { name, notes }) } else { Err(ApiError::invalid_study(problems)) }
    }
}

/// Check `config` against the trials `trial_ids`, plan its GA runs and queue it with its
/// name and notes.
pub(crate) async fn create(
    state: &AppState,
    trial_ids: Vec<i64>,
    config: StudyConfig,
    text: StudyTextChange,
) -> Result<StudyRecord, ApiError> {
    if trial_ids.is_empty() {
        return Err(ApiError::invalid_study([("trials".to_string(), "expected at least one trial id".to_string())]));
    }
    let text = text.applied_to(StudyText::default())?;
    let problems = config.check();
    if !problems.is_empty() {
        return Err(config_problems(problems));
    }
    let trials = super::trials::load(state, &trial_ids).await?;
    // Setting the study up checks it against the trials (calibrations, protocol length,
    // joints for the Markovian filter) — the same checks the worker's set-up makes.
    let planned = tokio::task::spawn_blocking(move || {
        Study::new(trials, config).map(|study| {
            let runs: Vec<NewGaRun> = study
                .ga_runs()
                .iter()
                .map(|r| NewGaRun {
                    run_index: r.index as i64,
                    trial_index: r.trial as i64,
                    filter: r.filter.name().to_string(),
                    calibration: r.calibration.clone(),
                    start_point: r.start as i64,
                })
                .collect();
            (study.config, runs)
        })
    })
    .await
    .map_err(|e| ApiError::Internal(format!("planning the study panicked: {e}")))?;
    let (config, runs) = planned.map_err(|optimizer::study::StudyError::Config(p)| config_problems(p))?;
    let config_json =
        serde_json::to_string(&config).map_err(|e| ApiError::Internal(format!("serialising the config: {e}")))?;
    let new = NewStudy { config_json, text, trial_ids, runs, generations_per_run: config.ga.generations as i64 };
    let study = match state.store.create_study(new).await? {
        CreateStudyOutcome::Created(s) => *s,
        CreateStudyOutcome::UnknownTrial { position, id } => {
            return Err(ApiError::invalid_study([(format!("trials[{position}]"), format!("no trial with id {id}"))]));
        }
    };
    state.jobs.wake();
    tracing::info!(study_id = study.id, runs = study.progress.ga_runs_total, "study queued");
    Ok(study)
}

/// Page `page` of the list, oldest first.
pub(crate) async fn list(state: &AppState, page: super::Page) -> Result<super::Paged<StudyRecord>, ApiError> {
    Ok(state.store.list_studies(page).await?)
}

pub(crate) async fn get(state: &AppState, id: i64) -> Result<StudyRecord, ApiError> {
    state.store.get_study(id).await?.ok_or_else(|| ApiError::NotFound(format!("no study {id}")))
}

/// Change the name or notes of study `id`.
pub(crate) async fn update_text(state: &AppState, id: i64, change: StudyTextChange) -> Result<StudyRecord, ApiError> {
    let study = get(state, id).await?;
    let text = change.applied_to(StudyText { name: study.name, notes: study.notes })?;
    state
        .store
        .set_study_text(id, &text, crate::now_ms())
        .await?
        .ok_or_else(|| ApiError::NotFound(format!("no study {id}")))
}

/// A GA run's state and, when asked for, its costs so far.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct RunProgress {
    #[serde(flatten)]
    pub run: GaRunRecord,
    /// The best training cost (degrees) so far; absent for a run not started, or not asked for.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub best_cost: Option<f64>,
    /// Best and mean cost per generation so far (asked for with `?history=true`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub history: Option<Vec<GenerationRecord>>,
}

/// The costs a saved GA state holds (the rest of it — population, random state — is skipped).
#[derive(Deserialize)]
struct SavedCosts {
    best_cost: Option<f64>,
    #[serde(default)]
    history: Vec<GenerationRecord>,
}

/// A finished run's result: its final state's costs.
#[derive(Deserialize)]
struct FinishedCosts {
    outcome_state: SavedCosts,
}

fn costs_of(run: &GaRunRecord) -> Result<Option<SavedCosts>, serde_json::Error> {
    if let Some(result) = &run.result {
        return serde_json::from_str::<FinishedCosts>(result).map(|f| Some(f.outcome_state));
    }
    run.ga_state.as_deref().map(serde_json::from_str::<SavedCosts>).transpose()
}

/// The state of each GA run of study `id`; with `history`, also its costs so far.
pub(crate) async fn runs(state: &AppState, id: i64, history: bool) -> Result<Vec<RunProgress>, ApiError> {
    let study = get(state, id).await?;
    let runs = state.store.ga_runs(study.id, history).await?;
    if !history {
        return Ok(runs.into_iter().map(|run| RunProgress { run, best_cost: None, history: None }).collect());
    }
    tokio::task::spawn_blocking(move || {
        runs.into_iter()
            .map(|run| {
                let costs = costs_of(&run).map_err(|e| {
                    ApiError::Internal(format!("the saved state of GA run {} does not parse: {e}", run.run_index))
                })?;
                let (best_cost, history) = match costs {
                    Some(c) => (c.best_cost, Some(c.history)),
                    None => (None, Some(Vec::new())),
                };
                Ok(RunProgress { run, best_cost, history })
            })
            .collect()
    })
    .await
    .map_err(|e| ApiError::Internal(format!("reading GA runs panicked: {e}")))?
}

/// How a cancel went.
pub(crate) enum Cancelled {
    /// It was queued and is cancelled now.
    Now(StudyRecord),
    /// It is running and stops at the end of the generation in flight.
    Requested(StudyRecord),
}

/// Ask study `id` to stop (409 when it has already finished).
pub(crate) async fn cancel(state: &AppState, id: i64) -> Result<Cancelled, ApiError> {
    match state.store.request_cancel(id, crate::now_ms()).await? {
        CancelOutcome::NotFound => Err(ApiError::NotFound(format!("no study {id}"))),
        CancelOutcome::Cancelled(s) => {
            state.events.publish(event_of(&s));
            Ok(Cancelled::Now(s))
        }
        CancelOutcome::Requested(s) => {
            state.jobs.cancel_local(id);
            Ok(Cancelled::Requested(s))
        }
        CancelOutcome::AlreadyFinished(s) => {
            Err(ApiError::Conflict(format!("study {id} is already {}", s.state.as_str())))
        }
    }
}

/// Delete study `id` with everything it computed. A running study is told to stop first
/// (in this process at once; a worker elsewhere learns at its next heartbeat), and its
/// worker can write nothing after the deletion (every job-side write is fenced by the job
/// row this removes). Its trials stay; they can be deleted once no study uses them.
pub(crate) async fn delete(state: &AppState, id: i64) -> Result<(), ApiError> {
    state.jobs.cancel_local(id);
    if state.store.delete_study(id).await? {
        state.results.forget(id);
        tracing::info!(study_id = id, "study deleted");
        Ok(())
    } else {
        Err(ApiError::NotFound(format!("no study {id}")))
    }
}

fn event_of(study: &StudyRecord) -> StudyEvent {
    StudyEvent { study_id: study.id, state: study.state, progress: study.progress, error: study.error.clone() }
}

/// How often the event stream also reads the database (studies run by another process,
/// events skipped by a slow subscriber).
const EVENT_POLL: Duration = Duration::from_millis(500);

struct EventStream {
    state: AppState,
    study_id: i64,
    receiver: tokio::sync::broadcast::Receiver<StudyEvent>,
    shutdown: tokio::sync::watch::Receiver<bool>,
    poll: tokio::time::Interval,
    last: Option<StudyEvent>,
    finished: bool,
}

impl EventStream {
    /// The next event to send, or None when the stream ends.
    async fn next(&mut self) -> Option<StudyEvent> {
        loop {
            if self.finished || *self.shutdown.borrow() {
                return None;
            }
            let candidate = tokio::select! {
                received = self.receiver.recv() => match received {
                    Ok(e) if e.study_id == self.study_id => Some(e),
                    Ok(_) | Err(RecvError::Lagged(_)) => None,
                    Err(RecvError::Closed) => return None,
                },
                _ = self.poll.tick() => match self.state.store.get_study(self.study_id).await {
                    Ok(Some(s)) => Some(event_of(&s)),
                    Ok(None) => return None,
                    Err(_) => None,
                },
                _ = self.shutdown.changed() => return None,
            };
            let Some(event) = candidate else { continue };
            if self.last.as_ref() == Some(&event) {
                continue;
            }
            // Events from the database and the channel can interleave: never go backwards (nor
            // repeat an event id).
            if let Some(last) = &self.last
                && (last.state.is_terminal() || event.sequence() <= last.sequence())
            {
                continue;
            }
            self.finished = event.state.is_terminal();
            self.last = Some(event.clone());
            return Some(event);
        }
    }
}

/// The events of study `id`: its current status first, then every change until it reaches
/// a terminal state (or the service shuts down, or the study is deleted). After `resume`
/// (the `Last-Event-ID` of a reconnecting client) only newer events are sent; `None` when
/// there is nothing newer to wait for (the client has the study's final event).
pub(crate) async fn events(
    state: &AppState,
    id: i64,
    resume: Option<crate::events::Sequence>,
) -> Result<Option<impl Stream<Item = StudyEvent> + use<>>, ApiError> {
    // Subscribe before reading the snapshot, so nothing between the two is missed.
    let receiver = state.events.subscribe();
    let study = get(state, id).await?;
    let first = event_of(&study);
    let seen = move |e: &StudyEvent| resume.is_some_and(|r| e.sequence() <= r);
    if first.state.is_terminal() && seen(&first) {
        return Ok(None);
    }
    let mut poll = tokio::time::interval(EVENT_POLL);
    poll.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let stream = EventStream {
        shutdown: state.shutdown.clone(),
        study_id: study.id,
        receiver,
        poll,
        finished: first.state.is_terminal(),
        last: Some(first.clone()),
        state: state.clone(),
    };
    let head = futures::stream::iter((!seen(&first)).then_some(first));
    let tail = futures::stream::unfold(stream, |mut s| async move {
        let event = s.next().await?;
        Some((event, s))
    });
    use futures::StreamExt;
    Ok(Some(head.chain(tail.filter(move |e| std::future::ready(!seen(e))))))
}
