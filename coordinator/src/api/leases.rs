//! The worker protocol: `POST /api/leases` (long poll), and per job `heartbeat`, `complete`,
//! `fail`, `release`, each under the lease token (a stale one gets 409).

use super::ApiPath;
use super::{ApiJson, AppError};
use crate::leases;
use crate::state::AppState;
use axum::Json;
use axum::extract::State;
use nrgs_schemas::api::{
    Completion, ErrorBody, Failure, Heartbeat, HeartbeatResponse, LeaseRequest, LeaseResponse,
    Release,
};
use std::sync::atomic::Ordering;
use std::time::Duration;

fn count_conflict<T>(state: &AppState, result: Result<T, AppError>) -> Result<T, AppError> {
    if let Err(AppError::Conflict(_)) = &result {
        state.counters.conflicts.fetch_add(1, Ordering::Relaxed);
    }
    result
}

/// Asks for a job, waiting up to `wait_ms` for one.
#[utoipa::path(post, path = "/api/leases", request_body = LeaseRequest,
    responses((status = 200, body = LeaseResponse), (status = 401, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn lease(
    State(state): State<AppState>,
    ApiJson(request): ApiJson<LeaseRequest>,
) -> Result<Json<LeaseResponse>, AppError> {
    let lease = leases::claim_waiting(
        &state.pool,
        &state.timings,
        state.wakeups.notify(),
        &request.worker_id,
        Duration::from_millis(request.wait_ms),
    )
    .await?;
    if let Some(lease) = &lease {
        state
            .counters
            .leases_granted
            .fetch_add(1, Ordering::Relaxed);
        let key = lease.job.output.manifest_key();
        state.manifests.remember(&lease.job.job_id, key);
    }
    Ok(Json(LeaseResponse { lease }))
}

/// Extends the lease and reports progress; the answer says whether to go on or cancel.
#[utoipa::path(post, path = "/api/jobs/{id}/heartbeat", params(("id" = String, Path)), request_body = Heartbeat,
    responses((status = 200, body = HeartbeatResponse), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody), (status = 409, body = ErrorBody)))]
pub async fn heartbeat(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    ApiJson(beat): ApiJson<Heartbeat>,
) -> Result<Json<HeartbeatResponse>, AppError> {
    state.counters.heartbeats.fetch_add(1, Ordering::Relaxed);
    let result = leases::heartbeat(&state.pool, &state.timings, &id, &beat)
        .await
        .map_err(AppError::from);
    count_conflict(&state, result).map(Json)
}

/// Completes the job with its committed manifest and metric rows.
#[utoipa::path(post, path = "/api/jobs/{id}/complete", params(("id" = String, Path)), request_body = Completion,
    responses((status = 204), (status = 404, body = ErrorBody), (status = 409, body = ErrorBody), (status = 503, body = ErrorBody)))]
pub async fn complete(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    ApiJson(completion): ApiJson<Completion>,
) -> Result<axum::http::StatusCode, AppError> {
    // The manifest is the artifact's commit point: a completion that comes before it (or
    // without it) would make readers look for an artifact that is not there. Only the job's
    // own key is looked up, never a key the request made up.
    let expected = match state.manifests.get(&id) {
        Some(key) => key,
        None => {
            let row = crate::db::jobs::get(&state.pool, &id)
                .await?
                .ok_or_else(|| AppError::NotFound(format!("unknown job {id:?}")))?;
            let spec: nrgs_schemas::api::JobSpec = serde_json::from_str(&row.spec_json)
                .map_err(|error| AppError::Internal(format!("job {id:?} spec: {error}")))?;
            spec.output.manifest_key()
        }
    };
    if completion.manifest_key != expected {
        state.counters.conflicts.fetch_add(1, Ordering::Relaxed);
        return Err(AppError::Conflict(format!(
            "job {id:?} commits to {expected:?}, not {}",
            nrgs_schemas::limits::quote(&completion.manifest_key)
        )));
    }
    let committed = state
        .store
        .head(&completion.manifest_key)
        .await
        .map_err(|error| {
            AppError::Unavailable(format!(
                "cannot check the store {} for {}: {error}",
                state.store.url(),
                completion.manifest_key
            ))
        })?;
    if committed.is_none() {
        state.counters.conflicts.fetch_add(1, Ordering::Relaxed);
        return Err(AppError::Conflict(format!(
            "job {id:?}: the store {} has no manifest at {}; commit the artifact before \
             completing the job",
            state.store.url(),
            completion.manifest_key
        )));
    }
    let result = leases::complete(&state.pool, &id, &completion)
        .await
        .map_err(AppError::from);
    count_conflict(&state, result)?;
    state.manifests.forget(&id);
    state.counters.completions.fetch_add(1, Ordering::Relaxed);
    state.wakeups.wake();
    Ok(axum::http::StatusCode::NO_CONTENT)
}

/// Reports a failed attempt; retryable ones are requeued while attempts are left.
#[utoipa::path(post, path = "/api/jobs/{id}/fail", params(("id" = String, Path)), request_body = Failure,
    responses((status = 204), (status = 409, body = ErrorBody)))]
pub async fn fail(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    ApiJson(failure): ApiJson<Failure>,
) -> Result<axum::http::StatusCode, AppError> {
    let result = leases::fail(&state.pool, &state.timings, &id, &failure)
        .await
        .map_err(AppError::from);
    count_conflict(&state, result)?;
    state.manifests.forget(&id);
    state.counters.failures.fetch_add(1, Ordering::Relaxed);
    state.wakeups.wake();
    Ok(axum::http::StatusCode::NO_CONTENT)
}

/// Gives the job back unfinished; no attempt is counted.
#[utoipa::path(post, path = "/api/jobs/{id}/release", params(("id" = String, Path)), request_body = Release,
    responses((status = 204), (status = 409, body = ErrorBody)))]
pub async fn release(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    ApiJson(release): ApiJson<Release>,
) -> Result<axum::http::StatusCode, AppError> {
    let result = leases::release(&state.pool, &id, &release)
        .await
        .map_err(AppError::from);
    count_conflict(&state, result)?;
    state.manifests.forget(&id);
    state.wakeups.wake();
    Ok(axum::http::StatusCode::NO_CONTENT)
}
