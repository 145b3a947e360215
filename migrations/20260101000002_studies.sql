-- Studies: configuration, state, totals; the whole StudyResult once completed. Progress
-- (runs and generations done) is read from ga_runs, so a per-generation save touches one row.
CREATE TABLE studies (
    id                INTEGER PRIMARY KEY AUTOINCREMENT,
    config            TEXT    NOT NULL,     -- JSON of optimizer::study::StudyConfig
    state             TEXT    NOT NULL CHECK (state IN ('queued', 'running', 'completed', 'failed', 'cancelled')),
    cancel_requested  INTEGER NOT NULL DEFAULT 0,
    ga_runs_total     INTEGER NOT NULL,
    generations_total INTEGER NOT NULL,
    error             TEXT,
    created_at        INTEGER NOT NULL,
    updated_at        INTEGER NOT NULL,
    started_at        INTEGER,
    finished_at       INTEGER,
    result            TEXT                  -- JSON of optimizer::study::StudyResult
);

-- The trials of a study, in order. A trial a study uses cannot be deleted (RESTRICT).
CREATE TABLE study_trials (
    study_id  INTEGER NOT NULL REFERENCES studies(id) ON DELETE CASCADE,
    position  INTEGER NOT NULL,
    trial_id  INTEGER NOT NULL REFERENCES trials(id) ON DELETE RESTRICT,
    PRIMARY KEY (study_id, position)
);
CREATE INDEX study_trials_by_trial ON study_trials(trial_id);
