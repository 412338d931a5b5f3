//! Registered workers.

use crate::db::{Pool, Tx};

/// A worker as stored.
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
pub struct WorkerRow {
    pub id: String,
    pub name: String,
    pub threads: i64,
    pub stages_json: String,
    pub registered_at_ms: i64,
    pub last_seen_at_ms: i64,
    /// When it deregistered; `None` while registered.
    pub left_at_ms: Option<i64>,
}

/// Inserts a worker.
pub async fn insert(pool: &Pool, worker: &WorkerRow) -> Result<(), sqlx::Error> {
    let _turn = crate::db::write_gate(pool).await;
    sqlx::query(
        "INSERT INTO workers (id, name, threads, stages_json, registered_at_ms, last_seen_at_ms) \
         VALUES ($1, $2, $3, $4, $5, $6)",
    )
    .bind(&worker.id)
    .bind(&worker.name)
    .bind(worker.threads)
    .bind(&worker.stages_json)
    .bind(worker.registered_at_ms)
    .bind(worker.last_seen_at_ms)
    .execute(pool.writes())
    .await?;
    Ok(())
}

pub(crate) const TOUCH_SQL: &str = "UPDATE workers SET last_seen_at_ms = $1 \
    WHERE id = $2 AND left_at_ms IS NULL RETURNING stages_json";

/// Marks a registered worker seen now; returns its stages JSON (`None`: unknown, or it has
/// deregistered). Part of the claim's transaction.
pub async fn touch(tx: &mut Tx<'_>, id: &str, now_ms: i64) -> Result<Option<String>, sqlx::Error> {
    sqlx::query_scalar(TOUCH_SQL)
        .bind(now_ms)
        .bind(id)
        .fetch_optional(&mut **tx)
        .await
}

/// Marks a worker as gone (the first time only: leaving again keeps the first time); returns
/// the row, or `None` for an unknown worker.
pub async fn leave(pool: &Pool, id: &str, now_ms: i64) -> Result<Option<WorkerRow>, sqlx::Error> {
    let _turn = crate::db::write_gate(pool).await;
    sqlx::query_as(
        "UPDATE workers SET left_at_ms = COALESCE(left_at_ms, $1) WHERE id = $2 \
         RETURNING id, name, threads, stages_json, registered_at_ms, last_seen_at_ms, left_at_ms",
    )
    .bind(now_ms)
    .bind(id)
    .fetch_optional(pool.writes())
    .await
}

/// All workers, by registration.
pub async fn list(pool: &Pool) -> Result<Vec<WorkerRow>, sqlx::Error> {
    sqlx::query_as(
        "SELECT id, name, threads, stages_json, registered_at_ms, last_seen_at_ms, left_at_ms \
         FROM workers ORDER BY registered_at_ms, rowid",
    )
    .fetch_all(pool)
    .await
}
