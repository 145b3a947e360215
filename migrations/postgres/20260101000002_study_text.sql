-- A study's name and notes (as the SQLite migration 20260101000008_study_text.sql).
ALTER TABLE studies ADD COLUMN name TEXT;
ALTER TABLE studies ADD COLUMN notes TEXT;
