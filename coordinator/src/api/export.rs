//! `/api/runs/{id}/results.csv` and `.parquet`: a run's results with one row per (trial,
//! scene, frame, query): the keys, the trial's setting and every regularize parameter as its
//! own column (so a frame groups by `gamma` or `seed` without parsing names; empty for the
//! baseline), then one column per metric (the scene figures are the rows without frame and
//! query). `/api/runs/{id}/jobs.csv`: one row per job of the run with its runtime. For
//! pandas, polars, DuckDB or a spreadsheet.

use super::ApiPath;
use super::AppError;
use crate::db;
use crate::state::AppState;
use crate::summary::RunSummary;
use arrow_array::{ArrayRef, BooleanArray, Float64Array, Int64Array, RecordBatch, StringArray};
use arrow_schema::{DataType, Field, Schema};
use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;
use nrgs_schemas::stage::RegularizeParams;
use parquet::arrow::ArrowWriter;
use serde_json::Value;
use std::collections::BTreeMap;
use std::sync::Arc;

/// The key columns; the parameter columns ([`param_columns`]) and the metric columns follow.
pub const KEY_COLUMNS: [&str; 9] = [
    "run_id", "dataset", "protocol", "trial", "setting", "baseline", "scene", "frame", "query",
];

/// The parameter columns that come first, in this order; the others follow by name.
pub const LEADING_PARAMS: [&str; 5] = [
    "gamma",
    "lambda_cos",
    "variant",
    "variance_weighted",
    "seed",
];

/// A column of the trials' regularize parameters: every field of [`RegularizeParams`] (as it
/// serializes), [`LEADING_PARAMS`] first, with the Arrow type of its values.
pub fn param_columns() -> Vec<(String, DataType)> {
    let Ok(Value::Object(fields)) = serde_json::to_value(RegularizeParams::default()) else {
        unreachable!("RegularizeParams serializes as an object");
    };
    let mut fields: Vec<(String, Value)> = fields.into_iter().collect();
    fields.sort_by_key(|(name, _)| {
        (
            LEADING_PARAMS
                .iter()
                .position(|p| p == name)
                .unwrap_or(LEADING_PARAMS.len()),
            name.clone(),
        )
    });
    fields
        .into_iter()
        .map(|(name, value)| {
            let kind = match value {
                Value::Bool(_) => DataType::Boolean,
                Value::Number(n) if n.is_f64() => DataType::Float64,
                Value::Number(_) => DataType::Int64,
                _ => DataType::Utf8,
            };
            (name, kind)
        })
        .collect()
}

/// What the export says of each trial: its setting and its params as JSON fields.
struct TrialColumns {
    setting: String,
    baseline: bool,
    params: serde_json::Map<String, Value>,
}

fn trial_columns(summary: &RunSummary) -> BTreeMap<String, TrialColumns> {
    let mut out = BTreeMap::new();
    for setting in &summary.settings {
        for trial in setting.trials() {
            let params = summary
                .trials
                .iter()
                .find(|t| t.name == trial)
                .and_then(|t| t.params.as_ref())
                .and_then(|p| match serde_json::to_value(p) {
                    Ok(Value::Object(map)) => Some(map),
                    _ => None,
                })
                .unwrap_or_default();
            out.insert(
                trial.to_string(),
                TrialColumns {
                    setting: setting.name.clone(),
                    baseline: setting.baseline,
                    params,
                },
            );
        }
    }
    out
}

/// A parameter's JSON value as a CSV field (empty for none).
fn param_text(value: Option<&Value>) -> String {
    match value {
        None | Some(Value::Null) => String::new(),
        Some(Value::String(s)) => csv_field(s),
        Some(other) => other.to_string(),
    }
}

/// A run's results pivoted: the metric names (sorted) and the rows in result order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct WideResults {
    pub metrics: Vec<String>,
    /// `(trial, scene, frame, query)` and one value per metric.
    pub rows: Vec<(WideKey, Vec<Option<f64>>)>,
}

/// The key of a wide row.
pub type WideKey = (String, String, Option<String>, Option<String>);

/// Pivots every result row of a run.
pub async fn wide_results(state: &AppState, run_id: &str) -> Result<WideResults, AppError> {
    let mut records = Vec::new();
    let page = 100_000;
    loop {
        let batch = db::results::list(
            &state.pool,
            &db::results::ResultFilter {
                run_id: Some(run_id.to_string()),
                limit: page,
                offset: records.len() as i64,
                ..Default::default()
            },
        )
        .await?;
        let done = (batch.len() as i64) < page;
        records.extend(batch);
        if done {
            break;
        }
    }
    let mut metrics: Vec<String> = records.iter().map(|r| r.metric.clone()).collect();
    metrics.sort();
    metrics.dedup();
    let column: BTreeMap<&str, usize> = metrics
        .iter()
        .enumerate()
        .map(|(i, m)| (m.as_str(), i))
        .collect();
    let mut index: BTreeMap<WideKey, usize> = BTreeMap::new();
    let mut rows: Vec<(WideKey, Vec<Option<f64>>)> = Vec::new();
    for r in &records {
        let key = (
            r.trial.clone(),
            r.scene.clone(),
            r.frame.clone(),
            r.query.clone(),
        );
        let i = *index.entry(key.clone()).or_insert_with(|| {
            rows.push((key, vec![None; metrics.len()]));
            rows.len() - 1
        });
        rows[i].1[column[r.metric.as_str()]] = Some(r.value);
    }
    Ok(WideResults { metrics, rows })
}

/// A download: its content type, a file name to save it under, and the bytes.
fn attachment(content_type: &str, file_name: String, body: impl IntoResponse) -> impl IntoResponse {
    (
        [
            (header::CONTENT_TYPE, content_type.to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{file_name}\""),
            ),
        ],
        body,
    )
}

async fn require_run(state: &AppState, id: &str) -> Result<(), AppError> {
    db::runs::get(&state.pool, id)
        .await?
        .map(|_| ())
        .ok_or_else(|| AppError::NotFound(format!("unknown run {id:?}")))
}

/// Quotes a CSV field when it needs it.
pub fn csv_field(text: &str) -> String {
    if text.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text.to_string()
    }
}

async fn summary(state: &AppState, id: &str) -> Result<std::sync::Arc<RunSummary>, AppError> {
    state
        .summaries
        .get(&state.pool, id)
        .await?
        .ok_or_else(|| AppError::NotFound(format!("unknown run {id:?}")))
}

/// The results as CSV text (see [`wide_batch`] for the columns).
pub fn wide_csv(summary: &RunSummary, wide: &WideResults) -> String {
    let trials = trial_columns(summary);
    let params = param_columns();
    let id = &summary.info.id;
    let mut out = KEY_COLUMNS.join(",");
    for (name, _) in &params {
        out.push(',');
        out.push_str(&csv_field(name));
    }
    for metric in &wide.metrics {
        out.push(',');
        out.push_str(&csv_field(metric));
    }
    out.push('\n');
    for ((trial, scene, frame, query), values) in &wide.rows {
        let columns = trials.get(trial);
        let fields = [
            csv_field(id),
            csv_field(&summary.info.dataset),
            summary.info.protocol.to_string(),
            csv_field(trial),
            csv_field(columns.map_or(trial.as_str(), |c| c.setting.as_str())),
            columns.is_some_and(|c| c.baseline).to_string(),
            csv_field(scene),
            csv_field(frame.as_deref().unwrap_or("")),
            csv_field(query.as_deref().unwrap_or("")),
        ];
        out.push_str(&fields.join(","));
        for (name, _) in &params {
            out.push(',');
            out.push_str(&param_text(columns.and_then(|c| c.params.get(name))));
        }
        for value in values {
            out.push(',');
            if let Some(v) = value {
                out.push_str(&v.to_string());
            }
        }
        out.push('\n');
    }
    out
}

/// A run's results as CSV, one row per (trial, scene, frame, query), with the trial's
/// parameters as columns.
#[utoipa::path(get, path = "/api/runs/{id}/results.csv", params(("id" = String, Path)),
    responses((status = 200, content_type = "text/csv", body = String), (status = 404, body = nrgs_schemas::api::ErrorBody)))]
pub async fn csv(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<impl IntoResponse, AppError> {
    // The summary answers 404 for an unknown run.
    let summary = summary(&state, &id).await?;
    let wide = wide_results(&state, &id).await?;
    Ok(attachment(
        "text/csv; charset=utf-8",
        format!("{id}-results.csv"),
        wide_csv(&summary, &wide),
    ))
}

/// The wide results as one Arrow batch: [`KEY_COLUMNS`], then [`param_columns`] (null for
/// the baseline), then one `Float64` column per metric.
pub fn wide_batch(summary: &RunSummary, wide: &WideResults) -> Result<RecordBatch, AppError> {
    let trials = trial_columns(summary);
    let params = param_columns();
    let rows = &wide.rows;
    let of = |trial: &str| trials.get(trial);
    let mut fields = vec![
        Field::new("run_id", DataType::Utf8, false),
        Field::new("dataset", DataType::Utf8, false),
        Field::new("protocol", DataType::Utf8, false),
        Field::new("trial", DataType::Utf8, false),
        Field::new("setting", DataType::Utf8, false),
        Field::new("baseline", DataType::Boolean, false),
        Field::new("scene", DataType::Utf8, false),
        Field::new("frame", DataType::Utf8, true),
        Field::new("query", DataType::Utf8, true),
    ];
    let mut columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|_| summary.info.id.as_str()),
        )),
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|_| summary.info.dataset.as_str()),
        )),
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|_| summary.info.protocol.as_str()),
        )),
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|(k, _)| k.0.as_str()),
        )),
        Arc::new(StringArray::from_iter_values(rows.iter().map(|(k, _)| {
            of(&k.0).map_or(k.0.as_str(), |c| c.setting.as_str())
        }))),
        Arc::new(BooleanArray::from_iter(
            rows.iter()
                .map(|(k, _)| Some(of(&k.0).is_some_and(|c| c.baseline))),
        )),
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|(k, _)| k.1.as_str()),
        )),
        Arc::new(StringArray::from_iter(
            rows.iter().map(|(k, _)| k.2.as_deref()),
        )),
        Arc::new(StringArray::from_iter(
            rows.iter().map(|(k, _)| k.3.as_deref()),
        )),
    ];
    for (name, kind) in &params {
        let value = |k: &WideKey| of(&k.0).and_then(|c| c.params.get(name));
        let column: ArrayRef = match kind {
            DataType::Boolean => Arc::new(BooleanArray::from_iter(
                rows.iter().map(|(k, _)| value(k).and_then(Value::as_bool)),
            )),
            DataType::Float64 => Arc::new(Float64Array::from_iter(
                rows.iter().map(|(k, _)| value(k).and_then(Value::as_f64)),
            )),
            DataType::Int64 => Arc::new(Int64Array::from_iter(
                rows.iter().map(|(k, _)| value(k).and_then(Value::as_i64)),
            )),
            _ => Arc::new(StringArray::from_iter(
                rows.iter().map(|(k, _)| value(k).and_then(Value::as_str)),
            )),
        };
        fields.push(Field::new(name, kind.clone(), true));
        columns.push(column);
    }
    for (m, metric) in wide.metrics.iter().enumerate() {
        fields.push(Field::new(metric, DataType::Float64, true));
        columns.push(Arc::new(Float64Array::from_iter(
            rows.iter().map(|(_, values)| values[m]),
        )));
    }
    RecordBatch::try_new(Arc::new(Schema::new(fields)), columns)
        .map_err(|e| AppError::Internal(format!("building the results table: {e}")))
}

/// A run's jobs as CSV: `job_id, stage, scene, state, trials, num_leases, worker,
/// runtime_seconds, cache_hit`. The runtime is the last lease to the success (empty for a
/// cache hit or a job that did not succeed); `trials` names the trials whose evaluate job is
/// the job or depends on it directly (`;`-separated).
#[utoipa::path(get, path = "/api/runs/{id}/jobs.csv", params(("id" = String, Path)),
    responses((status = 200, content_type = "text/csv", body = String), (status = 404, body = nrgs_schemas::api::ErrorBody)))]
pub async fn jobs_csv(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<impl IntoResponse, AppError> {
    require_run(&state, &id).await?;
    let jobs = db::jobs::run_job_metrics(&state.pool, &id).await?;
    let mut out = String::from(
        "job_id,stage,scene,state,trials,num_leases,worker,runtime_seconds,cache_hit\n",
    );
    for job in &jobs {
        let fields = [
            csv_field(&job.id),
            job.stage.as_str().to_string(),
            csv_field(&job.scene),
            job.state.as_str().to_string(),
            csv_field(&job.trials),
            job.num_leases.to_string(),
            csv_field(job.worker.as_deref().unwrap_or("")),
            job.runtime_ms
                .filter(|_| job.state == nrgs_schemas::JobState::Succeeded)
                .map(|ms| (ms.max(0) as f64 / 1000.0).to_string())
                .unwrap_or_default(),
            job.cache_hit.to_string(),
        ];
        out.push_str(&fields.join(","));
        out.push('\n');
    }
    Ok(attachment(
        "text/csv; charset=utf-8",
        format!("{id}-jobs.csv"),
        out,
    ))
}

/// A run's results as a zstd Parquet file, one row per (trial, scene, frame, query).
#[utoipa::path(get, path = "/api/runs/{id}/results.parquet", params(("id" = String, Path)),
    responses((status = 200, content_type = "application/vnd.apache.parquet", body = Vec<u8>), (status = 404, body = nrgs_schemas::api::ErrorBody)))]
pub async fn parquet(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<impl IntoResponse, AppError> {
    // The summary answers 404 for an unknown run.
    let summary = summary(&state, &id).await?;
    let wide = wide_results(&state, &id).await?;
    let batch = wide_batch(&summary, &wide)?;
    let internal = |e: parquet::errors::ParquetError| {
        AppError::Internal(format!("writing the results Parquet: {e}"))
    };
    let mut bytes = Vec::new();
    let mut writer = ArrowWriter::try_new(
        &mut bytes,
        batch.schema(),
        Some(nrgs_store::shards::writer_properties()),
    )
    .map_err(internal)?;
    writer.write(&batch).map_err(internal)?;
    writer.close().map_err(internal)?;
    Ok(attachment(
        "application/vnd.apache.parquet",
        format!("{id}-results.parquet"),
        bytes,
    ))
}

/// Query of `GET /api/runs/{id}/report`.
#[derive(Debug, Clone, Default, serde::Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct ReportQuery {
    /// Runs of the same trials on datasets with other noise levels, in increasing noise,
    /// comma-separated (at most 16, none empty): with the main run they make the noise
    /// study (`report --noise-run`).
    #[param(pattern = r"^[^,\s]+(,[^,\s]+){0,15}$")]
    pub noise_runs: Option<String>,
}

/// A run's benchmark report as a zip archive (`report.md`, its SVG figures and
/// `tables.tex`): what `nrgs-coordinator report` writes, from any host that reaches the
/// coordinator (`report --coordinator URL` fetches and unpacks it).
#[utoipa::path(get, path = "/api/runs/{id}/report", params(("id" = String, Path), ReportQuery),
    responses((status = 200, content_type = "application/zip", body = Vec<u8>),
        (status = 404, body = nrgs_schemas::api::ErrorBody)))]
pub async fn report(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    super::ApiQuery(query): super::ApiQuery<ReportQuery>,
) -> Result<impl IntoResponse, AppError> {
    require_run(&state, &id).await?;
    let noise_runs: Vec<String> = match &query.noise_runs {
        None => Vec::new(),
        Some(list) => list.split(',').map(|run| run.trim().to_string()).collect(),
    };
    if noise_runs.len() > 16 {
        return Err(AppError::BadRequest(format!(
            "noise_runs names {} runs; a noise study takes at most 16",
            noise_runs.len()
        )));
    }
    for run in &noise_runs {
        if run.is_empty() {
            return Err(AppError::BadRequest(
                "noise_runs holds an empty run id (a comma too many?)".into(),
            ));
        }
        require_run(&state, run).await?;
    }
    let report = crate::report::Report::load(&state.pool, &state.store, &id, &noise_runs)
        .await
        .map_err(|e| AppError::Internal(format!("loading the report of {id}: {e:#}")))?;
    let bytes = crate::report::zip_archive(&report)
        .map_err(|e| AppError::Internal(format!("zipping the report of {id}: {e:#}")))?;
    Ok(attachment(
        "application/zip",
        format!("{id}-report.zip"),
        bytes,
    ))
}
