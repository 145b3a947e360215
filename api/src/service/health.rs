//! Health: whether the database answers and can be written.

use crate::server::AppState;

/// `Ok` when the database answers and a small write commits; otherwise what failed, in
/// words for clients (the database's own error text is logged, not returned).
pub(crate) async fn database(state: &AppState) -> Result<(), String> {
    if let Err(e) = state.store.ping().await {
        tracing::error!(error = %e, "health: the database does not answer");
        return Err("cannot read".into());
    }
    if let Err(e) = state.store.probe_write().await {
        tracing::error!(error = %e, "health: the database cannot be written");
        return Err("cannot write".into());
    }
    Ok(())
}
