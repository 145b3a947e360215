//! The storage contract, run on both backends: SQLite (in memory) and PostgreSQL (a fresh
//! database per test, dropped after; skipped with a message when no server is reachable,
//! unless `KFTUNE_REQUIRE_POSTGRES=1`). The queue, leases and their fencing, cancellation,
//! trial deletion. Times are given explicitly, so nothing here waits or depends on the clock.

mod common;

use std::sync::Arc;

use api::store::*;
use common::install_write_faults;
use common::postgres::PgTestDb;

#[derive(Clone, Copy, Debug)]
enum Backend {
    Sqlite,
    Postgres,
}

/// A fresh, migrated store; for PostgreSQL it holds the test database, dropped with it.
struct Fresh {
    store: Arc<dyn Store>,
    _db: Option<PgTestDb>,
}

impl std::ops::Deref for Fresh {
    type Target = dyn Store;
    fn deref(&self) -> &dyn Store {
        self.store.as_ref()
    }
}

/// `None` when the PostgreSQL server is not reachable (and not required).
async fn fresh(backend: Backend, test: &str) -> Option<Fresh> {
    let (store, db) = match backend {
        Backend::Sqlite => (connect("sqlite::memory:", SyncMode::Full).await.unwrap(), None),
        Backend::Postgres => {
            let db = PgTestDb::create(test).await?;
            let store = connect(&db.url, SyncMode::Full).await.unwrap();
            (store, Some(db))
        }
    };
    store.migrate().await.unwrap();
    Some(Fresh { store, _db: db })
}

/// Each contract check as one test per backend: `name::sqlite` and `name::postgres`.
macro_rules! on_both_backends {
    ($($name:ident),* $(,)?) => {$(
        mod $name {
            #[tokio::test]
            async fn sqlite() {
                super::$name(super::Backend::Sqlite).await
            }
            #[tokio::test]
            async fn postgres() {
                super::$name(super::Backend::Postgres).await
            }
        }
    )*};
}

on_both_backends!(
    leases_fence_every_job_write,
    a_released_job_is_claimable_at_once,
    cancel_and_delete,
    the_bundled_marker_inserts_once,
    a_group_commit_saves_every_run_of_the_batch_or_none_after_a_lost_lease,
    a_retried_job_is_claimable_after_its_delay_with_its_count,
    deleting_a_study_removes_its_runs_and_job_and_frees_its_trial,
    two_claims_at_once_take_different_jobs,
    json_documents_come_back_byte_for_byte,
    a_restarted_worker_takes_back_its_own_claim_at_once,
    a_study_keeps_its_name_and_notes,
);

async fn store_with_study(backend: Backend, runs: i64) -> Option<(Fresh, i64, i64)> {
    let store = fresh(backend, "store contract").await?;
    let trial = store
        .insert_trial(NewTrial {
            name: "t".into(),
            source: "upload".into(),
            summary: serde_json::json!({"segments": ["thigh"]}),
            trial_json: "{}".into(),
        })
        .await
        .unwrap();
    let id = add_study(&*store, trial.id, runs).await;
    Some((store, trial.id, id))
}

async fn add_study(store: &dyn Store, trial: i64, runs: i64) -> i64 {
    let runs = (0..runs)
        .map(|i| NewGaRun {
            run_index: i,
            trial_index: 0,
            filter: "local".into(),
            calibration: "cal1".into(),
            start_point: i,
        })
        .collect();
    let CreateStudyOutcome::Created(study) = store
        .create_study(NewStudy {
            config_json: "{}".into(),
            text: Default::default(),
            trial_ids: vec![trial],
            runs,
            generations_per_run: 10,
        })
        .await
        .unwrap()
    else {
        panic!("the trial exists");
    };
    assert_eq!(study.state, StudyState::Queued);
    assert_eq!(study.trial_ids, vec![trial]);
    study.id
}

async fn leases_fence_every_job_write(backend: Backend) {
    let Some((store, _, id)) = store_with_study(backend, 2).await else { return };
    let lease = 1_000;
    let job = store.claim_job("w1", 10_000, lease).await.unwrap().unwrap();
    assert_eq!((job.study_id, job.claims), (id, 1));
    assert!(store.claim_job("w2", 10_500, lease).await.unwrap().is_none(), "a held lease is not claimable");
    assert_eq!(store.get_study(id).await.unwrap().unwrap().state, StudyState::Running);

    assert_eq!(store.start_run("w1", id, 0, None, 10_100).await.unwrap(), Fenced::Written);
    assert_eq!(store.save_generation("w1", id, 0, 0, "{\"g\":0}", 10_200).await.unwrap(), Fenced::Written);
    assert_eq!(store.save_generation("w1", id, 0, 1, "{\"g\":1}", 10_300).await.unwrap(), Fenced::Written);
    let progress = store.get_study(id).await.unwrap().unwrap().progress;
    assert_eq!(progress, Progress { ga_runs_done: 0, ga_runs_total: 2, generations_done: 1, generations_total: 20 });
    assert_eq!(store.heartbeat("w1", id, 10_900, lease).await.unwrap(), Heartbeat::Renewed { cancel_requested: false });

    // w1 stalls past its lease; w2 takes the job over.
    let job = store.claim_job("w2", 12_000, lease).await.unwrap().unwrap();
    assert_eq!(job.claims, 2);
    for write in [
        store.save_generation("w1", id, 0, 2, "{\"g\":2}", 12_100).await.unwrap(),
        store.finish_run("w1", id, 0, "{}", 12_100).await.unwrap(),
        store.start_run("w1", id, 1, None, 12_100).await.unwrap(),
        store.end_job("w1", id, JobEnd::Cancelled, 12_100).await.unwrap(),
    ] {
        assert_eq!(write, Fenced::LeaseLost);
    }
    assert_eq!(store.heartbeat("w1", id, 12_100, lease).await.unwrap(), Heartbeat::LeaseLost);
    // The saved state is w1's last committed one, for w2 to resume from.
    let runs = store.ga_runs(id, true).await.unwrap();
    assert_eq!(runs[0].status, RunStatus::Running);
    assert_eq!(runs[0].generation, Some(1));
    assert_eq!(runs[0].ga_state.as_deref(), Some("{\"g\":1}"));
    assert_eq!(runs[1].status, RunStatus::Pending);

    assert_eq!(store.start_run("w2", id, 0, Some(1), 12_200).await.unwrap(), Fenced::Written);
    assert_eq!(store.finish_run("w2", id, 0, "{\"done\":0}", 12_300).await.unwrap(), Fenced::Written);
    assert_eq!(store.finish_run("w2", id, 1, "{\"done\":1}", 12_300).await.unwrap(), Fenced::Written);
    let runs = store.ga_runs(id, true).await.unwrap();
    assert_eq!((runs[0].attempts, runs[0].resumed_from), (2, Some(1)));
    assert!(runs.iter().all(|r| r.status == RunStatus::Done && r.ga_state.is_none() && r.result.is_some()));
    // A done run is never written again.
    assert_eq!(store.save_generation("w2", id, 0, 3, "{}", 12_400).await.unwrap(), Fenced::LeaseLost);

    let row = ParameterRow {
        study_id: id,
        run_index: 0,
        trial_id: 1,
        trial_name: "t".into(),
        filter: "local".into(),
        calibration: "cal1".into(),
        start_point: 0,
        training_rmse_deg: 1.25,
        segments: vec!["thigh".into()],
        parameter_set: serde_json::json!({"values": {}}),
    };
    let end = JobEnd::Completed { result_json: "{\"ok\":true}".into(), parameter_sets: vec![row] };
    assert_eq!(store.end_job("w2", id, end, 12_500).await.unwrap(), Fenced::Written);
    let study = store.get_study(id).await.unwrap().unwrap();
    assert_eq!(study.state, StudyState::Completed);
    assert_eq!(study.progress.generations_done, 20);
    assert_eq!(store.study_result(id).await.unwrap().as_deref(), Some("{\"ok\":true}"));
    assert!(store.claim_job("w3", 99_000, lease).await.unwrap().is_none(), "a finished study leaves the queue");
    let found = store.parameters(&ParameterQuery { filter: Some("local".into()), ..Default::default() }).await.unwrap();
    assert_eq!(found.len(), 1);
    let none =
        store.parameters(&ParameterQuery { calibration: Some("cal2".into()), ..Default::default() }).await.unwrap();
    assert!(none.is_empty());
}

async fn a_released_job_is_claimable_at_once(backend: Backend) {
    let Some((store, _, id)) = store_with_study(backend, 1).await else { return };
    store.claim_job("w1", 1_000, 60_000).await.unwrap().unwrap();
    store.release_job("w1", id, 2_000).await.unwrap();
    assert_eq!(store.get_study(id).await.unwrap().unwrap().state, StudyState::Queued);
    let job = store.claim_job("w2", 2_001, 60_000).await.unwrap().unwrap();
    assert_eq!(job.claims, 2);
}

async fn cancel_and_delete(backend: Backend) {
    let Some((store, trial, id)) = store_with_study(backend, 1).await else { return };
    // A trial a study uses stays.
    assert!(matches!(store.delete_trial(trial).await.unwrap(), DeleteTrialOutcome::InUse(s) if s == vec![id]));
    assert!(matches!(store.delete_trial(trial + 1).await.unwrap(), DeleteTrialOutcome::NotFound));
    // Running: flagged, and the heartbeat relays it.
    store.claim_job("w1", 1_000, 10_000).await.unwrap().unwrap();
    assert!(
        matches!(store.request_cancel(id, 1_500).await.unwrap(), CancelOutcome::Requested(s) if s.cancel_requested)
    );
    assert_eq!(store.heartbeat("w1", id, 2_000, 10_000).await.unwrap(), Heartbeat::Renewed { cancel_requested: true });
    assert_eq!(store.end_job("w1", id, JobEnd::Cancelled, 2_100).await.unwrap(), Fenced::Written);
    assert!(matches!(store.request_cancel(id, 2_200).await.unwrap(), CancelOutcome::AlreadyFinished(_)));
    assert!(matches!(store.request_cancel(id + 1, 2_200).await.unwrap(), CancelOutcome::NotFound));
    // Queued (or its worker's lease expired): cancelled at once and dequeued.
    let Some((store, _, id)) = store_with_study(backend, 1).await else { return };
    assert!(
        matches!(store.request_cancel(id, 1_000).await.unwrap(), CancelOutcome::Cancelled(s) if s.state == StudyState::Cancelled)
    );
    assert!(store.claim_job("w1", 1_100, 10_000).await.unwrap().is_none());
    // A study that names a missing trial is not created.
    let outcome = store
        .create_study(NewStudy {
            config_json: "{}".into(),
            text: Default::default(),
            trial_ids: vec![1, 42],
            runs: vec![],
            generations_per_run: 1,
        })
        .await
        .unwrap();
    assert!(matches!(outcome, CreateStudyOutcome::UnknownTrial { position: 1, id: 42 }));
    assert_eq!(store.list_studies().await.unwrap().len(), 1);
}

async fn the_bundled_marker_inserts_once(backend: Backend) {
    let Some(store) = fresh(backend, "the_bundled_marker_inserts_once").await else { return };
    let new = || NewTrial {
        name: "b".into(),
        source: "bundled".into(),
        summary: serde_json::json!({}),
        trial_json: "{}".into(),
    };
    assert!(store.insert_trial_once("k", new()).await.unwrap().is_some());
    assert!(store.insert_trial_once("k", new()).await.unwrap().is_none());
    assert_eq!(store.list_trials().await.unwrap().len(), 1);
}

async fn a_group_commit_saves_every_run_of_the_batch_or_none_after_a_lost_lease(backend: Backend) {
    let Some((store, _, id)) = store_with_study(backend, 3).await else { return };
    let lease = 1_000;
    store.claim_job("w1", 10_000, lease).await.unwrap().unwrap();
    let batch: Vec<GenerationSave> = (0..3)
        .map(|i| GenerationSave { run_index: i, generation: i + 1, ga_state_json: format!("{{\"run\":{i}}}") })
        .collect();
    let fenced = store.save_generations("w1", id, &batch, 10_100).await.unwrap();
    assert_eq!(fenced, vec![Fenced::Written; 3]);
    let progress = store.get_study(id).await.unwrap().unwrap().progress;
    assert_eq!(progress.generations_done, 1 + 2 + 3);
    // After the lease has passed to another worker, the same batch writes nothing.
    store.claim_job("w2", 12_000, lease).await.unwrap().unwrap();
    let fenced = store.save_generations("w1", id, &batch, 12_100).await.unwrap();
    assert_eq!(fenced, vec![Fenced::LeaseLost; 3]);
}

fn small_trial(name: &str) -> NewTrial {
    NewTrial { name: name.into(), source: "upload".into(), summary: serde_json::json!({}), trial_json: "{}".into() }
}

#[tokio::test]
async fn writes_work_again_after_a_transient_write_failure_on_sqlite() {
    let dir = tempfile::tempdir().unwrap();
    let url = format!("sqlite://{}", dir.path().join("kftune.sqlite").display());
    let store = SqliteStore::connect(&url).await.unwrap();
    store.migrate().await.unwrap();
    install_write_faults(store.pool(), &["trials", "meta"]).await;
    store.insert_trial(small_trial("before")).await.unwrap();
    store.probe_write().await.unwrap();

    sqlx::query("INSERT INTO fault VALUES ('trials'), ('meta')").execute(store.pool()).await.unwrap();
    for _ in 0..4 {
        let error = store.insert_trial(small_trial("during")).await.unwrap_err();
        assert!(error.to_string().contains("disk is full"), "{error}");
        assert!(store.probe_write().await.is_err(), "the write probe must see the failure");
    }
    store.ping().await.expect("reads still work");
    sqlx::query("DELETE FROM fault").execute(store.pool()).await.unwrap();

    // Every connection of the pool gets used; none may be stuck in a dead transaction.
    for i in 0..24 {
        store.insert_trial(small_trial(&format!("after {i}"))).await.unwrap_or_else(|e| panic!("write {i}: {e}"));
    }
    store.probe_write().await.unwrap();
    assert_eq!(store.list_trials().await.unwrap().len(), 25);
}

async fn a_retried_job_is_claimable_after_its_delay_with_its_count(backend: Backend) {
    let Some((store, _, id)) = store_with_study(backend, 1).await else { return };
    let job = store.claim_job("w1", 1_000, 60_000).await.unwrap().unwrap();
    assert_eq!(job.retries, 0);
    assert_eq!(store.retry_job("w1", id, 2_000, 5_000).await.unwrap(), Fenced::Written);
    assert_eq!(store.get_study(id).await.unwrap().unwrap().state, StudyState::Queued);
    assert!(store.claim_job("w2", 6_999, 60_000).await.unwrap().is_none(), "claimed before its delay");
    let job = store.claim_job("w2", 7_000, 60_000).await.unwrap().unwrap();
    assert_eq!((job.claims, job.retries), (2, 1));
    // Only the lease holder can give it back.
    assert_eq!(store.retry_job("w1", id, 7_100, 5_000).await.unwrap(), Fenced::LeaseLost);
}

async fn deleting_a_study_removes_its_runs_and_job_and_frees_its_trial(backend: Backend) {
    let Some((store, trial, id)) = store_with_study(backend, 2).await else { return };
    store.claim_job("w1", 1_000, 60_000).await.unwrap().unwrap();
    assert!(store.delete_study(id).await.unwrap());
    assert!(!store.delete_study(id).await.unwrap());
    assert!(store.get_study(id).await.unwrap().is_none());
    assert!(store.ga_runs(id, false).await.unwrap().is_empty());
    // The worker that held it writes nothing more.
    assert_eq!(store.save_generation("w1", id, 0, 1, "{}", 1_100).await.unwrap(), Fenced::LeaseLost);
    assert_eq!(store.end_job("w1", id, JobEnd::Cancelled, 1_200).await.unwrap(), Fenced::LeaseLost);
    assert!(matches!(store.delete_trial(trial).await.unwrap(), DeleteTrialOutcome::Deleted));
}

async fn two_claims_at_once_take_different_jobs(backend: Backend) {
    let Some((store, trial, first)) = store_with_study(backend, 1).await else { return };
    let second = add_study(&*store, trial, 1).await;
    let (a, b) = tokio::join!(store.claim_job("w1", 1_000, 60_000), store.claim_job("w2", 1_000, 60_000));
    let mut claimed = vec![a.unwrap().unwrap().study_id, b.unwrap().unwrap().study_id];
    claimed.sort();
    assert_eq!(claimed, vec![first, second]);
    assert!(store.claim_job("w3", 1_000, 60_000).await.unwrap().is_none());
}

async fn json_documents_come_back_byte_for_byte(backend: Backend) {
    let Some((store, _, id)) = store_with_study(backend, 1).await else { return };
    store.claim_job("w1", 1_000, 60_000).await.unwrap().unwrap();
    // Key order, spacing and a float's digits are kept as written (no JSONB normalisation).
    let state = "{\"z\": 1, \"a\":[0.1000000000000000055511151231257827, 1e300]}";
    assert_eq!(store.save_generation("w1", id, 0, 3, state, 1_100).await.unwrap(), Fenced::Written);
    assert_eq!(store.ga_runs(id, true).await.unwrap()[0].ga_state.as_deref(), Some(state));
    let result = "{\"b\":2,\"a\":1}";
    assert_eq!(
        store
            .end_job("w1", id, JobEnd::Completed { result_json: result.into(), parameter_sets: vec![] }, 1_200)
            .await
            .unwrap(),
        Fenced::Written
    );
    assert_eq!(store.study_result(id).await.unwrap().as_deref(), Some(result));
}

#[test]
fn a_test_database_url_keeps_the_server_and_options() {
    use common::postgres::with_database;
    assert_eq!(with_database("postgres://u@h:5432/postgres", "x"), "postgres://u@h:5432/x");
    assert_eq!(with_database("postgres://u@h/postgres?sslmode=disable", "x"), "postgres://u@h/x?sslmode=disable");
    assert_eq!(with_database("postgres://u@h:5432", "x"), "postgres://u@h:5432/x");
}

async fn a_restarted_worker_takes_back_its_own_claim_at_once(backend: Backend) {
    let Some((store, trial, id)) = store_with_study(backend, 1).await else { return };
    store.claim_job("w1", 1_000, 60_000).await.unwrap().unwrap();
    let younger = add_study(&*store, trial, 1).await;
    // w1 died and came back under its id: its own study first, before the queued one.
    let job = store.claim_job("w1", 2_000, 60_000).await.unwrap().unwrap();
    assert_eq!((job.study_id, job.claims), (id, 2));
    assert_eq!(store.claim_job("w2", 2_000, 60_000).await.unwrap().unwrap().study_id, younger);
    // Others take it only after the renewed lease.
    assert!(store.claim_job("w3", 61_999, 60_000).await.unwrap().is_none());
    assert_eq!(store.claim_job("w3", 62_000, 60_000).await.unwrap().unwrap().study_id, id);
}

async fn a_study_keeps_its_name_and_notes(backend: Backend) {
    let Some((store, _, id)) = store_with_study(backend, 1).await else { return };
    let before = store.get_study(id).await.unwrap().unwrap();
    assert_eq!((before.name.as_deref(), before.notes.as_deref()), (None, None));
    let text = StudyText { name: Some("walk, cold start".into()), notes: Some("two lines\nof notes".into()) };
    let after = store.set_study_text(id, &text, 5_000).await.unwrap().unwrap();
    assert_eq!((after.name, after.notes), (text.name.clone(), text.notes.clone()));
    assert_eq!(after.updated_at, 5_000);
    assert_eq!(after.state, before.state, "the text changes nothing else");
    let listed = store.list_studies().await.unwrap();
    assert_eq!(listed[0].name, text.name);
    let cleared = store.set_study_text(id, &StudyText::default(), 6_000).await.unwrap().unwrap();
    assert_eq!((cleared.name, cleared.notes), (None, None));
    assert!(store.set_study_text(id + 1, &text, 6_000).await.unwrap().is_none());
}
