-- Tuned parameter sets of completed studies, one row per GA run, for cross-study queries.
CREATE TABLE parameter_sets (
    study_id           INTEGER NOT NULL REFERENCES studies(id) ON DELETE CASCADE,
    run_index          INTEGER NOT NULL,
    trial_id           INTEGER NOT NULL,
    trial_name         TEXT    NOT NULL,
    filter             TEXT    NOT NULL,
    calibration        TEXT    NOT NULL,
    start_point        INTEGER NOT NULL,
    training_rmse_deg  REAL    NOT NULL,
    segments           TEXT    NOT NULL,    -- JSON list of the trial's segment names, in order
    parameter_set      TEXT    NOT NULL,    -- JSON of optimizer::study::ParameterSet
    PRIMARY KEY (study_id, run_index)
);
CREATE INDEX parameter_sets_by_method ON parameter_sets(filter, calibration);
CREATE INDEX parameter_sets_by_trial ON parameter_sets(trial_id);
