//! `/api/results`: result rows filtered by run, trial, scene and metric, as JSON or CSV.

use super::ApiQuery;
use super::AppError;
use super::export::csv_field;
use crate::db;
use crate::state::AppState;
use axum::Json;
use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;
use nrgs_schemas::api::ResultRow;
use serde::Deserialize;

/// The most rows one request returns.
pub const MAX_RESULT_ROWS: i64 = 100_000;

/// Filters and paging of a results query.
#[derive(Debug, Clone, Default, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct ResultQuery {
    pub run: Option<String>,
    pub trial: Option<String>,
    pub scene: Option<String>,
    pub metric: Option<String>,
    /// At most 100000; default 1000.
    #[param(minimum = 1, maximum = 100000)]
    pub limit: Option<i64>,
    /// Rows skipped; default 0.
    #[param(minimum = 0)]
    pub offset: Option<i64>,
}

/// Runs a results query.
pub async fn query_results(
    state: &AppState,
    query: &ResultQuery,
) -> Result<Vec<ResultRow>, AppError> {
    let limit = query.limit.unwrap_or(1_000);
    if !(1..=MAX_RESULT_ROWS).contains(&limit) {
        return Err(AppError::BadRequest(format!(
            "limit must be between 1 and {MAX_RESULT_ROWS}, got {limit}"
        )));
    }
    let offset = query.offset.unwrap_or(0);
    if offset < 0 {
        return Err(AppError::BadRequest(format!(
            "offset must be >= 0, got {offset}"
        )));
    }
    let filter = db::results::ResultFilter {
        run_id: query.run.clone(),
        trial: query.trial.clone(),
        scene: query.scene.clone(),
        metric: query.metric.clone(),
        limit,
        offset,
    };
    Ok(db::results::list(&state.pool, &filter)
        .await?
        .into_iter()
        .map(|r| ResultRow {
            run_id: r.run_id,
            trial: r.trial,
            scene: r.scene,
            job_id: r.job_id,
            frame: r.frame,
            query: r.query,
            metric: r.metric,
            value: r.value,
        })
        .collect())
}

/// Result rows as JSON.
#[utoipa::path(get, path = "/api/results", params(ResultQuery),
    responses((status = 200, body = Vec<ResultRow>), (status = 400, body = nrgs_schemas::api::ErrorBody)))]
pub async fn list(
    State(state): State<AppState>,
    ApiQuery(query): ApiQuery<ResultQuery>,
) -> Result<Json<Vec<ResultRow>>, AppError> {
    Ok(Json(query_results(&state, &query).await?))
}

/// Result rows as CSV (`run_id,trial,scene,job_id,frame,query,metric,value`).
#[utoipa::path(get, path = "/api/results.csv", params(ResultQuery),
    responses((status = 200, content_type = "text/csv", body = String)))]
pub async fn csv(
    State(state): State<AppState>,
    ApiQuery(query): ApiQuery<ResultQuery>,
) -> Result<impl IntoResponse, AppError> {
    let rows = query_results(&state, &query).await?;
    let mut out = String::from("run_id,trial,scene,job_id,frame,query,metric,value\n");
    for row in rows {
        let fields = [
            csv_field(&row.run_id),
            csv_field(&row.trial),
            csv_field(&row.scene),
            csv_field(&row.job_id),
            csv_field(row.frame.as_deref().unwrap_or("")),
            csv_field(row.query.as_deref().unwrap_or("")),
            csv_field(&row.metric),
            row.value.to_string(),
        ];
        out.push_str(&fields.join(","));
        out.push('\n');
    }
    Ok(([(header::CONTENT_TYPE, "text/csv; charset=utf-8")], out))
}

#[cfg(test)]
mod tests {
    #[test]
    fn csv_fields_are_quoted_when_needed() {
        assert_eq!(super::csv_field("plain"), "plain");
        assert_eq!(super::csv_field("a,b"), "\"a,b\"");
        assert_eq!(super::csv_field("say \"hi\""), "\"say \"\"hi\"\"\"");
    }
}
