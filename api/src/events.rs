//! Live study events for SSE subscribers: one tokio broadcast channel per process.
//!
//! The job runner publishes a [`StudyEvent`] after every persisted generation, finished GA
//! run and state change. Subscribers that fall behind skip events (a later event carries
//! the full progress, so nothing is lost but intermediate counts). Runs other processes
//! compute reach this channel through [`relay`] on PostgreSQL (LISTEN/NOTIFY); on SQLite the
//! SSE handler's own polling of the database sees them.

use serde::{Deserialize, Serialize};
use tokio::sync::broadcast;

use crate::store::{Progress, StudyState};

/// Events kept for slow subscribers before they start skipping.
const CAPACITY: usize = 1024;

/// What happened to a study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct StudyEvent {
    pub study_id: i64,
    pub state: StudyState,
    pub progress: Progress,
    /// The failure message, for `failed`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// Where an event is in its study's progress: generations done, GA runs done, stage
/// (queued 0, running 1, finished 2). It only grows along a stream.
pub type Sequence = (i64, i64, u8);

impl StudyEvent {
    pub fn sequence(&self) -> Sequence {
        let stage = match self.state {
            StudyState::Queued => 0,
            StudyState::Running => 1,
            _ => 2,
        };
        (self.progress.generations_done, self.progress.ga_runs_done, stage)
    }

    /// The event's SSE id, `GENERATIONS-RUNS-STAGE` (its [`Sequence`]): a client that
    /// reconnects with it as `Last-Event-ID` is sent only what is newer.
    pub fn id(&self) -> String {
        let (g, r, s) = self.sequence();
        format!("{g}-{r}-{s}")
    }

    /// The sequence an id names, if it is one: two runs of 1–18 digits and a stage 0–2,
    /// joined by `-` (the OpenAPI document declares the same pattern).
    pub fn parse_id(id: &str) -> Option<Sequence> {
        let count = |part: &str| -> Option<i64> {
            let digits = (1..=18).contains(&part.len()) && part.bytes().all(|b| b.is_ascii_digit());
            digits.then(|| part.parse().ok()).flatten()
        };
        let mut parts = id.split('-');
        let g = count(parts.next()?)?;
        let r = count(parts.next()?)?;
        let s = match parts.next()? {
            "0" => 0,
            "1" => 1,
            "2" => 2,
            _ => return None,
        };
        parts.next().is_none().then_some((g, r, s))
    }
}

/// The process-wide event hub.
#[derive(Clone)]
pub struct EventHub {
    sender: broadcast::Sender<StudyEvent>,
}

impl Default for EventHub {
    fn default() -> Self {
        Self { sender: broadcast::channel(CAPACITY).0 }
    }
}

impl EventHub {
    pub fn publish(&self, event: StudyEvent) {
        // No subscribers is not an error: nobody is watching.
        let _ = self.sender.send(event);
    }

    pub fn subscribe(&self) -> broadcast::Receiver<StudyEvent> {
        self.sender.subscribe()
    }
}

/// How long changes announced by other processes are gathered before each changed study is
/// read once and published (a busy study announces every generation of every run).
const RELAY_BATCH: std::time::Duration = std::time::Duration::from_millis(100);

/// Publish, in this process, the changes other processes announce (`changes`: study ids from
/// the store's feed, PostgreSQL's LISTEN/NOTIFY), so that this process's SSE streams show
/// runs computed elsewhere as they happen. Ends when the feed or `shutdown` does.
pub(crate) async fn relay(
    store: std::sync::Arc<dyn crate::store::Store>,
    events: EventHub,
    mut changes: tokio::sync::mpsc::UnboundedReceiver<i64>,
    mut shutdown: tokio::sync::watch::Receiver<bool>,
) {
    loop {
        let first = tokio::select! {
            id = changes.recv() => match id {
                Some(id) => id,
                None => return,
            },
            _ = shutdown.changed() => return,
        };
        tokio::time::sleep(RELAY_BATCH).await;
        let mut ids = vec![first];
        while let Ok(id) = changes.try_recv() {
            if !ids.contains(&id) {
                ids.push(id);
            }
        }
        for id in ids {
            crate::jobs::publish_study(store.as_ref(), &events, id, None).await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::StudyEvent;

    #[test]
    fn an_event_id_is_parsed_back_and_nothing_else_is() {
        for (g, r, s) in [(0, 0, 0), (3, 1, 2), (999_999_999_999_999_999, 42, 1)] {
            assert_eq!(StudyEvent::parse_id(&format!("{g}-{r}-{s}")), Some((g, r, s)));
        }
        for text in
            ["", "null", "1-2", "1-2-3", "1-2-1-4", "+1-2-1", "1--2-1", " 1-2-1", "1234567890123456789-0-0", "a-b-c"]
        {
            assert_eq!(StudyEvent::parse_id(text), None, "{text:?}");
        }
    }
}
