-- A job's prompts after its first (the first stays in jobs.prompt / jobs.prompt_view):
-- a user who corrects a result view sends it as one more annotated view.
CREATE TABLE job_prompts (
    job_id TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
    ord    INTEGER NOT NULL,
    view   INTEGER NOT NULL,
    png    BLOB NOT NULL,
    PRIMARY KEY (job_id, ord)
);

-- A scan's preparation progress (as jobs have theirs) and the file name it was uploaded as.
ALTER TABLE scans ADD COLUMN stage TEXT;
ALTER TABLE scans ADD COLUMN progress REAL NOT NULL DEFAULT 0;
ALTER TABLE scans ADD COLUMN name TEXT;
