-- When a worker deregistered (it exits: --exit-when-idle, --max-jobs, or a shutdown signal);
-- NULL while it is registered. A worker that has left leases nothing more.
ALTER TABLE workers ADD COLUMN left_at_ms INTEGER;
