//! The regression outcome model: the mean outcome over the k_reg nearest transitions with the
//! action, in the whole dataset (DESIGN §3.4, the paper's "RG").
use super::neighbours::{IndexError, Neighbour, QueryScratch, SpatialIndex};

/// One spatial index per action over that action's transitions.
#[derive(Debug)]
pub struct RegressionModel {
    per_action: Vec<Option<ActionIndex>>,
    k_reg: usize,
}

#[derive(Debug)]
struct ActionIndex {
    index: SpatialIndex,
    rows: Vec<u32>,
}

impl RegressionModel {
    /// Build from every row's projected coordinates (`dims` each) and action; actions without
    /// data get no index, and their estimates are undefined.
    pub fn build(
        coords: &[f64],
        dims: usize,
        period: &[f64],
        actions: &[u32],
        action_count: usize,
        k_reg: usize,
    ) -> Result<Self, IndexError> {
        let mut rows: Vec<Vec<u32>> = vec![Vec::new(); action_count];
        for (i, &a) in actions.iter().enumerate() {
            rows[a as usize].push(i as u32);
        }
        let per_action = rows
            .into_iter()
            .map(|rows| {
                if rows.is_empty() {
                    return Ok(None);
                }
                let mut c = Vec::with_capacity(rows.len() * dims);
                for &r in &rows {
                    c.extend_from_slice(&coords[r as usize * dims..(r as usize + 1) * dims]);
                }
                let index = SpatialIndex::build(c, dims, period.to_vec())?;
                Ok(Some(ActionIndex { index, rows }))
            })
            .collect::<Result<Vec<_>, IndexError>>()?;
        Ok(Self { per_action, k_reg })
    }

    /// Number of transitions with action `a`.
    pub fn count(&self, a: usize) -> usize {
        self.per_action[a].as_ref().map_or(0, |ai| ai.rows.len())
    }

    /// `f̂_a(q)`: the mean of `outcomes` (`p` per dataset row) over the `min(k_reg, n_a)`
    /// nearest rows with action `a` to the projected point `q`. Returns `false` when the
    /// action has no data.
    #[allow(clippy::too_many_arguments)]
    pub fn predict(
        &self,
        q: &[f64],
        a: usize,
        outcomes: &[f64],
        p: usize,
        scratch: &mut QueryScratch,
        nbrs: &mut Vec<Neighbour>,
        out: &mut [f64],
    ) -> bool {
        let Some(ai) = &self.per_action[a] else {
            return false;
        };
        ai.index.knn(q, self.k_reg, scratch, nbrs);
        out[..p].fill(0.0);
        for nb in nbrs.iter() {
            let r = ai.rows[nb.item as usize] as usize;
            for (o, &v) in out[..p].iter_mut().zip(&outcomes[r * p..(r + 1) * p]) {
                *o += v;
            }
        }
        let m = nbrs.len() as f64;
        out[..p].iter_mut().for_each(|o| *o /= m);
        true
    }
}
