//! `/api/runs`: create (idempotent), list, get, cancel, results.

use super::results::{ResultQuery, query_results};
use super::{ApiJson, AppError, AppState};
use crate::db::{self, DbError, events, now_ms};
use crate::scheduler;
use axum::Json;
use axum::extract::{Path, Query, State};
use nrgs_schemas::api::{
    ErrorBody, JobCounts, ResultRow, RunCreated, RunInfo, RunRequest, StageCounts,
};
use nrgs_schemas::{JobState, RunState, Stage};
use sqlx::SqlitePool;

/// Submits a run; the same request again returns the same run and creates no work.
#[utoipa::path(post, path = "/api/runs", request_body = RunRequest,
    responses((status = 200, body = RunCreated), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn create(
    State(state): State<AppState>,
    ApiJson(request): ApiJson<RunRequest>,
) -> Result<Json<RunCreated>, AppError> {
    let created = scheduler::submit(&state.pool, &request, state.timings.max_attempts).await?;
    state.work_available.notify_waiters();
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
    Path(id): Path<String>,
) -> Result<Json<RunInfo>, AppError> {
    let run = find(&state, &id).await?;
    Ok(Json(run_info(&state.pool, run).await?))
}

async fn find(state: &AppState, id: &str) -> Result<db::runs::RunRow, AppError> {
    db::runs::get(&state.pool, id)
        .await?
        .ok_or_else(|| AppError::NotFound(format!("unknown run {id:?}")))
}

/// Adds `count` jobs in `state` to the counts.
pub fn add_count(counts: &mut JobCounts, state: JobState, count: u64) {
    match state {
        JobState::Blocked => counts.blocked += count,
        JobState::Queued => counts.queued += count,
        JobState::Leased => counts.leased += count,
        JobState::Succeeded => counts.succeeded += count,
        JobState::Failed => counts.failed += count,
        JobState::Cancelled => counts.cancelled += count,
    }
}

/// A run's info by id; `None` for an unknown run.
pub async fn run_info_by_id(pool: &SqlitePool, id: &str) -> Result<Option<RunInfo>, DbError> {
    match db::runs::get(pool, id).await? {
        Some(run) => Ok(Some(run_info(pool, run).await?)),
        None => Ok(None),
    }
}

/// A run's info: its state and job counts per stage.
pub async fn run_info(pool: &SqlitePool, run: db::runs::RunRow) -> Result<RunInfo, DbError> {
    let mut total = JobCounts::default();
    let mut stages: Vec<StageCounts> = Stage::ALL
        .iter()
        .map(|&stage| StageCounts {
            stage,
            jobs: JobCounts::default(),
        })
        .collect();
    for (stage, job_state, count) in db::jobs::counts_for_run(pool, &run.id).await? {
        add_count(&mut total, job_state, count as u64);
        if let Some(entry) = stages.iter_mut().find(|s| s.stage == stage) {
            add_count(&mut entry.jobs, job_state, count as u64);
        }
    }
    stages.retain(|s| s.jobs.total() > 0);
    let run_state = if run.state == RunState::Cancelled {
        RunState::Cancelled
    } else if !total.is_finished() {
        RunState::Active
    } else if total.failed > 0 || total.cancelled > 0 {
        RunState::Failed
    } else {
        RunState::Succeeded
    };
    let trials = db::runs::trials(pool, &run.id)
        .await?
        .into_iter()
        .map(|t| t.name)
        .collect();
    Ok(RunInfo {
        scenes: db::runs::scenes(pool, &run.id).await?,
        id: run.id,
        dataset: run.dataset,
        state: run_state,
        created_at_ms: run.created_at_ms,
        trials,
        jobs: total,
        stages,
        request: serde_json::from_str(&run.request_json).map_err(DbError::Json)?,
    })
}

/// Cancels a run: its open jobs that no other active run needs become `cancelled`, and the
/// workers running them are told so at their next heartbeat.
#[utoipa::path(post, path = "/api/runs/{id}/cancel", params(("id" = String, Path)),
    responses((status = 200, body = RunInfo), (status = 404, body = ErrorBody), (status = 409, body = ErrorBody)))]
pub async fn cancel(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<RunInfo>, AppError> {
    find(&state, &id).await?;
    let now = now_ms();
    let mut tx = state.pool.begin().await?;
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

/// The result rows of a run (filter by trial, scene, metric; paged).
#[utoipa::path(get, path = "/api/runs/{id}/results", params(("id" = String, Path), ResultQuery),
    responses((status = 200, body = Vec<ResultRow>), (status = 404, body = ErrorBody)))]
pub async fn results(
    State(state): State<AppState>,
    Path(id): Path<String>,
    Query(mut query): Query<ResultQuery>,
) -> Result<Json<Vec<ResultRow>>, AppError> {
    find(&state, &id).await?;
    query.run = Some(id);
    Ok(Json(query_results(&state, &query).await?))
}
