//! Committed artifacts (the cache) and the metric rows of completed jobs.

use super::Tx;
use crate::db::Pool;
use nrgs_schemas::api::MetricRow;

pub(crate) const INSERT_ARTIFACT_SQL: &str = "INSERT INTO artifacts \
    (cache_key, stage, dataset, scene, manifest_key, job_id, committed_at_ms) \
    VALUES ($1, $2, $3, $4, $5, $6, $7) ON CONFLICT (cache_key) DO UPDATE SET \
    manifest_key = excluded.manifest_key, job_id = excluded.job_id, \
    committed_at_ms = excluded.committed_at_ms";

/// Records a committed artifact (the cache entry of its key).
pub async fn insert_artifact(
    tx: &mut Tx<'_>,
    cache_key: &str,
    stage: &str,
    location: (&str, &str),
    manifest_key: &str,
    job_id: &str,
    now_ms: i64,
) -> Result<(), sqlx::Error> {
    sqlx::query(INSERT_ARTIFACT_SQL)
        .bind(cache_key)
        .bind(stage)
        .bind(location.0)
        .bind(location.1)
        .bind(manifest_key)
        .bind(job_id)
        .bind(now_ms)
        .execute(&mut **tx)
        .await?;
    Ok(())
}

/// The manifest key of a committed artifact.
pub async fn artifact_manifest(
    tx: &mut Tx<'_>,
    cache_key: &str,
) -> Result<Option<String>, sqlx::Error> {
    sqlx::query_scalar("SELECT manifest_key FROM artifacts WHERE cache_key = $1")
        .bind(cache_key)
        .fetch_optional(&mut **tx)
        .await
}

pub(crate) const DELETE_METRICS_SQL: &str = "DELETE FROM results WHERE job_id = $1";

/// Metric rows one INSERT takes: 6 parameters a row; SQLite allows 32766 per statement and
/// PostgreSQL 65535.
pub(crate) const METRICS_PER_INSERT: usize = 5_000;

/// The INSERT of `rows` metric rows: parameters `$1…$6` are the first row's job id, scene,
/// frame, query, metric and value, `$7…$12` the second's, and so on.
pub(crate) fn insert_metrics_sql(rows: usize) -> String {
    let mut sql =
        String::from("INSERT INTO results (job_id, scene, frame, query, metric, value) VALUES ");
    for row in 0..rows {
        let first = row * 6;
        if row > 0 {
            sql.push_str(", ");
        }
        sql += &format!(
            "(${}, ${}, ${}, ${}, ${}, ${})",
            first + 1,
            first + 2,
            first + 3,
            first + 4,
            first + 5,
            first + 6
        );
    }
    sql
}

/// Stores a job's metric rows (replacing any earlier ones of the job).
pub async fn insert_metrics(
    tx: &mut Tx<'_>,
    job_id: &str,
    scene: &str,
    rows: &[MetricRow],
) -> Result<(), sqlx::Error> {
    sqlx::query(DELETE_METRICS_SQL)
        .bind(job_id)
        .execute(&mut **tx)
        .await?;
    for chunk in rows.chunks(METRICS_PER_INSERT) {
        let mut query = sqlx::query(sqlx::AssertSqlSafe(insert_metrics_sql(chunk.len())));
        for metric in chunk {
            query = query
                .bind(job_id)
                .bind(scene)
                .bind(&metric.frame)
                .bind(&metric.query)
                .bind(&metric.metric)
                .bind(metric.value);
        }
        query.execute(&mut **tx).await?;
    }
    Ok(())
}

/// A result row with the run and trial it belongs to.
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
pub struct ResultRecord {
    pub run_id: String,
    pub trial: String,
    pub scene: String,
    pub job_id: String,
    pub frame: Option<String>,
    pub query: Option<String>,
    pub metric: String,
    pub value: f64,
}

/// Filters of the results query; `None` matches everything.
#[derive(Debug, Clone, Default)]
pub struct ResultFilter {
    pub run_id: Option<String>,
    pub trial: Option<String>,
    pub scene: Option<String>,
    pub metric: Option<String>,
    pub limit: i64,
    pub offset: i64,
}

/// The result rows of evaluate jobs, labelled by run and trial.
pub async fn list(pool: &Pool, filter: &ResultFilter) -> Result<Vec<ResultRecord>, sqlx::Error> {
    sqlx::query_as(
        "SELECT tj.run_id, tj.trial, tj.scene, r.job_id, r.frame, r.query, r.metric, r.value \
         FROM trial_jobs tj JOIN results r ON r.job_id = tj.job_id \
         WHERE ($1 IS NULL OR tj.run_id = $1) AND ($2 IS NULL OR tj.trial = $2) \
         AND ($3 IS NULL OR tj.scene = $3) AND ($4 IS NULL OR r.metric = $4) \
         ORDER BY tj.run_id, tj.trial, tj.scene, r.id LIMIT $5 OFFSET $6",
    )
    .bind(&filter.run_id)
    .bind(&filter.trial)
    .bind(&filter.scene)
    .bind(&filter.metric)
    .bind(filter.limit)
    .bind(filter.offset)
    .fetch_all(pool)
    .await
}

/// A scene-level figure (a row without frame and query) of a run's trial.
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
pub struct SceneFigure {
    pub trial: String,
    pub scene: String,
    pub metric: String,
    pub value: f64,
}

/// The scene-level figures of a run (served by the partial index `results_scene_level`).
pub async fn scene_figures(pool: &Pool, run_id: &str) -> Result<Vec<SceneFigure>, sqlx::Error> {
    sqlx::query_as(
        "SELECT tj.trial, tj.scene, r.metric, r.value FROM trial_jobs tj \
         JOIN results r ON r.job_id = tj.job_id \
         WHERE tj.run_id = $1 AND r.frame IS NULL AND r.query IS NULL",
    )
    .bind(run_id)
    .fetch_all(pool)
    .await
}
