-- One row per GA run of a study (Study::ga_runs order). `ga_state` is the GaState saved
-- after the latest generation; `result` the GaRunResult once done. A done run is never
-- recomputed; a pending or running one resumes from `ga_state`.
CREATE TABLE ga_runs (
    study_id      INTEGER NOT NULL REFERENCES studies(id) ON DELETE CASCADE,
    run_index     INTEGER NOT NULL,
    trial_index   INTEGER NOT NULL,
    filter        TEXT    NOT NULL,
    calibration   TEXT    NOT NULL,
    start_point   INTEGER NOT NULL,
    status        TEXT    NOT NULL CHECK (status IN ('pending', 'running', 'done')),
    generation    INTEGER,                  -- generation of ga_state (0 = initial population)
    ga_state      TEXT,
    result        TEXT,
    attempts      INTEGER NOT NULL DEFAULT 0,
    resumed_from  INTEGER,                  -- generation the latest attempt resumed from
    updated_at    INTEGER NOT NULL,
    PRIMARY KEY (study_id, run_index)
);
