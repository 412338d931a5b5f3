//! Job rows and their transitions. States: `blocked → queued → leased → succeeded | failed |
//! cancelled`; each transition below is one guarded statement. Rows hold the stage and the
//! state typed ([`Stage`], [`JobState`]): a value the enums do not know fails to decode. The
//! SQL names states by their stored text (`JobState::as_str`); a test checks every state
//! literal in these statements against the enum.

use super::{Backend, Tx};
use crate::db::Pool;
use nrgs_schemas::{JobState, Stage};

/// The columns every job query returns (a macro so that queries stay `&'static str`).
macro_rules! job_columns {
    () => {
        "id, cache_key, stage, depth, dataset, scene, spec_json, state, priority, attempt, \
         max_attempts, not_before_ms, worker_id, lease_token, lease_expires_at_ms, progress_done, \
         progress_total, progress_message, error, manifest_key, num_leases, num_completions, \
         created_at_ms, updated_at_ms"
    };
}

/// A job as stored.
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
pub struct JobRow {
    pub id: String,
    pub cache_key: String,
    pub stage: Stage,
    pub depth: i64,
    pub dataset: String,
    pub scene: String,
    pub spec_json: String,
    pub state: JobState,
    pub priority: i64,
    pub attempt: i64,
    pub max_attempts: i64,
    pub not_before_ms: i64,
    pub worker_id: Option<String>,
    pub lease_token: Option<String>,
    pub lease_expires_at_ms: Option<i64>,
    pub progress_done: i64,
    pub progress_total: i64,
    pub progress_message: String,
    pub error: Option<String>,
    pub manifest_key: Option<String>,
    pub num_leases: i64,
    pub num_completions: i64,
    pub created_at_ms: i64,
    pub updated_at_ms: i64,
}

/// A job to insert.
#[derive(Debug, Clone)]
pub struct NewJob<'a> {
    pub id: &'a str,
    pub cache_key: &'a str,
    pub stage: Stage,
    pub depth: i64,
    pub dataset: &'a str,
    pub scene: &'a str,
    pub spec_json: &'a str,
    pub state: JobState,
    pub priority: i64,
    pub max_attempts: i64,
    pub manifest_key: Option<&'a str>,
    pub now_ms: i64,
}

/// Inserts a job unless one with its cache key exists; returns whether a row was inserted.
pub async fn insert_if_absent(tx: &mut Tx<'_>, job: &NewJob<'_>) -> Result<bool, sqlx::Error> {
    Ok(sqlx::query(
        "INSERT INTO jobs (id, cache_key, stage, depth, dataset, scene, spec_json, state, \
         priority, max_attempts, manifest_key, created_at_ms, updated_at_ms) \
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $12) \
         ON CONFLICT (cache_key) DO NOTHING",
    )
    .bind(job.id)
    .bind(job.cache_key)
    .bind(job.stage)
    .bind(job.depth)
    .bind(job.dataset)
    .bind(job.scene)
    .bind(job.spec_json)
    .bind(job.state)
    .bind(job.priority)
    .bind(job.max_attempts)
    .bind(job.manifest_key)
    .bind(job.now_ms)
    .execute(&mut **tx)
    .await?
    .rows_affected()
        > 0)
}

/// Raises a shared job's priority to at least that of a run that needs it.
pub async fn raise_priority(tx: &mut Tx<'_>, id: &str, priority: i64) -> Result<(), sqlx::Error> {
    sqlx::query("UPDATE jobs SET priority = $2 WHERE id = $1 AND priority < $2")
        .bind(id)
        .bind(priority)
        .execute(&mut **tx)
        .await?;
    Ok(())
}

/// The id and state of the job with a cache key.
pub async fn find_by_cache_key(
    tx: &mut Tx<'_>,
    cache_key: &str,
) -> Result<Option<(String, JobState)>, sqlx::Error> {
    sqlx::query_as("SELECT id, state FROM jobs WHERE cache_key = $1")
        .bind(cache_key)
        .fetch_optional(&mut **tx)
        .await
}

/// The state of a job, inside a transaction.
pub async fn state_in_tx(tx: &mut Tx<'_>, id: &str) -> Result<Option<JobState>, sqlx::Error> {
    sqlx::query_scalar("SELECT state FROM jobs WHERE id = $1")
        .bind(id)
        .fetch_optional(&mut **tx)
        .await
}

/// Records that `job_id` needs `depends_on`.
pub async fn insert_dependency(
    tx: &mut Tx<'_>,
    job_id: &str,
    depends_on: &str,
) -> Result<(), sqlx::Error> {
    sqlx::query(
        "INSERT INTO job_dependencies (job_id, depends_on) VALUES ($1, $2) \
         ON CONFLICT DO NOTHING",
    )
    .bind(job_id)
    .bind(depends_on)
    .execute(&mut **tx)
    .await?;
    Ok(())
}

/// A cancelled job that a new run needs again goes back to `blocked` or `queued`.
pub async fn revive_cancelled(tx: &mut Tx<'_>, id: &str, now_ms: i64) -> Result<u64, sqlx::Error> {
    Ok(sqlx::query(
        "UPDATE jobs SET state = CASE WHEN EXISTS (SELECT 1 FROM job_dependencies d \
         JOIN jobs u ON u.id = d.depends_on WHERE d.job_id = jobs.id AND u.state != 'succeeded') \
         THEN 'blocked' ELSE 'queued' END, attempt = 0, error = NULL, updated_at_ms = $2 \
         WHERE id = $1 AND state = 'cancelled'",
    )
    .bind(id)
    .bind(now_ms)
    .execute(&mut **tx)
    .await?
    .rows_affected())
}

/// The claim: the best runnable job of the given stages (priority, then downstream-first,
/// then age) leased in one statement, so two claimers never get the same job. The stage list
/// is a JSON array; on PostgreSQL the candidate row is locked `FOR UPDATE SKIP LOCKED`, so
/// concurrent claimers take different rows instead of queueing on one.
macro_rules! claim_sql {
    ($stages:literal, $lock:literal) => {
        concat!(
            "UPDATE jobs SET state = 'leased', worker_id = $1, lease_token = $2, \
             lease_expires_at_ms = $3, updated_at_ms = $4, progress_done = 0, progress_total = 0, \
             progress_message = '', num_leases = num_leases + 1 \
             WHERE id = (SELECT id FROM jobs WHERE state = 'queued' AND not_before_ms <= $4 \
               AND stage IN (",
            $stages,
            ") ORDER BY priority DESC, depth DESC, created_at_ms, rowid LIMIT 1",
            $lock,
            ") AND state = 'queued' RETURNING ",
            job_columns!()
        )
    };
}

/// The claim on SQLite, where a write transaction has the database to itself.
pub(crate) const CLAIM_SQLITE_SQL: &str = claim_sql!("SELECT value FROM json_each($5)", "");

/// Claims the best runnable job of the given stages (`stages_json`, a JSON array of stage
/// names) for a worker under a fresh lease token.
pub async fn claim(
    tx: &mut Tx<'_>,
    backend: Backend,
    worker_id: &str,
    stages_json: &str,
    lease_token: &str,
    now_ms: i64,
    expires_at_ms: i64,
) -> Result<Option<JobRow>, sqlx::Error> {
    let sql = match backend {
        Backend::Sqlite => CLAIM_SQLITE_SQL,
        Backend::Postgres => claim_sql!(
            "SELECT json_array_elements_text(CAST($5 AS json))",
            " FOR UPDATE SKIP LOCKED"
        ),
    };
    sqlx::query_as(sql)
        .bind(worker_id)
        .bind(lease_token)
        .bind(expires_at_ms)
        .bind(now_ms)
        .bind(stages_json)
        .fetch_optional(&mut **tx)
        .await
}

/// The backoff before attempt `attempt + 1`: `base << attempt`, the shift capped at 30, the
/// whole capped at `max` (CASE, as SQLite has no LEAST and PostgreSQL no scalar min).
macro_rules! backoff_sql {
    ($base:literal, $max:literal) => {
        concat!(
            "CASE WHEN (",
            $base,
            " << CAST(CASE WHEN attempt < 30 THEN attempt ELSE 30 END AS INTEGER)) < ",
            $max,
            " THEN (",
            $base,
            " << CAST(CASE WHEN attempt < 30 THEN attempt ELSE 30 END AS INTEGER)) ELSE ",
            $max,
            " END"
        )
    };
}

pub(crate) const HEARTBEAT_SQL: &str = "UPDATE jobs SET lease_expires_at_ms = $3, progress_done = $4, progress_total = $5, \
     progress_message = $6, updated_at_ms = $7 \
     WHERE id = $1 AND state = 'leased' AND lease_token = $2 RETURNING lease_expires_at_ms";

/// Extends a live lease and records progress; `None` when the job is not leased under
/// this token.
pub async fn heartbeat(
    pool: &Pool,
    id: &str,
    lease_token: &str,
    expires_at_ms: i64,
    progress: (i64, i64, &str),
    now_ms: i64,
) -> Result<Option<i64>, sqlx::Error> {
    let _turn = crate::db::write_gate(pool).await;
    sqlx::query_scalar(HEARTBEAT_SQL)
        .bind(id)
        .bind(lease_token)
        .bind(expires_at_ms)
        .bind(progress.0)
        .bind(progress.1)
        .bind(progress.2)
        .bind(now_ms)
        .fetch_optional(pool.writes())
        .await
}

/// The state and lease token of a job (to tell a cancelled job from a stale token).
pub async fn state_and_token(
    pool: &Pool,
    id: &str,
) -> Result<Option<(JobState, Option<String>)>, sqlx::Error> {
    sqlx::query_as("SELECT state, lease_token FROM jobs WHERE id = $1")
        .bind(id)
        .fetch_optional(pool)
        .await
}

pub(crate) const MARK_SUCCEEDED_SQL: &str = concat!(
    "UPDATE jobs SET state = 'succeeded', manifest_key = $3, error = NULL, \
     num_completions = num_completions + 1, lease_expires_at_ms = NULL, \
     progress_done = CASE WHEN progress_done > progress_total THEN progress_done \
     ELSE progress_total END, updated_at_ms = $4 \
     WHERE id = $1 AND state = 'leased' AND lease_token = $2 RETURNING ",
    job_columns!()
);

/// `leased → succeeded` under the lease token; returns the job.
pub async fn mark_succeeded(
    tx: &mut Tx<'_>,
    id: &str,
    lease_token: &str,
    manifest_key: &str,
    now_ms: i64,
) -> Result<Option<JobRow>, sqlx::Error> {
    sqlx::query_as(MARK_SUCCEEDED_SQL)
        .bind(id)
        .bind(lease_token)
        .bind(manifest_key)
        .bind(now_ms)
        .fetch_optional(&mut **tx)
        .await
}

/// `leased → queued` (retryable, attempts left; after a backoff) or `leased → failed`, under
/// the lease token; returns the new state.
pub async fn mark_attempt_failed(
    tx: &mut Tx<'_>,
    id: &str,
    lease_token: &str,
    error: &str,
    retryable: bool,
    backoff: (i64, i64),
    now_ms: i64,
) -> Result<Option<JobState>, sqlx::Error> {
    sqlx::query_scalar(concat!(
        "UPDATE jobs SET state = CASE WHEN $4 <> 0 AND attempt + 1 < max_attempts \
             THEN 'queued' ELSE 'failed' END, attempt = attempt + 1, error = $3, \
             lease_expires_at_ms = NULL, not_before_ms = $7 + ",
        backoff_sql!("$5", "$6"),
        ", updated_at_ms = $7 \
             WHERE id = $1 AND state = 'leased' AND lease_token = $2 RETURNING state"
    ))
    .bind(id)
    .bind(lease_token)
    .bind(error)
    .bind(i64::from(retryable))
    .bind(backoff.0)
    .bind(backoff.1)
    .bind(now_ms)
    .fetch_optional(&mut **tx)
    .await
}

/// `leased → queued` without counting an attempt (a worker gave the job back).
pub async fn release(
    tx: &mut Tx<'_>,
    id: &str,
    lease_token: &str,
    now_ms: i64,
) -> Result<u64, sqlx::Error> {
    Ok(sqlx::query(
        "UPDATE jobs SET state = 'queued', lease_expires_at_ms = NULL, updated_at_ms = $3 \
         WHERE id = $1 AND state = 'leased' AND lease_token = $2",
    )
    .bind(id)
    .bind(lease_token)
    .bind(now_ms)
    .execute(&mut **tx)
    .await?
    .rows_affected())
}

/// Expired leases go back to `queued` with attempt + 1 (after a backoff), or to `failed`
/// once `max_attempts` is reached; returns `(id, new state)` of each.
pub async fn reap_expired(
    tx: &mut Tx<'_>,
    backoff: (i64, i64),
    now_ms: i64,
) -> Result<Vec<(String, JobState)>, sqlx::Error> {
    sqlx::query_as(concat!(
        "UPDATE jobs SET state = CASE WHEN attempt + 1 < max_attempts THEN 'queued' \
         ELSE 'failed' END, attempt = attempt + 1, \
         error = 'lease expired: worker ' || coalesce(worker_id, '?') || ' stopped heartbeating', \
         lease_expires_at_ms = NULL, not_before_ms = $3 + ",
        backoff_sql!("$1", "$2"),
        ", updated_at_ms = $3 \
         WHERE state = 'leased' AND lease_expires_at_ms < $3 RETURNING id, state"
    ))
    .bind(backoff.0)
    .bind(backoff.1)
    .bind(now_ms)
    .fetch_all(&mut **tx)
    .await
}

/// The statements that change the jobs next to one job (its dependents, its downstream, its
/// run's) go from that job's rows to the jobs by key: `x CROSS JOIN jobs j` fixes that join
/// order on SQLite, whose planner (without statistics) would otherwise drive `WHERE state =
/// 'blocked' AND id IN (…)` from the state index and read every blocked job of every run on
/// each completion: 1,000 per completion in the lease benchmark, 10,000 in a full run.
/// PostgreSQL reads a CROSS JOIN with a WHERE as an inner join and plans it as it likes.
/// `state_sql_tests` holds the SQLite plans to that.
pub(crate) const PROMOTE_DEPENDENTS_SQL: &str = "UPDATE jobs SET state = 'queued', updated_at_ms = $2 WHERE id IN (\
           SELECT j.id FROM job_dependencies x CROSS JOIN jobs j \
           WHERE x.depends_on = $1 AND j.id = x.job_id AND j.state = 'blocked' \
           AND NOT EXISTS (SELECT 1 FROM job_dependencies d JOIN jobs u ON u.id = d.depends_on \
             WHERE d.job_id = j.id AND u.state != 'succeeded'))";

/// `blocked → queued` for the dependents of `id` whose every dependency succeeded.
pub async fn promote_dependents(
    tx: &mut Tx<'_>,
    id: &str,
    now_ms: i64,
) -> Result<u64, sqlx::Error> {
    Ok(sqlx::query(PROMOTE_DEPENDENTS_SQL)
        .bind(id)
        .bind(now_ms)
        .execute(&mut **tx)
        .await?
        .rows_affected())
}

pub(crate) const FAIL_DOWNSTREAM_SQL: &str = "WITH RECURSIVE down(id) AS (SELECT job_id FROM job_dependencies WHERE depends_on = $1 \
           UNION SELECT d.job_id FROM job_dependencies d JOIN down ON d.depends_on = down.id) \
         UPDATE jobs SET state = 'failed', failed_upstream = 1, \
           error = 'upstream job ' || $1 || ' failed', updated_at_ms = $2 \
         WHERE id IN (SELECT j.id FROM down CROSS JOIN jobs j \
           WHERE j.id = down.id AND j.state = 'blocked')";

/// `blocked → failed` for everything downstream of a job that failed for good.
pub async fn fail_downstream(tx: &mut Tx<'_>, id: &str, now_ms: i64) -> Result<u64, sqlx::Error> {
    Ok(sqlx::query(FAIL_DOWNSTREAM_SQL)
        .bind(id)
        .bind(now_ms)
        .execute(&mut **tx)
        .await?
        .rows_affected())
}

/// `failed | cancelled → queued | blocked` with a fresh attempt count (an operator's retry).
pub async fn retry(
    tx: &mut Tx<'_>,
    id: &str,
    now_ms: i64,
) -> Result<Option<JobState>, sqlx::Error> {
    sqlx::query_scalar(
        "UPDATE jobs SET state = CASE WHEN EXISTS (SELECT 1 FROM job_dependencies d \
         JOIN jobs u ON u.id = d.depends_on WHERE d.job_id = jobs.id AND u.state != 'succeeded') \
         THEN 'blocked' ELSE 'queued' END, attempt = 0, error = NULL, failed_upstream = 0, \
         not_before_ms = 0, updated_at_ms = $2 \
         WHERE id = $1 AND state IN ('failed', 'cancelled') RETURNING state",
    )
    .bind(id)
    .bind(now_ms)
    .fetch_optional(&mut **tx)
    .await
}

/// The failed jobs a run depends on that failed of their own (not because of an upstream
/// job): its own jobs and their ancestors outside it (a synthetic dataset's synth jobs),
/// upstream first.
pub async fn run_root_failures(tx: &mut Tx<'_>, run_id: &str) -> Result<Vec<String>, sqlx::Error> {
    sqlx::query_scalar(
        "WITH RECURSIVE up(id) AS (SELECT job_id FROM run_jobs WHERE run_id = $1 \
           UNION SELECT d.depends_on FROM job_dependencies d JOIN up ON d.job_id = up.id) \
         SELECT j.id FROM jobs j WHERE j.id IN (SELECT id FROM up) \
           AND j.state = 'failed' AND j.failed_upstream = 0 ORDER BY j.depth, j.id",
    )
    .bind(run_id)
    .fetch_all(&mut **tx)
    .await
}

pub(crate) const UNBLOCK_DOWNSTREAM_SQL: &str = "WITH RECURSIVE down(id) AS (SELECT job_id FROM job_dependencies WHERE depends_on = $1 \
           UNION SELECT d.job_id FROM job_dependencies d JOIN down ON d.depends_on = down.id) \
         UPDATE jobs SET state = 'blocked', failed_upstream = 0, error = NULL, attempt = 0, \
           updated_at_ms = $2 \
         WHERE id IN (SELECT j.id FROM down CROSS JOIN jobs j \
           WHERE j.id = down.id AND j.state = 'failed' AND j.failed_upstream = 1)";

/// `failed → blocked` for the jobs downstream of `id` that failed only because it did.
pub async fn unblock_downstream(
    tx: &mut Tx<'_>,
    id: &str,
    now_ms: i64,
) -> Result<u64, sqlx::Error> {
    Ok(sqlx::query(UNBLOCK_DOWNSTREAM_SQL)
        .bind(id)
        .bind(now_ms)
        .execute(&mut **tx)
        .await?
        .rows_affected())
}

pub(crate) const CANCEL_FOR_RUN_SQL: &str = "UPDATE jobs SET state = 'cancelled', updated_at_ms = $2 WHERE id IN (\
           SELECT j.id FROM run_jobs x CROSS JOIN jobs j \
           WHERE x.run_id = $1 AND j.id = x.job_id AND j.state IN ('blocked', 'queued', 'leased') \
           AND NOT EXISTS (SELECT 1 FROM run_jobs rj JOIN runs r ON r.id = rj.run_id \
             WHERE rj.job_id = j.id AND r.state = 'active'))";

/// `blocked | queued | leased → cancelled` for the open jobs of a cancelled run that no
/// active run still needs.
pub async fn cancel_for_run(
    tx: &mut Tx<'_>,
    run_id: &str,
    now_ms: i64,
) -> Result<u64, sqlx::Error> {
    Ok(sqlx::query(CANCEL_FOR_RUN_SQL)
        .bind(run_id)
        .bind(now_ms)
        .execute(&mut **tx)
        .await?
        .rows_affected())
}

/// One job.
pub async fn get(pool: &Pool, id: &str) -> Result<Option<JobRow>, sqlx::Error> {
    sqlx::query_as(concat!(
        "SELECT ",
        job_columns!(),
        " FROM jobs WHERE id = $1"
    ))
    .bind(id)
    .fetch_optional(pool)
    .await
}

/// Filters of the job list; `None` matches everything.
#[derive(Debug, Clone, Default)]
pub struct JobFilter {
    pub run_id: Option<String>,
    pub state: Option<JobState>,
    pub stage: Option<Stage>,
    pub scene: Option<String>,
    pub limit: i64,
}

/// Jobs matching a filter, oldest first.
pub async fn list(pool: &Pool, filter: &JobFilter) -> Result<Vec<JobRow>, sqlx::Error> {
    sqlx::query_as(concat!(
        "SELECT ",
        job_columns!(),
        " FROM jobs WHERE ($1 IS NULL OR id IN \
         (SELECT job_id FROM run_jobs WHERE run_id = $1)) AND ($2 IS NULL OR state = $2) \
         AND ($3 IS NULL OR stage = $3) AND ($4 IS NULL OR scene = $4) \
         ORDER BY created_at_ms, rowid LIMIT $5"
    ))
    .bind(&filter.run_id)
    .bind(filter.state)
    .bind(filter.stage)
    .bind(&filter.scene)
    .bind(filter.limit)
    .fetch_all(pool)
    .await
}

/// `(stage, state, count)` of a run's jobs.
pub async fn counts_for_run(
    pool: &Pool,
    run_id: &str,
) -> Result<Vec<(Stage, JobState, i64)>, sqlx::Error> {
    sqlx::query_as(
        "SELECT j.stage, j.state, count(*) FROM run_jobs rj JOIN jobs j ON j.id = rj.job_id \
         WHERE rj.run_id = $1 GROUP BY j.stage, j.state",
    )
    .bind(run_id)
    .fetch_all(pool)
    .await
}

/// `(stage, state, count)` over all jobs (for `/metrics`).
pub async fn counts_all(pool: &Pool) -> Result<Vec<(Stage, JobState, i64)>, sqlx::Error> {
    sqlx::query_as("SELECT stage, state, count(*) FROM jobs GROUP BY stage, state")
        .fetch_all(pool)
        .await
}

/// Per (stage, scene) of a run: how many jobs ran to success and their summed lease →
/// completion time, with the first lease and the last completion (from the event log).
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
pub struct StageTimes {
    pub stage: Stage,
    pub scene: String,
    pub jobs: i64,
    pub total_ms: i64,
    pub first_leased_ms: i64,
    pub last_succeeded_ms: i64,
}

/// Runtimes of a run's jobs that ran (cache hits have no events and are left out), aggregated
/// in SQL so that a run of 10k jobs returns a few rows.
pub async fn run_stage_times(pool: &Pool, run_id: &str) -> Result<Vec<StageTimes>, sqlx::Error> {
    sqlx::query_as(
        "SELECT stage, scene, count(*) AS jobs, CAST(sum(done - leased) AS BIGINT) AS total_ms, \
         min(first_leased) AS first_leased_ms, max(done) AS last_succeeded_ms FROM ( \
           SELECT j.stage, j.scene, \
             min(CASE WHEN e.kind = 'leased' THEN e.at_ms END) AS first_leased, \
             max(CASE WHEN e.kind = 'leased' THEN e.at_ms END) AS leased, \
             max(CASE WHEN e.kind = 'succeeded' THEN e.at_ms END) AS done \
           FROM run_jobs rj JOIN jobs j ON j.id = rj.job_id \
           JOIN events e ON e.job_id = rj.job_id AND e.kind IN ('leased', 'succeeded') \
           WHERE rj.run_id = $1 GROUP BY j.id) AS per_job \
         WHERE leased IS NOT NULL AND done IS NOT NULL GROUP BY stage, scene",
    )
    .bind(run_id)
    .fetch_all(pool)
    .await
}

/// What the jobs page shows of a job (no spec), with the time its last lease began.
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
pub struct JobPageRow {
    pub id: String,
    pub stage: Stage,
    pub scene: String,
    pub state: JobState,
    pub attempt: i64,
    pub max_attempts: i64,
    pub worker_id: Option<String>,
    pub lease_expires_at_ms: Option<i64>,
    pub progress_done: i64,
    pub progress_total: i64,
    pub progress_message: String,
    pub error: Option<String>,
    pub updated_at_ms: i64,
    pub leased_at_ms: Option<i64>,
}

/// Jobs matching a filter, most recently changed first (the jobs page). Only the filters
/// given become conditions, so SQLite can use `jobs_updated` (no filter), `jobs_scene` or
/// the run's `run_jobs` rows.
pub async fn list_page(pool: &Pool, filter: &JobFilter) -> Result<Vec<JobPageRow>, sqlx::Error> {
    let mut sql = String::from(
        "SELECT id, stage, scene, state, attempt, max_attempts, worker_id, lease_expires_at_ms, \
         progress_done, progress_total, progress_message, error, updated_at_ms, \
         (SELECT max(at_ms) FROM events e WHERE e.job_id = jobs.id AND e.kind = 'leased') \
         AS leased_at_ms FROM jobs WHERE TRUE",
    );
    let mut next = 0;
    let mut placeholder = || {
        next += 1;
        format!("${next}")
    };
    if filter.run_id.is_some() {
        sql += &format!(
            " AND id IN (SELECT job_id FROM run_jobs WHERE run_id = {})",
            placeholder()
        );
    }
    if filter.state.is_some() {
        sql += &format!(" AND state = {}", placeholder());
    }
    if filter.stage.is_some() {
        sql += &format!(" AND stage = {}", placeholder());
    }
    if filter.scene.is_some() {
        sql += &format!(" AND scene = {}", placeholder());
    }
    sql += &format!(" ORDER BY updated_at_ms DESC LIMIT {}", placeholder());
    let mut query = sqlx::query_as(sqlx::AssertSqlSafe(sql));
    if let Some(run_id) = &filter.run_id {
        query = query.bind(run_id);
    }
    if let Some(state) = filter.state {
        query = query.bind(state);
    }
    if let Some(stage) = filter.stage {
        query = query.bind(stage);
    }
    if let Some(scene) = &filter.scene {
        query = query.bind(scene);
    }
    query.bind(filter.limit).fetch_all(pool).await
}

/// One job of a run as the job-metrics export shows it: what it was, how it ended, and how
/// long it ran (its last lease to its success; `None` for a cache hit or a job that did not
/// succeed).
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
pub struct JobMetricsRow {
    pub id: String,
    pub stage: Stage,
    pub scene: String,
    pub state: JobState,
    /// The trials of the run whose evaluate job is this job or depends on it directly (a
    /// regularize job; the lift, for the baseline), `;`-separated; empty for the others.
    pub trials: String,
    pub num_leases: i64,
    /// The worker that holds or last held its lease.
    pub worker: Option<String>,
    pub runtime_ms: Option<i64>,
    #[sqlx(try_from = "super::IntFlag")]
    pub cache_hit: bool,
}

/// Every job of a run with its runtime, by stage, scene and id.
pub async fn run_job_metrics(pool: &Pool, run_id: &str) -> Result<Vec<JobMetricsRow>, sqlx::Error> {
    // Set-based (no per-job subquery): the trials each job serves, and each job's last lease
    // and success from the event log, each grouped once.
    sqlx::query_as(
        "WITH served AS ( \
           SELECT tj.job_id AS job, tj.trial FROM trial_jobs tj WHERE tj.run_id = $1 \
           UNION \
           SELECT d.depends_on AS job, tj.trial FROM trial_jobs tj \
           JOIN job_dependencies d ON d.job_id = tj.job_id WHERE tj.run_id = $1), \
         trials AS ( \
           SELECT job, string_agg(trial, ';' ORDER BY trial) AS trials \
           FROM served GROUP BY job), \
         times AS ( \
           SELECT e.job_id, max(CASE WHEN e.kind = 'leased' THEN e.at_ms END) AS leased, \
             max(CASE WHEN e.kind = 'succeeded' THEN e.at_ms END) AS done \
           FROM run_jobs rj JOIN events e ON e.job_id = rj.job_id \
           WHERE rj.run_id = $1 AND e.kind IN ('leased', 'succeeded') GROUP BY e.job_id) \
         SELECT j.id, j.stage, j.scene, j.state, coalesce(t.trials, '') AS trials, \
           j.num_leases, w.name AS worker, times.done - times.leased AS runtime_ms, \
           CASE WHEN j.state = 'succeeded' AND j.num_leases = 0 THEN 1 ELSE 0 END AS cache_hit \
         FROM run_jobs rj JOIN jobs j ON j.id = rj.job_id \
         LEFT JOIN trials t ON t.job = j.id \
         LEFT JOIN times ON times.job_id = j.id \
         LEFT JOIN workers w ON w.id = j.worker_id \
         WHERE rj.run_id = $1 ORDER BY j.depth, j.stage, j.scene, j.id",
    )
    .bind(run_id)
    .fetch_all(pool)
    .await
}
