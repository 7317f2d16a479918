-- Several worker processes on one database (issue 17).

-- The worker process that holds a running job's or a preparing scan's lease. Every write of
-- a task's outcome checks it, so a worker whose lease expired (paused, partitioned) and was
-- taken over cannot overwrite the new holder's result.
ALTER TABLE jobs ADD COLUMN claimed_by TEXT;
ALTER TABLE scans ADD COLUMN claimed_by TEXT;

-- Live worker processes: each renews its row every few seconds; /readyz on an API replica
-- counts the rows seen recently.
CREATE TABLE workers (
    id         TEXT PRIMARY KEY,          -- host, pid and a random suffix
    host       TEXT NOT NULL,
    slots      INTEGER NOT NULL,          -- jobs it runs at once
    running    INTEGER NOT NULL DEFAULT 0,
    started_at INTEGER NOT NULL,
    seen_at    INTEGER NOT NULL
);
