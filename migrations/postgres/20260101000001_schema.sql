-- The PostgreSQL schema: the same tables and columns as the SQLite migrations (../), in
-- PostgreSQL's types. JSON documents are TEXT, not JSONB, so they come back byte for byte
-- as written (JSONB reorders keys and reformats numbers). Flags and times are BIGINT, as
-- SQLite's INTEGER, so both backends decode into the same i64 fields.
CREATE TABLE trials (
    id          BIGSERIAL PRIMARY KEY,
    name        TEXT   NOT NULL,
    source      TEXT   NOT NULL,
    created_at  BIGINT NOT NULL,          -- unix milliseconds
    summary     TEXT   NOT NULL,          -- JSON
    trial       TEXT   NOT NULL           -- JSON of the validated Trial
);

CREATE TABLE studies (
    id                BIGSERIAL PRIMARY KEY,
    config            TEXT   NOT NULL,     -- JSON of optimizer::study::StudyConfig
    state             TEXT   NOT NULL CHECK (state IN ('queued', 'running', 'completed', 'failed', 'cancelled')),
    cancel_requested  BIGINT NOT NULL DEFAULT 0,
    ga_runs_total     BIGINT NOT NULL,
    generations_total BIGINT NOT NULL,
    error             TEXT,
    created_at        BIGINT NOT NULL,
    updated_at        BIGINT NOT NULL,
    started_at        BIGINT,
    finished_at       BIGINT,
    result            TEXT                 -- JSON of optimizer::study::StudyResult
);

CREATE TABLE study_trials (
    study_id  BIGINT NOT NULL REFERENCES studies(id) ON DELETE CASCADE,
    position  BIGINT NOT NULL,
    trial_id  BIGINT NOT NULL REFERENCES trials(id) ON DELETE RESTRICT,
    PRIMARY KEY (study_id, position)
);
CREATE INDEX study_trials_by_trial ON study_trials(trial_id);

CREATE TABLE ga_runs (
    study_id      BIGINT NOT NULL REFERENCES studies(id) ON DELETE CASCADE,
    run_index     BIGINT NOT NULL,
    trial_index   BIGINT NOT NULL,
    filter        TEXT   NOT NULL,
    calibration   TEXT   NOT NULL,
    start_point   BIGINT NOT NULL,
    status        TEXT   NOT NULL CHECK (status IN ('pending', 'running', 'done')),
    generation    BIGINT,
    ga_state      TEXT,
    result        TEXT,
    attempts      BIGINT NOT NULL DEFAULT 0,
    resumed_from  BIGINT,
    updated_at    BIGINT NOT NULL,
    PRIMARY KEY (study_id, run_index)
);

CREATE TABLE jobs (
    study_id          BIGINT PRIMARY KEY REFERENCES studies(id) ON DELETE CASCADE,
    enqueued_at       BIGINT NOT NULL,
    lease_owner       TEXT,
    lease_expires_at  BIGINT NOT NULL DEFAULT 0,
    heartbeat_at      BIGINT,
    claims            BIGINT NOT NULL DEFAULT 0,
    retries           BIGINT NOT NULL DEFAULT 0
);
CREATE INDEX jobs_by_expiry ON jobs(lease_expires_at);

CREATE TABLE parameter_sets (
    study_id           BIGINT NOT NULL REFERENCES studies(id) ON DELETE CASCADE,
    run_index          BIGINT NOT NULL,
    trial_id           BIGINT NOT NULL,
    trial_name         TEXT   NOT NULL,
    filter             TEXT   NOT NULL,
    calibration        TEXT   NOT NULL,
    start_point        BIGINT NOT NULL,
    training_rmse_deg  DOUBLE PRECISION NOT NULL,
    segments           TEXT   NOT NULL,    -- JSON list of the trial's segment names, in order
    parameter_set      TEXT   NOT NULL,    -- JSON of optimizer::study::ParameterSet
    PRIMARY KEY (study_id, run_index)
);
CREATE INDEX parameter_sets_by_method ON parameter_sets(filter, calibration);
CREATE INDEX parameter_sets_by_trial ON parameter_sets(trial_id);

CREATE TABLE meta (
    key    TEXT PRIMARY KEY,
    value  TEXT NOT NULL
);
