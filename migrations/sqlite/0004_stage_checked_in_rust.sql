-- no-transaction
-- The set of stages is checked in Rust (`nrgs_schemas::Stage`, decoded as a typed column), not
-- by a CHECK on jobs.stage: a new stage needs no table rebuild. This is the last rebuild for
-- it, by the same procedure as 0003 (https://www.sqlite.org/lang_altertable.html#otheralter):
-- foreign keys off (a no-op inside a transaction, hence `no-transaction` and the explicit
-- BEGIN/COMMIT), create the new table, copy every row, drop the old one, rename, recreate its
-- indexes, check the foreign keys, commit, foreign keys back on. The job states keep their
-- CHECK: the lifecycle is the coordinator's own and fixed.
PRAGMA foreign_keys = OFF;
BEGIN;
CREATE TABLE jobs_new (
    id                  TEXT PRIMARY KEY,
    cache_key           TEXT NOT NULL UNIQUE,
    stage               TEXT NOT NULL,
    depth               INTEGER NOT NULL,
    dataset             TEXT NOT NULL,
    scene               TEXT NOT NULL,
    spec_json           TEXT NOT NULL,
    state               TEXT NOT NULL CHECK (state IN ('blocked', 'queued', 'leased', 'succeeded', 'failed', 'cancelled')),
    priority            INTEGER NOT NULL DEFAULT 0,
    attempt             INTEGER NOT NULL DEFAULT 0,
    max_attempts        INTEGER NOT NULL,
    not_before_ms       INTEGER NOT NULL DEFAULT 0,
    worker_id           TEXT,
    lease_token         TEXT,
    lease_expires_at_ms INTEGER,
    progress_done       INTEGER NOT NULL DEFAULT 0,
    progress_total      INTEGER NOT NULL DEFAULT 0,
    progress_message    TEXT NOT NULL DEFAULT '',
    error               TEXT,
    failed_upstream     INTEGER NOT NULL DEFAULT 0,
    manifest_key        TEXT,
    num_leases          INTEGER NOT NULL DEFAULT 0,
    num_completions     INTEGER NOT NULL DEFAULT 0,
    created_at_ms       INTEGER NOT NULL,
    updated_at_ms       INTEGER NOT NULL
);
INSERT INTO jobs_new (rowid, id, cache_key, stage, depth, dataset, scene, spec_json, state,
    priority, attempt, max_attempts, not_before_ms, worker_id, lease_token, lease_expires_at_ms,
    progress_done, progress_total, progress_message, error, failed_upstream, manifest_key,
    num_leases, num_completions, created_at_ms, updated_at_ms)
SELECT rowid, id, cache_key, stage, depth, dataset, scene, spec_json, state,
    priority, attempt, max_attempts, not_before_ms, worker_id, lease_token, lease_expires_at_ms,
    progress_done, progress_total, progress_message, error, failed_upstream, manifest_key,
    num_leases, num_completions, created_at_ms, updated_at_ms
FROM jobs;
DROP TABLE jobs;
ALTER TABLE jobs_new RENAME TO jobs;
CREATE INDEX jobs_claim ON jobs (state, priority DESC, depth DESC, created_at_ms);
CREATE INDEX jobs_lease ON jobs (state, lease_expires_at_ms);
CREATE INDEX jobs_updated ON jobs (updated_at_ms);
CREATE INDEX jobs_scene ON jobs (scene, updated_at_ms);
PRAGMA foreign_key_check;
COMMIT;
PRAGMA foreign_keys = ON;
