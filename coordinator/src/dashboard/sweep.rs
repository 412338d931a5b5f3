//! A run's sweep page: `gamma × lambda_cos` heatmaps of mean mIoU and localization accuracy,
//! and of one scene's figures on demand (`?scene=`).

use super::{PageError, PageResult, layout};
use crate::charts::heatmap_svg;
use crate::state::AppState;
use crate::summary::METRICS;
use axum::extract::{Path, Query, State};
use maud::html;
use nrgs_schemas::RunState;
use serde::Deserialize;

/// Which scene's heatmaps to draw (the mean over scenes when absent).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepQuery {
    pub scene: Option<String>,
}

/// `GET /runs/{id}/sweep`.
pub async fn page(
    State(state): State<AppState>,
    Path(id): Path<String>,
    Query(query): Query<SweepQuery>,
) -> PageResult {
    let summary = super::run_summary(&state, &id).await?;
    let scene = query.scene.as_deref().filter(|s| !s.is_empty());
    if let Some(scene) = scene
        && !summary.info.scenes.iter().any(|s| s == scene)
    {
        return Err(PageError::NotFound(format!(
            "run {id} has no scene {scene:?}"
        )));
    }
    let info = &summary.info;
    let maps: Vec<(&str, String, _)> = METRICS
        .iter()
        .flat_map(|(metric, label)| {
            let title = match scene {
                Some(s) => format!("{label} on {s}"),
                None => format!("mean {label}"),
            };
            summary
                .heatmaps(metric, scene)
                .into_iter()
                .map(move |map| (*metric, title.clone(), map))
        })
        .collect();
    let body = html! {
        p { a href={"/runs/" (info.id)} { "← run " (info.id) } " · dataset " b { (info.dataset) } }
        nav class="pills" {
            "Heatmaps of: "
            @if scene.is_none() { b { "mean over scenes" } } @else { a href="?" { "mean over scenes" } }
            @for s in &info.scenes {
                @if scene == Some(s.as_str()) { b { (s) } } @else { a href={"?scene=" (s)} { (s) } }
            }
        }
        @for (metric, title, map) in &maps {
            div class="heatmap-box" data-metric=(metric) { (heatmap_svg(map, title)) }
        }
        @if maps.is_empty() {
            p class="muted" { "This run has no γ × λ_cos grid (fewer than two regularized settings of one configuration)." }
        }
    };
    let poll = format!("/api/sweeps/{}/grid", info.id);
    Ok(layout(
        &format!("Sweep {}", info.id),
        (info.state == RunState::Active).then_some(poll.as_str()),
        body,
    ))
}
