-- bridgeseg service schema on PostgreSQL: the SQLite schema of migrations/0001-0005 in one
-- step. Integers are BIGINT and reals DOUBLE PRECISION, so that rows decode to the same Rust
-- types on both backends; BLOB is BYTEA. Large artefacts live in the storage (files or an
-- S3 bucket); rows reference them.

CREATE TABLE api_keys (
    id         TEXT PRIMARY KEY,
    hash       TEXT NOT NULL UNIQUE,
    created_at BIGINT NOT NULL
);

CREATE TABLE scans (
    id            TEXT PRIMARY KEY,
    owner         TEXT NOT NULL,
    status        TEXT NOT NULL CHECK (status IN ('preparing', 'ready', 'failed')),
    format        TEXT,
    file          TEXT NOT NULL,
    name          TEXT,
    bytes         BIGINT NOT NULL,
    sha256        TEXT NOT NULL,
    points        BIGINT,
    info          TEXT,
    views         TEXT,
    views_bytes   BIGINT NOT NULL DEFAULT 0,
    error         TEXT,
    stage         TEXT,
    progress      DOUBLE PRECISION NOT NULL DEFAULT 0,
    attempts      BIGINT NOT NULL DEFAULT 0,
    crashes       BIGINT NOT NULL DEFAULT 0,
    interruptions BIGINT NOT NULL DEFAULT 0,
    lease_until   BIGINT,
    claimed_at    BIGINT,
    claimed_by    TEXT,
    not_before    BIGINT,
    created_at    BIGINT NOT NULL,
    updated_at    BIGINT NOT NULL
);
CREATE INDEX scans_owner ON scans(owner, created_at);
CREATE INDEX scans_status ON scans(status);
CREATE INDEX scans_owner_claimed ON scans(owner, claimed_at);

CREATE TABLE jobs (
    id               TEXT PRIMARY KEY,
    owner            TEXT NOT NULL,
    scan_id          TEXT NOT NULL REFERENCES scans(id) ON DELETE CASCADE,
    idempotency_key  TEXT,
    request_sha256   TEXT,
    status           TEXT NOT NULL CHECK (status IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    stage            TEXT,
    progress         DOUBLE PRECISION NOT NULL DEFAULT 0,
    params           TEXT NOT NULL,
    classes          TEXT,
    prompt           BYTEA NOT NULL,
    prompt_view      BIGINT NOT NULL DEFAULT 0,
    error            TEXT,
    summary          TEXT,
    timings          TEXT,
    attempts         BIGINT NOT NULL DEFAULT 0,
    crashes          BIGINT NOT NULL DEFAULT 0,
    interruptions    BIGINT NOT NULL DEFAULT 0,
    lease_until      BIGINT,
    claimed_at       BIGINT,
    claimed_by       TEXT,
    not_before       BIGINT,
    cancel_requested BIGINT NOT NULL DEFAULT 0,
    created_at       BIGINT NOT NULL,
    started_at       BIGINT,
    finished_at      BIGINT,
    updated_at       BIGINT NOT NULL
);
CREATE UNIQUE INDEX jobs_idempotency ON jobs(owner, idempotency_key) WHERE idempotency_key IS NOT NULL;
CREATE INDEX jobs_status ON jobs(status, created_at);
CREATE INDEX jobs_scan ON jobs(scan_id);
CREATE INDEX jobs_owner_claimed ON jobs(owner, claimed_at);

CREATE TABLE job_prompts (
    job_id TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
    ord    BIGINT NOT NULL,
    view   BIGINT NOT NULL,
    png    BYTEA NOT NULL,
    PRIMARY KEY (job_id, ord)
);

CREATE TABLE masks (
    job_id TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
    view   BIGINT NOT NULL,
    png    BYTEA NOT NULL,
    PRIMARY KEY (job_id, view)
);

CREATE TABLE results (
    job_id    TEXT PRIMARY KEY REFERENCES jobs(id) ON DELETE CASCADE,
    points    BIGINT NOT NULL,
    labels    BYTEA NOT NULL,
    files     TEXT NOT NULL,
    inventory TEXT NOT NULL,
    bytes     BIGINT NOT NULL DEFAULT 0
);

CREATE TABLE workers (
    id         TEXT PRIMARY KEY,
    host       TEXT NOT NULL,
    slots      BIGINT NOT NULL,
    running    BIGINT NOT NULL DEFAULT 0,
    started_at BIGINT NOT NULL,
    seen_at    BIGINT NOT NULL
);
