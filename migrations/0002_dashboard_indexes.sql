-- The dashboard and the report read the scene-level figures of a run (rows without frame and
-- query) and the lease/completion events of its jobs; these indexes keep those reads fast with
-- 100k result rows and 10k jobs.
CREATE INDEX results_scene_level ON results (job_id) WHERE frame IS NULL AND query IS NULL;
CREATE INDEX events_job_kind ON events (job_id, kind, at_ms);
