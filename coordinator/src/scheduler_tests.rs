//! Scheduler tests on fresh databases: idempotent submission, shared jobs across runs, the
//! cache, the DAG's shape and the request validation.

use super::*;
use crate::db::{jobs, results};
use crate::test_support::{register, request};
use nrgs_schemas::api::{InputRole, JobSpec, SweepGrid};
use nrgs_schemas::artifact::keys;
use nrgs_schemas::stage::LiftParams;
use nrgs_schemas::{DatasetName, JobState};

/// [`super::submit`] over an empty store: every scene's files digest to the empty listing's.
async fn submit(
    pool: &Pool,
    request: &RunRequest,
    max_attempts: u32,
) -> Result<RunCreated, ScheduleError> {
    let store = Store::open("memory://").unwrap();
    crate::scheduler::submit(pool, &store, request, max_attempts).await
}

async fn jobs_by_stage(pool: &Pool) -> BTreeMap<String, Vec<jobs::JobRow>> {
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

crate::db::conformance! {
async fn a_sweep_expands_into_one_ingest_and_lift_per_scene_and_two_jobs_per_trial(pool) {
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
        keys::lift(
            &gaussians.cache_key,
            &LiftParams::default(),
            lift.files.as_deref()
        )
    );
    assert!(
        lift.files.is_some(),
        "a registered dataset's files are digested"
    );
}
}

crate::db::conformance! {
async fn submitting_the_same_run_twice_creates_no_second_set_of_work(pool) {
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
}

crate::db::conformance! {
async fn two_runs_share_one_ingest_and_lift_per_scene(pool) {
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
    let lift_runs: i64 = sqlx::query_scalar("SELECT count(*) FROM run_jobs WHERE job_id = $1")
        .bind(&jobs["lift"][0].id)
        .fetch_one(&pool)
        .await
        .unwrap();
    assert_eq!(lift_runs, 2);
}
}

crate::db::conformance! {
async fn a_committed_artifact_makes_its_job_start_succeeded(pool) {
    register(&pool, "synth", &["a"]).await;
    let dataset = DatasetName::new("synth").unwrap();
    let scene = SceneName::new("a").unwrap();
    let empty = Store::open("memory://").unwrap();
    let files = nrgs_store::dataset_files::scene_files(&empty, &dataset, &scene)
        .await
        .unwrap();
    let ingest_key = keys::ingest(
        &dataset,
        &scene,
        &Default::default(),
        files.ingest.as_deref(),
    );
    let mut tx = crate::db::begin_write(&pool).await.unwrap();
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
    // Made from the params, the names hide the field that differs: the message says so.
    let hidden = message(serde_json::json!({"dataset": "d", "trials": [
        {"params": {"epochs": 10}}, {"params": {"epochs": 20}}]}));
    assert!(
        hidden.contains("both named \"g3_l1_shared_s0\"") && hidden.contains("its own \"name\""),
        "{hidden}"
    );
    assert!(
        message(serde_json::json!({"dataset": "d", "trials": [{"name": "../x"}]}))
            .contains("trial name")
    );
    let grid = SweepGrid::over(vec![f64::NAN], vec![1.0], Default::default());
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

crate::db::conformance! {
/// Found by trying it: replacing `point_cloud.ply` after a committed ingest was silently a
/// cache hit. A changed file is a new run whose stages from the first one reading it on are
/// new artifacts; the same request over the same files is still the same run.
async fn a_replaced_input_file_is_a_new_artifact_not_a_stale_cache_hit(pool) {
    register(&pool, "real", &["a"]).await;
    let store = Store::open("memory://").unwrap();
    let put = |relative: &str, bytes: &'static [u8]| {
        let store = store.clone();
        let key = format!("datasets/real/a/{relative}");
        async move {
            store
                .put(&key, bytes::Bytes::from_static(bytes))
                .await
                .unwrap()
        }
    };
    put("point_cloud.ply", b"ply one").await;
    put("language_features/frame_00001_f.npy", b"f").await;
    let run = request(serde_json::json!({"dataset": "real", "baseline": true}));
    let first = crate::scheduler::submit(&pool, &store, &run, 3).await.unwrap();
    let again = crate::scheduler::submit(&pool, &store, &run, 3).await.unwrap();
    assert_eq!(
        (again.run_id.as_str(), again.created),
        (first.run_id.as_str(), false)
    );
    let keys_of = |stage: &'static str| {
        let pool = pool.clone();
        async move {
            let mut keys: Vec<String> =
                sqlx::query_scalar("SELECT cache_key FROM jobs WHERE stage = $1")
                    .bind(stage)
                    .fetch_all(&pool)
                    .await
                    .unwrap();
            keys.sort();
            keys
        }
    };
    let (ingest, lift) = (keys_of("ingest").await, keys_of("lift").await);
    assert_eq!((ingest.len(), lift.len()), (1, 1));
    // A new feature file: the ingest is shared, the lift and the evaluation are new.
    put("language_features/frame_00002_f.npy", b"g").await;
    let second = crate::scheduler::submit(&pool, &store, &run, 3).await.unwrap();
    assert!(second.created && second.run_id != first.run_id);
    assert_eq!(keys_of("ingest").await, ingest);
    assert_eq!(keys_of("lift").await.len(), 2);
    assert_eq!(keys_of("evaluate").await.len(), 2);
    // A replaced PLY: everything is new.
    put("point_cloud.ply", b"ply two").await;
    let third = crate::scheduler::submit(&pool, &store, &run, 3).await.unwrap();
    assert!(third.created);
    assert_eq!(keys_of("ingest").await.len(), 2);
    assert_eq!(keys_of("lift").await.len(), 3);
}
}

#[test]
fn a_grid_over_epochs_and_hidden_width_names_each_trial_by_its_swept_values() {
    let scenes = vec!["a".to_string()];
    let plan = normalize(
        &request(
            serde_json::json!({"dataset": "d", "seeds": [0, 1], "grid": {
            "gamma": [3], "lambda_cos": [1], "epochs": [10, 20], "hidden_width": [64, 128]}}),
        ),
        &scenes,
    )
    .unwrap();
    let names: Vec<&str> = plan.trials.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(names.len(), 1 + 2 * 2 * 2, "{names:?}");
    assert!(names.contains(&"g3_l1_shared_e20_w64_s1"), "{names:?}");
    for trial in plan.trials.iter().filter(|t| t.params.is_some()) {
        let params = trial.params.as_ref().unwrap();
        assert_eq!(
            RegularizeParams::from_trial_name(&trial.name, &RegularizeParams::default()).unwrap(),
            *params,
            "{}",
            trial.name
        );
    }
    // A grid over γ and λ_cos only keeps its names.
    let plain = normalize(
        &request(serde_json::json!({"dataset": "d", "grid": {"gamma": [3], "lambda_cos": [1]}})),
        &scenes,
    )
    .unwrap();
    assert_eq!(plain.trials[1].name, "g3_l1_shared_s0");
    // Every axis counts toward the limits.
    let wide: Vec<u32> = (1..=101).collect();
    let error = normalize(
        &request(serde_json::json!({"dataset": "d", "grid": {"gamma": [3], "lambda_cos": [1], "epochs": wide}})),
        &scenes,
    )
    .map_or_else(|e| e.to_string(), |_| "accepted".to_string());
    assert!(error.contains("grid.epochs has 101 values"), "{error}");
    let error = normalize(
        &request(serde_json::json!({"dataset": "d", "grid": {"gamma": [3], "lambda_cos": [1],
            "epochs": [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11], "hidden_width": [8, 16, 24, 32, 40, 48, 56, 64, 72, 80],
            "num_blocks": [1, 2, 3, 4, 5, 6, 7, 8, 9, 10], "batch_size": [2]}})),
        &scenes,
    )
    .map_or_else(|e| e.to_string(), |_| "accepted".to_string());
    assert!(error.contains("MAX_TRIALS_PER_RUN"), "{error}");
}
