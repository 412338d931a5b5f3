//! `/api/datasets`: register a dataset and its scenes, list them, or generate a synthetic one.

use super::ApiPath;
use super::{ApiJson, AppError};
use crate::db::{self, now_ms};
use crate::state::AppState;
use axum::Json;
use axum::extract::State;
use nrgs_schemas::DatasetName;
use nrgs_schemas::api::{DatasetInfo, RegisterDataset, SynthDatasetCreated, SynthDatasetRequest};

/// Generates a synthetic dataset as coordinator jobs: registers it with its scenes
/// (`scene_000`, …) and enqueues one synth job per scene plus one for the text embeddings.
/// Runs on the dataset may be submitted at once: their ingest and evaluate jobs wait for the
/// synth jobs. The same request again creates nothing (`created: false`); another request for
/// an existing dataset is refused (409).
#[utoipa::path(post, path = "/api/datasets/synth", request_body = SynthDatasetRequest,
    responses((status = 200, body = SynthDatasetCreated),
        (status = 400, body = nrgs_schemas::api::ErrorBody),
        (status = 409, body = nrgs_schemas::api::ErrorBody)))]
pub async fn synth(
    State(state): State<AppState>,
    ApiJson(body): ApiJson<SynthDatasetRequest>,
) -> Result<Json<SynthDatasetCreated>, AppError> {
    Ok(Json(
        crate::synth::submit_synth(&state.pool, &body, state.timings.max_attempts).await?,
    ))
}

/// Registers a dataset (idempotent; scenes are added; the protocol is fixed at the first).
#[utoipa::path(post, path = "/api/datasets", request_body = RegisterDataset,
    responses((status = 200, body = DatasetInfo), (status = 400, body = nrgs_schemas::api::ErrorBody),
        (status = 409, body = nrgs_schemas::api::ErrorBody)))]
pub async fn register(
    State(state): State<AppState>,
    ApiJson(body): ApiJson<RegisterDataset>,
) -> Result<Json<DatasetInfo>, AppError> {
    if body.scenes.is_empty() {
        return Err(AppError::BadRequest(
            "a dataset needs at least one scene".into(),
        ));
    }
    let mut all: std::collections::BTreeSet<String> =
        db::datasets::scenes(&state.pool, body.name.as_str())
            .await?
            .into_iter()
            .collect();
    all.extend(body.scenes.iter().map(|scene| scene.as_str().to_string()));
    let max = nrgs_schemas::limits::MAX_SCENES_PER_DATASET;
    if all.len() > max {
        return Err(AppError::BadRequest(format!(
            "dataset {:?} would have {} scenes, more than {max} (MAX_SCENES_PER_DATASET)",
            body.name.as_str(),
            all.len()
        )));
    }
    let mut tx = crate::db::begin_write(&state.pool).await?;
    db::datasets::insert_dataset(&mut tx, body.name.as_str(), body.protocol, now_ms()).await?;
    // The first registration's protocol, read in the transaction that may have made it: a
    // concurrent first registration with another protocol is refused, not answered as ours.
    let protocol = db::datasets::protocol(&mut **tx, body.name.as_str())
        .await?
        .unwrap_or(body.protocol);
    if protocol != body.protocol {
        return Err(AppError::Conflict(format!(
            "dataset {:?} is registered with protocol {protocol}, not {}; a dataset's \
             protocol is fixed (import it again under another name)",
            body.name.as_str(),
            body.protocol
        )));
    }
    for scene in &body.scenes {
        db::datasets::insert_scene(&mut tx, body.name.as_str(), scene.as_str()).await?;
    }
    tx.commit().await?;
    let scenes = db::datasets::scenes(&state.pool, body.name.as_str()).await?;
    Ok(Json(DatasetInfo {
        name: body.name.to_string(),
        scenes,
        protocol,
    }))
}

/// All datasets with their scenes.
#[utoipa::path(get, path = "/api/datasets", responses((status = 200, body = Vec<DatasetInfo>)))]
pub async fn list(State(state): State<AppState>) -> Result<Json<Vec<DatasetInfo>>, AppError> {
    let mut out = Vec::new();
    for name in db::datasets::list(&state.pool).await? {
        let scenes = db::datasets::scenes(&state.pool, &name).await?;
        let protocol = db::datasets::protocol(&state.pool, &name)
            .await?
            .unwrap_or_default();
        out.push(DatasetInfo {
            name,
            scenes,
            protocol,
        });
    }
    Ok(Json(out))
}

/// The scenes of one dataset.
#[utoipa::path(get, path = "/api/datasets/{name}/scenes", params(("name" = DatasetName, Path)),
    responses((status = 200, body = Vec<String>), (status = 404, body = nrgs_schemas::api::ErrorBody)))]
pub async fn scenes(
    State(state): State<AppState>,
    ApiPath(name): ApiPath<String>,
) -> Result<Json<Vec<String>>, AppError> {
    let name = DatasetName::new(name).map_err(|e| AppError::BadRequest(e.to_string()))?;
    if !db::datasets::exists(&state.pool, name.as_str()).await? {
        return Err(AppError::NotFound(format!(
            "unknown dataset {:?}",
            name.as_str()
        )));
    }
    Ok(Json(
        db::datasets::scenes(&state.pool, name.as_str()).await?,
    ))
}
