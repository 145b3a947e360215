-- Trials: the validated, canonical trial (optimizer::trial::Trial as JSON, which re-reads
-- to the identical value) and a summary for listings. `source` is `upload` or `bundled`.
CREATE TABLE trials (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    name        TEXT    NOT NULL,
    source      TEXT    NOT NULL,
    created_at  INTEGER NOT NULL,          -- unix milliseconds
    summary     TEXT    NOT NULL,          -- JSON
    trial       TEXT    NOT NULL           -- JSON of the validated Trial
);
