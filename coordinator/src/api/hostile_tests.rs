//! The findings of issue 21 ("tried as an attacker and a careless user would"), each with the
//! request that showed it: a large grid, sizes that kill a worker, a completion without its
//! artifact, long failure messages, and the smaller holes of the API (token scheme case,
//! progress past its total, a negative offset, unknown filter values, the OpenAPI document).

use super::tests::{TOKEN, call, post, row_counts, state_on};
use crate::state::AppState;
use axum::http::StatusCode;
use bytes::Bytes;
use nrgs_schemas::api::{ErrorBody, LeaseResponse, WorkerInfo};
use std::time::Instant;

async fn registered(state: &AppState) {
    let (status, text) = post(
        state,
        "/api/datasets",
        r#"{"name": "synth", "scenes": ["a", "b"]}"#,
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{text}");
}

fn message(text: &str) -> String {
    serde_json::from_str::<ErrorBody>(text)
        .unwrap_or_else(|e| panic!("{e}: {text}"))
        .message
}

crate::db::conformance! {
/// A 200 × 200 grid made 80,003 jobs in a 45 s transaction during which heartbeats failed
/// ("database is locked"); 1000 × 1000 never answered. Both are refused at once, naming the
/// limit, and nothing is written.
async fn grids_past_the_limits_are_refused_at_once_and_write_nothing(pool) {
    let state = state_on(pool);
    registered(&state).await;
    let before = row_counts(&state).await;
    let values = |n: usize| (0..n).map(|i| i.to_string()).collect::<Vec<_>>().join(",");
    for (gamma, lambda, seeds, limit) in [
        (200, 200, 1, "MAX_GRID_AXIS_VALUES"),
        (1000, 1000, 1, "MAX_GRID_AXIS_VALUES"),
        (40, 30, 1, "MAX_TRIALS_PER_RUN"),
        (10, 10, 11, "MAX_TRIALS_PER_RUN"),
    ] {
        let body = format!(
            r#"{{"dataset": "synth", "seeds": [{}], "grid": {{"gamma": [{}], "lambda_cos": [{}]}}}}"#,
            values(seeds),
            values(gamma),
            values(lambda)
        );
        let started = Instant::now();
        let (status, text) = post(&state, "/api/runs", &body).await;
        assert_eq!(status, StatusCode::BAD_REQUEST, "{text}");
        assert!(
            message(&text).contains(limit),
            "{gamma}x{lambda}x{seeds}: {text}"
        );
        assert!(
            started.elapsed().as_secs_f64() < 2.0,
            "{:?}",
            started.elapsed()
        );
    }
    assert_eq!(row_counts(&state).await, before, "nothing written");
    // 1,000 trials (the limit) over 5 scenes would be 10,015 jobs: past MAX_JOBS_PER_RUN.
    register_wide(&state, 5).await;
    let before_wide = row_counts(&state).await;
    let body = format!(
        r#"{{"dataset": "wide", "grid": {{"gamma": [{}], "lambda_cos": [{}]}}}}"#,
        values(100),
        values(10)
    );
    let (status, text) = post(&state, "/api/runs", &body).await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{text}");
    assert!(message(&text).contains("MAX_JOBS_PER_RUN"), "{text}");
    assert_eq!(row_counts(&state).await, before_wide);
}
}

/// Registers the dataset `wide` of `num_scenes` scenes `s0`, `s1`, ….
async fn register_wide(state: &AppState, num_scenes: usize) {
    let scenes: Vec<String> = (0..num_scenes).map(|i| format!("\"s{i}\"")).collect();
    let (status, text) = post(
        state,
        "/api/datasets",
        &format!(r#"{{"name": "wide", "scenes": [{}]}}"#, scenes.join(",")),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{text}");
}

crate::db::conformance! {
/// The largest run the limits allow is inserted in one transaction. On SQLite it holds the
/// write lock, so it must stay well under the busy timeout (10 s) for a heartbeat waiting on it
/// never to fail. PostgreSQL locks rows, not the database: heartbeats and claims go on beside
/// it, and the bound is the submitting client's patience (30 s; it takes about 13 s on the
/// 2-core machine, a statement per row over loopback). Measured here, not assumed.
async fn the_largest_allowed_run_is_inserted_well_within_the_busy_timeout(pool) {
    let state = state_on(pool);
    register_wide(&state, 10).await;
    // 83 γ × 6 seeds = 498 trials: 10 scenes × (2 + 2 × 498 + 1) = 9,990 jobs, just under.
    let gammas: Vec<String> = (0..83).map(|i| i.to_string()).collect();
    let body = format!(
        r#"{{"dataset": "wide", "seeds": [0, 1, 2, 3, 4, 5], "grid": {{"gamma": [{}], "lambda_cos": [1]}}}}"#,
        gammas.join(",")
    );
    let started = Instant::now();
    let (status, text) = post(&state, "/api/runs", &body).await;
    let seconds = started.elapsed().as_secs_f64();
    assert_eq!(status, StatusCode::OK, "{text}");
    let created: nrgs_schemas::api::RunCreated = serde_json::from_str(&text).unwrap();
    assert_eq!(created.num_jobs, 10 * (2 + 2 * 498 + 1));
    let backend = crate::db::Backend::of(&state.pool);
    eprintln!("{} jobs inserted in {seconds:.2} s on {backend:?}", created.num_jobs);
    let bound = match backend {
        crate::db::Backend::Sqlite => 8.0,
        crate::db::Backend::Postgres => 30.0,
    };
    assert!(
        seconds < bound,
        "{} jobs took {seconds:.1} s",
        created.num_jobs
    );
}
}

crate::db::conformance! {
/// `hidden_width: 100000000` was accepted and killed every worker that leased the job.
async fn params_that_would_exhaust_a_worker_are_refused_at_submission(pool) {
    let state = state_on(pool);
    registered(&state).await;
    let before = row_counts(&state).await;
    for (base, needle) in [
        (
            r#"{"epochs": 1, "hidden_width": 100000000}"#,
            "MAX_HIDDEN_WIDTH",
        ),
        (r#"{"batch_size": 4000000000}"#, "MAX_BATCH_SIZE"),
        (r#"{"pe_frequencies": 200}"#, "MAX_PE_FREQUENCIES"),
    ] {
        let body = format!(
            r#"{{"dataset": "synth", "grid": {{"gamma": [0], "lambda_cos": [1], "base": {base}}}}}"#
        );
        let (status, text) = post(&state, "/api/runs", &body).await;
        assert_eq!(status, StatusCode::BAD_REQUEST, "{base}: {text}");
        assert!(message(&text).contains(needle), "{base}: {text}");
    }
    // A γ of 1e308 was "invalid trial name"; it is out of range, and says so.
    let body = r#"{"dataset": "synth", "trials": [{"params": {"gamma": 1e308}}]}"#;
    let (status, text) = post(&state, "/api/runs", body).await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
    assert!(message(&text).contains("MAX_LOSS_WEIGHT"), "{text}");
    // Found by schemathesis: an empty axis made a grid of no cell, a "sweep" of the baseline.
    let body = r#"{"dataset": "synth", "grid": {"gamma": [1], "lambda_cos": [1], "variance_weighted": []}}"#;
    let (status, text) = post(&state, "/api/sweeps", body).await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{text}");
    assert!(message(&text).contains("variance_weighted"), "{text}");
    let body = r#"{"dataset": "synth", "evaluate": {"box_filter_size": 100000000}}"#;
    let (status, text) = post(&state, "/api/runs", body).await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
    assert!(message(&text).contains("MAX_FILTER_SIZE"), "{text}");
    assert_eq!(row_counts(&state).await, before);
}
}

/// A worker of the `ingest` stage holding the lease of the first job.
async fn leased(state: &AppState) -> (String, String, String) {
    registered(state).await;
    let (status, text) = post(
        state,
        "/api/runs",
        r#"{"dataset": "synth", "trials": [{}]}"#,
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{text}");
    let (_, text) = post(
        state,
        "/api/workers",
        r#"{"name": "w", "threads": 1, "stages": ["ingest"]}"#,
    )
    .await;
    let worker: WorkerInfo = serde_json::from_str(&text).unwrap();
    let (_, text) = post(
        state,
        "/api/leases",
        &format!(r#"{{"worker_id": "{}"}}"#, worker.id),
    )
    .await;
    let lease = serde_json::from_str::<LeaseResponse>(&text)
        .unwrap()
        .lease
        .unwrap();
    (
        lease.job.job_id.clone(),
        lease.lease_token,
        lease.job.output.manifest_key(),
    )
}

crate::db::conformance! {
/// A completion posted before the manifest exists was accepted (204, `succeeded`): readers
/// then looked for an artifact that was not there. It is refused until the manifest is in
/// the store, and the job stays leased.
async fn a_completion_without_its_manifest_in_the_store_is_refused(pool) {
    let state = state_on(pool);
    let (job, token, key) = leased(&state).await;
    let body = format!(r#"{{"lease_token": "{token}", "manifest_key": "{key}"}}"#);
    let (status, text) = post(&state, &format!("/api/jobs/{job}/complete"), &body).await;
    assert_eq!(status, StatusCode::CONFLICT, "{text}");
    assert!(message(&text).contains("has no manifest at"), "{text}");
    let (_, text) = call(&state, "GET", &format!("/api/jobs/{job}"), Some(TOKEN), "").await;
    assert!(text.contains(r#""state":"leased""#), "{text}");
    // Another key than the job's own is refused without looking it up.
    let other = format!(r#"{{"lease_token": "{token}", "manifest_key": "../../etc/passwd"}}"#);
    let (status, text) = post(&state, &format!("/api/jobs/{job}/complete"), &other).await;
    assert_eq!(status, StatusCode::CONFLICT, "{text}");
    assert!(message(&text).contains("commits to"), "{text}");
    state
        .store
        .put(&key, Bytes::from_static(b"{}"))
        .await
        .unwrap();
    let (status, text) = post(&state, &format!("/api/jobs/{job}/complete"), &body).await;
    assert_eq!(status, StatusCode::NO_CONTENT, "{text}");
}
}

crate::db::conformance! {
/// The completion's check takes the job's manifest key from what the lease remembered
/// (`manifests`); a coordinator that did not grant the lease (restarted, or another one of
/// the same PostgreSQL database) reads it from the job instead, with the same answers.
async fn a_completion_is_checked_the_same_whoever_granted_the_lease(pool) {
    let state = state_on(pool);
    let (job, token, key) = leased(&state).await;
    assert_eq!(state.manifests.get(&job).as_deref(), Some(key.as_str()));
    let mut elsewhere = state.clone();
    elsewhere.manifests = Default::default();
    let wrong = format!(r#"{{"lease_token": "{token}", "manifest_key": "{key}.other"}}"#);
    let right = format!(r#"{{"lease_token": "{token}", "manifest_key": "{key}"}}"#);
    for state in [&state, &elsewhere] {
        let (status, text) = post(state, &format!("/api/jobs/{job}/complete"), &wrong).await;
        assert_eq!(status, StatusCode::CONFLICT, "{text}");
        assert!(message(&text).contains(&format!("commits to {key:?}")), "{text}");
        let (status, text) = post(state, &format!("/api/jobs/{job}/complete"), &right).await;
        assert_eq!(status, StatusCode::CONFLICT, "{text}");
        assert!(message(&text).contains("has no manifest at"), "{text}");
    }
    let (status, text) = post(&state, "/api/jobs/job-that-is-not-there/complete", &right).await;
    assert_eq!(status, StatusCode::NOT_FOUND, "{text}");
    state.store.put(&key, Bytes::from_static(b"{}")).await.unwrap();
    let (status, text) = post(&elsewhere, &format!("/api/jobs/{job}/complete"), &right).await;
    assert_eq!(status, StatusCode::NO_CONTENT, "{text}");
    // The lease is over: the granting coordinator's entry is stale only in that it is
    // still there; a second completion through it is the stale token's conflict.
    let (status, text) = post(&state, &format!("/api/jobs/{job}/complete"), &right).await;
    assert_eq!(status, StatusCode::CONFLICT, "{text}");
    assert!(message(&text).contains("the lease was lost"), "{text}");
    assert!(elsewhere.manifests.get(&job).is_none());
}
}

crate::db::conformance! {
/// A 10 MB failure message was refused with 413 ("larger than 0 bytes"); the job then
/// expired three times and ended "lease expired", its cause lost. The limit is named, and a
/// long message that fits is kept clipped.
async fn long_failure_messages_are_kept_clipped_and_the_body_limit_is_named(pool) {
    let state = state_on(pool);
    let (job, token, _) = leased(&state).await;
    let huge = "y".repeat(100_000);
    let body = format!(r#"{{"lease_token": "{token}", "error": "{huge}", "retryable": false}}"#);
    let (status, text) = post(&state, &format!("/api/jobs/{job}/fail"), &body).await;
    assert_eq!(status, StatusCode::PAYLOAD_TOO_LARGE);
    assert!(
        message(&text).contains(&format!("limit of {} bytes", 64 * 1024)),
        "{text}"
    );
    let long = format!("cause at the start: {}", "z".repeat(50_000));
    let body = format!(r#"{{"lease_token": "{token}", "error": "{long}", "retryable": false}}"#);
    let (status, text) = post(&state, &format!("/api/jobs/{job}/fail"), &body).await;
    assert_eq!(status, StatusCode::NO_CONTENT, "{text}");
    let row = crate::db::jobs::get(&state.pool, &job)
        .await
        .unwrap()
        .unwrap();
    let error = row.error.unwrap();
    assert!(
        error.starts_with("cause at the start: zzz"),
        "{}",
        &error[..40]
    );
    assert!(
        error.len() <= nrgs_schemas::limits::MAX_MESSAGE_BYTES,
        "{}",
        error.len()
    );
    assert!(
        error.ends_with("clipped)"),
        "{}",
        &error[error.len() - 40..]
    );
}
}

crate::db::conformance! {
async fn the_smaller_holes_of_the_api_are_closed(pool) {
    let state = state_on(pool);
    let (job, token, _) = leased(&state).await;
    // The auth scheme is case-insensitive (RFC 7235).
    for scheme in ["bearer", "BEARER", "Bearer"] {
        let response = crate::app::app(state.clone())
            .oneshot(
                axum::http::Request::get("/api/runs")
                    .header("authorization", format!("{scheme} {TOKEN}"))
                    .body(axum::body::Body::empty())
                    .unwrap(),
            )
            .await
            .unwrap();
        assert_eq!(response.status(), StatusCode::OK, "{scheme}");
    }
    // Progress past its total is refused, not stored.
    let beat = format!(r#"{{"lease_token": "{token}", "done": 5, "total": 3}}"#);
    let (status, text) = post(&state, &format!("/api/jobs/{job}/heartbeat"), &beat).await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{text}");
    assert!(message(&text).contains("must not exceed total"), "{text}");
    let row = crate::db::jobs::get(&state.pool, &job)
        .await
        .unwrap()
        .unwrap();
    assert_eq!((row.progress_done, row.progress_total), (0, 0));
    // A negative offset was taken as 0.
    let (status, text) = call(&state, "GET", "/api/results?offset=-1", Some(TOKEN), "").await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{text}");
    assert!(message(&text).contains("offset must be >= 0"), "{text}");
    // Unknown filter values are 400 naming the choices, on the API as on the pages.
    for uri in ["/api/jobs?state=bogus", "/api/jobs?stage=bogus"] {
        let (status, text) = call(&state, "GET", uri, Some(TOKEN), "").await;
        assert_eq!(status, StatusCode::BAD_REQUEST, "{uri}: {text}");
        assert!(message(&text).contains("bogus"), "{text}");
    }
    // A bad query string or path is a JSON 400 like every other error, not axum's text.
    for uri in [
        "/api/jobs?bogus=1",
        "/api/results?limit=many",
        "/api/jobs/%FF",
    ] {
        let (status, text) = call(&state, "GET", uri, Some(TOKEN), "").await;
        assert_eq!(status, StatusCode::BAD_REQUEST, "{uri}: {text}");
        let _ = message(&text);
    }
    // A worker name's limit is in characters, not bytes.
    let name = "é".repeat(150);
    let (status, text) = post(
        &state,
        "/api/workers",
        &format!(r#"{{"name": "{name}", "threads": 1, "stages": ["lift"]}}"#),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{text}");
    // Messages quote the user's input as typed.
    let (status, text) = post(
        &state,
        "/api/runs",
        r#"{"dataset": "synth", "trials": [{"params": {"variant": "ShaRed"}}]}"#,
    )
    .await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
    assert!(message(&text).contains("ShaRed"), "{text}");
    // A message quoting a huge input stays short.
    let (status, text) = post(
        &state,
        "/api/runs",
        &format!(
            r#"{{"dataset": "synth", "trials": [{{"params": {{"variant": "{}"}}}}]}}"#,
            "v".repeat(60_000)
        ),
    )
    .await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
    assert!(
        text.len() <= nrgs_schemas::limits::MAX_MESSAGE_BYTES + 100,
        "{}",
        text.len()
    );
}
}

crate::db::conformance! {
/// The document declares the bearer scheme, and query parameters are `in: query`.
async fn the_openapi_document_declares_its_security_and_query_parameters(pool) {
    let state = state_on(pool);
    let (status, text) = call(&state, "GET", "/api/openapi.json", None, "").await;
    assert_eq!(status, StatusCode::OK);
    let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(
        doc["components"]["securitySchemes"]["bearer"]["scheme"],
        "bearer"
    );
    assert_eq!(doc["security"][0]["bearer"], serde_json::json!([]));
    for (path, name) in [
        ("/api/jobs", "state"),
        ("/api/results", "offset"),
        ("/api/sweeps/{id}/best", "metric"),
    ] {
        let parameters = doc["paths"][path]["get"]["parameters"].as_array().unwrap();
        let parameter = parameters
            .iter()
            .find(|p| p["name"] == name)
            .unwrap_or_else(|| panic!("{path} {name}"));
        assert_eq!(parameter["in"], "query", "{path} {name}");
    }
}
}

use tower::ServiceExt;
