//! The HTML dashboard (docs/architecture.md §Coordinator): server-rendered pages over the same
//! database the REST API reads, no front-end build step. maud escapes every interpolated string, so
//! a scene, trial or query named `<script>` shows as text.
//!
//! Pages: `/` (runs), `/runs/{id}` (tables), `/runs/{id}/sweep` (heatmaps),
//! `/runs/{id}/relevancy` (pictures), `/jobs`, `/workers`. While something is running, a small
//! script polls the JSON API and reloads the page when the answer changes.

mod jobs;
mod relevancy;
mod runs;
mod sweep;
mod training;

use crate::db::DbError;
use crate::state::AppState;
use axum::Router;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use maud::{DOCTYPE, Markup, PreEscaped, html};
use nrgs_schemas::JobState;
use nrgs_schemas::api::JobCounts;

/// The dashboard's routes (merged into the app by [`crate::app::app`]).
pub fn routes() -> Router<AppState> {
    Router::new()
        .route("/", get(runs::list))
        .route("/runs/{id}", get(runs::page))
        .route("/runs/{id}/sweep", get(sweep::page))
        .route("/runs/{id}/relevancy", get(relevancy::page))
        .route("/runs/{id}/training", get(training::page))
        .route("/jobs/{id}/files/{*name}", get(relevancy::file))
        .route("/jobs", get(jobs::jobs))
        .route("/workers", get(jobs::workers))
}

/// Why a page could not be shown; rendered as a small HTML page with the right status.
#[derive(Debug)]
pub enum PageError {
    NotFound(String),
    BadRequest(String),
    Internal(String),
}

impl From<DbError> for PageError {
    fn from(error: DbError) -> PageError {
        tracing::error!(%error, "dashboard database error");
        PageError::Internal("the database failed; see the coordinator's log".into())
    }
}

impl From<sqlx::Error> for PageError {
    fn from(error: sqlx::Error) -> PageError {
        DbError::from(error).into()
    }
}

impl IntoResponse for PageError {
    fn into_response(self) -> Response {
        let (status, message) = match self {
            PageError::NotFound(m) => (StatusCode::NOT_FOUND, m),
            PageError::BadRequest(m) => (StatusCode::BAD_REQUEST, m),
            PageError::Internal(m) => (StatusCode::INTERNAL_SERVER_ERROR, m),
        };
        let body = layout(
            status.canonical_reason().unwrap_or("error"),
            None,
            html! { p class="error" { (message) } },
        );
        (status, body).into_response()
    }
}

/// A page's result.
pub type PageResult = Result<Markup, PageError>;

/// The (cached) summary of the run a page is about; an unknown run is a 404 page.
async fn run_summary(
    state: &AppState,
    id: &str,
) -> Result<std::sync::Arc<crate::summary::RunSummary>, PageError> {
    state
        .summaries
        .get(&state.pool, id)
        .await?
        .ok_or_else(|| PageError::NotFound(format!("unknown run {id:?}")))
}

const STYLE: &str = r#"
body { font-family: system-ui, sans-serif; margin: 0; color: #1d2330; background: #fafbfc; }
header { background: #1d2330; color: #fff; padding: 10px 24px; display: flex; gap: 24px; align-items: baseline; }
header a { color: #cfe0ff; text-decoration: none; } header b { font-size: 18px; }
main { padding: 16px 24px 48px; max-width: 1400px; }
table { border-collapse: collapse; margin: 8px 0 20px; background: #fff; }
th, td { border: 1px solid #d8dde6; padding: 4px 10px; text-align: right; font-variant-numeric: tabular-nums; }
th:first-child, td:first-child { text-align: left; }
thead th { background: #eef1f6; }
td.best { font-weight: bold; } td.second { text-decoration: underline; }
td.text { text-align: left; max-width: 420px; overflow: hidden; text-overflow: ellipsis; white-space: nowrap; }
.bar { display: inline-flex; width: 220px; height: 12px; background: #e6e9ef; border-radius: 3px; overflow: hidden; vertical-align: middle; }
.bar span { display: block; height: 100%; }
.succeeded { background: #3c9d5d; } .leased { background: #3b6fb6; } .queued { background: #a9b4c6; }
.blocked { background: #d6dbe4; } .failed { background: #c8413b; } .cancelled { background: #6d6d6d; }
.state { padding: 1px 6px; border-radius: 3px; color: #fff; font-size: 12px; }
.state.blocked, .state.queued { color: #1d2330; }
.state.active { background: #3b6fb6; }
.muted { color: #69718a; } .error { color: #a3221c; }
.spread { font-size: 85%; color: #69718a; } .short { font-size: 85%; color: #a3621c; }
form.filters { display: flex; gap: 10px; align-items: end; margin: 8px 0; }
form.filters label { display: flex; flex-direction: column; font-size: 12px; color: #69718a; }
.gallery { display: flex; flex-wrap: wrap; gap: 12px; }
.gallery figure { margin: 0; background: #fff; border: 1px solid #d8dde6; padding: 6px; }
.gallery img { display: block; max-width: 320px; image-rendering: pixelated; }
.gallery figcaption { font-size: 12px; margin-top: 4px; max-width: 320px; }
nav.pills a, nav.pills b { margin-right: 10px; } nav.pills { margin: 4px 0; }
"#;

/// The live-refresh script: polls the URL in `data-poll` every 3 s and reloads the page when
/// the JSON answer changes (so counts, progress and results appear without a manual reload).
const POLL_SCRIPT: &str = r#"
(function () {
  var url = document.body.getAttribute("data-poll");
  if (!url) return;
  var first = null;
  setInterval(function () {
    fetch(url, { headers: { accept: "application/json" } })
      .then(function (r) { return r.text(); })
      .then(function (t) { if (first === null) first = t; else if (t !== first) location.reload(); })
      .catch(function () {});
  }, 3000);
})();
"#;

/// The page shell: header navigation, styles and (when `poll` is given) the live refresh.
pub fn layout(title: &str, poll: Option<&str>, body: Markup) -> Markup {
    html! {
        (DOCTYPE)
        html lang="en" {
            head {
                meta charset="utf-8";
                meta name="viewport" content="width=device-width, initial-scale=1";
                title { (title) " · NRGS" }
                style { (PreEscaped(STYLE)) }
            }
            body data-poll=[poll] {
                header {
                    b { "NRGS" }
                    a href="/" { "Runs" }
                    a href="/jobs" { "Jobs" }
                    a href="/workers" { "Workers" }
                    a href="/api/openapi.json" { "API" }
                }
                main {
                    h1 { (title) }
                    (body)
                }
                script { (PreEscaped(POLL_SCRIPT)) }
            }
        }
    }
}

/// Stacked progress bar of job counts, with a count label.
pub fn progress_bar(label: &str, counts: &JobCounts) -> Markup {
    let total = counts.total().max(1) as f64;
    let parts = [
        (JobState::Succeeded, counts.succeeded),
        (JobState::Leased, counts.leased),
        (JobState::Queued, counts.queued),
        (JobState::Blocked, counts.blocked),
        (JobState::Failed, counts.failed),
        (JobState::Cancelled, counts.cancelled),
    ];
    html! {
        div class="progress" data-stage=(label) data-succeeded=(counts.succeeded) data-total=(counts.total()) {
            span class="bar" title={
                @for (name, count) in parts { @if count > 0 { (count) " " (name) "  " } }
            } {
                @for (name, count) in parts {
                    @if count > 0 {
                        span class=(name) style={"width:" (format!("{:.2}", 100.0 * count as f64 / total)) "%"} {}
                    }
                }
            }
            " " (label) " " (counts.succeeded) "/" (counts.total())
            @if counts.failed > 0 { span class="error" { " · " (counts.failed) " failed" } }
        }
    }
}

/// A job or run state as a coloured tag.
/// What a dataset's protocol means, in a few words (run page, report).
pub fn protocol_words(protocol: nrgs_schemas::stage::Protocol) -> &'static str {
    match protocol {
        nrgs_schemas::stage::Protocol::Nrgs => {
            "labelled frames held out of the lift and scored as test views (the paper's)"
        }
        nrgs_schemas::stage::Protocol::Langsplat => {
            "every image lifted, labelled frames included, as LangSplat's and OccamLGS's scripts do"
        }
    }
}

pub fn state_tag(state: impl std::fmt::Display) -> Markup {
    html! { span class={"state " (state)} { (state) } }
}

/// Milliseconds as `1h 02m`, `3m 12s` or `4.2 s`.
pub fn duration(ms: i64) -> String {
    let seconds = ms.max(0) as f64 / 1000.0;
    if seconds < 60.0 {
        format!("{seconds:.1} s")
    } else if seconds < 3600.0 {
        format!(
            "{}m {:02}s",
            (seconds / 60.0) as u64,
            (seconds % 60.0) as u64
        )
    } else {
        format!(
            "{}h {:02}m",
            (seconds / 3600.0) as u64,
            ((seconds % 3600.0) / 60.0) as u64
        )
    }
}

/// A Unix time in ms as UTC (`2026-12-12T08:31:52Z`).
pub fn timestamp(ms: i64) -> String {
    let time = std::time::UNIX_EPOCH + std::time::Duration::from_millis(ms.max(0) as u64);
    humantime::format_rfc3339_seconds(time).to_string()
}

/// A figure with three decimals, or a dash.
pub fn figure(value: Option<f64>) -> String {
    value.map_or_else(|| "–".to_string(), |v| format!("{v:.3}"))
}

#[cfg(test)]
mod tests;
