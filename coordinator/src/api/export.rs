//! `/api/runs/{id}/results.csv` and `.parquet`: a run's results with one row per (trial,
//! scene, frame, query) and one column per metric (the scene figures are the rows without
//! frame and query). For pandas, polars, DuckDB or a spreadsheet.

use super::ApiPath;
use super::AppError;
use crate::db;
use crate::state::AppState;
use arrow_array::{ArrayRef, Float64Array, RecordBatch, StringArray};
use arrow_schema::{DataType, Field, Schema};
use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;
use parquet::arrow::ArrowWriter;
use std::collections::BTreeMap;
use std::sync::Arc;

/// The columns before the metric columns.
pub const KEY_COLUMNS: [&str; 5] = ["run_id", "trial", "scene", "frame", "query"];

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

/// A run's results as CSV, one row per (trial, scene, frame, query).
#[utoipa::path(get, path = "/api/runs/{id}/results.csv", params(("id" = String, Path)),
    responses((status = 200, content_type = "text/csv", body = String), (status = 404, body = nrgs_schemas::api::ErrorBody)))]
pub async fn csv(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<impl IntoResponse, AppError> {
    require_run(&state, &id).await?;
    let wide = wide_results(&state, &id).await?;
    let mut out = KEY_COLUMNS.join(",");
    for metric in &wide.metrics {
        out.push(',');
        out.push_str(&csv_field(metric));
    }
    out.push('\n');
    for ((trial, scene, frame, query), values) in &wide.rows {
        let fields = [
            csv_field(&id),
            csv_field(trial),
            csv_field(scene),
            csv_field(frame.as_deref().unwrap_or("")),
            csv_field(query.as_deref().unwrap_or("")),
        ];
        out.push_str(&fields.join(","));
        for value in values {
            out.push(',');
            if let Some(v) = value {
                out.push_str(&v.to_string());
            }
        }
        out.push('\n');
    }
    Ok((
        [
            (header::CONTENT_TYPE, "text/csv; charset=utf-8".to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{id}-results.csv\""),
            ),
        ],
        out,
    ))
}

/// The wide results as one Arrow batch.
pub fn wide_batch(run_id: &str, wide: &WideResults) -> Result<RecordBatch, AppError> {
    let mut fields = vec![
        Field::new("run_id", DataType::Utf8, false),
        Field::new("trial", DataType::Utf8, false),
        Field::new("scene", DataType::Utf8, false),
        Field::new("frame", DataType::Utf8, true),
        Field::new("query", DataType::Utf8, true),
    ];
    fields.extend(
        wide.metrics
            .iter()
            .map(|m| Field::new(m, DataType::Float64, true)),
    );
    let rows = &wide.rows;
    let mut columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(rows.iter().map(|_| run_id))),
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|(k, _)| k.0.as_str()),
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
    for m in 0..wide.metrics.len() {
        columns.push(Arc::new(Float64Array::from_iter(
            rows.iter().map(|(_, values)| values[m]),
        )));
    }
    RecordBatch::try_new(Arc::new(Schema::new(fields)), columns)
        .map_err(|e| AppError::Internal(format!("building the results table: {e}")))
}

/// A run's results as a zstd Parquet file, one row per (trial, scene, frame, query).
#[utoipa::path(get, path = "/api/runs/{id}/results.parquet", params(("id" = String, Path)),
    responses((status = 200, content_type = "application/vnd.apache.parquet", body = Vec<u8>), (status = 404, body = nrgs_schemas::api::ErrorBody)))]
pub async fn parquet(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<impl IntoResponse, AppError> {
    require_run(&state, &id).await?;
    let wide = wide_results(&state, &id).await?;
    let batch = wide_batch(&id, &wide)?;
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
    Ok((
        [
            (
                header::CONTENT_TYPE,
                "application/vnd.apache.parquet".to_string(),
            ),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{id}-results.parquet\""),
            ),
        ],
        bytes,
    ))
}
