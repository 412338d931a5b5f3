//! The runs list and a run's page (the paper's tables, the ablation, runtimes).

use super::{PageResult, duration, figure, layout, progress_bar, timestamp};
use crate::charts::heatmap_svg;
use crate::db::{self, now_ms};
use crate::state::AppState;
use crate::summary::{METRICS, Rank, RunSummary, SceneTable};
use axum::extract::{Path, Query, State};
use maud::{Markup, html};
use nrgs_schemas::RunState;

/// How many runs the list shows.
const RUNS_SHOWN: i64 = 200;

/// Elapsed time and, while active, a linear ETA from the jobs finished so far.
fn timing(summary: &RunSummary, now: i64) -> (Option<i64>, Option<i64>) {
    let active = summary.info.state == RunState::Active;
    // A run with nothing finished yet counts from its creation.
    let Some(started) = summary
        .started_ms
        .or(active.then_some(summary.info.created_at_ms))
    else {
        return (None, None);
    };
    let jobs = &summary.info.jobs;
    let finished = jobs.succeeded + jobs.failed + jobs.cancelled;
    if !active {
        let end = summary.last_completed_ms.unwrap_or(now).max(started);
        return (Some(end - started), None);
    }
    let elapsed = now - started;
    let remaining = jobs.total().saturating_sub(finished);
    let eta = (finished > 0).then(|| elapsed * remaining as i64 / finished as i64);
    (Some(elapsed), eta)
}

/// `GET /`: every run with its per-stage progress, start, elapsed time and ETA.
pub async fn list(State(state): State<AppState>) -> PageResult {
    let now = now_ms();
    let mut summaries = Vec::new();
    for run in db::runs::list(&state.pool, RUNS_SHOWN).await? {
        if let Some(summary) = state.summaries.get(&state.pool, &run.id).await? {
            summaries.push(summary);
        }
    }
    let any_active = summaries.iter().any(|s| s.info.state == RunState::Active);
    let body = html! {
        @if summaries.is_empty() {
            p class="muted" { "No runs yet. Submit one with " code { "nrgs-coordinator submit" }
              " or " code { "POST /api/runs" } "." }
        } @else {
            table id="runs" {
                thead { tr { th { "run" } th { "dataset" } th { "state" } th { "progress per stage" }
                    th { "scenes" } th { "trials" } th { "created (UTC)" } th { "elapsed" } th { "ETA" } } }
                tbody {
                    @for s in &summaries {
                        @let (elapsed, eta) = timing(s, now);
                        tr data-run=(s.info.id) {
                            td { a href={"/runs/" (s.info.id)} { (s.info.id) } }
                            td class="text" { (s.info.dataset) }
                            td { (super::state_tag(s.info.state)) }
                            td { @for stage in &s.info.stages { (progress_bar(stage.stage.as_str(), &stage.jobs)) } }
                            td { (s.info.scenes.len()) }
                            td { (s.info.trials.len()) }
                            td { (timestamp(s.info.created_at_ms)) }
                            td { (elapsed.map(duration).unwrap_or_else(|| "–".into())) }
                            td { (eta.map(|e| format!("≈ {}", duration(e))).unwrap_or_else(|| "–".into())) }
                        }
                    }
                }
            }
        }
    };
    Ok(layout("Runs", any_active.then_some("/api/runs"), body))
}

/// A table of figures: best of each column bold, second underlined; a mean over several seeds
/// shows its standard deviation, and a cell missing seeds says how many it has. Each cell
/// carries its row, column, value (the mean), std and count of seeds as `data-*` attributes.
/// Below the table, a note for each column whose best and second are within one std.
pub fn figure_table(table: &SceneTable, id: &str, first_header: &str) -> Markup {
    let close_calls = table.close_calls();
    html! {
        table id=(id) class="figures" data-metric=(table.metric) {
            thead { tr { th { (first_header) } @for column in &table.columns { th { (column) } } } }
            tbody {
                @for (r, row) in table.rows.iter().enumerate() {
                    tr data-trial=(row.trial) {
                        td class="text" title=(row.trial) { (row.label) }
                        @for (c, value) in row.values.iter().enumerate() {
                            @let class = match table.rank(r, c) {
                                Rank::Best => "best",
                                Rank::Second => "second",
                                Rank::Other => "",
                            };
                            @let partial = table.is_partial_mean(r, c);
                            @let stat = row.stats[c];
                            @let std = stat.and_then(|s| s.std);
                            @let short = stat.is_some_and(|s| s.short());
                            td class=(class) data-trial=(row.trial) data-column=(table.columns[c])
                                data-value=[*value] data-std=[std] data-n=[stat.map(|s| s.n)]
                                title=[partial.then_some("mean over the scenes finished so far")] {
                                @if table.ranked { (figure(*value)) } @else {
                                    (value.map(|v| format!("{v:.1}")).unwrap_or_else(|| "–".into()))
                                }
                                @if let Some(std) = std { span class="spread" { " ± " (format!("{std:.3}")) } }
                                @if let (true, Some(stat)) = (short, stat) {
                                    span class="short" title="seeds with this figure / seeds of the setting" {
                                        " (n " (stat.n) "/" (stat.of) ")"
                                    }
                                }
                                @if partial { "*" }
                            }
                        }
                    }
                }
            }
        }
        @for (column, best, second) in &close_calls {
            p class="muted close-call" data-table=(id) data-column=(table.columns[*column]) {
                (table.columns[*column]) ": the best (" (best) ") and the second (" (second)
                ") are within one standard deviation over seeds; these seeds do not decide between them."
            }
        }
    }
}

/// `?seeds=each` shows one row per trial (each seed its own row) instead of the mean over
/// seeds.
#[derive(Debug, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunQuery {
    pub seeds: Option<String>,
}

/// `GET /runs/{id}`: the run's progress and its tables in the paper's layout.
pub async fn page(
    State(state): State<AppState>,
    Path(id): Path<String>,
    Query(query): Query<RunQuery>,
) -> PageResult {
    let per_seed = match query.seeds.as_deref() {
        None | Some("" | "mean") => false,
        Some("each") => true,
        Some(other) => {
            return Err(super::PageError::BadRequest(format!(
                "seeds={other:?}: expected \"mean\" or \"each\""
            )));
        }
    };
    let summary = super::run_summary(&state, &id).await?;
    let info = &summary.info;
    let now = now_ms();
    let (elapsed, eta) = timing(&summary, now);
    let ablation = summary.ablation();
    let heatmaps = summary.heatmaps("miou", None);
    let runtime = summary.runtime_table();
    let curves = crate::training::setting_curves(
        &state.pool,
        &state.store,
        &state.training,
        &summary,
        crate::training::MAX_JOBS_DRAWN,
    )
    .await;
    let seeds = summary
        .settings
        .iter()
        .map(|s| s.replicates.len())
        .max()
        .unwrap_or(1);
    let body = html! {
        p {
            "Dataset " b { (info.dataset) }
            " · protocol " b title=(super::protocol_words(info.protocol)) { (info.protocol) }
            " · " (super::state_tag(info.state))
            " · created " (timestamp(info.created_at_ms))
            @if let Some(e) = elapsed { " · elapsed " (duration(e)) }
            @if let Some(e) = eta { " · ETA ≈ " (duration(e)) }
        }
        nav class="pills" {
            a href={"/runs/" (info.id) "/sweep"} { "sweep heatmaps" }
            a href={"/runs/" (info.id) "/relevancy"} { "relevancy pictures" }
            a href={"/runs/" (info.id) "/training"} { "training curves" }
            a href={"/jobs?run=" (info.id)} { "jobs" }
            a href={"/api/runs/" (info.id) "/results.csv"} { "results CSV" }
            a href={"/api/runs/" (info.id) "/results.parquet"} { "results Parquet" }
            a href={"/api/runs/" (info.id) "/jobs.csv"} { "job runtimes CSV" }
            a href={"/api/runs/" (info.id)} { "JSON" }
        }
        p class="seeds-toggle" {
            @if seeds > 1 {
                "Seeds (" (seeds) " per setting): "
                @if per_seed {
                    a href={"/runs/" (info.id)} { "mean ± std over seeds" } " · " b { "each seed" }
                } @else {
                    b { "mean ± std over seeds" } " · " a href={"/runs/" (info.id) "?seeds=each"} { "each seed" }
                }
            }
        }
        h2 { "Progress" }
        @for stage in &info.stages { (progress_bar(stage.stage.as_str(), &stage.jobs)) }
        @for (metric, label) in METRICS {
            h2 { (label) }
            @if per_seed {
                (figure_table(&summary.scene_table_per_seed(metric), &format!("table-{metric}"), "trial"))
            } @else {
                (figure_table(&summary.scene_table(metric), &format!("table-{metric}"), "setting"))
            }
        }
        @if let Some(ablation) = &ablation {
            h2 { "Ablation (mean over scenes)" }
            (figure_table(ablation, "table-ablation", "configuration"))
        }
        @if let Some(map) = heatmaps.first() {
            h2 { "Sweep" }
            (heatmap_svg(map, "mean mIoU"))
            p { a href={"/runs/" (info.id) "/sweep"} { "all heatmaps, per scene" } }
        }
        h2 { "Training" }
        @match &curves {
            Ok(Some(curves)) => (super::training::curves_section(curves)),
            // The tables above stand without the curves (e.g. a store that moved).
            Err(error) => p class="error" { "The training curves could not be read: " (error.to_string()) },
            Ok(None) => p class="muted" { "More than " (crate::training::MAX_JOBS_DRAWN)
                " regularize jobs: see " a href={"/runs/" (info.id) "/training"} { "the training curves" } "." },
        }
        h2 { "Runtime per stage and scene (seconds, lease to completion)" }
        @if runtime.rows.is_empty() {
            p class="muted" { "No job has finished yet (cache hits take no time)." }
        } @else {
            (figure_table(&runtime, "table-runtime", "stage"))
        }
        h2 { "Trials" }
        table {
            thead { tr { th { "trial" } th { "params" } } }
            tbody {
                @for trial in &summary.trials {
                    tr {
                        td class="text" { (trial.name) }
                        td class="text" { @match &trial.params {
                            Some(p) => code { (serde_json::to_string(p).unwrap_or_default()) },
                            None => "lift only",
                        } }
                    }
                }
            }
        }
    };
    let poll = format!("/api/runs/{}", info.id);
    Ok(layout(
        &format!("Run {}", info.id),
        (info.state == RunState::Active).then_some(poll.as_str()),
        body,
    ))
}
