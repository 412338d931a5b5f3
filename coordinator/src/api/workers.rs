//! `/api/workers`: register, list, deregister.

use super::ApiPath;
use super::{ApiJson, AppError};
use crate::db::{self, now_ms};
use crate::state::AppState;
use axum::Json;
use axum::extract::State;
use nrgs_schemas::Stage;
use nrgs_schemas::api::{ErrorBody, RegisterWorker, WorkerInfo};
use rand::RngCore;

fn worker_info(row: db::workers::WorkerRow, store: &str) -> Result<WorkerInfo, AppError> {
    let stages: Vec<Stage> =
        serde_json::from_str(&row.stages_json).map_err(|e| AppError::Internal(e.to_string()))?;
    Ok(WorkerInfo {
        id: row.id,
        name: row.name,
        threads: row.threads as u32,
        stages,
        registered_at_ms: row.registered_at_ms,
        last_seen_at_ms: row.last_seen_at_ms,
        left_at_ms: row.left_at_ms,
        store: store.to_string(),
    })
}

/// Registers a worker; the reply's id goes into every lease request, and its store is the one
/// the worker must use.
#[utoipa::path(post, path = "/api/workers", request_body = RegisterWorker,
    responses((status = 200, body = WorkerInfo), (status = 400, body = ErrorBody), (status = 401, body = ErrorBody)))]
pub async fn register(
    State(state): State<AppState>,
    ApiJson(body): ApiJson<RegisterWorker>,
) -> Result<Json<WorkerInfo>, AppError> {
    if body.name.is_empty() || body.name.chars().count() > 200 {
        return Err(AppError::BadRequest(
            "a worker name must be 1 to 200 characters".into(),
        ));
    }
    if body.stages.is_empty() {
        return Err(AppError::BadRequest(
            "a worker must run at least one stage".into(),
        ));
    }
    let mut bytes = [0u8; 8];
    rand::rng().fill_bytes(&mut bytes);
    let now = now_ms();
    let row = db::workers::WorkerRow {
        id: format!("worker-{}", hex::encode(bytes)),
        name: body.name,
        threads: i64::from(body.threads),
        stages_json: serde_json::to_string(&body.stages)
            .map_err(|e| AppError::Internal(e.to_string()))?,
        registered_at_ms: now,
        last_seen_at_ms: now,
        left_at_ms: None,
    };
    db::workers::insert(&state.pool, &row).await?;
    Ok(Json(worker_info(row, state.store.url())?))
}

/// All workers.
#[utoipa::path(get, path = "/api/workers", responses((status = 200, body = Vec<WorkerInfo>)))]
pub async fn list(State(state): State<AppState>) -> Result<Json<Vec<WorkerInfo>>, AppError> {
    let rows = db::workers::list(&state.pool).await?;
    Ok(Json(
        rows.into_iter()
            .map(|row| worker_info(row, state.store.url()))
            .collect::<Result<_, _>>()?,
    ))
}

/// Deregisters a worker (it sends this as it exits): it is listed with the time it left and
/// given no more leases. Leases it still holds are not taken back here; they expire. Leaving
/// twice keeps the first time.
#[utoipa::path(delete, path = "/api/workers/{id}", params(("id" = String, Path)),
    responses((status = 200, body = WorkerInfo), (status = 401, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn deregister(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<WorkerInfo>, AppError> {
    let row = db::workers::leave(&state.pool, &id, now_ms())
        .await?
        .ok_or_else(|| AppError::NotFound(format!("worker {id:?} is not registered")))?;
    Ok(Json(worker_info(row, state.store.url())?))
}
