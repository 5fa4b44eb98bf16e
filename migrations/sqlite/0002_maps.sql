-- Elevation maps (docs/design.md §5.1f): immutable versions under a name, the heights split into
-- chunks of at most 2^20 nodes so that no single value nears SQLite's blob limit.
CREATE TABLE map_versions (
    name       TEXT NOT NULL,
    version    INTEGER NOT NULL,
    origin_x   REAL NOT NULL,
    origin_y   REAL NOT NULL,
    resolution REAL NOT NULL,
    cols       INTEGER NOT NULL,
    rows       INTEGER NOT NULL,
    height_min REAL NOT NULL,
    height_max REAL NOT NULL,
    sha256     TEXT NOT NULL,
    size_bytes INTEGER NOT NULL,
    created_ms INTEGER NOT NULL,
    PRIMARY KEY (name, version)
);

CREATE TABLE map_chunks (
    name    TEXT NOT NULL,
    version INTEGER NOT NULL,
    seq     INTEGER NOT NULL,
    heights BLOB NOT NULL,
    PRIMARY KEY (name, version, seq),
    FOREIGN KEY (name, version) REFERENCES map_versions (name, version) ON DELETE CASCADE
);

CREATE TABLE map_names (
    name           TEXT PRIMARY KEY,
    latest_version INTEGER NOT NULL,
    updated_ms     INTEGER NOT NULL
);
