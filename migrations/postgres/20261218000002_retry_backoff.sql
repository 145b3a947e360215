-- A storage failure's backoff is the study's, not the unit's: when one of a study's units
-- is given back after a storage failure, none of its units is claimed before `retry_at`,
-- and the other units the same failure hits meanwhile join that backoff instead of each
-- counting a retry (which let one outage exhaust the study's retries at once).
ALTER TABLE jobs ADD COLUMN retry_at BIGINT NOT NULL DEFAULT 0;
