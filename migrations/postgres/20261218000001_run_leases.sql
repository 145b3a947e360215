-- Claims per GA run (issue 15.2): each run of a queued or running study is a unit of work
-- with its own lease, heartbeat and fencing token (`claims`, one higher at every claim),
-- kept apart from the GA data in `ga_runs` so that claiming writes nothing there. The
-- study's row in `jobs` is now its queue entry and the claim of its final assembly.
CREATE TABLE run_leases (
    study_id          BIGINT NOT NULL,
    run_index         BIGINT NOT NULL,
    lease_owner       TEXT,
    lease_expires_at  BIGINT NOT NULL DEFAULT 0,
    heartbeat_at      BIGINT,
    claims            BIGINT NOT NULL DEFAULT 0,
    PRIMARY KEY (study_id, run_index),
    FOREIGN KEY (study_id, run_index) REFERENCES ga_runs(study_id, run_index) ON DELETE CASCADE
);
CREATE INDEX run_leases_by_owner ON run_leases(lease_owner);
INSERT INTO run_leases (study_id, run_index) SELECT study_id, run_index FROM ga_runs;
-- A study claimed as a whole by an earlier version is given back: its runs are claimed one by one.
UPDATE jobs SET lease_owner = NULL, lease_expires_at = 0;
