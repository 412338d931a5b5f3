//! `/api/jobs`: list and filter, get, retry.

use super::AppError;
use super::{ApiPath, ApiQuery};
use crate::db::{self, events, now_ms};
use crate::state::AppState;
use axum::Json;
use axum::extract::State;
use nrgs_schemas::api::{ErrorBody, JobInfo};
use serde::Deserialize;

/// Filters of the job list.
#[derive(Debug, Clone, Default, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct JobQuery {
    pub run: Option<String>,
    #[param(value_type = Option<nrgs_schemas::JobState>)]
    pub state: Option<String>,
    #[param(value_type = Option<nrgs_schemas::Stage>)]
    pub stage: Option<String>,
    pub scene: Option<String>,
    /// Default 1000, at most 100000.
    #[param(minimum = 1, maximum = 100000)]
    pub limit: Option<i64>,
}

/// A filter value parsed as a state or a stage; an unknown one is a 400 naming the choices.
pub fn parse_filter<T: std::str::FromStr<Err = String>>(
    value: Option<&str>,
) -> Result<Option<T>, AppError> {
    value
        .map(|value| value.parse().map_err(AppError::BadRequest))
        .transpose()
}

/// A stored job as the API shows it.
pub fn job_info(row: db::jobs::JobRow) -> Result<JobInfo, AppError> {
    Ok(JobInfo {
        stage: row.stage,
        id: row.id,
        dataset: row.dataset,
        scene: row.scene,
        state: row.state,
        cache_key: row.cache_key,
        attempt: row.attempt as u32,
        max_attempts: row.max_attempts as u32,
        worker_id: row.worker_id,
        lease_expires_at_ms: row.lease_expires_at_ms,
        progress_done: row.progress_done as u64,
        progress_total: row.progress_total as u64,
        progress_message: row.progress_message,
        error: row.error,
        manifest_key: row.manifest_key,
        num_leases: row.num_leases as u32,
        num_completions: row.num_completions as u32,
        created_at_ms: row.created_at_ms,
        updated_at_ms: row.updated_at_ms,
    })
}

/// Jobs, oldest first, filtered by run, state, stage and scene.
#[utoipa::path(get, path = "/api/jobs", params(JobQuery),
    responses((status = 200, body = Vec<JobInfo>), (status = 400, body = ErrorBody)))]
pub async fn list(
    State(state): State<AppState>,
    ApiQuery(query): ApiQuery<JobQuery>,
) -> Result<Json<Vec<JobInfo>>, AppError> {
    let limit = query.limit.unwrap_or(1_000);
    if !(1..=100_000).contains(&limit) {
        return Err(AppError::BadRequest(format!(
            "limit must be between 1 and 100000, got {limit}"
        )));
    }
    let filter = db::jobs::JobFilter {
        run_id: query.run,
        state: parse_filter(query.state.as_deref())?,
        stage: parse_filter(query.stage.as_deref())?,
        scene: query.scene,
        limit,
    };
    let rows = db::jobs::list(&state.pool, &filter).await?;
    Ok(Json(
        rows.into_iter().map(job_info).collect::<Result<_, _>>()?,
    ))
}

/// One job: state, attempts, lease, progress and its last error.
#[utoipa::path(get, path = "/api/jobs/{id}", params(("id" = String, Path)),
    responses((status = 200, body = JobInfo), (status = 404, body = ErrorBody)))]
pub async fn get(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<JobInfo>, AppError> {
    let row = db::jobs::get(&state.pool, &id)
        .await?
        .ok_or_else(|| AppError::NotFound(format!("unknown job {id:?}")))?;
    Ok(Json(job_info(row)?))
}

/// Retries a failed or cancelled job with a fresh attempt count (and the jobs downstream
/// that failed because of it).
#[utoipa::path(post, path = "/api/jobs/{id}/retry", params(("id" = String, Path)),
    responses((status = 200, body = JobInfo), (status = 404, body = ErrorBody), (status = 409, body = ErrorBody)))]
pub async fn retry(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<JobInfo>, AppError> {
    let now = now_ms();
    let mut tx = crate::db::begin_write(&state.pool).await?;
    let Some(new_state) = db::jobs::retry(&mut tx, &id, now).await? else {
        drop(tx);
        return Err(match db::jobs::get(&state.pool, &id).await? {
            None => AppError::NotFound(format!("unknown job {id:?}")),
            Some(row) => AppError::Conflict(format!(
                "job {id:?} is {}; only failed or cancelled jobs can be retried",
                row.state
            )),
        });
    };
    db::jobs::unblock_downstream(&mut tx, &id, now).await?;
    events::insert(
        &mut tx,
        &events::NewEvent {
            kind: "retried",
            job_id: Some(&id),
            message: new_state.as_str(),
            ..Default::default()
        },
        now,
    )
    .await?;
    tx.commit().await?;
    state.wakeups.wake();
    get(State(state), ApiPath(id)).await
}

impl From<crate::training::TrainingError> for AppError {
    fn from(error: crate::training::TrainingError) -> Self {
        use crate::training::TrainingError;
        match error {
            TrainingError::NotFound(message) => AppError::NotFound(message),
            TrainingError::Store(message) => AppError::Unavailable(message),
            TrainingError::Db(error) => AppError::from(error),
        }
    }
}

/// A succeeded regularize job's training curves: per model it trained, the mean batch loss of
/// each epoch, as its manifest recorded them.
#[utoipa::path(get, path = "/api/jobs/{id}/training", params(("id" = String, Path)),
    responses((status = 200, body = nrgs_schemas::api::TrainingCurves), (status = 404, body = ErrorBody), (status = 503, body = ErrorBody)))]
pub async fn training(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<nrgs_schemas::api::TrainingCurves>, AppError> {
    let curves = state.training.get(&state.pool, &state.store, &id).await?;
    Ok(Json(curves.as_ref().clone()))
}
