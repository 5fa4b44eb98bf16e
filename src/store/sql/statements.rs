//! The SQL both engines run unchanged. SQLite takes PostgreSQL's `$n` placeholders (sqlx binds
//! them by number), so one text serves both; the few statements that lock differently are each
//! engine's `Dialect` constants.

/// Columns of a `jobs` row, as `SqlStore::read_job` reads them.
macro_rules! job_cols {
    () => {
        "id, kind, dataset_id, spec, status, progress, stage, created_ms, started_ms, \
         finished_ms, updated_ms, error, result, artifact, lease_owner, lease_expires_ms, \
         cancel_requested, attempts"
    };
}
pub(crate) use job_cols;

/// Columns of a `datasets` row.
macro_rules! dataset_cols {
    () => {
        "id, name, schema, created_ms, row_count, action_counts, propensity_rows, reward_rows, \
         failure_rows, goal_rows, bounds, size_bytes"
    };
}
pub(crate) use dataset_cols;

/// Columns of a policy version joined with its name's pointer.
macro_rules! version_select {
    () => {
        "SELECT v.name, v.version, v.settings, v.dataset_id, v.job_id, v.created_ms, \
         CAST(LENGTH(v.blob) AS BIGINT) AS size_bytes, \
         (n.current_version = v.version) AS is_current \
         FROM policy_versions v JOIN policy_names n ON n.name = v.name "
    };
}

pub const INSERT_DATASET: &str = concat!(
    "INSERT INTO datasets (id, name, schema, created_ms, row_count, action_counts, ",
    "propensity_rows, reward_rows, bounds, size_bytes) VALUES ($1, $2, $3, $4, 0, $5, 0, 0, $6, 0) ",
    "RETURNING ",
    dataset_cols!()
);
pub const LIST_DATASETS: &str = concat!(
    "SELECT ",
    dataset_cols!(),
    " FROM datasets ORDER BY created_ms, id"
);
pub const GET_DATASET: &str = concat!("SELECT ", dataset_cols!(), " FROM datasets WHERE id = $1");
pub const GET_IDEMPOTENT: &str =
    "SELECT response FROM idempotency_keys WHERE dataset_id = $1 AND key = $2";
pub const INSERT_IDEMPOTENT: &str =
    "INSERT INTO idempotency_keys (dataset_id, key, response, created_ms) VALUES ($1, $2, $3, $4)";
pub const INSERT_CHUNK: &str = "INSERT INTO transition_chunks (dataset_id, first_row, n_rows, \
     episodes, episode_idx, t, state, feature, action, next_state, propensity, reward, terminal) \
     VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13)";
pub const UPDATE_DATASET_STATS: &str = "UPDATE datasets SET row_count = $2, action_counts = $3, \
     propensity_rows = $4, reward_rows = $5, bounds = $6, size_bytes = $7, failure_rows = $8, \
     goal_rows = $9 WHERE id = $1";
pub const SELECT_CHUNKS: &str = "SELECT n_rows, episodes, episode_idx, t, state, feature, \
     action, next_state, propensity, reward, terminal FROM transition_chunks WHERE dataset_id = $1 \
     ORDER BY first_row";

pub const INSERT_JOB: &str = concat!(
    "INSERT INTO jobs (id, kind, dataset_id, spec, status, progress, stage, created_ms, ",
    "updated_ms, cancel_requested, attempts) ",
    "VALUES ($1, $2, $3, $4, 'queued', 0, 'queued', $5, $5, FALSE, 0) RETURNING ",
    job_cols!()
);
pub const GET_JOB: &str = concat!("SELECT ", job_cols!(), " FROM jobs WHERE id = $1");
pub const LIST_JOBS: &str = concat!(
    "SELECT ",
    job_cols!(),
    " FROM jobs ORDER BY created_ms DESC, id DESC LIMIT $1"
);
pub const LIST_JOBS_BY_STATUS: &str = concat!(
    "SELECT ",
    job_cols!(),
    " FROM jobs WHERE status = $1 ORDER BY created_ms DESC, id DESC LIMIT $2"
);
pub const CANCEL_QUEUED: &str = concat!(
    "UPDATE jobs SET status = 'cancelled', stage = 'cancelled', cancel_requested = TRUE, ",
    "finished_ms = $2, updated_ms = $2 WHERE id = $1 AND status = 'queued' RETURNING ",
    job_cols!()
);
pub const CANCEL_RUNNING: &str = concat!(
    "UPDATE jobs SET cancel_requested = TRUE, updated_ms = $2 ",
    "WHERE id = $1 AND status = 'running' RETURNING ",
    job_cols!()
);
/// Fails jobs whose workers died `max_attempts` times, so a job that kills its worker cannot
/// take the fleet down one restart at a time.
pub const FAIL_EXHAUSTED: &str = "UPDATE jobs SET status = 'failed', stage = 'failed', \
     error = 'the job''s lease expired ' || attempts || ' times (its worker died each time)', \
     finished_ms = $1, updated_ms = $1, lease_owner = NULL, lease_expires_ms = NULL \
     WHERE status = 'running' AND lease_expires_ms < $1 AND attempts >= $2";
pub const RENEW: &str = "UPDATE jobs SET lease_expires_ms = $3, updated_ms = $4 \
     WHERE id = $1 AND lease_owner = $2 AND status = 'running' RETURNING cancel_requested";
pub const RENEW_WITH_PROGRESS: &str = "UPDATE jobs SET lease_expires_ms = $3, updated_ms = $4, \
     stage = $5, progress = $6 \
     WHERE id = $1 AND lease_owner = $2 AND status = 'running' RETURNING cancel_requested";
pub const HAND_BACK: &str = "UPDATE jobs SET status = 'queued', stage = 'queued', \
     lease_owner = NULL, lease_expires_ms = NULL, \
     attempts = CASE WHEN attempts > 0 THEN attempts - 1 ELSE 0 END, updated_ms = $3 \
     WHERE id = $1 AND lease_owner = $2 AND status = 'running'";
pub const FINISH: &str = concat!(
    "UPDATE jobs SET status = $3, stage = $3, error = $4, result = $5, ",
    "progress = COALESCE($6, progress), finished_ms = $7, updated_ms = $7, ",
    "lease_owner = NULL, lease_expires_ms = NULL ",
    "WHERE id = $1 AND lease_owner = $2 AND status = 'running' RETURNING ",
    job_cols!()
);
pub const SET_ARTIFACT: &str = concat!(
    "UPDATE jobs SET artifact = $2 WHERE id = $1 RETURNING ",
    job_cols!()
);
pub const QUEUE_DEPTH: &str = "SELECT status, COUNT(*) AS n FROM jobs \
     WHERE status IN ('queued', 'running') GROUP BY status";

pub const ENSURE_NAME: &str = "INSERT INTO policy_names (name, current_version, updated_ms) \
     VALUES ($1, 0, $2) ON CONFLICT (name) DO NOTHING";
pub const MAX_VERSION: &str =
    "SELECT COALESCE(MAX(version), 0) AS v FROM policy_versions WHERE name = $1";
pub const INSERT_VERSION: &str = "INSERT INTO policy_versions (name, version, blob, settings, \
     dataset_id, job_id, created_ms) VALUES ($1, $2, $3, $4, $5, $6, $7)";
pub const MOVE_NAME: &str =
    "UPDATE policy_names SET current_version = $2, updated_ms = $3 WHERE name = $1";
pub const LIST_CURRENT: &str = concat!(
    version_select!(),
    "WHERE v.version = n.current_version ORDER BY v.name"
);
pub const GET_CURRENT: &str = concat!(
    version_select!(),
    "WHERE n.name = $1 AND v.version = n.current_version"
);
pub const GET_VERSION: &str = concat!(version_select!(), "WHERE v.name = $1 AND v.version = $2");
pub const LIST_VERSIONS: &str = concat!(version_select!(), "WHERE v.name = $1 ORDER BY v.version");
pub const LOAD_BLOB: &str = "SELECT blob FROM policy_versions WHERE name = $1 AND version = $2";
pub const CURRENT_VERSIONS: &str =
    "SELECT name, current_version FROM policy_names WHERE current_version > 0 ORDER BY name";

pub const INSERT_FIELD: &str = "INSERT INTO moment_fields (id, dataset_id, job_id, points, \
     settings, field, created_ms) VALUES ($1, $2, $3, $4, $5, $6, $7)";
pub const GET_FIELD: &str = "SELECT id, dataset_id, job_id, points, settings, field, created_ms \
     FROM moment_fields WHERE id = $1";

macro_rules! map_select {
    () => {
        "SELECT v.name, v.version, v.origin_x, v.origin_y, v.resolution, v.cols, v.rows, \
         v.height_min, v.height_max, v.sha256, v.size_bytes, v.created_ms, \
         (n.latest_version = v.version) AS is_latest \
         FROM map_versions v JOIN map_names n ON n.name = v.name "
    };
}

pub const ENSURE_MAP_NAME: &str = "INSERT INTO map_names (name, latest_version, updated_ms) \
     VALUES ($1, 0, $2) ON CONFLICT (name) DO NOTHING";
pub const INSERT_MAP_VERSION: &str = "INSERT INTO map_versions (name, version, origin_x, \
     origin_y, resolution, cols, rows, height_min, height_max, sha256, size_bytes, created_ms) \
     VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12)";
pub const INSERT_MAP_CHUNK: &str =
    "INSERT INTO map_chunks (name, version, seq, heights) VALUES ($1, $2, $3, $4)";
pub const MOVE_MAP_NAME: &str =
    "UPDATE map_names SET latest_version = $2, updated_ms = $3 WHERE name = $1";
pub const LIST_LATEST_MAPS: &str = concat!(
    map_select!(),
    "WHERE v.version = n.latest_version ORDER BY v.name"
);
pub const GET_LATEST_MAP: &str = concat!(
    map_select!(),
    "WHERE n.name = $1 AND v.version = n.latest_version"
);
pub const GET_MAP_VERSION: &str = concat!(map_select!(), "WHERE v.name = $1 AND v.version = $2");
pub const LIST_MAP_VERSIONS: &str = concat!(map_select!(), "WHERE v.name = $1 ORDER BY v.version");
pub const LOAD_MAP_CHUNKS: &str =
    "SELECT seq, heights FROM map_chunks WHERE name = $1 AND version = $2 ORDER BY seq";
