//! Migrations 0003 and 0004 rebuild `jobs` (to let its stage be `synth`, then to leave the set
//! of stages to Rust): a database that holds rows keeps every one of them, its indexes and its
//! foreign keys.

use super::jobs::JobRow;
use sqlx::AnyPool as SqlitePool;

/// A pool of one connection on a SQLite file, through the Any driver as the coordinator opens
/// it, with foreign keys on; one connection, so the PRAGMAs a check reads are the migration's.
async fn one_connection(url: &str) -> SqlitePool {
    sqlx::any::install_default_drivers();
    sqlx::any::AnyPoolOptions::new()
        .max_connections(1)
        .after_connect(|connection, _| {
            Box::pin(async move {
                sqlx::Executor::execute(connection, "PRAGMA foreign_keys = ON").await?;
                Ok(())
            })
        })
        .connect(&format!("{url}?mode=rwc"))
        .await
        .unwrap()
}

const OLD_ROWS: &str = "
INSERT INTO datasets (name, registered_at_ms) VALUES ('d', 1);
INSERT INTO scenes (dataset, name) VALUES ('d', 's');
INSERT INTO runs (id, request_hash, dataset, request_json, state, priority, created_at_ms)
    VALUES ('run-1', 'h', 'd', '{}', 'active', 3, 2);
INSERT INTO trials (run_id, name, baseline, params_json, gamma, lambda_cos, variant)
    VALUES ('run-1', 'baseline', 1, NULL, NULL, NULL, NULL);
INSERT INTO jobs (id, cache_key, stage, depth, dataset, scene, spec_json, state, priority,
    attempt, max_attempts, not_before_ms, worker_id, lease_token, lease_expires_at_ms,
    progress_done, progress_total, progress_message, error, failed_upstream, manifest_key,
    num_leases, num_completions, created_at_ms, updated_at_ms) VALUES
    ('ingest-1', 'k1', 'ingest', 0, 'd', 's', '{\"a\":1}', 'succeeded', 3, 1, 3, 0, 'w1',
        NULL, NULL, 3, 3, 'committed', NULL, 0, 'artifacts/m1', 1, 1, 10, 11),
    ('lift-1', 'k2', 'lift', 1, 'd', 's', '{}', 'leased', 3, 0, 3, 5, 'w1', 'tok', 99,
        1, 4, 'lifting', NULL, 0, NULL, 2, 0, 12, 13),
    ('evaluate-1', 'k3', 'evaluate', 3, 'd', 's', '{}', 'failed', 0, 3, 3, 0, NULL, NULL,
        NULL, 0, 0, '', 'upstream failed', 1, NULL, 0, 0, 14, 15);
INSERT INTO job_dependencies (job_id, depends_on) VALUES
    ('lift-1', 'ingest-1'), ('evaluate-1', 'lift-1');
INSERT INTO run_jobs (run_id, job_id) VALUES
    ('run-1', 'ingest-1'), ('run-1', 'lift-1'), ('run-1', 'evaluate-1');
INSERT INTO trial_jobs (run_id, trial, scene, job_id) VALUES ('run-1', 'baseline', 's', 'evaluate-1');
INSERT INTO artifacts (cache_key, stage, dataset, scene, manifest_key, job_id, committed_at_ms)
    VALUES ('k1', 'ingest', 'd', 's', 'artifacts/m1', 'ingest-1', 11);
INSERT INTO results (job_id, scene, frame, query, metric, value) VALUES
    ('ingest-1', 's', NULL, NULL, 'num_gaussians', 20000.0),
    ('evaluate-1', 's', 'f', 'q', 'iou', 0.5);
INSERT INTO events (at_ms, kind, job_id, run_id, worker_id, message)
    VALUES (16, 'job_leased', 'lift-1', 'run-1', 'w1', 'x');
";

async fn jobs(pool: &SqlitePool) -> Vec<(i64, i64, JobRow)> {
    let rows: Vec<JobRow> = sqlx::query_as("SELECT * FROM jobs ORDER BY rowid")
        .fetch_all(pool)
        .await
        .unwrap();
    let extra: Vec<(i64, i64)> =
        sqlx::query_as("SELECT rowid, failed_upstream FROM jobs ORDER BY rowid")
            .fetch_all(pool)
            .await
            .unwrap();
    extra
        .into_iter()
        .zip(rows)
        .map(|((rowid, failed_upstream), row)| (rowid, failed_upstream, row))
        .collect()
}

/// Every other table, as text.
async fn other_tables(pool: &SqlitePool) -> Vec<String> {
    let mut out = Vec::new();
    for query in [
        "SELECT job_id || '>' || depends_on FROM job_dependencies ORDER BY 1",
        "SELECT run_id || '>' || job_id FROM run_jobs ORDER BY 1",
        "SELECT run_id || trial || scene || job_id FROM trial_jobs ORDER BY 1",
        "SELECT cache_key || manifest_key || job_id FROM artifacts ORDER BY 1",
        "SELECT job_id || metric || value FROM results ORDER BY id",
        "SELECT kind || job_id FROM events ORDER BY id",
        "SELECT id || state FROM runs ORDER BY 1",
    ] {
        let rows: Vec<String> = sqlx::query_scalar(query).fetch_all(pool).await.unwrap();
        out.push(rows.join(","));
    }
    out
}

const SYNTH_JOB: &str = "INSERT INTO jobs (id, cache_key, stage, depth, dataset, scene, \
    spec_json, state, max_attempts, created_at_ms, updated_at_ms) \
    VALUES ('synth-1', 'k9', 'synth', 0, 'd', 's', '{}', 'queued', 3, 20, 20)";

#[tokio::test]
async fn migration_0003_keeps_every_row_index_and_reference() {
    let folder = tempfile::tempdir().unwrap();
    let url = format!("sqlite://{}/old.db", folder.path().display());
    let pool = one_connection(&url).await;
    let migrator = sqlx::migrate!("../migrations/sqlite");
    migrator.run_to(2, &pool).await.unwrap();
    sqlx::raw_sql(OLD_ROWS).execute(&pool).await.unwrap();
    assert!(
        sqlx::query(SYNTH_JOB).execute(&pool).await.is_err(),
        "0001 refuses the synth stage"
    );
    let (jobs_before, others_before) = (jobs(&pool).await, other_tables(&pool).await);
    assert_eq!(jobs_before.len(), 3);
    let job_indexes = |pool: SqlitePool| async move {
        sqlx::query_scalar::<_, String>(
            "SELECT name FROM sqlite_master WHERE type = 'index' AND tbl_name = 'jobs' \
             AND name NOT LIKE 'sqlite_autoindex%' ORDER BY name",
        )
        .fetch_all(&pool)
        .await
        .unwrap()
    };
    let indexes_before = job_indexes(pool.clone()).await;
    assert_eq!(
        indexes_before,
        ["jobs_claim", "jobs_lease", "jobs_scene", "jobs_updated"]
    );

    migrator.run_to(3, &pool).await.unwrap();

    assert_eq!(jobs(&pool).await, jobs_before);
    assert_eq!(other_tables(&pool).await, others_before);
    assert_eq!(job_indexes(pool.clone()).await, indexes_before);
    let violations = sqlx::query("PRAGMA foreign_key_check")
        .fetch_all(&pool)
        .await
        .unwrap();
    assert!(
        violations.is_empty(),
        "{} foreign key violations",
        violations.len()
    );
    sqlx::query(SYNTH_JOB).execute(&pool).await.unwrap();
    assert!(
        sqlx::query("INSERT INTO job_dependencies (job_id, depends_on) VALUES ('synth-1', 'nope')")
            .execute(&pool)
            .await
            .is_err(),
        "foreign keys are enforced again"
    );
    assert!(
        sqlx::query(
            "INSERT INTO jobs (id, cache_key, stage, depth, dataset, scene, spec_json, state, \
             max_attempts, created_at_ms, updated_at_ms) \
             VALUES ('x', 'k8', 'train', 0, 'd', 's', '{}', 'queued', 3, 20, 20)"
        )
        .execute(&pool)
        .await
        .is_err(),
        "other stages are still refused"
    );
    let foreign_keys: i64 = sqlx::query_scalar("PRAGMA foreign_keys")
        .fetch_one(&pool)
        .await
        .unwrap();
    assert_eq!(foreign_keys, 1);
}

/// A database at 0003 with rows, one connection (the PRAGMAs checked are the migration's own).
async fn database_at_0003(folder: &std::path::Path) -> SqlitePool {
    let url = format!("sqlite://{}/old.db", folder.display());
    let pool = one_connection(&url).await;
    let migrator = sqlx::migrate!("../migrations/sqlite");
    migrator.run_to(2, &pool).await.unwrap();
    sqlx::raw_sql(OLD_ROWS).execute(&pool).await.unwrap();
    migrator.run_to(3, &pool).await.unwrap();
    sqlx::query(SYNTH_JOB).execute(&pool).await.unwrap();
    pool
}

#[tokio::test]
async fn migration_0004_keeps_every_row_and_leaves_the_stages_to_rust() {
    let folder = tempfile::tempdir().unwrap();
    let pool = database_at_0003(folder.path()).await;
    let (jobs_before, others_before) = (jobs(&pool).await, other_tables(&pool).await);
    assert_eq!(jobs_before.len(), 4);
    sqlx::migrate!("../migrations/sqlite")
        .run(&pool)
        .await
        .unwrap();
    assert_eq!(jobs(&pool).await, jobs_before);
    assert_eq!(other_tables(&pool).await, others_before);
    let indexes: Vec<String> = sqlx::query_scalar(
        "SELECT name FROM sqlite_master WHERE type = 'index' AND tbl_name = 'jobs' \
         AND name NOT LIKE 'sqlite_autoindex%' ORDER BY name",
    )
    .fetch_all(&pool)
    .await
    .unwrap();
    assert_eq!(
        indexes,
        ["jobs_claim", "jobs_lease", "jobs_scene", "jobs_updated"]
    );
    let violations = sqlx::query("PRAGMA foreign_key_check")
        .fetch_all(&pool)
        .await
        .unwrap();
    assert!(violations.is_empty());
    let foreign_keys: i64 = sqlx::query_scalar("PRAGMA foreign_keys")
        .fetch_one(&pool)
        .await
        .unwrap();
    assert_eq!(foreign_keys, 1);

    // SQL no longer names the stages; Rust does: a stage it does not know is stored (by an
    // older or newer coordinator, or by hand) but fails to decode instead of being misread.
    sqlx::query(
        "INSERT INTO jobs (id, cache_key, stage, depth, dataset, scene, spec_json, state, \
         max_attempts, created_at_ms, updated_at_ms) \
         VALUES ('x', 'k8', 'train', 0, 'd', 's', '{}', 'queued', 3, 20, 20)",
    )
    .execute(&pool)
    .await
    .unwrap();
    let error = super::jobs::get(&super::Pool::shared(pool.clone()), "x")
        .await
        .unwrap_err()
        .to_string();
    assert!(error.contains("train"), "{error}");
    // The job states keep their CHECK.
    assert!(
        sqlx::query("UPDATE jobs SET state = 'paused' WHERE id = 'ingest-1'")
            .execute(&pool)
            .await
            .is_err()
    );
}

#[tokio::test]
async fn migration_0005_drops_the_evaluate_seconds_rows_and_only_those() {
    let folder = tempfile::tempdir().unwrap();
    let pool = database_at_0003(folder.path()).await;
    let migrator = sqlx::migrate!("../migrations/sqlite");
    migrator.run_to(4, &pool).await.unwrap();
    sqlx::raw_sql(
        "INSERT INTO results (job_id, scene, frame, query, metric, value) VALUES \
         ('ingest-1', 's', NULL, NULL, 'miou', 0.5), \
         ('ingest-1', 's', NULL, NULL, 'evaluate_seconds', 12.5), \
         ('ingest-1', 's', 'frame_00001', 'mug', 'iou', 0.25)",
    )
    .execute(&pool)
    .await
    .unwrap();
    migrator.run(&pool).await.unwrap();
    let left: Vec<(String, f64)> = sqlx::query_as(
        "SELECT metric, value FROM results WHERE job_id = 'ingest-1' \
             AND metric IN ('miou', 'evaluate_seconds', 'iou') ORDER BY id",
    )
    .fetch_all(&pool)
    .await
    .unwrap();
    assert_eq!(left, [("miou".into(), 0.5), ("iou".into(), 0.25)]);
}
