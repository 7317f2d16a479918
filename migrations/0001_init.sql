-- bridgeseg service schema. Large artefacts (uploaded scans, result clouds, rendered views)
-- are files under the data directory; rows reference them with their SHA-256.

CREATE TABLE api_keys (
    id         TEXT PRIMARY KEY,          -- short public id, the owner of scans and jobs
    hash       TEXT NOT NULL UNIQUE,      -- hex SHA-256 of the key; keys are never stored
    created_at INTEGER NOT NULL
);

CREATE TABLE scans (
    id          TEXT PRIMARY KEY,         -- UUID
    owner       TEXT NOT NULL,            -- api_keys.id, '' without keys
    status      TEXT NOT NULL CHECK (status IN ('preparing', 'ready', 'failed')),
    format      TEXT,                     -- format hint from Content-Type or ?format=
    file        TEXT NOT NULL,            -- path relative to the data directory
    bytes       INTEGER NOT NULL,
    sha256      TEXT NOT NULL,
    points      INTEGER,
    info        TEXT,                     -- JSON: bounds, properties
    views       TEXT,                     -- JSON of `bridgeseg views`
    error       TEXT,                     -- JSON {code, message} when failed
    attempts    INTEGER NOT NULL DEFAULT 0,
    lease_until INTEGER,                  -- unix ms; a worker holds the scan until then
    created_at  INTEGER NOT NULL,
    updated_at  INTEGER NOT NULL
);
CREATE INDEX scans_owner ON scans(owner, created_at);
CREATE INDEX scans_status ON scans(status);

CREATE TABLE jobs (
    id               TEXT PRIMARY KEY,
    owner            TEXT NOT NULL,
    scan_id          TEXT NOT NULL REFERENCES scans(id) ON DELETE CASCADE,
    idempotency_key  TEXT,
    status           TEXT NOT NULL CHECK (status IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    stage            TEXT,
    progress         REAL NOT NULL DEFAULT 0,
    params           TEXT NOT NULL,       -- JSON Params
    classes          TEXT,                -- JSON array of allowed ids, or NULL
    prompt           BLOB NOT NULL,       -- the view-0 mask as uploaded (PNG)
    error            TEXT,                -- JSON {code, message}
    summary          TEXT,                -- JSON summary of the run
    timings          TEXT,                -- JSON per-stage seconds
    attempts         INTEGER NOT NULL DEFAULT 0,
    lease_until      INTEGER,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    created_at       INTEGER NOT NULL,
    started_at       INTEGER,
    finished_at      INTEGER,
    updated_at       INTEGER NOT NULL
);
CREATE UNIQUE INDEX jobs_idempotency ON jobs(owner, idempotency_key) WHERE idempotency_key IS NOT NULL;
CREATE INDEX jobs_status ON jobs(status, created_at);
CREATE INDEX jobs_scan ON jobs(scan_id);

CREATE TABLE masks (
    job_id TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
    view   INTEGER NOT NULL,
    png    BLOB NOT NULL,                 -- class-id mask, 8-bit gray
    PRIMARY KEY (job_id, view)
);

CREATE TABLE results (
    job_id    TEXT PRIMARY KEY REFERENCES jobs(id) ON DELETE CASCADE,
    points    INTEGER NOT NULL,
    labels    BLOB NOT NULL,              -- one byte per point, input order, deflate
    files     TEXT NOT NULL,              -- JSON {ply|las|laz: {path, bytes, sha256}}
    inventory TEXT NOT NULL               -- JSON component inventory
);
