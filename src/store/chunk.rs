//! Transitions packed by column: one stored row holds up to `CHUNK_ROWS` transitions as
//! little-endian blobs, so a 5M-row dataset is ~1200 rows in the database, not 5M × dims.
use super::error::StoreError;
use super::types::Bounds;
use causalnav_core::estimate::{Dataset, Schema, Terminal, Transition};
use std::collections::HashMap;

/// Transitions per stored chunk; large enough to amortise statement cost, small enough that a
/// chunk buffer stays well under a megabyte.
pub const CHUNK_ROWS: usize = 4096;

/// Validated transitions of one upload chunk, by column.
#[derive(Debug, Clone, PartialEq)]
pub struct TransitionChunk {
    state_dim: usize,
    feature_dim: usize,
    rows: usize,
    /// Distinct episode names in first-seen order (dictionary encoding).
    episode_names: Vec<String>,
    episode_lookup: HashMap<String, u32>,
    episode_idx: Vec<u32>,
    t: Vec<i64>,
    state: Vec<f64>,
    feature: Vec<f64>,
    action: Vec<u32>,
    next_state: Vec<f64>,
    /// NaN marks a row without a propensity (a real one is never NaN, docs/design.md §2).
    propensity: Vec<f64>,
    /// NaN marks a row without a reward.
    reward: Vec<f64>,
    /// [`Terminal::code`] per row.
    terminal: Vec<u8>,
    propensity_rows: usize,
    reward_rows: usize,
    failure_rows: usize,
    goal_rows: usize,
}

/// Column blobs of one chunk as stored.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ChunkBlobs {
    /// Transitions in the chunk.
    pub rows: i64,
    /// Episode dictionary: `u32` count, then per name a `u32` byte length and UTF-8 bytes.
    pub episodes: Vec<u8>,
    /// `u32` per row: index into the episode dictionary.
    pub episode_idx: Vec<u8>,
    /// `i64` per row.
    pub t: Vec<u8>,
    /// `f64` per row and state dim.
    pub state: Vec<u8>,
    /// `f64` per row and feature dim.
    pub feature: Vec<u8>,
    /// `u32` per row.
    pub action: Vec<u8>,
    /// `f64` per row and state dim.
    pub next_state: Vec<u8>,
    /// `f64` per row (NaN = absent), or `None` when no row of the chunk has one.
    pub propensity: Option<Vec<u8>>,
    /// `f64` per row (NaN = absent), or `None` when no row of the chunk has one.
    pub reward: Option<Vec<u8>>,
    /// One [`Terminal::code`] byte per row, or `None` when no row of the chunk ends an episode.
    pub terminal: Option<Vec<u8>>,
}

impl ChunkBlobs {
    /// Total bytes of all blobs, for the dataset's reported size.
    pub fn byte_len(&self) -> usize {
        self.episodes.len()
            + self.episode_idx.len()
            + self.t.len()
            + self.state.len()
            + self.feature.len()
            + self.action.len()
            + self.next_state.len()
            + self.propensity.as_ref().map_or(0, Vec::len)
            + self.reward.as_ref().map_or(0, Vec::len)
            + self.terminal.as_ref().map_or(0, Vec::len)
    }
}

impl TransitionChunk {
    /// An empty chunk for this schema.
    pub fn new(schema: &Schema) -> Self {
        let (ds, dc) = (schema.state_dim(), schema.feature_dim());
        Self {
            state_dim: ds,
            feature_dim: dc,
            rows: 0,
            episode_names: Vec::new(),
            episode_lookup: HashMap::new(),
            episode_idx: Vec::with_capacity(CHUNK_ROWS),
            t: Vec::with_capacity(CHUNK_ROWS),
            state: Vec::with_capacity(CHUNK_ROWS * ds),
            feature: Vec::with_capacity(CHUNK_ROWS * dc),
            action: Vec::with_capacity(CHUNK_ROWS),
            next_state: Vec::with_capacity(CHUNK_ROWS * ds),
            propensity: Vec::with_capacity(CHUNK_ROWS),
            reward: Vec::with_capacity(CHUNK_ROWS),
            terminal: Vec::with_capacity(CHUNK_ROWS),
            propensity_rows: 0,
            reward_rows: 0,
            failure_rows: 0,
            goal_rows: 0,
        }
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.rows
    }

    /// No transitions held.
    pub fn is_empty(&self) -> bool {
        self.rows == 0
    }

    /// The chunk holds `CHUNK_ROWS` transitions and should be written.
    pub fn is_full(&self) -> bool {
        self.rows >= CHUNK_ROWS
    }

    /// Append one transition that `validate_transition` has accepted.
    pub fn push(&mut self, tr: &Transition) {
        let idx = match self.episode_lookup.get(&tr.episode) {
            Some(&i) => i,
            None => {
                let i = self.episode_names.len() as u32;
                self.episode_names.push(tr.episode.clone());
                self.episode_lookup.insert(tr.episode.clone(), i);
                i
            }
        };
        self.episode_idx.push(idx);
        self.t.push(tr.t);
        self.state.extend_from_slice(&tr.state);
        self.feature.extend_from_slice(&tr.feature);
        self.action.push(tr.action as u32);
        self.next_state.extend_from_slice(&tr.next_state);
        self.propensity.push(tr.propensity.unwrap_or(f64::NAN));
        self.reward.push(tr.reward.unwrap_or(f64::NAN));
        self.propensity_rows += usize::from(tr.propensity.is_some());
        self.reward_rows += usize::from(tr.reward.is_some());
        self.terminal.push(Terminal::code(tr.terminal));
        self.failure_rows += usize::from(tr.terminal == Some(Terminal::Failure));
        self.goal_rows += usize::from(tr.terminal == Some(Terminal::Goal));
        self.rows += 1;
    }

    /// Empty the chunk, keeping its buffers.
    pub fn clear(&mut self) {
        self.rows = 0;
        self.episode_names.clear();
        self.episode_lookup.clear();
        self.episode_idx.clear();
        self.t.clear();
        self.state.clear();
        self.feature.clear();
        self.action.clear();
        self.next_state.clear();
        self.propensity.clear();
        self.reward.clear();
        self.terminal.clear();
        self.propensity_rows = 0;
        self.reward_rows = 0;
        self.failure_rows = 0;
        self.goal_rows = 0;
    }

    /// Fold this chunk's counts and bounds into running dataset statistics.
    pub fn accumulate(&self, stats: &mut ChunkStats) {
        stats.rows += self.rows as u64;
        stats.propensity_rows += self.propensity_rows as u64;
        stats.reward_rows += self.reward_rows as u64;
        stats.failure_rows += self.failure_rows as u64;
        stats.goal_rows += self.goal_rows as u64;
        for &a in &self.action {
            if let Some(c) = stats.action_counts.get_mut(a as usize) {
                *c += 1;
            }
        }
        let ds = self.state_dim;
        for row in self
            .state
            .chunks_exact(ds)
            .chain(self.next_state.chunks_exact(ds))
        {
            widen(&mut stats.bounds.state, row);
        }
        if self.feature_dim > 0 {
            for row in self.feature.chunks_exact(self.feature_dim) {
                widen(&mut stats.bounds.feature, row);
            }
        }
    }

    /// Pack the columns as little-endian blobs.
    pub fn to_blobs(&self) -> ChunkBlobs {
        let mut episodes = Vec::new();
        episodes.extend_from_slice(&(self.episode_names.len() as u32).to_le_bytes());
        for name in &self.episode_names {
            episodes.extend_from_slice(&(name.len() as u32).to_le_bytes());
            episodes.extend_from_slice(name.as_bytes());
        }
        ChunkBlobs {
            rows: self.rows as i64,
            episodes,
            episode_idx: pack_u32(&self.episode_idx),
            t: self.t.iter().flat_map(|v| v.to_le_bytes()).collect(),
            state: pack_f64(&self.state),
            feature: pack_f64(&self.feature),
            action: pack_u32(&self.action),
            next_state: pack_f64(&self.next_state),
            propensity: (self.propensity_rows > 0).then(|| pack_f64(&self.propensity)),
            reward: (self.reward_rows > 0).then(|| pack_f64(&self.reward)),
            terminal: (self.failure_rows + self.goal_rows > 0).then(|| self.terminal.clone()),
        }
    }
}

/// Running counts and bounds of a dataset, merged chunk by chunk.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ChunkStats {
    /// Transitions.
    pub rows: u64,
    /// Transitions per action.
    pub action_counts: Vec<u64>,
    /// Rows with a logged propensity.
    pub propensity_rows: u64,
    /// Rows with a logged reward.
    pub reward_rows: u64,
    /// Rows that ended their episode in a failure.
    pub failure_rows: u64,
    /// Rows that ended their episode at the goal.
    pub goal_rows: u64,
    /// Bounds; empty vectors until the first row.
    pub bounds: Bounds,
}

impl ChunkStats {
    /// Zero statistics for a schema with `actions` actions.
    pub fn empty(actions: usize) -> Self {
        Self {
            action_counts: vec![0; actions],
            ..Self::default()
        }
    }

    /// Merge another set of statistics (e.g. an upload's) into these.
    pub fn merge(&mut self, other: &ChunkStats) {
        self.rows += other.rows;
        self.propensity_rows += other.propensity_rows;
        self.reward_rows += other.reward_rows;
        self.failure_rows += other.failure_rows;
        self.goal_rows += other.goal_rows;
        if self.action_counts.len() < other.action_counts.len() {
            self.action_counts.resize(other.action_counts.len(), 0);
        }
        for (c, o) in self.action_counts.iter_mut().zip(&other.action_counts) {
            *c += o;
        }
        merge_bounds(&mut self.bounds.state, &other.bounds.state);
        merge_bounds(&mut self.bounds.feature, &other.bounds.feature);
    }
}

fn widen(bounds: &mut Vec<[f64; 2]>, row: &[f64]) {
    if bounds.is_empty() {
        bounds.extend(row.iter().map(|&v| [v, v]));
        return;
    }
    for (b, &v) in bounds.iter_mut().zip(row) {
        b[0] = b[0].min(v);
        b[1] = b[1].max(v);
    }
}

fn merge_bounds(into: &mut Vec<[f64; 2]>, other: &[[f64; 2]]) {
    if into.is_empty() {
        into.extend_from_slice(other);
        return;
    }
    for (b, o) in into.iter_mut().zip(other) {
        b[0] = b[0].min(o[0]);
        b[1] = b[1].max(o[1]);
    }
}

/// `f64`s as little-endian bytes.
pub fn pack_f64(v: &[f64]) -> Vec<u8> {
    let mut out = Vec::with_capacity(v.len() * 8);
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
    out
}

/// `u32`s as little-endian bytes.
pub fn pack_u32(v: &[u32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(v.len() * 4);
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
    out
}

/// `u64`s as little-endian bytes.
pub fn pack_u64(v: &[u64]) -> Vec<u8> {
    let mut out = Vec::with_capacity(v.len() * 8);
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
    out
}

/// Little-endian `f64`s back, checking the length is `expected` values.
pub fn unpack_f64(what: &'static str, b: &[u8], expected: usize) -> Result<Vec<f64>, StoreError> {
    check_len(what, b, expected, 8)?;
    Ok(b.chunks_exact(8)
        .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
        .collect())
}

/// Little-endian `u32`s back, checking the length is `expected` values.
pub fn unpack_u32(what: &'static str, b: &[u8], expected: usize) -> Result<Vec<u32>, StoreError> {
    check_len(what, b, expected, 4)?;
    Ok(b.chunks_exact(4)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect())
}

/// Little-endian `u64`s back, checking the length is `expected` values.
pub fn unpack_u64(what: &'static str, b: &[u8], expected: usize) -> Result<Vec<u64>, StoreError> {
    check_len(what, b, expected, 8)?;
    Ok(b.chunks_exact(8)
        .map(|c| u64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
        .collect())
}

fn check_len(
    what: &'static str,
    b: &[u8],
    expected: usize,
    width: usize,
) -> Result<(), StoreError> {
    if b.len() != expected * width {
        return Err(StoreError::corrupt(
            what,
            format!(
                "{} bytes, expected {} values of {width} bytes",
                b.len(),
                expected
            ),
        ));
    }
    Ok(())
}

/// Bounds blob: per state dim then per feature dim, `min, max` as `f64` (empty = no rows).
pub fn pack_bounds(b: &Bounds) -> Vec<u8> {
    let flat: Vec<f64> = b
        .state
        .iter()
        .chain(&b.feature)
        .flatten()
        .copied()
        .collect();
    pack_f64(&flat)
}

/// Decode a bounds blob for a schema with these dimensions.
pub fn unpack_bounds(b: &[u8], state_dim: usize, feature_dim: usize) -> Result<Bounds, StoreError> {
    if b.is_empty() {
        return Ok(Bounds::default());
    }
    let v = unpack_f64("dataset bounds", b, 2 * (state_dim + feature_dim))?;
    let pairs: Vec<[f64; 2]> = v.chunks_exact(2).map(|p| [p[0], p[1]]).collect();
    Ok(Bounds {
        state: pairs[..state_dim].to_vec(),
        feature: pairs[state_dim..].to_vec(),
    })
}

/// Accumulates stored chunks, in row order, into an `estimate::Dataset`.
#[derive(Debug)]
pub struct DatasetAssembler {
    ds: Dataset,
    propensity_complete: bool,
    reward_complete: bool,
}

impl DatasetAssembler {
    /// Start an empty dataset for `schema`, reserving room for `rows` transitions.
    pub fn new(schema: Schema, rows: usize) -> Self {
        let (ds, dc) = (schema.state_dim(), schema.feature_dim());
        Self {
            ds: Dataset {
                schema,
                len: 0,
                episode: Vec::with_capacity(rows),
                t: Vec::with_capacity(rows),
                state: Vec::with_capacity(rows * ds),
                feature: Vec::with_capacity(rows * dc),
                action: Vec::with_capacity(rows),
                next_state: Vec::with_capacity(rows * ds),
                propensity: Some(Vec::with_capacity(rows)),
                reward: Some(Vec::with_capacity(rows)),
                terminal: None,
            },
            propensity_complete: true,
            reward_complete: true,
        }
    }

    /// Decode one stored chunk and append it.
    pub fn push(&mut self, b: &ChunkBlobs) -> Result<(), StoreError> {
        let n = usize::try_from(b.rows).map_err(|e| StoreError::corrupt("chunk rows", e))?;
        let (ds, dc) = (self.ds.state_dim(), self.ds.feature_dim());
        let names = unpack_episodes(&b.episodes)?;
        let idx = unpack_u32("chunk episode index", &b.episode_idx, n)?;
        for i in idx {
            let name = names
                .get(i as usize)
                .ok_or_else(|| StoreError::corrupt("chunk episode index", "index out of range"))?;
            self.ds.episode.push(name.clone());
        }
        check_len("chunk t", &b.t, n, 8)?;
        self.ds.t.extend(
            b.t.chunks_exact(8)
                .map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]])),
        );
        self.ds
            .state
            .extend(unpack_f64("chunk state", &b.state, n * ds)?);
        self.ds
            .feature
            .extend(unpack_f64("chunk feature", &b.feature, n * dc)?);
        let actions = unpack_u32("chunk action", &b.action, n)?;
        if actions
            .iter()
            .any(|&a| a as usize >= self.ds.schema.action_count())
        {
            return Err(StoreError::corrupt(
                "chunk action",
                "action index out of range",
            ));
        }
        self.ds.action.extend(actions);
        self.ds
            .next_state
            .extend(unpack_f64("chunk next_state", &b.next_state, n * ds)?);
        Self::push_optional(
            &mut self.ds.propensity,
            &mut self.propensity_complete,
            b.propensity.as_deref(),
            n,
            "chunk propensity",
        )?;
        Self::push_optional(
            &mut self.ds.reward,
            &mut self.reward_complete,
            b.reward.as_deref(),
            n,
            "chunk reward",
        )?;
        if let Some(b) = b.terminal.as_deref() {
            check_len("chunk terminal", b, n, 1)?;
            let codes = b
                .iter()
                .map(|&c| Terminal::from_code(c))
                .collect::<Result<Vec<_>, u8>>()
                .map_err(|c| StoreError::corrupt("chunk terminal", format!("code {c}")))?;
            // Rows before the first chunk with a terminal had none.
            let col = self
                .ds
                .terminal
                .get_or_insert_with(|| vec![None; self.ds.len]);
            col.extend(codes);
        } else if let Some(col) = self.ds.terminal.as_mut() {
            col.resize(self.ds.len + n, None);
        }
        self.ds.len += n;
        Ok(())
    }

    fn push_optional(
        col: &mut Option<Vec<f64>>,
        complete: &mut bool,
        blob: Option<&[u8]>,
        n: usize,
        what: &'static str,
    ) -> Result<(), StoreError> {
        if !*complete {
            return Ok(());
        }
        let values = match blob {
            Some(b) => unpack_f64(what, b, n)?,
            None => {
                *complete = false;
                *col = None;
                return Ok(());
            }
        };
        // DatasetBuilder keeps an optional column only when every row has it (docs/design.md §2).
        if values.iter().any(|v| v.is_nan()) {
            *complete = false;
            *col = None;
            return Ok(());
        }
        if let Some(c) = col.as_mut() {
            c.extend(values);
        }
        Ok(())
    }

    /// The assembled dataset (`DataError::Empty` semantics are the caller's: it may be empty).
    pub fn finish(mut self) -> Dataset {
        if self.ds.len == 0 {
            self.ds.propensity = None;
            self.ds.reward = None;
        }
        self.ds
    }
}

fn unpack_episodes(b: &[u8]) -> Result<Vec<String>, StoreError> {
    let bad = |r: &str| StoreError::corrupt("chunk episodes", r);
    let read_u32 = |at: usize| -> Result<u32, StoreError> {
        b.get(at..at + 4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .ok_or_else(|| bad("truncated"))
    };
    let count = read_u32(0)? as usize;
    let mut at = 4;
    let mut names = Vec::with_capacity(count.min(b.len()));
    for _ in 0..count {
        let len = read_u32(at)? as usize;
        at += 4;
        let bytes = b.get(at..at + len).ok_or_else(|| bad("truncated"))?;
        names.push(String::from_utf8(bytes.to_vec()).map_err(|_| bad("not UTF-8"))?);
        at += len;
    }
    Ok(names)
}

#[cfg(test)]
mod tests {
    use super::*;
    use causalnav_core::estimate::{ActionSpec, DimKind, FeatureDim, StateDim};

    fn schema() -> Schema {
        Schema {
            state: vec![
                StateDim {
                    name: "x".into(),
                    kind: DimKind::Linear,
                },
                StateDim {
                    name: "h".into(),
                    kind: DimKind::Angle,
                },
            ],
            features: vec![FeatureDim::logged("f")],
            action_params: vec![],
            actions: vec![
                ActionSpec {
                    name: "a".into(),
                    params: vec![],
                },
                ActionSpec {
                    name: "b".into(),
                    params: vec![],
                },
            ],
            pose: None,
            map: None,
        }
    }

    fn tr(i: usize, prop: bool) -> Transition {
        Transition {
            episode: format!("ep{}", i / 3),
            t: i as i64,
            state: vec![i as f64, -0.5],
            feature: vec![0.1 * i as f64],
            action: i % 2,
            next_state: vec![i as f64 + 1.0, 0.25],
            propensity: prop.then_some(0.5),
            reward: None,
            terminal: None,
        }
    }

    #[test]
    fn blobs_round_trip_into_a_dataset_with_stats() {
        let s = schema();
        let mut c = TransitionChunk::new(&s);
        let rows: Vec<_> = (0..10).map(|i| tr(i, true)).collect();
        rows.iter().for_each(|r| c.push(r));
        let mut stats = ChunkStats::empty(2);
        c.accumulate(&mut stats);
        assert_eq!(stats.action_counts, vec![5, 5]);
        assert_eq!(stats.bounds.state, vec![[0.0, 10.0], [-0.5, 0.25]]);
        assert_eq!(stats.bounds.feature[0][1], 0.1 * 9.0);
        let blobs = c.to_blobs();
        assert_eq!(blobs.state.len(), 10 * 2 * 8);
        assert!(blobs.reward.is_none());
        let mut asm = DatasetAssembler::new(s.clone(), 10);
        asm.push(&blobs).unwrap();
        let ds = asm.finish();
        let want = Dataset::from_transitions(s, &rows).unwrap();
        assert_eq!(ds, want);
    }

    #[test]
    fn a_chunk_without_propensities_drops_the_column_like_the_builder() {
        let s = schema();
        let mut asm = DatasetAssembler::new(s.clone(), 4);
        for prop in [true, false] {
            let mut c = TransitionChunk::new(&s);
            c.push(&tr(0, prop));
            c.push(&tr(1, prop));
            asm.push(&c.to_blobs()).unwrap();
        }
        let ds = asm.finish();
        assert_eq!(ds.len, 4);
        assert!(ds.propensity.is_none());
    }

    #[test]
    fn a_truncated_blob_is_corrupt_not_a_panic() {
        let s = schema();
        let mut c = TransitionChunk::new(&s);
        c.push(&tr(0, false));
        let mut b = c.to_blobs();
        b.state.pop();
        let mut asm = DatasetAssembler::new(s, 1);
        assert!(matches!(
            asm.push(&b),
            Err(StoreError::Corrupt {
                what: "chunk state",
                ..
            })
        ));
    }
}
