-- A study's name and notes: free text a user sets at submission and may edit later
-- (PATCH /api/studies/{id}); neither takes part in the computation.
ALTER TABLE studies ADD COLUMN name TEXT;
ALTER TABLE studies ADD COLUMN notes TEXT;
