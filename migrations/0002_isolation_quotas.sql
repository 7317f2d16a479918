-- Task isolation, fair scheduling and quotas (issue 13).

-- A job's or scan's task runs in its own process; a crash of that process is counted here,
-- apart from the attempts that a stopped server interrupted.
ALTER TABLE jobs ADD COLUMN crashes INTEGER NOT NULL DEFAULT 0;
ALTER TABLE scans ADD COLUMN crashes INTEGER NOT NULL DEFAULT 0;
-- Attempts that a stopped server interrupted (kill -9, power loss): not the job's fault, so
-- they are given back and counted here instead.
ALTER TABLE jobs ADD COLUMN interruptions INTEGER NOT NULL DEFAULT 0;
ALTER TABLE scans ADD COLUMN interruptions INTEGER NOT NULL DEFAULT 0;
-- unix ms before which the row is not claimed (a retry after a full disk).
ALTER TABLE jobs ADD COLUMN not_before INTEGER;
ALTER TABLE scans ADD COLUMN not_before INTEGER;
-- unix ms of the last claim of a scan or job (round-robin between tenants).
ALTER TABLE scans ADD COLUMN claimed_at INTEGER;
ALTER TABLE jobs ADD COLUMN claimed_at INTEGER;
-- Bytes of the rendered views of a ready scan (per-tenant storage quota).
ALTER TABLE scans ADD COLUMN views_bytes INTEGER NOT NULL DEFAULT 0;
-- Bytes of a job's result files (per-tenant storage quota).
ALTER TABLE results ADD COLUMN bytes INTEGER NOT NULL DEFAULT 0;
-- SHA-256 of the request that created the job (scan, prompt, params, classes): an
-- Idempotency-Key reused with another request is refused.
ALTER TABLE jobs ADD COLUMN request_sha256 TEXT;

CREATE INDEX jobs_owner_claimed ON jobs(owner, claimed_at);
CREATE INDEX scans_owner_claimed ON scans(owner, claimed_at);
