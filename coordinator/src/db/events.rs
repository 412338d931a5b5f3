//! The event log: one row per notable transition, for people and for tests.

use super::Tx;
use crate::db::Pool;

/// An event to record.
#[derive(Debug, Clone, Default)]
pub struct NewEvent<'a> {
    pub kind: &'a str,
    pub job_id: Option<&'a str>,
    pub run_id: Option<&'a str>,
    pub worker_id: Option<&'a str>,
    pub message: &'a str,
}

pub(crate) const INSERT_SQL: &str = "INSERT INTO events \
    (at_ms, kind, job_id, run_id, worker_id, message) VALUES ($1, $2, $3, $4, $5, $6)";

/// Appends an event.
pub async fn insert(tx: &mut Tx<'_>, event: &NewEvent<'_>, now_ms: i64) -> Result<(), sqlx::Error> {
    sqlx::query(INSERT_SQL)
        .bind(now_ms)
        .bind(event.kind)
        .bind(event.job_id)
        .bind(event.run_id)
        .bind(event.worker_id)
        .bind(event.message)
        .execute(&mut **tx)
        .await?;
    Ok(())
}

/// How many events of a kind a job has (e.g. how many times it was leased).
pub async fn count_for_job(pool: &Pool, job_id: &str, kind: &str) -> Result<i64, sqlx::Error> {
    sqlx::query_scalar("SELECT count(*) FROM events WHERE job_id = $1 AND kind = $2")
        .bind(job_id)
        .bind(kind)
        .fetch_one(pool)
        .await
}

/// A stamp that changes whenever a job changes state or a result is stored (every
/// transition writes an event; results come with their job's completion): the newest event
/// and result ids. Both are `INTEGER PRIMARY KEY` maxima, so this costs two index lookups.
pub async fn change_stamp(pool: &Pool) -> Result<(i64, i64), sqlx::Error> {
    sqlx::query_as(
        "SELECT (SELECT coalesce(max(id), 0) FROM events), \
         (SELECT coalesce(max(id), 0) FROM results)",
    )
    .fetch_one(pool)
    .await
}
