//! Scheduler tests on fresh databases: idempotent submission, shared jobs across runs, the
//! cache, the DAG's shape and the request validation.

use super::*;
use crate::db::{jobs, open_temp, results};
use crate::test_support::{register, request};
use nrgs_schemas::api::{InputRole, JobSpec, SweepGrid};
use nrgs_schemas::artifact::keys;
use nrgs_schemas::stage::LiftParams;
use nrgs_schemas::{DatasetName, JobState};

async fn jobs_by_stage(pool: &SqlitePool) -> BTreeMap<String, Vec<jobs::JobRow>> {
    let mut out: BTreeMap<String, Vec<jobs::JobRow>> = BTreeMap::new();
    let all = jobs::list(
        pool,
        &jobs::JobFilter {
            limit: 10_000,
            ..Default::default()
        },
    )
    .await
    .unwrap();
    for job in all {
        out.entry(job.stage.as_str().to_string())
            .or_default()
            .push(job);
    }
    out
}

#[tokio::test]
async fn a_sweep_expands_into_one_ingest_and_lift_per_scene_and_two_jobs_per_trial() {
    let (_dir, pool) = open_temp().await;
    register(&pool, "synth", &["a", "b"]).await;
    let sweep = request(serde_json::json!({
        "dataset": "synth",
        "grid": {"gamma": [0.0, 3.0], "lambda_cos": [0.5, 1.0]},
    }));
    let created = submit(&pool, &sweep, 3).await.unwrap();
    assert!(created.created);
    assert_eq!(created.num_trials, 5, "4 grid trials and the baseline");
    let jobs = jobs_by_stage(&pool).await;
    assert_eq!(jobs["ingest"].len(), 2);
    assert_eq!(jobs["lift"].len(), 2);
    assert_eq!(jobs["regularize"].len(), 8);
    assert_eq!(jobs["evaluate"].len(), 10);
    assert_eq!(created.num_jobs, 22);
    assert!(jobs["ingest"].iter().all(|j| j.state == JobState::Queued));
    assert!(jobs["lift"].iter().all(|j| j.state == JobState::Blocked));
    // Every job's spec names the cache key the stages compute.
    for job in jobs.values().flatten() {
        let spec: JobSpec = serde_json::from_str(&job.spec_json).unwrap();
        assert_eq!(spec.output.cache_key.as_str(), job.cache_key);
        assert_eq!(spec.job_id, job.id);
    }
    let lift: JobSpec = serde_json::from_str(&jobs["lift"][0].spec_json).unwrap();
    let gaussians = lift.inputs.get(InputRole::Gaussians).cloned().unwrap();
    assert_eq!(
        lift.output.cache_key,
        keys::lift(&gaussians.cache_key, &LiftParams::default())
    );
}

#[tokio::test]
async fn submitting_the_same_run_twice_creates_no_second_set_of_work() {
    let (_dir, pool) = open_temp().await;
    register(&pool, "synth", &["a", "b"]).await;
    let first = request(serde_json::json!({
        "dataset": "synth", "scenes": {"only": ["b", "a"]},
        "trials": [{"params": {"gamma": 1.0}}],
    }));
    // Same work, spelt differently: scenes in another order, "all", priority changed.
    let second = request(serde_json::json!({
        "dataset": "synth", "scenes": "all", "priority": 5,
        "trials": [{"params": {"gamma": 1.0}}, {"params": {"gamma": 1.0}}],
    }));
    let a = submit(&pool, &first, 3).await.unwrap();
    let b = submit(&pool, &second, 3).await.unwrap();
    assert!(a.created);
    assert!(!b.created);
    assert_eq!(a.run_id, b.run_id);
    let total: usize = jobs_by_stage(&pool).await.values().map(Vec::len).sum();
    assert_eq!(total as u64, a.num_jobs);
    assert_eq!(db::runs::list(&pool, 10).await.unwrap().len(), 1);
}

#[tokio::test]
async fn two_runs_share_one_ingest_and_lift_per_scene() {
    let (_dir, pool) = open_temp().await;
    register(&pool, "synth", &["a"]).await;
    let one = submit(
        &pool,
        &request(serde_json::json!({"dataset": "synth", "trials": [{"params": {"gamma": 0.0}}]})),
        3,
    )
    .await
    .unwrap();
    let two = submit(
        &pool,
        &request(serde_json::json!({"dataset": "synth", "trials": [{"params": {"gamma": 3.0}}]})),
        3,
    )
    .await
    .unwrap();
    assert_ne!(one.run_id, two.run_id);
    let jobs = jobs_by_stage(&pool).await;
    assert_eq!(jobs["ingest"].len(), 1);
    assert_eq!(jobs["lift"].len(), 1);
    // The baseline evaluate is the same job for both runs too.
    assert_eq!(jobs["evaluate"].len(), 3);
    assert_eq!(jobs["regularize"].len(), 2);
    let lift_runs: i64 = sqlx::query_scalar("SELECT count(*) FROM run_jobs WHERE job_id = ?")
        .bind(&jobs["lift"][0].id)
        .fetch_one(&pool)
        .await
        .unwrap();
    assert_eq!(lift_runs, 2);
}

#[tokio::test]
async fn a_committed_artifact_makes_its_job_start_succeeded() {
    let (_dir, pool) = open_temp().await;
    register(&pool, "synth", &["a"]).await;
    let dataset = DatasetName::new("synth").unwrap();
    let scene = SceneName::new("a").unwrap();
    let ingest_key = keys::ingest(&dataset, &scene, &Default::default());
    let mut tx = pool.begin().await.unwrap();
    results::insert_artifact(
        &mut tx,
        ingest_key.as_str(),
        "ingest",
        ("synth", "a"),
        "artifacts/synth/a/gaussians/x/manifest.json",
        "earlier-job",
        1,
    )
    .await
    .unwrap();
    tx.commit().await.unwrap();
    let run = request(serde_json::json!({"dataset": "synth", "baseline": false}));
    submit(&pool, &run, 3).await.unwrap();
    let jobs = jobs_by_stage(&pool).await;
    assert_eq!(jobs["ingest"][0].state, JobState::Succeeded);
    assert_eq!(
        jobs["lift"][0].state,
        JobState::Queued,
        "its input is already there"
    );
}

#[test]
fn requests_with_bad_values_are_refused_with_a_clear_message() {
    let scenes = vec!["a".to_string()];
    let message = |json: serde_json::Value| match normalize(&request(json), &scenes) {
        Err(ScheduleError::Invalid(message)) => message,
        other => panic!("expected a refusal, got {other:?}"),
    };
    assert!(
        message(serde_json::json!({"dataset": "d", "trials": [{"params": {"gamma": -1.0}}]}))
            .contains("gamma")
    );
    assert!(
        message(serde_json::json!({"dataset": "d", "scenes": {"only": ["b"]}}))
            .contains("unknown scene")
    );
    assert!(message(serde_json::json!({"dataset": "d", "seeds": []})).contains("seeds"));
    assert!(
        message(serde_json::json!({"dataset": "d", "trials": [{"name": "baseline"}]}))
            .contains("reserved")
    );
    assert!(
        message(serde_json::json!({"dataset": "d", "trials": [
        {"name": "t", "params": {"gamma": 1.0}}, {"name": "t", "params": {"gamma": 2.0}}]}))
        .contains("both named")
    );
    assert!(
        message(serde_json::json!({"dataset": "d", "trials": [{"name": "../x"}]}))
            .contains("trial name")
    );
    let grid = SweepGrid {
        gamma: vec![f64::NAN],
        lambda_cos: vec![1.0],
        variants: vec![Default::default()],
        variance_weighted: vec![true],
        base: Default::default(),
    };
    let mut nan = request(serde_json::json!({"dataset": "d"}));
    nan.grid = Some(grid);
    assert!(
        matches!(normalize(&nan, &scenes), Err(ScheduleError::Invalid(m)) if m.contains("gamma"))
    );
}

#[test]
fn seeds_multiply_trials_and_names_follow_the_params() {
    let plan = normalize(
        &request(serde_json::json!({
            "dataset": "d", "seeds": [0, 1], "baseline": false,
            "grid": {"gamma": [0.0, 3.0], "lambda_cos": [1.0]},
        })),
        &["a".to_string()],
    )
    .unwrap();
    let names: Vec<&str> = plan.trials.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "g0_l1_shared_s0",
            "g0_l1_shared_s1",
            "g3_l1_shared_s0",
            "g3_l1_shared_s1"
        ]
    );
}
