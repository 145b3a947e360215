//! Live study events for SSE subscribers: one tokio broadcast channel per process.
//!
//! The job runner publishes a [`StudyEvent`] after every persisted generation, finished GA
//! run and state change. Subscribers that fall behind skip events (a later event carries
//! the full progress, so nothing is lost but intermediate counts); the SSE handler also
//! polls the database, so it sees studies run by another process too.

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
