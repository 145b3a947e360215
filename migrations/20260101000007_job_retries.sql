-- Retries of a job after a storage failure (a full disk, an I/O error): the worker gives
-- the job back with a delay (`lease_expires_at` in the future, no owner) and counts it
-- here; past a bound the study fails.
ALTER TABLE jobs ADD COLUMN retries INTEGER NOT NULL DEFAULT 0;
