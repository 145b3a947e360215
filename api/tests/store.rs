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
    runs_are_claimed_one_by_one_and_every_write_is_fenced,
    a_released_claim_is_claimable_at_once,
    cancel_and_delete,
    the_bundled_marker_inserts_once,
    a_group_commit_saves_every_run_of_the_batch_or_none_after_a_lost_lease,
    a_retried_claim_is_claimable_after_its_delay_with_its_count,
    one_failure_of_several_units_is_one_retry_of_their_study,
    deleting_a_study_removes_its_runs_and_job_and_frees_its_trial,
    two_claims_at_once_take_different_units,
    json_documents_come_back_byte_for_byte,
    a_restarted_worker_takes_back_its_own_claims_at_once,
    the_study_with_fewest_runs_in_flight_is_served_first,
    an_assembly_is_claimed_once_and_only_after_every_run,
    a_study_keeps_its_name_and_notes,
    lists_come_a_page_at_a_time_with_the_whole_count,
    parameter_rows_are_filtered_and_paged_in_the_store,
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

/// Claim the next unit for `worker`, which must be there.
async fn claim(store: &dyn Store, worker: &str, now: i64, lease: i64) -> ClaimedWork {
    store.claim_work(worker, now, lease).await.unwrap().unwrap_or_else(|| panic!("{worker} found no work at {now}"))
}

async fn runs_are_claimed_one_by_one_and_every_write_is_fenced(backend: Backend) {
    let Some((store, _, id)) = store_with_study(backend, 2).await else { return };
    let lease = 1_000;
    let a = claim(&*store, "w1", 10_000, lease).await;
    assert_eq!((a.claim.study_id, a.claim.unit, a.claim.token, a.retries), (id, Unit::Run(0), 1, 0));
    assert_eq!(a.run.as_ref().unwrap().status, RunStatus::Pending);
    let b = claim(&*store, "w2", 10_000, lease).await;
    assert_eq!(b.claim.unit, Unit::Run(1), "a second worker takes the study's next run");
    assert!(store.claim_work("w3", 10_500, lease).await.unwrap().is_none(), "held runs are not claimable");
    assert_eq!(store.get_study(id).await.unwrap().unwrap().state, StudyState::Running);

    let w1 = &a.claim;
    assert_eq!(store.start_run(w1, None, 10_100).await.unwrap(), Fenced::Written);
    assert_eq!(store.save_generation(w1, 0, "{\"g\":0}", 10_200).await.unwrap(), Fenced::Written);
    assert_eq!(store.save_generation(w1, 1, "{\"g\":1}", 10_300).await.unwrap(), Fenced::Written);
    let progress = store.get_study(id).await.unwrap().unwrap().progress;
    assert_eq!(progress, Progress { ga_runs_done: 0, ga_runs_total: 2, generations_done: 1, generations_total: 20 });
    assert_eq!(store.heartbeat(w1, 10_900, lease).await.unwrap(), Heartbeat::Renewed { cancel_requested: false });
    assert_eq!(store.heartbeat(&b.claim, 10_900, lease).await.unwrap(), Heartbeat::Renewed { cancel_requested: false });

    // w1 stalls past its lease; w3 takes its run over (and only its run).
    let c = claim(&*store, "w3", 12_000, lease).await;
    assert_eq!((c.claim.unit, c.claim.token), (Unit::Run(0), 2));
    assert_eq!(c.run.as_ref().unwrap().ga_state.as_deref(), Some("{\"g\":1}"), "the last committed state");
    for write in [
        store.save_generation(w1, 2, "{\"g\":2}", 12_100).await.unwrap(),
        store.finish_run(w1, "{}", 12_100).await.unwrap(),
        store.start_run(w1, None, 12_100).await.unwrap(),
        store.end_job(w1, JobEnd::Failed { error: "x".into() }, 12_100).await.unwrap(),
    ] {
        assert_eq!(write, Fenced::LeaseLost);
    }
    assert_eq!(store.heartbeat(w1, 12_100, lease).await.unwrap(), Heartbeat::LeaseLost);
    // The same worker name with the old token is fenced too (a restarted worker's old self).
    let stale = Claim { worker: "w3".into(), token: 1, ..c.claim.clone() };
    assert_eq!(store.save_generation(&stale, 2, "{}", 12_100).await.unwrap(), Fenced::LeaseLost);
    let runs = store.ga_runs(id, true).await.unwrap();
    assert_eq!((runs[0].status, runs[0].generation), (RunStatus::Running, Some(1)));
    assert_eq!(runs[1].status, RunStatus::Pending);

    assert_eq!(store.start_run(&c.claim, Some(1), 12_200).await.unwrap(), Fenced::Written);
    assert_eq!(store.finish_run(&c.claim, "{\"done\":0}", 12_300).await.unwrap(), Fenced::Written);
    // A done run is never written again, and w2's run is still w2's.
    assert_eq!(store.save_generation(&c.claim, 3, "{}", 12_400).await.unwrap(), Fenced::LeaseLost);
    assert_eq!(store.heartbeat(&b.claim, 11_500, lease).await.unwrap(), Heartbeat::Renewed { cancel_requested: false });
    assert_eq!(store.finish_run(&b.claim, "{\"done\":1}", 12_300).await.unwrap(), Fenced::Written);
    let runs = store.ga_runs(id, true).await.unwrap();
    assert_eq!((runs[0].attempts, runs[0].resumed_from), (2, Some(1)));
    assert!(runs.iter().all(|r| r.status == RunStatus::Done && r.ga_state.is_none() && r.result.is_some()));

    // Every run done: the assembly is the study's last unit; only its claim completes it.
    let asm = claim(&*store, "w2", 12_500, lease).await;
    assert_eq!((asm.claim.unit, asm.claim.token, asm.run.is_none()), (Unit::Assembly, 1, true));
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
    let end = || JobEnd::Completed { result_json: "{\"ok\":true}".into(), parameter_sets: vec![row.clone()] };
    assert_eq!(store.end_job(&c.claim, end(), 12_600).await.unwrap(), Fenced::LeaseLost, "a run's claim");
    assert_eq!(store.end_job(&asm.claim, end(), 12_600).await.unwrap(), Fenced::Written);
    assert_eq!(store.end_job(&asm.claim, end(), 12_700).await.unwrap(), Fenced::LeaseLost, "recorded once");
    let study = store.get_study(id).await.unwrap().unwrap();
    assert_eq!(study.state, StudyState::Completed);
    assert_eq!(study.progress.generations_done, 20);
    assert_eq!(store.study_result(id).await.unwrap().as_deref(), Some("{\"ok\":true}"));
    assert!(store.claim_work("w3", 99_000, lease).await.unwrap().is_none(), "a finished study leaves the queue");
    let found = store
        .parameters(&ParameterQuery { filter: Some("local".into()), ..Default::default() }, Page::ALL)
        .await
        .unwrap()
        .items;
    assert_eq!(found.len(), 1);
    let none = store
        .parameters(&ParameterQuery { calibration: Some("cal2".into()), ..Default::default() }, Page::ALL)
        .await
        .unwrap();
    assert_eq!(none.total, 0);
    let none = none.items;
    assert!(none.is_empty());
}

async fn a_released_claim_is_claimable_at_once(backend: Backend) {
    let Some((store, _, id)) = store_with_study(backend, 1).await else { return };
    let first = claim(&*store, "w1", 1_000, 60_000).await;
    store.release(&first.claim, 2_000).await.unwrap();
    assert_eq!(store.get_study(id).await.unwrap().unwrap().state, StudyState::Queued, "nothing in flight");
    let again = claim(&*store, "w2", 2_001, 60_000).await;
    assert_eq!((again.claim.unit, again.claim.token), (Unit::Run(0), 2));
    assert_eq!(store.get_study(id).await.unwrap().unwrap().state, StudyState::Running);
}

async fn cancel_and_delete(backend: Backend) {
    let Some((store, trial, id)) = store_with_study(backend, 2).await else { return };
    // A trial a study uses stays.
    assert!(matches!(store.delete_trial(trial).await.unwrap(), DeleteTrialOutcome::InUse(s) if s == vec![id]));
    assert!(matches!(store.delete_trial(trial + 1).await.unwrap(), DeleteTrialOutcome::NotFound));
    // Running: flagged, the heartbeat relays it, and no further run is handed out.
    let held = claim(&*store, "w1", 1_000, 10_000).await;
    assert!(
        matches!(store.request_cancel(id, 1_500).await.unwrap(), CancelOutcome::Requested(s) if s.cancel_requested)
    );
    assert_eq!(
        store.heartbeat(&held.claim, 2_000, 10_000).await.unwrap(),
        Heartbeat::Renewed { cancel_requested: true }
    );
    assert!(store.claim_work("w2", 2_000, 10_000).await.unwrap().is_none());
    assert_eq!(store.get_study(id).await.unwrap().unwrap().state, StudyState::Running, "a run is still in flight");
    // Its worker stops and gives the run back: nothing in flight, so the study is cancelled.
    store.release(&held.claim, 2_100).await.unwrap();
    assert_eq!(store.get_study(id).await.unwrap().unwrap().state, StudyState::Cancelled);
    assert!(matches!(store.request_cancel(id, 2_200).await.unwrap(), CancelOutcome::AlreadyFinished(_)));
    assert!(matches!(store.request_cancel(id + 1, 2_200).await.unwrap(), CancelOutcome::NotFound));
    // A worker that died holding a cancelled study's run: settled once its lease has passed.
    let second = add_study(&*store, trial, 1).await;
    claim(&*store, "w1", 3_000, 10_000).await;
    assert!(matches!(store.request_cancel(second, 3_500).await.unwrap(), CancelOutcome::Requested(_)));
    assert!(store.settle_cancelled(12_999).await.unwrap().is_empty());
    assert_eq!(store.settle_cancelled(13_000).await.unwrap(), vec![second]);
    assert_eq!(store.get_study(second).await.unwrap().unwrap().state, StudyState::Cancelled);
    // Queued: cancelled at once and dequeued.
    let Some((store, _, id)) = store_with_study(backend, 1).await else { return };
    assert!(
        matches!(store.request_cancel(id, 1_000).await.unwrap(), CancelOutcome::Cancelled(s) if s.state == StudyState::Cancelled)
    );
    assert!(store.claim_work("w1", 1_100, 10_000).await.unwrap().is_none());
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
    assert_eq!(store.list_studies(Page::ALL).await.unwrap().items.len(), 1);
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
    assert_eq!(store.list_trials(Page::ALL).await.unwrap().items.len(), 1);
}

async fn a_group_commit_saves_every_run_of_the_batch_or_none_after_a_lost_lease(backend: Backend) {
    let Some((store, trial, id)) = store_with_study(backend, 3).await else { return };
    let other = add_study(&*store, trial, 1).await;
    let lease = 1_000;
    let mut claims = Vec::new();
    for _ in 0..4 {
        claims.push(claim(&*store, "w1", 10_000, lease).await.claim);
    }
    let mut units: Vec<(i64, i64)> = claims.iter().map(|c| (c.study_id, c.unit_index())).collect();
    units.sort();
    assert_eq!(units, vec![(id, 0), (id, 1), (id, 2), (other, 0)]);
    let batch: Vec<GenerationSave> = claims
        .iter()
        .map(|c| GenerationSave {
            claim: c.clone(),
            generation: c.unit_index() + 1,
            ga_state_json: format!("{{\"run\":{}}}", c.unit_index()),
        })
        .collect();
    let fenced = store.save_generations(&batch, 10_100).await.unwrap();
    assert_eq!(fenced, vec![Fenced::Written; 4]);
    assert_eq!(store.get_study(id).await.unwrap().unwrap().progress.generations_done, 1 + 2 + 3);
    assert_eq!(store.get_study(other).await.unwrap().unwrap().progress.generations_done, 1);
    // After the leases have passed to another worker, the same batch writes nothing.
    for _ in 0..4 {
        claim(&*store, "w2", 12_000, lease).await;
    }
    let fenced = store.save_generations(&batch, 12_100).await.unwrap();
    assert_eq!(fenced, vec![Fenced::LeaseLost; 4]);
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
    assert_eq!(store.list_trials(Page::ALL).await.unwrap().items.len(), 25);
}

/// The job runner's shape of policy with round numbers: 5 s, then 10 s; two retries.
fn test_policy() -> RetryPolicy {
    RetryPolicy { max_retries: 2, delay: |retries| std::time::Duration::from_secs(5 << retries) }
}

async fn a_retried_claim_is_claimable_after_its_delay_with_its_count(backend: Backend) {
    let Some((store, _, id)) = store_with_study(backend, 1).await else { return };
    let policy = test_policy();
    let first = claim(&*store, "w1", 1_000, 60_000).await;
    assert_eq!(first.retries, 0);
    assert_eq!(
        store.retry(&first.claim, 2_000, &policy).await.unwrap(),
        Retried::Scheduled { retry: 1, until_ms: 7_000 }
    );
    assert_eq!(store.get_study(id).await.unwrap().unwrap().state, StudyState::Queued);
    assert!(store.claim_work("w2", 6_999, 60_000).await.unwrap().is_none(), "claimed before its delay");
    let again = claim(&*store, "w2", 7_000, 60_000).await;
    assert_eq!((again.claim.unit, again.claim.token, again.retries), (Unit::Run(0), 2, 1));
    // Only the claim's holder can give it back.
    assert_eq!(store.retry(&first.claim, 7_100, &policy).await.unwrap(), Retried::LeaseLost);
    // A failure after the backoff is the next retry, with the next delay; after the last
    // one, nothing is written and the claim stays its worker's (to fail the study).
    assert_eq!(
        store.retry(&again.claim, 8_000, &policy).await.unwrap(),
        Retried::Scheduled { retry: 2, until_ms: 18_000 }
    );
    let third = claim(&*store, "w3", 18_000, 60_000).await;
    assert_eq!(third.retries, 2);
    assert_eq!(store.retry(&third.claim, 19_000, &policy).await.unwrap(), Retried::Exhausted { retries: 2 });
    assert_eq!(
        store.heartbeat(&third.claim, 19_100, 60_000).await.unwrap(),
        Heartbeat::Renewed { cancel_requested: false }
    );
    assert_eq!(
        store.end_job(&third.claim, JobEnd::Failed { error: "disk full".into() }, 19_200).await.unwrap(),
        Fenced::Written
    );
    assert_eq!(store.get_study(id).await.unwrap().unwrap().state, StudyState::Failed);
}

/// One storage failure hits every unit of a study in flight: it is one retry of the study,
/// and none of its units — also those not claimed yet — is claimed before the backoff ends.
async fn one_failure_of_several_units_is_one_retry_of_their_study(backend: Backend) {
    let Some((store, _, id)) = store_with_study(backend, 4).await else { return };
    let policy = test_policy();
    let a = claim(&*store, "w1", 1_000, 60_000).await;
    let b = claim(&*store, "w1", 1_000, 60_000).await;
    let c = claim(&*store, "w2", 1_000, 60_000).await;
    assert_eq!(store.retry(&a.claim, 2_000, &policy).await.unwrap(), Retried::Scheduled { retry: 1, until_ms: 7_000 });
    assert_eq!(store.retry(&b.claim, 2_001, &policy).await.unwrap(), Retried::Joined { until_ms: 7_000 });
    assert_eq!(store.retry(&c.claim, 6_999, &policy).await.unwrap(), Retried::Joined { until_ms: 7_000 });
    // Run 3 was never claimed; it waits for the backoff too.
    assert!(store.claim_work("w3", 6_999, 60_000).await.unwrap().is_none(), "claimed during the backoff");
    assert_eq!(store.get_study(id).await.unwrap().unwrap().state, StudyState::Queued);
    let mut units = Vec::new();
    for _ in 0..4 {
        let work = claim(&*store, "w3", 7_000, 60_000).await;
        assert_eq!(work.retries, 1);
        units.push(work.claim.unit);
    }
    units.sort_by_key(|u| match u {
        Unit::Run(r) => *r,
        Unit::Assembly => -1,
    });
    assert_eq!(units, [Unit::Run(0), Unit::Run(1), Unit::Run(2), Unit::Run(3)]);
}

async fn deleting_a_study_removes_its_runs_and_job_and_frees_its_trial(backend: Backend) {
    let Some((store, trial, id)) = store_with_study(backend, 2).await else { return };
    let held = claim(&*store, "w1", 1_000, 60_000).await;
    assert!(store.delete_study(id).await.unwrap());
    assert!(!store.delete_study(id).await.unwrap());
    assert!(store.get_study(id).await.unwrap().is_none());
    assert!(store.ga_runs(id, false).await.unwrap().is_empty());
    // The worker that held a run writes nothing more.
    assert_eq!(store.save_generation(&held.claim, 1, "{}", 1_100).await.unwrap(), Fenced::LeaseLost);
    assert_eq!(store.finish_run(&held.claim, "{}", 1_100).await.unwrap(), Fenced::LeaseLost);
    assert_eq!(
        store.end_job(&held.claim, JobEnd::Failed { error: "x".into() }, 1_200).await.unwrap(),
        Fenced::LeaseLost
    );
    assert_eq!(store.heartbeat(&held.claim, 1_200, 60_000).await.unwrap(), Heartbeat::LeaseLost);
    assert!(matches!(store.delete_trial(trial).await.unwrap(), DeleteTrialOutcome::Deleted));
}

async fn two_claims_at_once_take_different_units(backend: Backend) {
    let Some((store, trial, first)) = store_with_study(backend, 1).await else { return };
    let second = add_study(&*store, trial, 1).await;
    let (a, b) = tokio::join!(store.claim_work("w1", 1_000, 60_000), store.claim_work("w2", 1_000, 60_000));
    let mut claimed = vec![a.unwrap().unwrap().claim.study_id, b.unwrap().unwrap().claim.study_id];
    claimed.sort();
    assert_eq!(claimed, vec![first, second]);
    assert!(store.claim_work("w3", 1_000, 60_000).await.unwrap().is_none());
}

async fn json_documents_come_back_byte_for_byte(backend: Backend) {
    let Some((store, _, id)) = store_with_study(backend, 1).await else { return };
    let run = claim(&*store, "w1", 1_000, 60_000).await;
    // Key order, spacing and a float's digits are kept as written (no JSONB normalisation).
    let state = "{\"z\": 1, \"a\":[0.1000000000000000055511151231257827, 1e300]}";
    assert_eq!(store.save_generation(&run.claim, 3, state, 1_100).await.unwrap(), Fenced::Written);
    assert_eq!(store.ga_runs(id, true).await.unwrap()[0].ga_state.as_deref(), Some(state));
    assert_eq!(store.finish_run(&run.claim, "{\"r\": 1}", 1_150).await.unwrap(), Fenced::Written);
    let asm = claim(&*store, "w1", 1_160, 60_000).await;
    let result = "{\"b\":2,\"a\":1}";
    assert_eq!(
        store
            .end_job(&asm.claim, JobEnd::Completed { result_json: result.into(), parameter_sets: vec![] }, 1_200)
            .await
            .unwrap(),
        Fenced::Written
    );
    assert_eq!(store.study_result(id).await.unwrap().as_deref(), Some(result));
    assert_eq!(store.ga_runs(id, true).await.unwrap()[0].result.as_deref(), Some("{\"r\": 1}"));
}

#[test]
fn a_test_database_url_keeps_the_server_and_options() {
    use common::postgres::with_database;
    assert_eq!(with_database("postgres://u@h:5432/postgres", "x"), "postgres://u@h:5432/x");
    assert_eq!(with_database("postgres://u@h/postgres?sslmode=disable", "x"), "postgres://u@h/x?sslmode=disable");
    assert_eq!(with_database("postgres://u@h:5432", "x"), "postgres://u@h:5432/x");
}

async fn a_restarted_worker_takes_back_its_own_claims_at_once(backend: Backend) {
    let Some((store, trial, id)) = store_with_study(backend, 2).await else { return };
    let old = [claim(&*store, "w1", 1_000, 60_000).await.claim, claim(&*store, "w1", 1_000, 60_000).await.claim];
    let younger = add_study(&*store, trial, 1).await;
    // w1 died and came back under its id: both of its runs at once, with new tokens.
    let back = store.take_back("w1", 2_000, 60_000).await.unwrap();
    let units: Vec<(i64, Unit, i64)> = back.iter().map(|w| (w.claim.study_id, w.claim.unit, w.claim.token)).collect();
    assert_eq!(units, vec![(id, Unit::Run(0), 2), (id, Unit::Run(1), 2)]);
    for stale in &old {
        assert_eq!(store.save_generation(stale, 1, "{}", 2_100).await.unwrap(), Fenced::LeaseLost);
    }
    assert_eq!(store.save_generation(&back[0].claim, 1, "{}", 2_100).await.unwrap(), Fenced::Written);
    assert!(store.take_back("w2", 2_000, 60_000).await.unwrap().is_empty());
    assert_eq!(claim(&*store, "w2", 2_000, 60_000).await.claim.study_id, younger);
    // Others take them only after the renewed lease.
    assert!(store.claim_work("w3", 61_999, 60_000).await.unwrap().is_none());
    assert_eq!(claim(&*store, "w3", 62_000, 60_000).await.claim.study_id, id);
}

async fn the_study_with_fewest_runs_in_flight_is_served_first(backend: Backend) {
    let Some((store, trial, large)) = store_with_study(backend, 4).await else { return };
    let small = add_study(&*store, trial, 2).await;
    let mut order = Vec::new();
    for _ in 0..6 {
        let c = claim(&*store, "w", 1_000, 60_000).await.claim;
        order.push((c.study_id, c.unit_index()));
    }
    // Ties go to the older study; otherwise the one with fewer runs in flight.
    assert_eq!(order, vec![(large, 0), (small, 0), (large, 1), (small, 1), (large, 2), (large, 3)]);
}

async fn an_assembly_is_claimed_once_and_only_after_every_run(backend: Backend) {
    let Some((store, _, id)) = store_with_study(backend, 2).await else { return };
    let a = claim(&*store, "w1", 1_000, 60_000).await;
    let b = claim(&*store, "w2", 1_000, 60_000).await;
    assert_eq!(store.finish_run(&a.claim, "{}", 1_100).await.unwrap(), Fenced::Written);
    assert!(store.claim_work("w3", 1_200, 60_000).await.unwrap().is_none(), "a run is still in flight");
    assert_eq!(store.finish_run(&b.claim, "{}", 1_300).await.unwrap(), Fenced::Written);
    let (x, y) = tokio::join!(store.claim_work("w3", 1_400, 1_000), store.claim_work("w4", 1_400, 1_000));
    let claimed: Vec<ClaimedWork> = [x.unwrap(), y.unwrap()].into_iter().flatten().collect();
    assert_eq!(claimed.len(), 1, "one assembly, one claim");
    assert_eq!((claimed[0].claim.study_id, claimed[0].claim.unit), (id, Unit::Assembly));
    // Its worker dies: another claims the assembly after the lease, with a new token.
    let again = claim(&*store, "w5", 2_400, 1_000).await;
    assert_eq!((again.claim.unit, again.claim.token), (Unit::Assembly, 2));
    let end = JobEnd::Completed { result_json: "{}".into(), parameter_sets: vec![] };
    assert_eq!(store.end_job(&claimed[0].claim, end.clone(), 2_500).await.unwrap(), Fenced::LeaseLost);
    assert_eq!(store.end_job(&again.claim, end, 2_500).await.unwrap(), Fenced::Written);
}

/// Live progress across processes (issue 15.3): a second pool stands for another process;
/// what it commits for a study reaches the first pool's change feed (LISTEN/NOTIFY). SQLite
/// has no feed (event streams poll it).
#[tokio::test]
async fn another_process_s_progress_is_announced_on_postgres() {
    let sqlite = connect("sqlite::memory:", SyncMode::Full).await.unwrap();
    assert!(sqlite.watch_changes().await.unwrap().is_none());
    let Some(db) = PgTestDb::create("another_process_s_progress_is_announced_on_postgres").await else { return };
    let api = connect(&db.url, SyncMode::Full).await.unwrap();
    api.migrate().await.unwrap();
    let mut changes = api.watch_changes().await.unwrap().expect("PostgreSQL has a change feed");
    let worker = connect(&db.url, SyncMode::Full).await.unwrap();
    let trial = worker.insert_trial(small_trial("t")).await.unwrap();
    let id = add_study(&*worker, trial.id, 1).await;
    let run = claim(&*worker, "w1", 1_000, 60_000).await;
    assert_eq!(next(&mut changes).await, id, "the study started running");
    assert_eq!(worker.save_generation(&run.claim, 1, "{}", 1_100).await.unwrap(), Fenced::Written);
    assert_eq!(next(&mut changes).await, id, "a generation was saved");
    assert_eq!(worker.finish_run(&run.claim, "{}", 1_200).await.unwrap(), Fenced::Written);
    assert_eq!(next(&mut changes).await, id, "a run finished");
    // A write the fence refuses announces nothing.
    assert_eq!(worker.save_generation(&run.claim, 2, "{}", 1_300).await.unwrap(), Fenced::LeaseLost);
    let quiet = tokio::time::timeout(std::time::Duration::from_millis(300), changes.recv()).await;
    assert!(quiet.is_err(), "announced a refused write: {quiet:?}");
}

/// The next study id the feed announces (bounded wait).
async fn next(changes: &mut tokio::sync::mpsc::UnboundedReceiver<i64>) -> i64 {
    tokio::time::timeout(std::time::Duration::from_secs(10), changes.recv()).await.expect("announced").unwrap()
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
    let listed = store.list_studies(Page::ALL).await.unwrap().items;
    assert_eq!(listed[0].name, text.name);
    let cleared = store.set_study_text(id, &StudyText::default(), 6_000).await.unwrap().unwrap();
    assert_eq!((cleared.name, cleared.notes), (None, None));
    assert!(store.set_study_text(id + 1, &text, 6_000).await.unwrap().is_none());
}

/// The ids of `all` that the page `(limit, offset)` holds, counted independently of the store.
fn expected_page(all: &[i64], limit: usize, offset: usize) -> Vec<i64> {
    all.iter().copied().skip(offset).take(limit).collect()
}

async fn lists_come_a_page_at_a_time_with_the_whole_count(backend: Backend) {
    let Some(store) = fresh(backend, "lists_come_a_page_at_a_time").await else { return };
    let empty = store.list_trials(Page { limit: 3, offset: 0 }).await.unwrap();
    assert_eq!((empty.items.len(), empty.total), (0, 0));
    let mut trials = Vec::new();
    for i in 0..7 {
        trials.push(store.insert_trial(small_trial(&format!("t{i}"))).await.unwrap().id);
    }
    // One deleted from the middle: the list is by id, not by position.
    assert!(matches!(store.delete_trial(trials[2]).await.unwrap(), DeleteTrialOutcome::Deleted));
    trials.remove(2);
    let mut studies = Vec::new();
    for &trial in &trials {
        studies.push(add_study(&*store, trial, 1).await);
    }
    for (limit, offset) in [(1, 0), (2, 0), (2, 2), (4, 3), (10, 0), (3, 5), (3, 6), (5, 100)] {
        let page = Page { limit, offset };
        let t = store.list_trials(page).await.unwrap();
        let ids: Vec<i64> = t.items.iter().map(|r| r.id).collect();
        assert_eq!((ids, t.total), (expected_page(&trials, limit, offset), trials.len()), "trials {page:?}");
        let s = store.list_studies(page).await.unwrap();
        let ids: Vec<i64> = s.items.iter().map(|r| r.id).collect();
        assert_eq!((ids, s.total), (expected_page(&studies, limit, offset), studies.len()), "studies {page:?}");
        assert!(s.items.iter().all(|r| r.trial_ids.len() == 1), "a listed study has its trials");
    }
    // Consecutive pages cover the list once, in order.
    let mut seen = Vec::new();
    for i in 0.. {
        let page = store.list_studies(Page { limit: 4, offset: 4 * i }).await.unwrap();
        if page.items.is_empty() {
            break;
        }
        seen.extend(page.items.iter().map(|r| r.id));
    }
    assert_eq!(seen, studies);
    let all = store.list_studies(Page::ALL).await.unwrap();
    assert_eq!((all.items.len(), all.total), (studies.len(), studies.len()));
}

async fn parameter_rows_are_filtered_and_paged_in_the_store(backend: Backend) {
    let Some((store, trial, id)) = store_with_study(backend, 6).await else { return };
    // Six runs over two filters and calibrations, on a trial with segments thigh and shank.
    let lease = 1_000;
    for _ in 0..6 {
        let c = claim(&*store, "w", 1_000, lease).await;
        assert_eq!(store.finish_run(&c.claim, "{}", 1_100).await.unwrap(), Fenced::Written);
    }
    let asm = claim(&*store, "w", 1_200, lease).await;
    let row = |run: i64| ParameterRow {
        study_id: id,
        run_index: run,
        trial_id: trial,
        trial_name: "t".into(),
        filter: if run % 2 == 0 { "local" } else { "matricial" }.into(),
        calibration: if run < 3 { "cal1" } else { "cal2" }.into(),
        start_point: run,
        training_rmse_deg: run as f64,
        segments: if run == 5 { vec!["thigh".into()] } else { vec!["thigh".into(), "shank".into()] },
        parameter_set: serde_json::json!({"values": {"run": run}}),
    };
    // Stored out of order: the list is by run all the same.
    let rows = vec![row(3), row(0), row(5), row(1), row(4), row(2)];
    let end = JobEnd::Completed { result_json: "{}".into(), parameter_sets: rows };
    assert_eq!(store.end_job(&asm.claim, end, 1_300).await.unwrap(), Fenced::Written);

    let runs = |query: ParameterQuery, page: Page| {
        let store = &store;
        async move {
            let found = store.parameters(&query, page).await.unwrap();
            (found.items.iter().map(|r| r.run_index).collect::<Vec<i64>>(), found.total)
        }
    };
    let all = ParameterQuery::default();
    assert_eq!(runs(all.clone(), Page::ALL).await, (vec![0, 1, 2, 3, 4, 5], 6));
    assert_eq!(runs(all.clone(), Page { limit: 2, offset: 1 }).await, (vec![1, 2], 6));
    assert_eq!(runs(all.clone(), Page { limit: 2, offset: 5 }).await, (vec![5], 6));
    assert_eq!(runs(all.clone(), Page { limit: 2, offset: 9 }).await, (vec![], 6), "past the end: still counted");
    let local = ParameterQuery { filter: Some("local".into()), ..Default::default() };
    assert_eq!(runs(local.clone(), Page::ALL).await, (vec![0, 2, 4], 3));
    assert_eq!(runs(local, Page { limit: 1, offset: 1 }).await, (vec![2], 3));
    let cal2_matricial =
        ParameterQuery { filter: Some("matricial".into()), calibration: Some("cal2".into()), ..Default::default() };
    assert_eq!(runs(cal2_matricial, Page::ALL).await, (vec![3, 5], 2));
    let shank = ParameterQuery { segment: Some("shank".into()), ..Default::default() };
    assert_eq!(runs(shank.clone(), Page::ALL).await, (vec![0, 1, 2, 3, 4], 5), "run 5's trial has no shank");
    assert_eq!(runs(shank, Page { limit: 3, offset: 3 }).await, (vec![3, 4], 5));
    // A segment name is matched whole, not as a part of the stored JSON text.
    let part = ParameterQuery { segment: Some("sha".into()), ..Default::default() };
    assert_eq!(runs(part, Page::ALL).await, (vec![], 0));
    let by_ids = ParameterQuery { study_id: Some(id), trial_id: Some(trial), ..Default::default() };
    assert_eq!(runs(by_ids, Page { limit: 10, offset: 4 }).await, (vec![4, 5], 6));
    let other = ParameterQuery { study_id: Some(id + 1), ..Default::default() };
    assert_eq!(runs(other, Page::ALL).await, (vec![], 0));
    let found = store.parameters(&ParameterQuery::default(), Page { limit: 1, offset: 5 }).await.unwrap();
    assert_eq!(found.items[0].parameter_set, serde_json::json!({"values": {"run": 5}}), "documents come back whole");
    assert_eq!(found.items[0].segments, vec!["thigh".to_string()]);
}
