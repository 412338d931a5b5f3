//! Runs, their trials, the jobs they need, and the evaluate job of each (trial, scene).

use super::Tx;
use crate::db::Pool;
use nrgs_schemas::RunState;

/// A run as stored.
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
pub struct RunRow {
    pub id: String,
    pub request_hash: String,
    pub dataset: String,
    pub request_json: String,
    pub state: RunState,
    pub priority: i64,
    pub created_at_ms: i64,
}

macro_rules! run_columns {
    () => {
        "id, request_hash, dataset, request_json, state, priority, created_at_ms"
    };
}

/// Inserts a run unless its request hash is known; returns whether it was inserted.
pub async fn insert_if_absent(tx: &mut Tx<'_>, run: &RunRow) -> Result<bool, sqlx::Error> {
    Ok(sqlx::query(
        "INSERT INTO runs (id, request_hash, dataset, request_json, state, priority, created_at_ms) \
         VALUES ($1, $2, $3, $4, $5, $6, $7) ON CONFLICT DO NOTHING",
    )
    .bind(&run.id)
    .bind(&run.request_hash)
    .bind(&run.dataset)
    .bind(&run.request_json)
    .bind(run.state)
    .bind(run.priority)
    .bind(run.created_at_ms)
    .execute(&mut **tx)
    .await?
    .rows_affected()
        > 0)
}

/// One run.
pub async fn get(pool: &Pool, id: &str) -> Result<Option<RunRow>, sqlx::Error> {
    sqlx::query_as(concat!(
        "SELECT ",
        run_columns!(),
        " FROM runs WHERE id = $1"
    ))
    .bind(id)
    .fetch_optional(pool)
    .await
}

/// All runs, newest first.
pub async fn list(pool: &Pool, limit: i64) -> Result<Vec<RunRow>, sqlx::Error> {
    sqlx::query_as(concat!(
        "SELECT ",
        run_columns!(),
        " FROM runs ORDER BY created_at_ms DESC, rowid DESC LIMIT $1"
    ))
    .bind(limit)
    .fetch_all(pool)
    .await
}

/// `active → cancelled`.
pub async fn mark_cancelled(tx: &mut Tx<'_>, id: &str) -> Result<u64, sqlx::Error> {
    Ok(
        sqlx::query("UPDATE runs SET state = 'cancelled' WHERE id = $1 AND state = 'active'")
            .bind(id)
            .execute(&mut **tx)
            .await?
            .rows_affected(),
    )
}

/// A trial of a run.
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
pub struct TrialRow {
    pub run_id: String,
    pub name: String,
    #[sqlx(try_from = "super::IntFlag")]
    pub baseline: bool,
    pub params_json: Option<String>,
    pub gamma: Option<f64>,
    pub lambda_cos: Option<f64>,
    pub variant: Option<String>,
}

/// Inserts a trial.
pub async fn insert_trial(tx: &mut Tx<'_>, trial: &TrialRow) -> Result<(), sqlx::Error> {
    sqlx::query(
        "INSERT INTO trials (run_id, name, baseline, params_json, gamma, lambda_cos, variant) \
         VALUES ($1, $2, $3, $4, $5, $6, $7)",
    )
    .bind(&trial.run_id)
    .bind(&trial.name)
    .bind(i64::from(trial.baseline))
    .bind(&trial.params_json)
    .bind(trial.gamma)
    .bind(trial.lambda_cos)
    .bind(&trial.variant)
    .execute(&mut **tx)
    .await?;
    Ok(())
}

/// A run's trials, by name.
pub async fn trials(pool: &Pool, run_id: &str) -> Result<Vec<TrialRow>, sqlx::Error> {
    sqlx::query_as(
        "SELECT run_id, name, baseline, params_json, gamma, lambda_cos, variant FROM trials \
         WHERE run_id = $1 ORDER BY name",
    )
    .bind(run_id)
    .fetch_all(pool)
    .await
}

/// Records that a run needs a job.
pub async fn link_job(tx: &mut Tx<'_>, run_id: &str, job_id: &str) -> Result<(), sqlx::Error> {
    sqlx::query("INSERT INTO run_jobs (run_id, job_id) VALUES ($1, $2) ON CONFLICT DO NOTHING")
        .bind(run_id)
        .bind(job_id)
        .execute(&mut **tx)
        .await?;
    Ok(())
}

/// Records the evaluate job of a (trial, scene).
pub async fn link_trial_job(
    tx: &mut Tx<'_>,
    run_id: &str,
    trial: &str,
    scene: &str,
    job_id: &str,
) -> Result<(), sqlx::Error> {
    sqlx::query(
        "INSERT INTO trial_jobs (run_id, trial, scene, job_id) VALUES ($1, $2, $3, $4) ON CONFLICT DO NOTHING",
    )
    .bind(run_id)
    .bind(trial)
    .bind(scene)
    .bind(job_id)
    .execute(&mut **tx)
    .await?;
    Ok(())
}

/// The scenes a run covers.
pub async fn scenes(pool: &Pool, run_id: &str) -> Result<Vec<String>, sqlx::Error> {
    sqlx::query_scalar(
        "SELECT DISTINCT j.scene FROM run_jobs rj JOIN jobs j ON j.id = rj.job_id \
         WHERE rj.run_id = $1 ORDER BY j.scene",
    )
    .bind(run_id)
    .fetch_all(pool)
    .await
}

/// Number of jobs a run needs.
pub async fn num_jobs(tx: &mut Tx<'_>, run_id: &str) -> Result<i64, sqlx::Error> {
    sqlx::query_scalar("SELECT count(*) FROM run_jobs WHERE run_id = $1")
        .bind(run_id)
        .fetch_one(&mut **tx)
        .await
}

/// Number of trials of a run.
pub async fn num_trials(tx: &mut Tx<'_>, run_id: &str) -> Result<i64, sqlx::Error> {
    sqlx::query_scalar("SELECT count(*) FROM trials WHERE run_id = $1")
        .bind(run_id)
        .fetch_one(&mut **tx)
        .await
}

/// The evaluate job that scores a trial on a scene.
pub async fn trial_job(
    pool: &Pool,
    run_id: &str,
    trial: &str,
    scene: &str,
) -> Result<Option<String>, sqlx::Error> {
    sqlx::query_scalar(
        "SELECT job_id FROM trial_jobs WHERE run_id = $1 AND trial = $2 AND scene = $3",
    )
    .bind(run_id)
    .bind(trial)
    .bind(scene)
    .fetch_optional(pool)
    .await
}
