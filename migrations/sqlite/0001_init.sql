-- The coordinator's state (DESIGN.md §Coordinator). Times are Unix milliseconds; states are
-- text; every state change is one guarded UPDATE in coordinator/src/db/.

CREATE TABLE workers (
    id               TEXT PRIMARY KEY,
    name             TEXT NOT NULL,
    threads          INTEGER NOT NULL,
    stages_json      TEXT NOT NULL,
    registered_at_ms INTEGER NOT NULL,
    last_seen_at_ms  INTEGER NOT NULL
);

CREATE TABLE datasets (
    name             TEXT PRIMARY KEY,
    registered_at_ms INTEGER NOT NULL
);

CREATE TABLE scenes (
    dataset TEXT NOT NULL REFERENCES datasets(name),
    name    TEXT NOT NULL,
    PRIMARY KEY (dataset, name)
);

-- A run's id is derived from the hash of its normalized request: the same request twice is
-- the same run.
CREATE TABLE runs (
    id            TEXT PRIMARY KEY,
    request_hash  TEXT NOT NULL UNIQUE,
    dataset       TEXT NOT NULL REFERENCES datasets(name),
    request_json  TEXT NOT NULL,
    state         TEXT NOT NULL CHECK (state IN ('active', 'cancelled')),
    priority      INTEGER NOT NULL DEFAULT 0,
    created_at_ms INTEGER NOT NULL
);

CREATE TABLE trials (
    run_id      TEXT NOT NULL REFERENCES runs(id),
    name        TEXT NOT NULL,
    baseline    INTEGER NOT NULL,
    params_json TEXT,
    gamma       REAL,
    lambda_cos  REAL,
    variant     TEXT,
    PRIMARY KEY (run_id, name)
);

-- One job per cache key: two runs that need the same artifact share its job.
CREATE TABLE jobs (
    id                  TEXT PRIMARY KEY,
    cache_key           TEXT NOT NULL UNIQUE,
    stage               TEXT NOT NULL CHECK (stage IN ('ingest', 'lift', 'regularize', 'evaluate')),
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
CREATE INDEX jobs_claim ON jobs (state, priority DESC, depth DESC, created_at_ms);
CREATE INDEX jobs_lease ON jobs (state, lease_expires_at_ms);

CREATE TABLE job_dependencies (
    job_id     TEXT NOT NULL REFERENCES jobs(id),
    depends_on TEXT NOT NULL REFERENCES jobs(id),
    PRIMARY KEY (job_id, depends_on)
);
CREATE INDEX job_dependencies_upstream ON job_dependencies (depends_on);

-- Which jobs a run needs (shared jobs appear under several runs).
CREATE TABLE run_jobs (
    run_id TEXT NOT NULL REFERENCES runs(id),
    job_id TEXT NOT NULL REFERENCES jobs(id),
    PRIMARY KEY (run_id, job_id)
);
CREATE INDEX run_jobs_job ON run_jobs (job_id);

-- The evaluate job that scores a trial on a scene.
CREATE TABLE trial_jobs (
    run_id TEXT NOT NULL,
    trial  TEXT NOT NULL,
    scene  TEXT NOT NULL,
    job_id TEXT NOT NULL REFERENCES jobs(id),
    PRIMARY KEY (run_id, trial, scene),
    FOREIGN KEY (run_id, trial) REFERENCES trials(run_id, name)
);
CREATE INDEX trial_jobs_job ON trial_jobs (job_id);

-- Committed artifacts, recorded when their job completes: the cache.
CREATE TABLE artifacts (
    cache_key       TEXT PRIMARY KEY,
    stage           TEXT NOT NULL,
    dataset         TEXT NOT NULL,
    scene           TEXT NOT NULL,
    manifest_key    TEXT NOT NULL,
    job_id          TEXT NOT NULL,
    committed_at_ms INTEGER NOT NULL
);

CREATE TABLE results (
    id     INTEGER PRIMARY KEY,
    job_id TEXT NOT NULL REFERENCES jobs(id),
    scene  TEXT NOT NULL,
    frame  TEXT,
    query  TEXT,
    metric TEXT NOT NULL,
    value  REAL NOT NULL
);
CREATE INDEX results_job ON results (job_id);

CREATE TABLE events (
    id        INTEGER PRIMARY KEY,
    at_ms     INTEGER NOT NULL,
    kind      TEXT NOT NULL,
    job_id    TEXT,
    run_id    TEXT,
    worker_id TEXT,
    message   TEXT NOT NULL DEFAULT ''
);
CREATE INDEX events_job ON events (job_id);
