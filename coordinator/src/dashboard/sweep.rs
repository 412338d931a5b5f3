//! A run's sweep page: heatmaps of mean mIoU and localization accuracy over two axes the
//! user picks among the swept parameters (`?rows=gamma&columns=lambda_cos` by default; the
//! other axes and the seeds are averaged), of one scene's figures on demand (`?scene=`), and
//! a parallel-coordinates chart of every setting for one metric (`?metric=miou`).

use super::{PageError, PageResult, layout};
use crate::charts::{heatmap_svg, parallel_svg};
use crate::state::AppState;
use crate::summary::{METRICS, NUMERIC_AXES, axis_label};
use axum::extract::{Path, Query, State};
use maud::html;
use nrgs_schemas::RunState;
use serde::Deserialize;

/// Which scene's heatmaps to draw (the mean over scenes when absent).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepQuery {
    pub scene: Option<String>,
    /// The heatmaps' rows axis (a swept numeric parameter); default `gamma`.
    pub rows: Option<String>,
    /// The heatmaps' columns axis; default `lambda_cos`.
    pub columns: Option<String>,
    /// The parallel-coordinates chart's metric; default `miou`.
    pub metric: Option<String>,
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
    let axes = summary.swept_axes();
    let pick = |chosen: Option<&str>, default: &'static str| -> Result<String, PageError> {
        match chosen.filter(|a| !a.is_empty()) {
            None => Ok(default.to_string()),
            Some(axis) if NUMERIC_AXES.contains(&axis) => Ok(axis.to_string()),
            Some(axis) => Err(PageError::BadRequest(format!(
                "{axis:?} is not a numeric regularize parameter; the axes are {}",
                NUMERIC_AXES.join(", ")
            ))),
        }
    };
    let rows = pick(query.rows.as_deref(), "gamma")?;
    let columns = pick(query.columns.as_deref(), "lambda_cos")?;
    if rows == columns {
        return Err(PageError::BadRequest(format!(
            "rows and columns are both {rows:?}: pick two different axes"
        )));
    }
    let metric = query.metric.clone().unwrap_or_else(|| "miou".into());
    let Some((_, metric_label)) = METRICS.iter().find(|(m, _)| *m == metric) else {
        return Err(PageError::BadRequest(format!(
            "unknown metric {metric:?}; one of {}",
            METRICS.map(|(m, _)| m).join(", ")
        )));
    };
    let info = &summary.info;
    let maps: Vec<(&str, String, _)> = METRICS
        .iter()
        .flat_map(|(metric, label)| {
            let title = match scene {
                Some(s) => format!("{label} on {s}"),
                None => format!("mean {label}"),
            };
            summary
                .heatmaps_on(metric, scene, &rows, &columns)
                .into_iter()
                .map(move |map| (*metric, title.clone(), map))
        })
        .collect();
    // Parallel coordinates: every regularized setting's swept values and its mean figure
    // over scenes (on the page of the mean over scenes; a scene's page has its heatmaps).
    let mut parallel_axes: Vec<String> = axes.iter().map(|a| axis_label(a).to_string()).collect();
    parallel_axes.push(metric_label.to_string());
    let parallel: Vec<(String, Vec<f64>)> = summary
        .settings
        .iter()
        .filter(|_| scene.is_none())
        .filter_map(|setting| {
            let params = setting.params.as_ref()?;
            let figure = summary.stat(setting, &metric)?.mean;
            let mut values: Vec<f64> = axes
                .iter()
                .map(|a| params.numeric_field(a).unwrap_or(f64::NAN))
                .collect();
            values.push(figure);
            Some((setting.name.clone(), values))
        })
        .collect();
    let body = html! {
        p { a href={"/runs/" (info.id)} { "← run " (info.id) } " · dataset " b { (info.dataset) } }
        nav class="pills" {
            "Heatmaps of: "
            @if scene.is_none() { b { "mean over scenes" } } @else { a href={"?rows=" (rows) "&columns=" (columns)} { "mean over scenes" } }
            @for s in &info.scenes {
                @if scene == Some(s.as_str()) { b { (s) } } @else { a href={"?scene=" (s) "&rows=" (rows) "&columns=" (columns)} { (s) } }
            }
        }
        nav class="pills" {
            "Axes (swept: " (if axes.is_empty() { "none".to_string() } else { axes.join(", ") }) "): "
            @for r in &axes {
                @for c in &axes {
                    @if r != c {
                        @let here = *r == rows && *c == columns;
                        @let href = format!("?rows={r}&columns={c}{}", scene.map(|s| format!("&scene={s}")).unwrap_or_default());
                        @if here { b { (axis_label(r)) " × " (axis_label(c)) } } @else { a href=(href) { (axis_label(r)) " × " (axis_label(c)) } }
                    }
                }
            }
        }
        @for (metric, title, map) in &maps {
            div class="heatmap-box" data-metric=(metric) { (heatmap_svg(map, title)) }
        }
        @if maps.is_empty() {
            p class="muted" { "This run has no " (axis_label(&rows)) " × " (axis_label(&columns))
                " grid (fewer than two regularized settings of one configuration along those axes)." }
        }
        @if !parallel.is_empty() {
            h2 { "All settings: " (metric_label) " (parallel coordinates)" }
            nav class="pills" {
                "Metric: "
                @for (m, label) in METRICS {
                    @if m == metric { b { (label) } } @else { a href={"?rows=" (rows) "&columns=" (columns) "&metric=" (m)} { (label) } }
                }
            }
            div class="parallel-box" data-metric=(metric) {
                (parallel_svg(&format!("mean {metric_label} over seeds and scenes, per setting"), &parallel_axes, &parallel))
            }
        }
    };
    let poll = format!("/api/sweeps/{}/grid", info.id);
    Ok(layout(
        &format!("Sweep {}", info.id),
        (info.state == RunState::Active).then_some(poll.as_str()),
        body,
    ))
}
