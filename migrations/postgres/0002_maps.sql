-- Elevation maps (docs/design.md §5.1f): immutable versions under a name, the heights split into
-- chunks of at most 2^20 nodes so that no single value nears PostgreSQL's 1 GiB field limit.
CREATE TABLE map_versions (
    name       TEXT NOT NULL,
    version    BIGINT NOT NULL,
    origin_x   DOUBLE PRECISION NOT NULL,
    origin_y   DOUBLE PRECISION NOT NULL,
    resolution DOUBLE PRECISION NOT NULL,
    cols       BIGINT NOT NULL,
    rows       BIGINT NOT NULL,
    height_min DOUBLE PRECISION NOT NULL,
    height_max DOUBLE PRECISION NOT NULL,
    sha256     TEXT NOT NULL,
    size_bytes BIGINT NOT NULL,
    created_ms BIGINT NOT NULL,
    PRIMARY KEY (name, version)
);

CREATE TABLE map_chunks (
    name    TEXT NOT NULL,
    version BIGINT NOT NULL,
    seq     BIGINT NOT NULL,
    heights BYTEA NOT NULL,
    PRIMARY KEY (name, version, seq),
    FOREIGN KEY (name, version) REFERENCES map_versions (name, version) ON DELETE CASCADE
);

CREATE TABLE map_names (
    name           TEXT PRIMARY KEY,
    latest_version BIGINT NOT NULL,
    updated_ms     BIGINT NOT NULL
);
