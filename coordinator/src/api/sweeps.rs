//! `/api/sweeps`: a run from a grid, its results grid (mean over scenes per trial and
//! metric) and its best trial.

use super::{ApiJson, AppError};
use super::{ApiPath, ApiQuery};
use crate::db;
use crate::state::AppState;
use axum::Json;
use axum::extract::State;
use nrgs_schemas::api::{BASELINE_TRIAL, ErrorBody, GridCell, RunCreated, RunRequest};
use serde::Deserialize;

/// Submits a sweep: a run that must carry a grid.
#[utoipa::path(post, path = "/api/sweeps", request_body = RunRequest,
    responses((status = 200, body = RunCreated), (status = 400, body = ErrorBody)))]
pub async fn create(
    State(state): State<AppState>,
    ApiJson(request): ApiJson<RunRequest>,
) -> Result<Json<RunCreated>, AppError> {
    if request.grid.is_none() {
        return Err(AppError::BadRequest(
            "a sweep needs a grid (gamma, lambda_cos, variants)".into(),
        ));
    }
    super::runs::create(State(state), ApiJson(request)).await
}

async fn cells(state: &AppState, id: &str) -> Result<Vec<GridCell>, AppError> {
    if db::runs::get(&state.pool, id).await?.is_none() {
        return Err(AppError::NotFound(format!("unknown sweep {id:?}")));
    }
    Ok(db::results::grid(&state.pool, id)
        .await?
        .into_iter()
        .map(|cell| GridCell {
            trial: cell.trial,
            gamma: cell.gamma,
            lambda_cos: cell.lambda_cos,
            variant: cell.variant,
            metric: cell.metric,
            mean: cell.mean,
            num_scenes: cell.num_scenes as u64,
        })
        .collect())
}

/// Per trial and metric, the mean of the scene figures over the sweep's scenes.
#[utoipa::path(get, path = "/api/sweeps/{id}/grid", params(("id" = String, Path)),
    responses((status = 200, body = Vec<GridCell>), (status = 404, body = ErrorBody)))]
pub async fn grid(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<Vec<GridCell>>, AppError> {
    Ok(Json(cells(&state, &id).await?))
}

/// Which metric ranks the trials.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct BestQuery {
    /// Defaults to `miou`.
    pub metric: Option<String>,
}

/// The trial (not the baseline) with the highest mean of a metric.
#[utoipa::path(get, path = "/api/sweeps/{id}/best", params(("id" = String, Path), BestQuery),
    responses((status = 200, body = GridCell), (status = 404, body = ErrorBody)))]
pub async fn best(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    ApiQuery(query): ApiQuery<BestQuery>,
) -> Result<Json<GridCell>, AppError> {
    let metric = query.metric.unwrap_or_else(|| "miou".into());
    cells(&state, &id)
        .await?
        .into_iter()
        .filter(|cell| cell.metric == metric && cell.trial != BASELINE_TRIAL)
        .max_by(|a, b| a.mean.total_cmp(&b.mean))
        .map(Json)
        .ok_or_else(|| AppError::NotFound(format!("no results of metric {metric:?} yet")))
}
