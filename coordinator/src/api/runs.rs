//! `/api/runs`: create (idempotent), list, get, cancel, results.

use super::results::{ResultQuery, query_results};
use super::{ApiJson, AppError};
use super::{ApiPath, ApiQuery};
use crate::db::{self, events, now_ms};
use crate::runs::run_info;
use crate::scheduler;
use crate::state::AppState;
use axum::Json;
use axum::extract::State;
use nrgs_schemas::api::{ErrorBody, ResultRow, RetriedJobs, RunCreated, RunInfo, RunRequest};

/// Submits a run; the same request again returns the same run and creates no work.
#[utoipa::path(post, path = "/api/runs", request_body = RunRequest,
    responses((status = 200, body = RunCreated), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn create(
    State(state): State<AppState>,
    ApiJson(request): ApiJson<RunRequest>,
) -> Result<Json<RunCreated>, AppError> {
    let created = scheduler::submit(
        &state.pool,
        &state.store,
        &request,
        state.timings.max_attempts,
    )
    .await?;
    state.wakeups.wake();
    Ok(Json(created))
}

/// All runs, newest first.
#[utoipa::path(get, path = "/api/runs", responses((status = 200, body = Vec<RunInfo>)))]
pub async fn list(State(state): State<AppState>) -> Result<Json<Vec<RunInfo>>, AppError> {
    let mut out = Vec::new();
    for run in db::runs::list(&state.pool, 1_000).await? {
        out.push(run_info(&state.pool, run).await?);
    }
    Ok(Json(out))
}

/// One run with its job counts per stage.
#[utoipa::path(get, path = "/api/runs/{id}", params(("id" = String, Path)),
    responses((status = 200, body = RunInfo), (status = 404, body = ErrorBody)))]
pub async fn get(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<RunInfo>, AppError> {
    let run = find(&state, &id).await?;
    Ok(Json(run_info(&state.pool, run).await?))
}

async fn find(state: &AppState, id: &str) -> Result<db::runs::RunRow, AppError> {
    db::runs::get(&state.pool, id)
        .await?
        .ok_or_else(|| AppError::NotFound(format!("unknown run {id:?}")))
}

/// Cancels a run: its open jobs that no other active run needs become `cancelled`, and the
/// workers running them are told so at their next heartbeat.
#[utoipa::path(post, path = "/api/runs/{id}/cancel", params(("id" = String, Path)),
    responses((status = 200, body = RunInfo), (status = 404, body = ErrorBody), (status = 409, body = ErrorBody)))]
pub async fn cancel(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<RunInfo>, AppError> {
    find(&state, &id).await?;
    let now = now_ms();
    let mut tx = crate::db::begin_write(&state.pool).await?;
    if db::runs::mark_cancelled(&mut tx, &id).await? == 0 {
        return Err(AppError::Conflict(format!(
            "run {id:?} is already cancelled"
        )));
    }
    let count = db::jobs::cancel_for_run(&mut tx, &id, now).await?;
    events::insert(
        &mut tx,
        &events::NewEvent {
            kind: "run_cancelled",
            run_id: Some(&id),
            message: &format!("{count} jobs cancelled"),
            ..Default::default()
        },
        now,
    )
    .await?;
    tx.commit().await?;
    let run = find(&state, &id).await?;
    Ok(Json(run_info(&state.pool, run).await?))
}

/// Retries every failed job of a run in one transaction: each job that failed of its own
/// (the run's, or an ancestor outside it such as a synth job) gets a fresh attempt count,
/// and the jobs that failed only because of it come back with it.
#[utoipa::path(post, path = "/api/runs/{id}/retry-failed", params(("id" = String, Path)),
    responses((status = 200, body = RetriedJobs), (status = 404, body = ErrorBody)))]
pub async fn retry_failed(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<RetriedJobs>, AppError> {
    find(&state, &id).await?;
    let now = now_ms();
    let mut tx = crate::db::begin_write(&state.pool).await?;
    let roots = db::jobs::run_root_failures(&mut tx, &id).await?;
    let mut downstream = 0;
    for job in &roots {
        db::jobs::retry(&mut tx, job, now).await?;
        downstream += db::jobs::unblock_downstream(&mut tx, job, now).await?;
        events::insert(
            &mut tx,
            &events::NewEvent {
                kind: "retried",
                job_id: Some(job),
                run_id: Some(&id),
                message: "retry-failed",
                ..Default::default()
            },
            now,
        )
        .await?;
    }
    tx.commit().await?;
    if !roots.is_empty() {
        state.wakeups.wake();
    }
    Ok(Json(RetriedJobs {
        retried: roots,
        downstream,
    }))
}

/// The result rows of a run (filter by trial, scene, metric; paged).
#[utoipa::path(get, path = "/api/runs/{id}/results", params(("id" = String, Path), ResultQuery),
    responses((status = 200, body = Vec<ResultRow>), (status = 404, body = ErrorBody)))]
pub async fn results(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    ApiQuery(mut query): ApiQuery<ResultQuery>,
) -> Result<Json<Vec<ResultRow>>, AppError> {
    find(&state, &id).await?;
    query.run = Some(id);
    Ok(Json(query_results(&state, &query).await?))
}
