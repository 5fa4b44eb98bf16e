-- causalnav store, SQLite flavour. Times are ms since the Unix epoch; vectors are little-endian
-- blobs (src/store/chunk.rs); JSON is TEXT.
CREATE TABLE datasets (
    id              TEXT PRIMARY KEY,
    name            TEXT NOT NULL,
    schema          TEXT NOT NULL,
    created_ms      INTEGER NOT NULL,
    row_count       INTEGER NOT NULL DEFAULT 0,
    action_counts   BLOB NOT NULL,
    propensity_rows INTEGER NOT NULL DEFAULT 0,
    reward_rows     INTEGER NOT NULL DEFAULT 0,
    bounds          BLOB NOT NULL,
    size_bytes      INTEGER NOT NULL DEFAULT 0
);

CREATE TABLE transition_chunks (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    dataset_id  TEXT NOT NULL REFERENCES datasets(id) ON DELETE CASCADE,
    first_row   INTEGER NOT NULL,
    n_rows      INTEGER NOT NULL,
    episodes    BLOB NOT NULL,
    episode_idx BLOB NOT NULL,
    t           BLOB NOT NULL,
    state       BLOB NOT NULL,
    feature     BLOB NOT NULL,
    action      BLOB NOT NULL,
    next_state  BLOB NOT NULL,
    propensity  BLOB,
    reward      BLOB,
    UNIQUE (dataset_id, first_row)
);

CREATE TABLE idempotency_keys (
    dataset_id TEXT NOT NULL REFERENCES datasets(id) ON DELETE CASCADE,
    key        TEXT NOT NULL,
    response   TEXT NOT NULL,
    created_ms INTEGER NOT NULL,
    PRIMARY KEY (dataset_id, key)
);

CREATE TABLE jobs (
    id               TEXT PRIMARY KEY,
    kind             TEXT NOT NULL,
    dataset_id       TEXT NOT NULL,
    spec             TEXT NOT NULL,
    status           TEXT NOT NULL,
    progress         REAL NOT NULL DEFAULT 0,
    stage            TEXT NOT NULL DEFAULT 'queued',
    created_ms       INTEGER NOT NULL,
    started_ms       INTEGER,
    finished_ms      INTEGER,
    updated_ms       INTEGER NOT NULL,
    error            TEXT,
    result           TEXT,
    artifact         TEXT,
    lease_owner      TEXT,
    lease_expires_ms INTEGER,
    cancel_requested BOOLEAN NOT NULL DEFAULT 0,
    attempts         INTEGER NOT NULL DEFAULT 0
);
CREATE INDEX jobs_claim ON jobs (status, created_ms);

CREATE TABLE moment_fields (
    id         TEXT PRIMARY KEY,
    dataset_id TEXT NOT NULL,
    job_id     TEXT,
    points     BLOB NOT NULL,
    settings   TEXT NOT NULL,
    field      BLOB NOT NULL,
    created_ms INTEGER NOT NULL
);

CREATE TABLE policy_versions (
    name       TEXT NOT NULL,
    version    INTEGER NOT NULL,
    blob       BLOB NOT NULL,
    settings   TEXT NOT NULL,
    dataset_id TEXT NOT NULL,
    job_id     TEXT,
    created_ms INTEGER NOT NULL,
    PRIMARY KEY (name, version)
);

CREATE TABLE policy_names (
    name            TEXT PRIMARY KEY,
    current_version INTEGER NOT NULL,
    updated_ms      INTEGER NOT NULL
);
