-- Facts about the database itself (e.g. that the bundled trial was loaded once).
CREATE TABLE meta (
    key    TEXT PRIMARY KEY,
    value  TEXT NOT NULL
);
