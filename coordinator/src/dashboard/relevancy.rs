//! Relevancy pictures: per test view and query, the heatmap the evaluate stage wrote into its
//! artifact (`relevancy/<frame>_<query index>.png`, the GT outline drawn in), read from the
//! object store through the committed manifest (size and checksum checked).

use super::{PageError, PageResult, figure, layout};
use crate::db;
use crate::state::AppState;
use crate::summary::BASELINE_TRIAL;
use axum::extract::{Path, Query, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use maud::html;
use nrgs_schemas::api::JobSpec;
use nrgs_schemas::artifact::Manifest;
use nrgs_schemas::evaluation::SceneEvaluation;
use nrgs_schemas::{JobState, Stage};
use nrgs_store::artifact::{read_artifact_file, read_manifest};
use serde::Deserialize;

/// Which scene and trial to show (the first scene and the baseline by default).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RelevancyQuery {
    pub scene: Option<String>,
    pub trial: Option<String>,
}

/// The committed manifest of a succeeded evaluate job.
async fn evaluate_manifest(state: &AppState, job_id: &str) -> Result<Manifest, PageError> {
    let job = db::jobs::get(&state.pool, job_id)
        .await?
        .ok_or_else(|| PageError::NotFound(format!("unknown job {job_id:?}")))?;
    if job.stage != Stage::Evaluate || job.state != JobState::Succeeded {
        return Err(PageError::NotFound(format!(
            "job {job_id} is a {} job in state {}: pictures come from succeeded evaluate jobs",
            job.stage, job.state
        )));
    }
    let spec: JobSpec = serde_json::from_str(&job.spec_json).map_err(db::DbError::Json)?;
    read_manifest(&state.store, &spec.output)
        .await
        .map_err(|e| PageError::Internal(format!("reading the manifest: {e}")))?
        .ok_or_else(|| {
            PageError::NotFound(format!(
                "the store {} has no manifest at {} (was the store moved?)",
                state.store.url(),
                spec.output.manifest_key()
            ))
        })
}

/// `GET /runs/{id}/relevancy`: the relevancy heatmaps of one (scene, trial).
pub async fn page(
    State(state): State<AppState>,
    Path(id): Path<String>,
    Query(query): Query<RelevancyQuery>,
) -> PageResult {
    let summary = super::run_summary(&state, &id).await?;
    let info = &summary.info;
    let scene = match query.scene.filter(|s| !s.is_empty()) {
        Some(scene) => scene,
        None => info
            .scenes
            .first()
            .cloned()
            .ok_or_else(|| PageError::NotFound(format!("run {id} has no scenes")))?,
    };
    let trial = query
        .trial
        .filter(|t| !t.is_empty())
        .or_else(|| {
            summary
                .trials
                .iter()
                .find(|t| t.name == BASELINE_TRIAL)
                .or(summary.trials.first())
                .map(|t| t.name.clone())
        })
        .ok_or_else(|| PageError::NotFound(format!("run {id} has no trials")))?;
    let job_id = db::runs::trial_job(&state.pool, &id, &trial, &scene)
        .await?
        .ok_or_else(|| {
            PageError::NotFound(format!(
                "run {id} has no evaluation of trial {trial:?} on scene {scene:?}"
            ))
        })?;
    let pictures = match evaluate_manifest(&state, &job_id).await {
        Ok(manifest) => Ok(SceneEvaluation::from_manifest(&manifest)
            .map_err(PageError::Internal)?
            .rows),
        Err(PageError::NotFound(why)) => Err(why),
        Err(error) => return Err(error),
    };
    let picker = |s: &str, t: &str| format!("?scene={s}&trial={t}");
    let body = html! {
        p { a href={"/runs/" (info.id)} { "← run " (info.id) } }
        nav class="pills" { "Scene: "
            @for s in &info.scenes {
                @if *s == scene { b { (s) } } @else { a href=(picker(s, &trial)) { (s) } }
            }
        }
        nav class="pills" { "Trial: "
            @for t in &summary.trials {
                @if t.name == trial { b { (t.name) } } @else { a href=(picker(&scene, &t.name)) { (t.name) } }
            }
        }
        @match &pictures {
            Err(why) => p class="muted" { (why) },
            Ok(rows) => {
                p class="muted" { (rows.len()) " (view, query) pairs; relevancy from blue (0) to red (1), the GT mask outlined." }
                div class="gallery" {
                    @for row in rows {
                        @let name = format!("relevancy/{}_{}.png", row.frame, row.query_index);
                        figure data-frame=(row.frame) data-query=(row.query) {
                            img loading="lazy" alt={"relevancy of " (row.query) " in " (row.frame)}
                                src={"/jobs/" (job_id) "/files/" (name)};
                            figcaption {
                                b { (row.query) } " · " (row.frame) br;
                                "IoU " (figure(Some(row.iou))) " (level " (row.seg_level) ") · "
                                @if row.hit { "hit" } @else { "miss" } " (level " (row.loc_level) ")"
                            }
                        }
                    }
                }
            }
        }
    };
    Ok(layout(
        &format!("Relevancy · {scene} · {trial}"),
        None,
        body,
    ))
}

/// `GET /jobs/{id}/files/{name}`: a PNG picture of a succeeded evaluate job's artifact.
pub async fn file(
    State(state): State<AppState>,
    Path((job_id, name)): Path<(String, String)>,
) -> Result<Response, PageError> {
    if !(name.starts_with("relevancy/") && name.ends_with(".png")) || name.contains("..") {
        return Err(PageError::BadRequest(format!(
            "only relevancy/<view>_<query>.png pictures are served, not {name:?}"
        )));
    }
    let manifest = evaluate_manifest(&state, &job_id).await?;
    if manifest.file(&name).is_none() {
        return Err(PageError::NotFound(format!(
            "job {job_id} wrote no picture {name:?}"
        )));
    }
    let bytes = read_artifact_file(&state.store, &manifest, &name)
        .await
        .map_err(|e| PageError::Internal(format!("reading {name}: {e}")))?;
    Ok((
        [
            (header::CONTENT_TYPE, "image/png"),
            (header::CACHE_CONTROL, "public, max-age=86400, immutable"),
        ],
        bytes,
    )
        .into_response())
}
