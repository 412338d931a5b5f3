//! The lease cycle's write transactions (the claim, the heartbeat, the completion), once per
//! engine. On a SQLite file they run on the [writer thread](super::writer) through rusqlite;
//! on PostgreSQL, and on an in-memory SQLite database, through sqlx. Both run the same SQL
//! (the statements of `jobs`, `workers`, `events` and `results`) in the same order, so the
//! rows they leave are the same; the conformance suite (`leases_tests`, on both engines) holds
//! them to the same outcomes. [`crate::leases`] holds what a cycle means; this module only
//! where its statements run.

use super::{Backend, DbError, Pool, events, jobs, results, workers};
use nrgs_schemas::api::{Completion, JobSpec, MetricRow};
use rusqlite::ToSql;

/// What a claim found.
#[derive(Debug, Clone, PartialEq)]
pub enum Claim {
    /// The worker is not registered (unknown, or it deregistered); nothing was written.
    UnknownWorker,
    /// No job is runnable for the worker's stages; the worker was marked seen.
    Nothing,
    /// The job leased, the worker marked seen, the `leased` event written.
    Leased { attempt: i64, spec_json: String },
}

/// Marks the worker seen and leases it the best runnable job of its stages under
/// `lease_token` until `expires_at_ms`, in one transaction.
pub async fn claim(
    pool: &Pool,
    worker_id: &str,
    lease_token: &str,
    now_ms: i64,
    expires_at_ms: i64,
) -> Result<Claim, DbError> {
    if let Some(writer) = pool.writer() {
        let (worker_id, lease_token) = (worker_id.to_owned(), lease_token.to_owned());
        return writer
            .run(move |c| sqlite::claim(c, &worker_id, &lease_token, now_ms, expires_at_ms))
            .await;
    }
    let mut tx = super::begin_write(pool).await?;
    let Some(stages_json) = workers::touch(&mut tx, worker_id, now_ms).await? else {
        tx.rollback().await?;
        return Ok(Claim::UnknownWorker);
    };
    let backend = Backend::of(pool);
    let row = jobs::claim(
        &mut tx,
        backend,
        worker_id,
        &stages_json,
        lease_token,
        now_ms,
        expires_at_ms,
    )
    .await?;
    let Some(row) = row else {
        tx.commit().await?; // the worker was seen
        return Ok(Claim::Nothing);
    };
    let message = leased_message(row.attempt);
    let event = events::NewEvent {
        kind: "leased",
        job_id: Some(&row.id),
        worker_id: Some(worker_id),
        message: &message,
        ..Default::default()
    };
    events::insert(&mut tx, &event, now_ms).await?;
    tx.commit().await?;
    Ok(Claim::Leased {
        attempt: row.attempt,
        spec_json: row.spec_json,
    })
}

/// Extends the lease of `job_id` under `lease_token` to `expires_at_ms` and records the
/// progress (done, total, message); the new expiry, or `None` when the job is not leased under
/// this token (nothing is written then).
pub async fn heartbeat(
    pool: &Pool,
    job_id: &str,
    lease_token: &str,
    expires_at_ms: i64,
    progress: (i64, i64, &str),
    now_ms: i64,
) -> Result<Option<i64>, DbError> {
    if let Some(writer) = pool.writer() {
        let (job_id, lease_token) = (job_id.to_owned(), lease_token.to_owned());
        let (done, total, message) = (progress.0, progress.1, progress.2.to_owned());
        return writer
            .run(move |c| {
                let progress = (done, total, message.as_str());
                sqlite::heartbeat(c, &job_id, &lease_token, expires_at_ms, progress, now_ms)
            })
            .await;
    }
    Ok(jobs::heartbeat(pool, job_id, lease_token, expires_at_ms, progress, now_ms).await?)
}

/// `leased → succeeded` under the completion's lease token, with the artifact, the metric rows,
/// the dependents whose inputs are now all there queued, and the `succeeded` event, in one
/// transaction. `false` when the job is not leased under this token (nothing is written); a
/// completion naming another manifest than the job's is a [`DbError::Conflict`] and writes
/// nothing either.
pub async fn complete(
    pool: &Pool,
    job_id: &str,
    completion: &Completion,
    now_ms: i64,
) -> Result<bool, DbError> {
    if let Some(writer) = pool.writer() {
        let (job_id, completion) = (job_id.to_owned(), completion.clone());
        return writer
            .run(move |c| sqlite::complete(c, &job_id, &completion, now_ms))
            .await;
    }
    let mut tx = super::begin_write(pool).await?;
    let Some(row) = jobs::mark_succeeded(
        &mut tx,
        job_id,
        &completion.lease_token,
        &completion.manifest_key,
        now_ms,
    )
    .await?
    else {
        tx.rollback().await?;
        return Ok(false);
    };
    if let Err(error) = check_manifest(job_id, &row.spec_json, &completion.manifest_key) {
        tx.rollback().await?;
        return Err(error);
    }
    results::insert_artifact(
        &mut tx,
        &row.cache_key,
        row.stage.as_str(),
        (&row.dataset, &row.scene),
        &completion.manifest_key,
        job_id,
        now_ms,
    )
    .await?;
    // A job succeeds once (the guarded update above), so it has no rows to replace; a
    // completion without metrics (ingest, lift, regularize) skips the statements.
    if !completion.metrics.is_empty() {
        results::insert_metrics(&mut tx, job_id, &row.scene, &completion.metrics).await?;
    }
    jobs::promote_dependents(&mut tx, job_id, now_ms).await?;
    let event = events::NewEvent {
        kind: "succeeded",
        job_id: Some(job_id),
        worker_id: row.worker_id.as_deref(),
        message: &completion.manifest_key,
        ..Default::default()
    };
    events::insert(&mut tx, &event, now_ms).await?;
    tx.commit().await?;
    Ok(true)
}

/// The `leased` event's message.
fn leased_message(attempt: i64) -> String {
    format!("attempt {attempt}")
}

/// A completion commits to the manifest key of its job's output, and to no other.
fn check_manifest(job_id: &str, spec_json: &str, manifest_key: &str) -> Result<(), DbError> {
    let spec: JobSpec = serde_json::from_str(spec_json)?;
    let expected = spec.output.manifest_key();
    if manifest_key != expected {
        return Err(DbError::Conflict(format!(
            "job {job_id:?} commits to {expected:?}, not {manifest_key:?}"
        )));
    }
    Ok(())
}

/// The transactions' bodies on the writer thread's rusqlite connection.
mod sqlite {
    use super::*;
    use rusqlite::{CachedStatement, Connection, Row};

    /// `sql` prepared (from the connection's cache) with its `$N` parameters bound to
    /// `values[N - 1]`, as sqlx binds them: the SQL is the one the sqlx path runs, whose
    /// parameters may appear in any order and more than once.
    fn bound<'c>(
        c: &'c Connection,
        sql: &str,
        values: &[&dyn ToSql],
    ) -> rusqlite::Result<CachedStatement<'c>> {
        let mut statement = c.prepare_cached(sql)?;
        for index in 1..=statement.parameter_count() {
            let name = statement.parameter_name(index).unwrap_or("?");
            let value = name
                .strip_prefix('$')
                .and_then(|number| number.parse::<usize>().ok())
                .and_then(|number| values.get(number.checked_sub(1)?))
                .ok_or_else(|| rusqlite::Error::InvalidParameterName(name.to_string()))?;
            statement.raw_bind_parameter(index, value)?;
        }
        Ok(statement)
    }

    /// The first row of a bound statement, if any (an `UPDATE … RETURNING` makes all its
    /// changes in its first step).
    fn optional_row<T>(
        mut statement: CachedStatement<'_>,
        read: impl FnOnce(&Row<'_>) -> rusqlite::Result<T>,
    ) -> rusqlite::Result<Option<T>> {
        let mut rows = statement.raw_query();
        match rows.next()? {
            Some(row) => Ok(Some(read(row)?)),
            None => Ok(None),
        }
    }

    fn insert_event(
        c: &Connection,
        kind: &str,
        job_id: &str,
        worker_id: Option<&str>,
        message: &str,
        now_ms: i64,
    ) -> rusqlite::Result<()> {
        let values: [&dyn ToSql; 6] =
            [&now_ms, &kind, &job_id, &None::<&str>, &worker_id, &message];
        bound(c, events::INSERT_SQL, &values)?.raw_execute()?;
        Ok(())
    }

    pub(super) fn claim(
        c: &Connection,
        worker_id: &str,
        lease_token: &str,
        now_ms: i64,
        expires_at_ms: i64,
    ) -> Result<Claim, DbError> {
        let touch = bound(c, workers::TOUCH_SQL, &[&now_ms, &worker_id])?;
        let Some(stages_json) = optional_row(touch, |row| row.get::<_, String>(0))? else {
            return Ok(Claim::UnknownWorker);
        };
        let values: [&dyn ToSql; 5] = [
            &worker_id,
            &lease_token,
            &expires_at_ms,
            &now_ms,
            &stages_json,
        ];
        let statement = bound(c, jobs::CLAIM_SQLITE_SQL, &values)?;
        let leased = optional_row(statement, |row| {
            Ok((
                row.get::<_, String>("id")?,
                row.get::<_, i64>("attempt")?,
                row.get::<_, String>("spec_json")?,
            ))
        })?;
        let Some((job_id, attempt, spec_json)) = leased else {
            return Ok(Claim::Nothing);
        };
        let message = leased_message(attempt);
        insert_event(c, "leased", &job_id, Some(worker_id), &message, now_ms)?;
        Ok(Claim::Leased { attempt, spec_json })
    }

    pub(super) fn heartbeat(
        c: &Connection,
        job_id: &str,
        lease_token: &str,
        expires_at_ms: i64,
        (done, total, message): (i64, i64, &str),
        now_ms: i64,
    ) -> Result<Option<i64>, DbError> {
        let values: [&dyn ToSql; 7] = [
            &job_id,
            &lease_token,
            &expires_at_ms,
            &done,
            &total,
            &message,
            &now_ms,
        ];
        let statement = bound(c, jobs::HEARTBEAT_SQL, &values)?;
        Ok(optional_row(statement, |row| row.get(0))?)
    }

    /// The columns of a succeeded job the completion needs.
    struct Succeeded {
        spec_json: String,
        cache_key: String,
        stage: String,
        dataset: String,
        scene: String,
        worker_id: Option<String>,
    }

    pub(super) fn complete(
        c: &Connection,
        job_id: &str,
        completion: &Completion,
        now_ms: i64,
    ) -> Result<bool, DbError> {
        let manifest_key = completion.manifest_key.as_str();
        let values: [&dyn ToSql; 4] = [&job_id, &completion.lease_token, &manifest_key, &now_ms];
        let statement = bound(c, jobs::MARK_SUCCEEDED_SQL, &values)?;
        let row = optional_row(statement, |row| {
            Ok(Succeeded {
                spec_json: row.get("spec_json")?,
                cache_key: row.get("cache_key")?,
                stage: row.get("stage")?,
                dataset: row.get("dataset")?,
                scene: row.get("scene")?,
                worker_id: row.get("worker_id")?,
            })
        })?;
        let Some(row) = row else {
            return Ok(false);
        };
        // An error from here on rolls back this request's writes, the update above with it
        // (the writer replays the rest of the batch without it).
        check_manifest(job_id, &row.spec_json, manifest_key)?;
        let values: [&dyn ToSql; 7] = [
            &row.cache_key,
            &row.stage,
            &row.dataset,
            &row.scene,
            &manifest_key,
            &job_id,
            &now_ms,
        ];
        bound(c, results::INSERT_ARTIFACT_SQL, &values)?.raw_execute()?;
        if !completion.metrics.is_empty() {
            insert_metrics(c, job_id, &row.scene, &completion.metrics)?;
        }
        bound(c, jobs::PROMOTE_DEPENDENTS_SQL, &[&job_id, &now_ms])?.raw_execute()?;
        let worker_id = row.worker_id.as_deref();
        insert_event(c, "succeeded", job_id, worker_id, manifest_key, now_ms)?;
        Ok(true)
    }

    fn insert_metrics(
        c: &Connection,
        job_id: &str,
        scene: &str,
        rows: &[MetricRow],
    ) -> rusqlite::Result<()> {
        bound(c, results::DELETE_METRICS_SQL, &[&job_id])?.raw_execute()?;
        for chunk in rows.chunks(results::METRICS_PER_INSERT) {
            let mut values: Vec<&dyn ToSql> = Vec::with_capacity(chunk.len() * 6);
            for metric in chunk {
                values.extend([
                    &job_id as &dyn ToSql,
                    &scene,
                    &metric.frame,
                    &metric.query,
                    &metric.metric,
                    &metric.value,
                ]);
            }
            let sql = results::insert_metrics_sql(chunk.len());
            bound(c, &sql, &values)?.raw_execute()?;
        }
        Ok(())
    }
}
