//! Lease tests on fresh databases: atomic claims, stale tokens, the reaper and max_attempts,
//! retryable vs permanent failures, cancellation reaching the heartbeat, and promotion.

use super::*;
use crate::db::{self, workers};
use crate::scheduler;
use crate::test_support::{register, request};
use nrgs_schemas::Stage;
use nrgs_schemas::api::HeartbeatAction;

async fn worker(pool: &Pool, name: &str) -> String {
    let id = format!("w-{name}");
    workers::insert(
        pool,
        &workers::WorkerRow {
            id: id.clone(),
            name: name.into(),
            threads: 1,
            stages_json: r#"["ingest","lift","regularize","evaluate"]"#.into(),
            registered_at_ms: 0,
            last_seen_at_ms: 0,
            left_at_ms: None,
        },
    )
    .await
    .unwrap();
    id
}

/// A dataset of `scenes` scenes and a lift-only run over it.
async fn lift_run(pool: &Pool, scenes: &[&str]) -> String {
    register(pool, "synth", scenes).await;
    scheduler::submit(
        pool,
        &nrgs_store::Store::open("memory://").unwrap(),
        &request(serde_json::json!({"dataset": "synth", "baseline": false})),
        3,
    )
    .await
    .unwrap()
    .run_id
}

fn timings() -> Timings {
    Timings::for_tests(60_000)
}

fn done(lease: &Lease) -> Completion {
    Completion {
        lease_token: lease.lease_token.clone(),
        manifest_key: lease.job.output.manifest_key(),
        metrics: vec![],
    }
}

async fn state(pool: &Pool, id: &str) -> JobState {
    jobs::get(pool, id).await.unwrap().unwrap().state
}

crate::db::conformance! {
async fn concurrent_claimers_never_get_the_same_job(pool) {
    let scenes: Vec<String> = (0..20).map(|i| format!("s{i:02}")).collect();
    let names: Vec<&str> = scenes.iter().map(String::as_str).collect();
    lift_run(&pool, &names).await;
    let mut tasks = Vec::new();
    for index in 0..8 {
        let pool = pool.clone();
        let id = worker(&pool, &format!("c{index}")).await;
        tasks.push(tokio::spawn(async move {
            let mut got = Vec::new();
            while let Some(lease) = claim(&pool, &timings(), &id).await.unwrap() {
                got.push(lease.job.job_id);
            }
            got
        }));
    }
    let mut all = Vec::new();
    for task in tasks {
        all.extend(task.await.unwrap());
    }
    let count = all.len();
    all.sort();
    all.dedup();
    assert_eq!(count, 20, "every queued ingest was claimed");
    assert_eq!(all.len(), 20, "no job was claimed twice");
}
}

crate::db::conformance! {
async fn downstream_first_then_age(pool) {
    lift_run(&pool, &["a", "b"]).await;
    let w = worker(&pool, "w").await;
    let first = claim(&pool, &timings(), &w).await.unwrap().unwrap();
    assert_eq!(first.job.scene.as_str(), "a");
    complete(&pool, &first.job.job_id, &done(&first))
        .await
        .unwrap();
    // Scene a's lift is now runnable and goes before scene b's ingest.
    let second = claim(&pool, &timings(), &w).await.unwrap().unwrap();
    assert_eq!(
        (second.job.stage.as_str(), second.job.scene.as_str()),
        ("lift", "a")
    );
}
}

crate::db::conformance! {
async fn stale_tokens_are_conflicts_and_the_database_is_unchanged(pool) {
    lift_run(&pool, &["a"]).await;
    let w = worker(&pool, "w").await;
    let lease = claim(&pool, &timings(), &w).await.unwrap().unwrap();
    let id = lease.job.job_id.clone();
    let wrong = Completion {
        lease_token: "0".repeat(64),
        ..done(&lease)
    };
    assert!(matches!(
        complete(&pool, &id, &wrong).await,
        Err(DbError::Conflict(_))
    ));
    let beat = Heartbeat {
        lease_token: "0".repeat(64),
        done: 1,
        total: 2,
        message: String::new(),
    };
    assert!(matches!(
        heartbeat(&pool, &timings(), &id, &beat).await,
        Err(DbError::Conflict(_))
    ));
    assert_eq!(state(&pool, &id).await, JobState::Leased);
    complete(&pool, &id, &done(&lease)).await.unwrap();
    // A second completion under the same (now spent) token is refused too.
    assert!(matches!(
        complete(&pool, &id, &done(&lease)).await,
        Err(DbError::Conflict(_))
    ));
    let job = jobs::get(&pool, &id).await.unwrap().unwrap();
    assert_eq!((job.state.as_str(), job.num_completions), ("succeeded", 1));
    assert!(matches!(
        heartbeat(&pool, &timings(), "nope", &beat).await,
        Err(DbError::NotFound(_))
    ));
}
}

crate::db::conformance! {
async fn a_completion_must_name_the_expected_manifest(pool) {
    lift_run(&pool, &["a"]).await;
    let w = worker(&pool, "w").await;
    let lease = claim(&pool, &timings(), &w).await.unwrap().unwrap();
    let elsewhere = Completion {
        manifest_key: "artifacts/x/y/gaussians/z/manifest.json".into(),
        ..done(&lease)
    };
    assert!(
        complete(&pool, &lease.job.job_id, &elsewhere)
            .await
            .is_err()
    );
    assert_eq!(state(&pool, &lease.job.job_id).await, JobState::Leased);
}
}

crate::db::conformance! {
async fn the_reaper_requeues_expired_leases_until_max_attempts(pool) {
    lift_run(&pool, &["a"]).await;
    let w = worker(&pool, "w").await;
    let short = Timings {
        lease_ms: 0,
        ..Timings::for_tests(1)
    };
    for attempt in 0..3 {
        let lease = claim(&pool, &short, &w).await.unwrap().unwrap();
        assert_eq!(lease.attempt, attempt);
        tokio::time::sleep(std::time::Duration::from_millis(2)).await;
        assert_eq!(reap(&pool, &short).await.unwrap(), 1);
        // The killed holder's late completion is refused.
        assert!(matches!(
            complete(&pool, &lease.job.job_id, &done(&lease)).await,
            Err(DbError::Conflict(_))
        ));
    }
    let all = jobs::list(
        &pool,
        &jobs::JobFilter {
            limit: 10,
            ..Default::default()
        },
    )
    .await
    .unwrap();
    let ingest = all
        .iter()
        .find(|j| j.stage == Stage::Ingest)
        .unwrap()
        .clone();
    assert_eq!(ingest.state, JobState::Failed);
    assert_eq!(ingest.attempt, 3);
    assert!(ingest.error.unwrap().contains("lease expired"));
    let lift = all.iter().find(|j| j.stage == Stage::Lift).unwrap();
    assert_eq!(
        lift.state,
        JobState::Failed,
        "downstream of a failed job fails too"
    );
    assert!(claim(&pool, &short, &w).await.unwrap().is_none());
}
}

crate::db::conformance! {
async fn a_retry_waits_for_its_backoff(pool) {
    lift_run(&pool, &["a"]).await;
    let w = worker(&pool, "w").await;
    let slow = Timings {
        backoff_base_ms: 60_000,
        backoff_max_ms: 60_000,
        ..timings()
    };
    let lease = claim(&pool, &slow, &w).await.unwrap().unwrap();
    let failure = Failure {
        lease_token: lease.lease_token.clone(),
        error: "storage: connection reset".into(),
        retryable: true,
    };
    assert_eq!(
        fail(&pool, &slow, &lease.job.job_id, &failure)
            .await
            .unwrap(),
        JobState::Queued
    );
    assert!(
        claim(&pool, &slow, &w).await.unwrap().is_none(),
        "still backing off"
    );
}
}

crate::db::conformance! {
async fn bad_input_fails_at_once_with_its_message_and_retry_brings_it_back(pool) {
    lift_run(&pool, &["a"]).await;
    let w = worker(&pool, "w").await;
    let lease = claim(&pool, &timings(), &w).await.unwrap().unwrap();
    let id = lease.job.job_id.clone();
    let failure = Failure {
        lease_token: lease.lease_token.clone(),
        error: "bad input: point_cloud.ply: not found".into(),
        retryable: false,
    };
    assert_eq!(
        fail(&pool, &timings(), &id, &failure).await.unwrap(),
        JobState::Failed
    );
    let job = jobs::get(&pool, &id).await.unwrap().unwrap();
    assert_eq!(job.attempt, 1);
    assert_eq!(
        job.error.as_deref(),
        Some("bad input: point_cloud.ply: not found")
    );
    let mut tx = crate::db::begin_write(&pool).await.unwrap();
    assert_eq!(
        jobs::retry(&mut tx, &id, 0).await.unwrap(),
        Some(JobState::Queued)
    );
    assert_eq!(jobs::unblock_downstream(&mut tx, &id, 0).await.unwrap(), 1);
    tx.commit().await.unwrap();
    let again = claim(&pool, &timings(), &w).await.unwrap().unwrap();
    assert_eq!(again.job.job_id, id);
    assert_ne!(again.lease_token, lease.lease_token);
}
}

crate::db::conformance! {
async fn cancelling_a_run_reaches_the_heartbeat_of_its_running_job(pool) {
    let run_id = lift_run(&pool, &["a"]).await;
    let w = worker(&pool, "w").await;
    let lease = claim(&pool, &timings(), &w).await.unwrap().unwrap();
    let beat = Heartbeat {
        lease_token: lease.lease_token.clone(),
        done: 1,
        total: 4,
        message: "view 1".into(),
    };
    let answer = heartbeat(&pool, &timings(), &lease.job.job_id, &beat)
        .await
        .unwrap();
    assert_eq!(answer.action, HeartbeatAction::Continue);
    let job = jobs::get(&pool, &lease.job.job_id).await.unwrap().unwrap();
    assert_eq!((job.progress_done, job.progress_total), (1, 4));
    let mut tx = crate::db::begin_write(&pool).await.unwrap();
    assert_eq!(db::runs::mark_cancelled(&mut tx, &run_id).await.unwrap(), 1);
    assert_eq!(jobs::cancel_for_run(&mut tx, &run_id, 0).await.unwrap(), 2);
    tx.commit().await.unwrap();
    let answer = heartbeat(&pool, &timings(), &lease.job.job_id, &beat)
        .await
        .unwrap();
    assert_eq!(answer.action, HeartbeatAction::Cancel);
    assert!(matches!(
        complete(&pool, &lease.job.job_id, &done(&lease)).await,
        Err(DbError::Conflict(_))
    ));
}
}

crate::db::conformance! {
async fn a_release_requeues_without_counting_an_attempt(pool) {
    lift_run(&pool, &["a"]).await;
    let w = worker(&pool, "w").await;
    let lease = claim(&pool, &timings(), &w).await.unwrap().unwrap();
    let token = Release {
        lease_token: lease.lease_token.clone(),
    };
    release(&pool, &lease.job.job_id, &token).await.unwrap();
    assert!(matches!(
        release(&pool, &lease.job.job_id, &token).await,
        Err(DbError::Conflict(_))
    ));
    let again = claim(&pool, &timings(), &w).await.unwrap().unwrap();
    assert_eq!(
        (again.job.job_id.as_str(), again.attempt),
        (lease.job.job_id.as_str(), 0)
    );
}
}

crate::db::conformance! {
async fn an_unknown_worker_cannot_claim(pool) {
    lift_run(&pool, &["a"]).await;
    assert!(matches!(
        claim(&pool, &timings(), "ghost").await,
        Err(DbError::NotFound(_))
    ));
}
}
