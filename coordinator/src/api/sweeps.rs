//! `/api/sweeps`: a run from a grid, its results grid (mean over scenes per trial and
//! metric) and its best trial.

use super::{ApiJson, AppError};
use super::{ApiPath, ApiQuery};
use crate::state::AppState;
use axum::Json;
use axum::extract::State;
use nrgs_schemas::api::{BestCell, ErrorBody, GridCell, RunCreated, RunRequest};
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

async fn summary(
    state: &AppState,
    id: &str,
) -> Result<std::sync::Arc<crate::summary::RunSummary>, AppError> {
    state
        .summaries
        .get(&state.pool, id)
        .await?
        .ok_or_else(|| AppError::NotFound(format!("unknown sweep {id:?}")))
}

/// Per setting (the trials that differ only in their seed) and metric: the mean over seeds
/// of each seed's mean over the sweep's scenes, the standard deviation and the count of
/// seeds, and the same per scene.
#[utoipa::path(get, path = "/api/sweeps/{id}/grid", params(("id" = String, Path)),
    responses((status = 200, body = Vec<GridCell>), (status = 404, body = ErrorBody)))]
pub async fn grid(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<Vec<GridCell>>, AppError> {
    Ok(Json(summary(&state, &id).await?.grid_cells()))
}

/// Which metric ranks the settings.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct BestQuery {
    /// Defaults to `miou`.
    pub metric: Option<String>,
}

/// The setting (not the baseline) with the highest mean over seeds of a metric, the second,
/// and whether the two are within one standard deviation of each other.
#[utoipa::path(get, path = "/api/sweeps/{id}/best", params(("id" = String, Path), BestQuery),
    responses((status = 200, body = BestCell), (status = 404, body = ErrorBody)))]
pub async fn best(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    ApiQuery(query): ApiQuery<BestQuery>,
) -> Result<Json<BestCell>, AppError> {
    let metric = query.metric.unwrap_or_else(|| "miou".into());
    summary(&state, &id)
        .await?
        .best(&metric)
        .map(Json)
        .ok_or_else(|| AppError::NotFound(format!("no results of metric {metric:?} yet")))
}
