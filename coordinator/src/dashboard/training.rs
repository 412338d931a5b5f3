//! A run's training curves page: the loss per epoch of every setting (seeds as a band), with
//! a table of each setting's first and final loss.

use super::{PageError, PageResult, layout};
use crate::charts::training_svg;
use crate::state::AppState;
use crate::training::{MAX_JOBS_DRAWN, SettingCurve, TrainingError, setting_curves};
use axum::extract::{Path, State};
use maud::{Markup, html};
use nrgs_schemas::RunState;

impl From<TrainingError> for PageError {
    fn from(error: TrainingError) -> Self {
        match error {
            TrainingError::NotFound(message) => PageError::NotFound(message),
            TrainingError::Store(message) => {
                PageError::Internal(format!("reading the store: {message}"))
            }
            TrainingError::Db(error) => PageError::from(error),
        }
    }
}

/// The chart and the table of the curves (or why there are none).
pub fn curves_section(curves: &[SettingCurve]) -> Markup {
    html! {
        @if curves.is_empty() {
            p class="muted" { "No regularize job has finished on every scene yet." }
        } @else {
            (training_svg("training loss per epoch (mean over scenes; band: lowest to highest seed)", curves))
            table id="table-training" {
                thead { tr { th { "setting" } th { "seeds" } th { "epochs" } th { "first loss" } th { "final loss" } } }
                tbody {
                    @for curve in curves {
                        tr data-setting=(curve.setting) {
                            td class="text" title=(curve.setting) { (curve.label) }
                            td { (curve.seeds) }
                            td { (curve.points.len()) }
                            td { (curve.points.first().map(|p| format!("{:.5}", p.mean)).unwrap_or_default()) }
                            td { (curve.points.last().map(|p| format!("{:.5}", p.mean)).unwrap_or_default()) }
                        }
                    }
                }
            }
        }
    }
}

/// `GET /runs/{id}/training`.
pub async fn page(State(state): State<AppState>, Path(id): Path<String>) -> PageResult {
    let summary = super::run_summary(&state, &id).await?;
    let curves = setting_curves(
        &state.pool,
        &state.store,
        &state.training,
        &summary,
        usize::MAX,
    )
    .await?
    .unwrap_or_default();
    let info = &summary.info;
    let body = html! {
        p { a href={"/runs/" (info.id)} { "← run " (info.id) } " · dataset " b { (info.dataset) }
            " · at most " (MAX_JOBS_DRAWN) " regularize jobs are drawn on the run page itself" }
        (curves_section(&curves))
    };
    let poll = format!("/api/runs/{}", info.id);
    Ok(layout(
        &format!("Training {}", info.id),
        (info.state == RunState::Active).then_some(poll.as_str()),
        body,
    ))
}
