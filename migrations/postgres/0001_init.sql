-- causalnav store, PostgreSQL flavour. Times are ms since the Unix epoch; vectors are little-endian
-- blobs (src/store/chunk.rs); JSON is TEXT.
CREATE TABLE datasets (
    id              TEXT PRIMARY KEY,
    name            TEXT NOT NULL,
    schema          TEXT NOT NULL,
    created_ms      BIGINT NOT NULL,
    row_count       BIGINT NOT NULL DEFAULT 0,
    action_counts   BYTEA NOT NULL,
    propensity_rows BIGINT NOT NULL DEFAULT 0,
    reward_rows     BIGINT NOT NULL DEFAULT 0,
    bounds          BYTEA NOT NULL,
    size_bytes      BIGINT NOT NULL DEFAULT 0
);

CREATE TABLE transition_chunks (
    id          BIGSERIAL PRIMARY KEY,
    dataset_id  TEXT NOT NULL REFERENCES datasets(id) ON DELETE CASCADE,
    first_row   BIGINT NOT NULL,
    n_rows      BIGINT NOT NULL,
    episodes    BYTEA NOT NULL,
    episode_idx BYTEA NOT NULL,
    t           BYTEA NOT NULL,
    state       BYTEA NOT NULL,
    feature     BYTEA NOT NULL,
    action      BYTEA NOT NULL,
    next_state  BYTEA NOT NULL,
    propensity  BYTEA,
    reward      BYTEA,
    UNIQUE (dataset_id, first_row)
);

CREATE TABLE idempotency_keys (
    dataset_id TEXT NOT NULL REFERENCES datasets(id) ON DELETE CASCADE,
    key        TEXT NOT NULL,
    response   TEXT NOT NULL,
    created_ms BIGINT NOT NULL,
    PRIMARY KEY (dataset_id, key)
);

CREATE TABLE jobs (
    id               TEXT PRIMARY KEY,
    kind             TEXT NOT NULL,
    dataset_id       TEXT NOT NULL,
    spec             TEXT NOT NULL,
    status           TEXT NOT NULL,
    progress         DOUBLE PRECISION NOT NULL DEFAULT 0,
    stage            TEXT NOT NULL DEFAULT 'queued',
    created_ms       BIGINT NOT NULL,
    started_ms       BIGINT,
    finished_ms      BIGINT,
    updated_ms       BIGINT NOT NULL,
    error            TEXT,
    result           TEXT,
    artifact         TEXT,
    lease_owner      TEXT,
    lease_expires_ms BIGINT,
    cancel_requested BOOLEAN NOT NULL DEFAULT FALSE,
    attempts         BIGINT NOT NULL DEFAULT 0
);
CREATE INDEX jobs_claim ON jobs (status, created_ms);

CREATE TABLE moment_fields (
    id         TEXT PRIMARY KEY,
    dataset_id TEXT NOT NULL,
    job_id     TEXT,
    points     BYTEA NOT NULL,
    settings   TEXT NOT NULL,
    field      BYTEA NOT NULL,
    created_ms BIGINT NOT NULL
);

CREATE TABLE policy_versions (
    name       TEXT NOT NULL,
    version    BIGINT NOT NULL,
    blob       BYTEA NOT NULL,
    settings   TEXT NOT NULL,
    dataset_id TEXT NOT NULL,
    job_id     TEXT,
    created_ms BIGINT NOT NULL,
    PRIMARY KEY (name, version)
);

CREATE TABLE policy_names (
    name            TEXT PRIMARY KEY,
    current_version BIGINT NOT NULL,
    updated_ms      BIGINT NOT NULL
);
