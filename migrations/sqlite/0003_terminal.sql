-- Episode ends (docs/design.md §2): one code byte per row of a chunk (0 none, 1 failure,
-- 2 goal), NULL for a chunk with no terminal; the dataset counts both kinds.
ALTER TABLE transition_chunks ADD COLUMN terminal BLOB;
ALTER TABLE datasets ADD COLUMN failure_rows INTEGER NOT NULL DEFAULT 0;
ALTER TABLE datasets ADD COLUMN goal_rows INTEGER NOT NULL DEFAULT 0;
