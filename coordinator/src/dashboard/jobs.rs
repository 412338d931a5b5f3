//! The jobs page (state, attempt, lease age, progress, last error, with filters) and the
//! workers page.

use super::{PageError, PageResult, duration, layout, state_tag, timestamp};
use crate::db::{self, now_ms};
use crate::state::AppState;
use axum::extract::{Query, State};
use maud::html;
use nrgs_schemas::{JobState, Stage};
use serde::Deserialize;

/// How many jobs one page shows.
const JOBS_SHOWN: i64 = 500;

/// The jobs page's filters (empty fields match everything).
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobsQuery {
    pub run: Option<String>,
    pub state: Option<String>,
    pub stage: Option<String>,
    pub scene: Option<String>,
}

fn non_empty(value: &Option<String>) -> Option<String> {
    value.clone().filter(|v| !v.trim().is_empty())
}

/// A state or stage filter; unknown names are a 400 that lists the choices.
fn parse<T: std::str::FromStr<Err = String>>(
    value: &Option<String>,
) -> Result<Option<T>, PageError> {
    non_empty(value)
        .map(|v| v.parse().map_err(PageError::BadRequest))
        .transpose()
}

/// `GET /jobs`: the newest jobs matching the filters.
pub async fn jobs(State(state): State<AppState>, Query(query): Query<JobsQuery>) -> PageResult {
    let filter = db::jobs::JobFilter {
        run_id: non_empty(&query.run),
        state: parse(&query.state)?,
        stage: parse(&query.stage)?,
        scene: non_empty(&query.scene),
        limit: JOBS_SHOWN,
    };
    let rows = db::jobs::list_page(&state.pool, &filter).await?;
    let now = now_ms();
    let any_running = rows.iter().any(|r| r.state == JobState::Leased);
    let body = html! {
        form class="filters" method="get" action="/jobs" {
            label { "run" input name="run" value=[filter.run_id.as_deref()] size="24"; }
            label { "state" select name="state" {
                option value="" { "any" }
                @for s in JobState::ALL { option value=(s) selected[filter.state == Some(s)] { (s) } }
            } }
            label { "stage" select name="stage" {
                option value="" { "any" }
                @for s in Stage::ALL { option value=(s) selected[filter.stage == Some(s)] { (s) } }
            } }
            label { "scene" input name="scene" value=[filter.scene.as_deref()] size="14"; }
            button type="submit" { "filter" }
        }
        p class="muted" { (rows.len()) " jobs shown (newest first, at most " (JOBS_SHOWN) ")" }
        table id="jobs" {
            thead { tr { th { "job" } th { "stage" } th { "scene" } th { "state" } th { "attempt" }
                th { "worker" } th { "lease age" } th { "lease left" } th { "progress" } th { "last error" } } }
            tbody {
                @for row in &rows {
                    @let job = row;
                    @let leased = job.state == JobState::Leased;
                    tr data-job=(job.id) data-state=(job.state) {
                        td class="text" { a href={"/api/jobs/" (job.id)} { (job.id) } }
                        td { (job.stage) }
                        td class="text" { (job.scene) }
                        td { (state_tag(job.state)) }
                        td { (job.attempt) "/" (job.max_attempts) }
                        td class="text" { (job.worker_id.as_deref().unwrap_or("–")) }
                        td { @if leased { (row.leased_at_ms.map(|t| duration(now - t)).unwrap_or_default()) } @else { "–" } }
                        td { @if leased { (job.lease_expires_at_ms.map(|t| duration(t - now)).unwrap_or_default()) } @else { "–" } }
                        td class="text" {
                            @if job.progress_total > 0 {
                                progress value=(job.progress_done) max=(job.progress_total) {}
                                " " (job.progress_done) "/" (job.progress_total) " "
                            }
                            span class="muted" { (job.progress_message) }
                        }
                        td class="text error" title=[job.error.as_deref()] { (job.error.as_deref().unwrap_or("")) }
                    }
                }
            }
        }
    };
    Ok(layout(
        "Jobs",
        any_running.then_some("/api/jobs?state=leased"),
        body,
    ))
}

/// `GET /workers`: registered workers, when they were last seen (and left) and what they run
/// now.
pub async fn workers(State(state): State<AppState>) -> PageResult {
    let workers = db::workers::list(&state.pool).await?;
    let running = db::jobs::list_page(
        &state.pool,
        &db::jobs::JobFilter {
            state: Some(JobState::Leased),
            limit: 10_000,
            ..Default::default()
        },
    )
    .await?;
    let now = now_ms();
    let body = html! {
        table id="workers" {
            thead { tr { th { "worker" } th { "id" } th { "threads" } th { "stages" } th { "registered (UTC)" }
                th { "last seen" } th { "running" } } }
            tbody {
                @for w in &workers {
                    tr data-worker=(w.id) {
                        td class="text" { (w.name) }
                        td class="text muted" { (w.id) }
                        td { (w.threads) }
                        td class="text" { (w.stages_json) }
                        td { (timestamp(w.registered_at_ms)) }
                        td { (duration(now - w.last_seen_at_ms)) " ago"
                            @if let Some(left) = w.left_at_ms { br; span class="muted" { "left " (duration(now - left)) " ago" } } }
                        td class="text" {
                            @for job in running.iter().filter(|r| r.worker_id.as_deref() == Some(w.id.as_str())) {
                                a href={"/jobs?state=leased&scene=" (job.scene)} { (job.id) }
                                " (" (job.progress_done) "/" (job.progress_total) ") "
                            }
                        }
                    }
                }
            }
        }
        @if workers.is_empty() { p class="muted" { "No worker has registered yet." } }
    };
    Ok(layout(
        "Workers",
        (!running.is_empty()).then_some("/api/jobs?state=leased"),
        body,
    ))
}
