-- The queue: one row per study that still has work. A worker owns a job while its lease
-- has not expired and renews it by heartbeat; an expired lease may be claimed by anyone.
CREATE TABLE jobs (
    study_id          INTEGER PRIMARY KEY REFERENCES studies(id) ON DELETE CASCADE,
    enqueued_at       INTEGER NOT NULL,
    lease_owner       TEXT,
    lease_expires_at  INTEGER NOT NULL DEFAULT 0,
    heartbeat_at      INTEGER,
    claims            INTEGER NOT NULL DEFAULT 0
);
CREATE INDEX jobs_by_expiry ON jobs(lease_expires_at);
