-- The evaluate stage's wall time was stored as a result row (`evaluate_seconds`), so it entered
-- the result means, the sweep grid and the exports as if it were a figure of the method. It is
-- a job's runtime, and the coordinator has that of every job (its lease and completion
-- events; `/api/runs/{id}/jobs.csv`). The old rows go.
DELETE FROM results WHERE metric = 'evaluate_seconds';
