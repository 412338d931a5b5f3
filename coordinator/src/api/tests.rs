//! In-process API tests with `oneshot` (no socket): auth, bad requests (4xx with a clear
//! message, database unchanged), and the happy path of the resources.

use crate::app::app;
use crate::config::Timings;
use crate::state::AppState;
use axum::body::Body;
use axum::http::{Request, StatusCode};
use http_body_util::BodyExt;
use tower::ServiceExt;

pub(super) const TOKEN: &str = "test-token-123";

/// The app's state on a fresh SQLite file (tests that are not about the database).
pub(super) async fn state() -> (tempfile::TempDir, AppState) {
    let (dir, pool) = crate::db::open_temp().await;
    (dir, state_on(pool))
}

/// The app's state on a database (each test gets a fresh one per backend).
pub(super) fn state_on(pool: crate::db::Pool) -> AppState {
    let mut state = AppState::new(
        pool,
        Timings::for_tests(60_000),
        TOKEN,
        nrgs_store::Store::open("memory://").unwrap(),
    );
    state.max_body_bytes = 64 * 1024;
    state
}

pub(super) async fn call(
    state: &AppState,
    method: &str,
    uri: &str,
    token: Option<&str>,
    body: &str,
) -> (StatusCode, String) {
    let mut request = Request::builder()
        .method(method)
        .uri(uri)
        .header("content-type", "application/json");
    if let Some(token) = token {
        request = request.header("authorization", format!("Bearer {token}"));
    }
    let response = app(state.clone())
        .oneshot(request.body(Body::from(body.to_string())).unwrap())
        .await
        .unwrap();
    let status = response.status();
    let bytes = response.into_body().collect().await.unwrap().to_bytes();
    (status, String::from_utf8_lossy(&bytes).into_owned())
}

pub(super) async fn post(state: &AppState, uri: &str, body: &str) -> (StatusCode, String) {
    call(state, "POST", uri, Some(TOKEN), body).await
}

pub(super) async fn row_counts(state: &AppState) -> Vec<i64> {
    let mut counts = Vec::new();
    for table in ["datasets", "scenes", "runs", "trials", "jobs", "workers"] {
        let query = match table {
            "datasets" => "SELECT count(*) FROM datasets",
            "scenes" => "SELECT count(*) FROM scenes",
            "runs" => "SELECT count(*) FROM runs",
            "trials" => "SELECT count(*) FROM trials",
            "jobs" => "SELECT count(*) FROM jobs",
            _ => "SELECT count(*) FROM workers",
        };
        counts.push(
            sqlx::query_scalar(query)
                .fetch_one(&state.pool)
                .await
                .unwrap(),
        );
    }
    counts
}

crate::db::conformance! {
async fn mutating_calls_need_the_right_token(pool) {
    let state = state_on(pool);
    let body = r#"{"name": "synth", "scenes": ["a"]}"#;
    let (status, text) = call(&state, "POST", "/api/datasets", None, body).await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    assert!(text.contains("missing bearer token"), "{text}");
    let (status, text) = call(&state, "POST", "/api/datasets", Some("wrong-token-1"), body).await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    assert!(text.contains("wrong bearer token"), "{text}");
    let (status, _) = call(&state, "POST", "/api/workers", None, "{}").await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    // Reads need it too unless the coordinator listens on loopback.
    let (status, _) = call(&state, "GET", "/api/runs", None, "").await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    assert_eq!(row_counts(&state).await, vec![0; 6]);
    let (status, _) = call(&state, "GET", "/healthz", None, "").await;
    assert_eq!(status, StatusCode::OK);
    let mut open = state.clone();
    open.open_reads = true;
    let (status, _) = call(&open, "GET", "/api/runs", None, "").await;
    assert_eq!(status, StatusCode::OK);
}
}

crate::db::conformance! {
async fn bad_requests_get_4xx_with_a_clear_message_and_change_nothing(pool) {
    let state = state_on(pool);
    let (status, _) = post(
        &state,
        "/api/datasets",
        r#"{"name": "synth", "scenes": ["a"]}"#,
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let before = row_counts(&state).await;
    let cases: &[(&str, &str, StatusCode, &str)] = &[
        (
            "/api/runs",
            r#"{"dataset": "synth""#,
            StatusCode::BAD_REQUEST,
            "EOF",
        ),
        (
            "/api/runs",
            r#"{"dataset": "synth", "sceens": "all"}"#,
            StatusCode::BAD_REQUEST,
            "unknown field",
        ),
        (
            "/api/runs",
            r#"{"dataset": "synth", "trials": [{"params": {"gamma": NaN}}]}"#,
            StatusCode::BAD_REQUEST,
            "expected value",
        ),
        (
            "/api/runs",
            r#"{"dataset": "synth", "trials": [{"params": {"gamma": -1}}]}"#,
            StatusCode::BAD_REQUEST,
            "gamma must be a finite number >= 0",
        ),
        (
            "/api/runs",
            r#"{"dataset": "synth", "grid": {"gamma": [-0.5], "lambda_cos": [1]}}"#,
            StatusCode::BAD_REQUEST,
            "gamma",
        ),
        (
            "/api/runs",
            r#"{"dataset": "nope"}"#,
            StatusCode::NOT_FOUND,
            "unknown dataset",
        ),
        (
            "/api/runs",
            r#"{"dataset": "synth", "scenes": {"only": ["../x"]}}"#,
            StatusCode::BAD_REQUEST,
            "scene name",
        ),
        (
            "/api/runs",
            r#"{"dataset": "synth", "scenes": {"only": ["b"]}}"#,
            StatusCode::BAD_REQUEST,
            "unknown scene",
        ),
        (
            "/api/runs",
            r#"{"dataset": "../etc"}"#,
            StatusCode::BAD_REQUEST,
            "dataset name",
        ),
        (
            "/api/datasets",
            r#"{"name": "x", "scenes": ["../x"]}"#,
            StatusCode::BAD_REQUEST,
            "scene name",
        ),
        (
            "/api/sweeps",
            r#"{"dataset": "synth"}"#,
            StatusCode::BAD_REQUEST,
            "needs a grid",
        ),
        (
            "/api/leases",
            r#"{"worker_id": "ghost"}"#,
            StatusCode::NOT_FOUND,
            "not registered",
        ),
        (
            "/api/jobs/nope/heartbeat",
            r#"{"lease_token": "x"}"#,
            StatusCode::NOT_FOUND,
            "job",
        ),
        (
            "/api/jobs/nope/retry",
            "",
            StatusCode::NOT_FOUND,
            "unknown job",
        ),
        (
            "/api/runs/nope/cancel",
            "",
            StatusCode::NOT_FOUND,
            "unknown run",
        ),
    ];
    for (uri, body, expected, needle) in cases {
        let (status, text) = post(&state, uri, body).await;
        assert_eq!(status, *expected, "{uri} {body}: {text}");
        let error: nrgs_schemas::api::ErrorBody = serde_json::from_str(&text).unwrap();
        assert!(
            error.message.contains(needle),
            "{uri} {body}: {}",
            error.message
        );
    }
    let big = format!(
        r#"{{"dataset": "synth", "pad": "{}"}}"#,
        "x".repeat(100_000)
    );
    let (status, _) = post(&state, "/api/runs", &big).await;
    assert_eq!(status, StatusCode::PAYLOAD_TOO_LARGE);
    let (status, _) = call(&state, "GET", "/api/results?limit=0", Some(TOKEN), "").await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
    let (status, _) = call(&state, "GET", "/api/nothing", Some(TOKEN), "").await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    assert_eq!(
        row_counts(&state).await,
        before,
        "the database is unchanged"
    );
}
}

crate::db::conformance! {
async fn a_run_over_rest_from_submission_to_lease_and_results(pool) {
    let state = state_on(pool);
    post(
        &state,
        "/api/datasets",
        r#"{"name": "synth", "scenes": ["a", "b"]}"#,
    )
    .await;
    let (status, text) = call(&state, "GET", "/api/datasets/synth/scenes", Some(TOKEN), "").await;
    assert_eq!((status, text.as_str()), (StatusCode::OK, r#"["a","b"]"#));
    let run = r#"{"dataset": "synth", "grid": {"gamma": [0, 3], "lambda_cos": [1]}}"#;
    let (status, text) = post(&state, "/api/sweeps", run).await;
    assert_eq!(status, StatusCode::OK, "{text}");
    let created: nrgs_schemas::api::RunCreated = serde_json::from_str(&text).unwrap();
    assert_eq!((created.num_jobs, created.num_trials), (2 + 2 + 4 + 6, 3));
    let (_, again) = post(&state, "/api/runs", run).await;
    assert!(again.contains(r#""created":false"#), "{again}");
    let (status, text) = call(
        &state,
        "GET",
        &format!("/api/runs/{}", created.run_id),
        Some(TOKEN),
        "",
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let info: nrgs_schemas::api::RunInfo = serde_json::from_str(&text).unwrap();
    assert_eq!(
        (info.state.as_str(), info.jobs.queued, info.jobs.blocked),
        ("active", 2, 12)
    );

    let (_, text) = post(
        &state,
        "/api/workers",
        r#"{"name": "w", "threads": 1, "stages": ["ingest"]}"#,
    )
    .await;
    let worker: nrgs_schemas::api::WorkerInfo = serde_json::from_str(&text).unwrap();
    let (_, text) = post(
        &state,
        "/api/leases",
        &format!(r#"{{"worker_id": "{}"}}"#, worker.id),
    )
    .await;
    let lease: nrgs_schemas::api::LeaseResponse = serde_json::from_str(&text).unwrap();
    let lease = lease.lease.unwrap();
    assert_eq!(lease.job.stage, nrgs_schemas::Stage::Ingest);
    let job_uri = format!("/api/jobs/{}", lease.job.job_id);
    let (status, _) = post(&state, &format!("{job_uri}/complete"), &format!(
        r#"{{"lease_token": "{}", "manifest_key": "{}", "metrics": [{{"metric": "seconds", "value": 1.5}}]}}"#,
        "f".repeat(64), lease.job.output.manifest_key())).await;
    assert_eq!(status, StatusCode::CONFLICT);
    state
        .store
        .put(
            &lease.job.output.manifest_key(),
            bytes::Bytes::from_static(b"{}"),
        )
        .await
        .unwrap();
    let (status, text) = post(
        &state,
        &format!("{job_uri}/complete"),
        &format!(
            r#"{{"lease_token": "{}", "manifest_key": "{}"}}"#,
            lease.lease_token,
            lease.job.output.manifest_key()
        ),
    )
    .await;
    assert_eq!(status, StatusCode::NO_CONTENT, "{text}");
    let (_, text) = call(&state, "GET", &job_uri, Some(TOKEN), "").await;
    assert!(text.contains(r#""state":"succeeded""#), "{text}");
    let (_, text) = call(
        &state,
        "GET",
        "/api/jobs?stage=lift&state=queued",
        Some(TOKEN),
        "",
    )
    .await;
    let queued: Vec<nrgs_schemas::api::JobInfo> = serde_json::from_str(&text).unwrap();
    assert_eq!(queued.len(), 1, "the finished ingest's lift is queued");
    // Only ingest jobs are given to an ingest-only worker.
    let (_, text) = post(
        &state,
        "/api/leases",
        &format!(r#"{{"worker_id": "{}"}}"#, worker.id),
    )
    .await;
    let next: nrgs_schemas::api::LeaseResponse = serde_json::from_str(&text).unwrap();
    assert_eq!(next.lease.unwrap().job.stage, nrgs_schemas::Stage::Ingest);

    let (status, text) = call(&state, "GET", "/api/results.csv", Some(TOKEN), "").await;
    assert_eq!(status, StatusCode::OK);
    assert!(text.starts_with("run_id,trial,scene,job_id,frame,query,metric,value\n"));
    let (_, text) = call(&state, "GET", "/metrics", Some(TOKEN), "").await;
    assert!(
        text.contains(r#"nrgs_jobs{stage="ingest",state="succeeded"} 1"#),
        "{text}"
    );
    assert!(text.contains("nrgs_lease_conflicts_total 1"), "{text}");
    let (_, text) = call(&state, "GET", "/api/openapi.json", None, "").await;
    let openapi: serde_json::Value = serde_json::from_str(&text).unwrap();
    for path in [
        "/api/runs",
        "/api/leases",
        "/api/jobs/{id}/heartbeat",
        "/api/sweeps/{id}/grid",
    ] {
        assert!(
            openapi["paths"].get(path).is_some(),
            "{path} missing from the OpenAPI document"
        );
    }
    let (status, text) = post(&state, &format!("/api/runs/{}/cancel", created.run_id), "").await;
    assert_eq!(status, StatusCode::OK, "{text}");
    assert!(text.contains(r#""state":"cancelled""#));
}
}

async fn synth_jobs_of(state: &AppState, dataset: &str) -> Vec<(String, String, String)> {
    sqlx::query_as(
        "SELECT id, scene, state FROM jobs WHERE stage = 'synth' AND dataset = $1 ORDER BY rowid",
    )
    .bind(dataset)
    .fetch_all(&state.pool)
    .await
    .unwrap()
}

async fn dependencies_of(state: &AppState, job: &str) -> Vec<String> {
    sqlx::query_scalar("SELECT depends_on FROM job_dependencies WHERE job_id = $1 ORDER BY 1")
        .bind(job)
        .fetch_all(&state.pool)
        .await
        .unwrap()
}

crate::db::conformance! {
async fn a_synth_request_registers_the_dataset_and_enqueues_a_job_per_scene(pool) {
    let state = state_on(pool);
    let body =
        r#"{"name": "gen", "scenes": 3, "params": {"seed": 4, "noise": {"missing_rate": 0.1}}}"#;
    let (status, text) = post(&state, "/api/datasets/synth", body).await;
    assert_eq!(status, StatusCode::OK, "{text}");
    let created: nrgs_schemas::api::SynthDatasetCreated = serde_json::from_str(&text).unwrap();
    assert!(created.created);
    assert_eq!(created.scenes, ["scene_000", "scene_001", "scene_002"]);
    assert_eq!(
        created.jobs.len(),
        4,
        "three scenes and the text embeddings"
    );
    let jobs = synth_jobs_of(&state, "gen").await;
    assert_eq!(
        jobs.iter().map(|j| j.0.clone()).collect::<Vec<_>>(),
        created.jobs
    );
    assert!(jobs.iter().all(|(_, _, state)| state == "queued"));
    let scenes: Vec<&str> = jobs.iter().map(|j| j.1.as_str()).collect();
    assert_eq!(scenes, ["scene_000", "scene_001", "scene_002", "scene_000"]);
    let row = crate::db::jobs::get(&state.pool, &created.jobs[1])
        .await
        .unwrap()
        .unwrap();
    let spec: nrgs_schemas::api::JobSpec = serde_json::from_str(&row.spec_json).unwrap();
    let nrgs_schemas::api::StageParams::Synth(task) = &spec.params else {
        panic!("{spec:?}");
    };
    assert_eq!(task.target, nrgs_schemas::synth::SynthTarget::Scene(1));
    assert_eq!((task.params.seed, task.params.num_scenes), (4, 3));
    assert_eq!(task.params.noise.missing_rate, 0.1);
    assert_eq!(
        spec.output.kind,
        nrgs_schemas::artifact::ArtifactKind::Synth
    );
    let (status, text) = call(&state, "GET", "/api/datasets/gen/scenes", Some(TOKEN), "").await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(text, r#"["scene_000","scene_001","scene_002"]"#);

    // The same request again: the same jobs, nothing new.
    let counts = row_counts(&state).await;
    let (status, text) = post(&state, "/api/datasets/synth", body).await;
    assert_eq!(status, StatusCode::OK, "{text}");
    let again: nrgs_schemas::api::SynthDatasetCreated = serde_json::from_str(&text).unwrap();
    assert!(!again.created);
    assert_eq!(again.jobs, created.jobs);
    assert_eq!(row_counts(&state).await, counts);

    // A run submitted before generation finished waits for it: each ingest on its scene's
    // synth job, each evaluate also on the text-embeddings job.
    let (status, text) = post(&state, "/api/runs", r#"{"dataset": "gen"}"#).await;
    assert_eq!(status, StatusCode::OK, "{text}");
    let ingests: Vec<(String, String, String)> =
        sqlx::query_as("SELECT id, scene, state FROM jobs WHERE stage = 'ingest' ORDER BY scene")
            .fetch_all(&state.pool)
            .await
            .unwrap();
    assert_eq!(ingests.len(), 3);
    for (index, (id, scene, job_state)) in ingests.iter().enumerate() {
        assert_eq!(job_state, "blocked", "{id}");
        assert_eq!(scene, &format!("scene_{index:03}"));
        assert_eq!(
            dependencies_of(&state, id).await,
            [created.jobs[index].clone()]
        );
    }
    let evaluates: Vec<String> = sqlx::query_scalar("SELECT id FROM jobs WHERE stage = 'evaluate'")
        .fetch_all(&state.pool)
        .await
        .unwrap();
    assert_eq!(evaluates.len(), 3);
    for id in &evaluates {
        assert!(
            dependencies_of(&state, id).await.contains(&created.jobs[3]),
            "{id}"
        );
    }

    // Scene 1's synth job succeeds: only its ingest is promoted.
    let now = crate::db::now_ms();
    let mut tx = crate::db::begin_write(&state.pool).await.unwrap();
    sqlx::query("UPDATE jobs SET state = 'succeeded' WHERE id = $1")
        .bind(&created.jobs[1])
        .execute(&mut **tx)
        .await
        .unwrap();
    let promoted = crate::db::jobs::promote_dependents(&mut tx, &created.jobs[1], now)
        .await
        .unwrap();
    tx.commit().await.unwrap();
    assert_eq!(promoted, 1);
    let states: Vec<String> =
        sqlx::query_scalar("SELECT state FROM jobs WHERE stage = 'ingest' ORDER BY scene")
            .fetch_all(&state.pool)
            .await
            .unwrap();
    assert_eq!(states, ["blocked", "queued", "blocked"]);
}
}

crate::db::conformance! {
async fn bad_synth_requests_get_400_or_409_and_write_nothing(pool) {
    let state = state_on(pool);
    let (status, _) = post(
        &state,
        "/api/datasets",
        r#"{"name": "real", "scenes": ["a"]}"#,
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let (status, _) = post(
        &state,
        "/api/datasets/synth",
        r#"{"name": "gen", "scenes": 1}"#,
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let before = row_counts(&state).await;
    let cases: &[(&str, StatusCode, &str)] = &[
        (
            r#"{"name": "x", "scenes": 2, "params": {"noise": {"missing_rate": 1.5}}}"#,
            StatusCode::BAD_REQUEST,
            "noise.missing_rate must be in [0, 1], got 1.5",
        ),
        (
            r#"{"name": "x", "scenes": 2, "params": {"floater_fraction": 2}}"#,
            StatusCode::BAD_REQUEST,
            "floater_fraction must be in [0, 1]",
        ),
        (
            r#"{"name": "x", "scenes": 0}"#,
            StatusCode::BAD_REQUEST,
            "num_scenes must be in 1..=1000, got 0",
        ),
        (
            r#"{"name": "x", "scenes": 1001}"#,
            StatusCode::BAD_REQUEST,
            "num_scenes must be in 1..=1000",
        ),
        (
            r#"{"name": "../x", "scenes": 1}"#,
            StatusCode::BAD_REQUEST,
            "dataset name",
        ),
        (
            r#"{"name": "x y", "scenes": 1}"#,
            StatusCode::BAD_REQUEST,
            "dataset name",
        ),
        (
            r#"{"name": "x", "scenes": 1, "params": {"sed": 1}}"#,
            StatusCode::BAD_REQUEST,
            "unknown field",
        ),
        (r#"{"name": "x"}"#, StatusCode::BAD_REQUEST, "scenes"),
        (
            r#"{"name": "real", "scenes": 1}"#,
            StatusCode::CONFLICT,
            "not generated by synth",
        ),
        (
            r#"{"name": "gen", "scenes": 2}"#,
            StatusCode::CONFLICT,
            "other synth params",
        ),
    ];
    for (body, expected, needle) in cases {
        let (status, text) = post(&state, "/api/datasets/synth", body).await;
        assert_eq!(status, *expected, "{body}: {text}");
        let error: nrgs_schemas::api::ErrorBody = serde_json::from_str(&text).unwrap();
        assert!(error.message.contains(needle), "{body}: {}", error.message);
        assert_eq!(row_counts(&state).await, before, "{body} wrote rows");
    }
}
}

crate::db::conformance! {
async fn a_datasets_protocol_is_fixed_at_registration_and_reaches_its_evaluations(pool) {
    let state = state_on(pool);
    let (status, text) = post(
        &state,
        "/api/datasets",
        r#"{"name": "lerf", "scenes": ["ramen"], "protocol": "langsplat"}"#,
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{text}");
    assert!(text.contains(r#""protocol":"langsplat""#), "{text}");
    // Again with the same protocol adds scenes; with another it is refused.
    let (status, _) = post(
        &state,
        "/api/datasets",
        r#"{"name": "lerf", "scenes": ["teatime"], "protocol": "langsplat"}"#,
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let (status, text) = post(&state, "/api/datasets", r#"{"name": "lerf", "scenes": ["x"]}"#).await;
    assert_eq!(status, StatusCode::CONFLICT, "{text}");
    assert!(text.contains("protocol langsplat, not nrgs"), "{text}");
    let (status, text) = post(
        &state,
        "/api/datasets",
        r#"{"name": "lerf", "scenes": ["x"], "protocol": "occam"}"#,
    )
    .await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{text}");
    let (_, text) = call(&state, "GET", "/api/datasets", Some(TOKEN), "").await;
    assert!(
        text.contains(r#""scenes":["ramen","teatime"],"protocol":"langsplat""#),
        "{text}"
    );

    // A run's evaluations carry the dataset's protocol; a contradicting request is refused.
    let (status, text) = post(
        &state,
        "/api/runs",
        r#"{"dataset": "lerf", "evaluate": {"protocol": "nrgs"}, "grid": {"gamma": [0], "lambda_cos": [1]}}"#,
    )
    .await;
    // nrgs is the default: it cannot be told apart from "not given", so it is accepted.
    assert_eq!(status, StatusCode::OK, "{text}");
    let created: nrgs_schemas::api::RunCreated = serde_json::from_str(&text).unwrap();
    let specs: Vec<String> =
        sqlx::query_scalar("SELECT spec_json FROM jobs WHERE stage = 'evaluate'")
            .fetch_all(&state.pool)
            .await
            .unwrap();
    assert_eq!(specs.len(), 4, "2 scenes × (baseline + 1 trial)");
    assert!(
        specs.iter().all(|s| s.contains(r#""protocol":"langsplat""#)),
        "{specs:?}"
    );
    let (_, text) = call(&state, "GET", &format!("/api/runs/{}", created.run_id), Some(TOKEN), "").await;
    assert!(text.contains(r#""protocol":"langsplat""#), "{text}");
    let (_, csv) = call(
        &state,
        "GET",
        &format!("/api/runs/{}/results.csv", created.run_id),
        Some(TOKEN),
        "",
    )
    .await;
    assert!(csv.starts_with("run_id,dataset,protocol,trial,"), "{csv}");

    post(&state, "/api/datasets", r#"{"name": "synth", "scenes": ["a"]}"#).await;
    let (status, text) = post(
        &state,
        "/api/runs",
        r#"{"dataset": "synth", "evaluate": {"protocol": "langsplat"}}"#,
    )
    .await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{text}");
    assert!(text.contains("contradicts dataset") && text.contains("protocol nrgs"), "{text}");
}
}

crate::db::conformance! {
async fn a_worker_that_deregisters_is_listed_as_left_and_leases_nothing(pool) {
    let state = state_on(pool);
    let (status, text) = post(
        &state,
        "/api/workers",
        r#"{"name": "w1", "threads": 1, "stages": ["lift"]}"#,
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{text}");
    let worker: nrgs_schemas::api::WorkerInfo = serde_json::from_str(&text).unwrap();
    assert_eq!(worker.left_at_ms, None);
    let uri = format!("/api/workers/{}", worker.id);
    // Without the token: refused, and nothing changes.
    let (status, _) = call(&state, "DELETE", &uri, None, "").await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    let (status, text) = call(&state, "DELETE", &uri, Some(TOKEN), "").await;
    assert_eq!(status, StatusCode::OK, "{text}");
    let left: nrgs_schemas::api::WorkerInfo = serde_json::from_str(&text).unwrap();
    let first = left.left_at_ms.expect("the time it left");
    assert!(first >= worker.registered_at_ms);
    // Leaving again keeps the first time.
    tokio::time::sleep(std::time::Duration::from_millis(5)).await;
    let (status, text) = call(&state, "DELETE", &uri, Some(TOKEN), "").await;
    assert_eq!(status, StatusCode::OK, "{text}");
    let again: nrgs_schemas::api::WorkerInfo = serde_json::from_str(&text).unwrap();
    assert_eq!(again.left_at_ms, Some(first));
    // It is listed with the time, and leases nothing more.
    let (_, text) = call(&state, "GET", "/api/workers", Some(TOKEN), "").await;
    let listed: Vec<nrgs_schemas::api::WorkerInfo> = serde_json::from_str(&text).unwrap();
    assert_eq!(listed.len(), 1);
    assert_eq!(listed[0].left_at_ms, Some(first));
    let body = format!(r#"{{"worker_id": "{}", "wait_ms": 0}}"#, worker.id);
    let (status, text) = post(&state, "/api/leases", &body).await;
    assert_eq!(status, StatusCode::NOT_FOUND, "{text}");
    assert!(text.contains("not registered"), "{text}");
    // An unknown worker: 404 naming it.
    let (status, text) = call(&state, "DELETE", "/api/workers/worker-nope", Some(TOKEN), "").await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    assert!(text.contains("worker-nope"), "{text}");
    // The metric counts registered workers only.
    let (_, text) = call(&state, "GET", "/metrics", Some(TOKEN), "").await;
    assert!(text.contains("\nnrgs_workers 0\n"), "{text}");
}
}
