-- The dashboard and the report read the scene-level figures of a run (rows without frame and
-- query), the lease and completion events of its jobs, and the most recently changed jobs;
-- these indexes keep those reads fast with 10k jobs and 100k result rows.
CREATE INDEX results_scene_level ON results (job_id) WHERE frame IS NULL AND query IS NULL;
CREATE INDEX events_job_kind ON events (job_id, kind, at_ms);
CREATE INDEX jobs_updated ON jobs (updated_at_ms);
CREATE INDEX jobs_scene ON jobs (scene, updated_at_ms);
