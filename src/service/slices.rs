//! Two-dimensional slices through a dataset's or a policy's state space, for the dashboard's maps
//! (docs/design.md §5.5): a regular grid over two chosen state dimensions with every other state
//! dimension and the feature held at one point.
//!
//! Both slices answer numbers only; drawing is the page's business.
use serde::Serialize;
use utoipa::ToSchema;
use uuid::Uuid;

use super::{PolicyRef, Service, ServiceError};
use causalnav_core::estimate::{
    ActionSpec, Diagnostics, EstimatorKind, EstimatorSettings, MomentField,
};
use causalnav_core::QueryPoints;

/// The largest grid side: a slice is at most `MAX_GRID²` = 4096 cells, the moments limit.
pub const MAX_GRID: usize = 64;

/// The most logged states a coverage reply samples.
pub const MAX_COVERAGE_POINTS: usize = 20_000;

/// Which slice to take: the two shown state dimensions, the grid side, and the point that fixes
/// the rest (`None`: the default of the resource, the midpoint of the bounds).
#[derive(Debug, Clone, PartialEq)]
pub struct SliceRequest {
    /// State dimension along the horizontal axis.
    pub x: usize,
    /// State dimension along the vertical axis.
    pub y: usize,
    /// Cells per side.
    pub grid: usize,
    /// A full `(s, c)` point whose other coordinates the slice holds fixed.
    pub at: Option<Vec<f64>>,
}

/// One axis of a slice: which state dimension and the range the grid spans.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct SliceAxis {
    /// Index of the state dimension.
    pub dim: usize,
    /// Its name.
    pub name: String,
    /// Left (bottom) edge of the first cell.
    pub min: f64,
    /// Right (top) edge of the last cell.
    pub max: f64,
}

/// Per cell and action, the §3.4 overlap diagnostics at the cell centre. Cells are row-major
/// from the bottom: cell `j·grid + i` has column i along x and row j along y.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct CoverageCells {
    /// Effective sample size of the action's IPW weights.
    pub ess: Vec<Vec<f64>>,
    /// Neighbours with the action in N(u).
    pub n: Vec<Vec<u32>>,
    /// The estimate exists.
    pub defined: Vec<Vec<bool>>,
    /// Fewer than `n_min` transitions of the action within ε (§4.5).
    pub unknown: Vec<Vec<bool>>,
}

/// Where a dataset's logs cover a slice of the state space, and how well per action.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct Coverage {
    /// The dataset.
    pub dataset: String,
    /// The horizontal axis.
    pub x: SliceAxis,
    /// The vertical axis.
    pub y: SliceAxis,
    /// Cells per side.
    pub grid: usize,
    /// The `(s, c)` point fixing the dimensions not shown.
    pub at: Vec<f64>,
    /// The estimator whose `defined` flags the cells carry.
    #[schema(value_type = String)]
    pub estimator: EstimatorKind,
    /// Action names, in action order.
    pub actions: Vec<String>,
    /// Transitions in the dataset.
    pub total: usize,
    /// A uniform sample of the logged states: `[x, y, action]`.
    pub points: Vec<[f64; 3]>,
    /// The diagnostics per cell.
    pub cells: CoverageCells,
}

/// A policy's value and chosen action over a slice of its support.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct PolicySlice {
    /// The policy name.
    pub name: String,
    /// The version sliced.
    pub version: u64,
    /// The horizontal axis.
    pub x: SliceAxis,
    /// The vertical axis.
    pub y: SliceAxis,
    /// Cells per side.
    pub grid: usize,
    /// The `(s, c)` point fixing the dimensions not shown.
    pub at: Vec<f64>,
    /// State dimension names.
    pub state_names: Vec<String>,
    /// Feature names.
    pub feature_names: Vec<String>,
    /// The action set.
    pub actions: Vec<ActionSpec>,
    /// Chosen action per cell; `null` where the policy has no finite answer.
    pub action: Vec<Option<usize>>,
    /// v(s) per cell; `null` where there is none.
    pub value: Vec<Option<f64>>,
    /// The cell centre lies outside the support, or its chosen action is unknown under
    /// pessimism (docs/design.md §4.7).
    pub out_of_support: Vec<bool>,
    /// Some action has no score at the cell centre.
    pub partial: Vec<bool>,
    /// The supporting states projected on the slice, `[x, y]`.
    pub support: Vec<[f64; 2]>,
}

/// The cell centres of a slice as `(s, c)` rows: `lo`/`hi` span each axis, `at` fixes the rest.
fn grid_points(req: &SliceRequest, x: &SliceAxis, y: &SliceAxis, at: &[f64]) -> Vec<Vec<f64>> {
    let g = req.grid as f64;
    let mut rows = Vec::with_capacity(req.grid * req.grid);
    for j in 0..req.grid {
        for i in 0..req.grid {
            let mut p = at.to_vec();
            p[x.dim] = x.min + (x.max - x.min) * (i as f64 + 0.5) / g;
            p[y.dim] = y.min + (y.max - y.min) * (j as f64 + 0.5) / g;
            rows.push(p);
        }
    }
    rows
}

/// Check the request against a space of `names.len()` state and `dc` feature dimensions, and
/// build its axes from the per-dimension `[min, max]` ranges and its fixed point from `default_at`.
fn axes(
    req: &SliceRequest,
    names: &[String],
    dc: usize,
    range: impl Fn(usize) -> [f64; 2],
    default_at: Vec<f64>,
) -> Result<(SliceAxis, SliceAxis, Vec<f64>), ServiceError> {
    let d = names.len();
    for (field, dim) in [("x", req.x), ("y", req.y)] {
        if dim >= d {
            return Err(ServiceError::invalid(
                field,
                format!("state dimension {dim} does not exist; the state has {d}"),
            ));
        }
    }
    if req.x == req.y {
        return Err(ServiceError::invalid(
            "y",
            format!("is the same dimension as x ({})", req.x),
        ));
    }
    if !(2..=MAX_GRID).contains(&req.grid) {
        return Err(ServiceError::invalid(
            "grid",
            format!("{} is outside 2..={MAX_GRID}", req.grid),
        ));
    }
    let at = match &req.at {
        None => default_at,
        Some(at) if at.len() != d + dc => {
            return Err(ServiceError::invalid(
                "at",
                format!(
                    "has {} values; a point here has {d} state and {dc} feature values",
                    at.len()
                ),
            ))
        }
        Some(at) => {
            if let Some(k) = at.iter().position(|v| !v.is_finite()) {
                return Err(ServiceError::invalid(
                    "at",
                    format!("value {k} is not a finite number"),
                ));
            }
            at.clone()
        }
    };
    let axis = |dim: usize| {
        let [lo, hi] = range(dim);
        // A dimension the data never moved along still needs a span to draw.
        let (lo, hi) = if hi > lo {
            (lo, hi)
        } else {
            (lo - 0.5, lo + 0.5)
        };
        SliceAxis {
            dim,
            name: names[dim].clone(),
            min: lo,
            max: hi,
        }
    };
    Ok((axis(req.x), axis(req.y), at))
}

/// Per dimension `[min, max]` of the rows of a flat `n × d` array.
fn column_ranges(flat: &[f64], d: usize) -> Vec<[f64; 2]> {
    let mut r = vec![[f64::INFINITY, f64::NEG_INFINITY]; d];
    for row in flat.chunks_exact(d.max(1)) {
        for (k, v) in row.iter().enumerate() {
            r[k][0] = r[k][0].min(*v);
            r[k][1] = r[k][1].max(*v);
        }
    }
    r.into_iter()
        .map(|[lo, hi]| if lo <= hi { [lo, hi] } else { [0.0, 0.0] })
        .collect()
}

/// One diagnostic of every action, per query point of `field`.
fn per_cell<T>(field: &MomentField, f: impl Fn(&Diagnostics) -> T) -> Vec<Vec<T>> {
    field
        .diagnostics
        .chunks_exact(field.actions.max(1))
        .map(|c| c.iter().map(&f).collect())
        .collect()
}

fn midpoint([lo, hi]: [f64; 2]) -> f64 {
    0.5 * (lo + hi)
}

impl Service {
    /// The coverage of a slice of dataset `id`: a sample of its logged states and, per cell, the
    /// overlap diagnostics of `estimator` at the cell centre (docs/design.md §5.5).
    pub async fn coverage(
        &self,
        id: Uuid,
        req: &SliceRequest,
        estimator: EstimatorKind,
        sample: usize,
    ) -> Result<Coverage, ServiceError> {
        if sample > MAX_COVERAGE_POINTS {
            return Err(ServiceError::invalid(
                "points",
                format!("{sample} is more than {MAX_COVERAGE_POINTS}"),
            ));
        }
        let info = self.inner.store.get_dataset(id).await?;
        let names: Vec<String> = info.schema.state.iter().map(|s| s.name.clone()).collect();
        let dc = info.schema.feature_dim();
        let bounds = info.bounds.clone();
        let default_at = bounds
            .state
            .iter()
            .chain(&bounds.feature)
            .map(|b| midpoint(*b))
            .collect();
        let (x, y, at) = axes(
            req,
            &names,
            dc,
            |k| bounds.state.get(k).copied().unwrap_or([0.0, 0.0]),
            default_at,
        )?;
        if info.rows == 0 {
            return Err(ServiceError::invalid(
                "dataset",
                format!("{id} holds no transitions yet; upload some before asking for coverage"),
            ));
        }
        let settings = EstimatorSettings {
            estimator,
            standard_errors: false,
            ..EstimatorSettings::default()
        };
        let est = self.estimator(&info, &settings).await?;
        let rows = grid_points(req, &x, &y, &at);
        let points =
            QueryPoints::from_rows(&rows, names.len(), dc).map_err(ServiceError::Points)?;
        let est2 = est.clone();
        let field = tokio::task::spawn_blocking(move || est2.field(&points))
            .await
            .map_err(|e| ServiceError::Internal {
                reason: format!("estimator worker: {e}"),
            })??;
        let cells = CoverageCells {
            ess: per_cell(&field, |d| d.ess),
            n: per_cell(&field, |d| d.n_a),
            defined: per_cell(&field, |d| d.defined),
            unknown: per_cell(&field, |d| d.unknown),
        };
        let data = est.dataset();
        // A fixed stride rather than a random draw: the same request draws the same picture.
        let stride = data.len.div_ceil(sample.max(1)).max(1);
        let points = (0..data.len)
            .step_by(stride)
            .take(sample)
            .map(|i| {
                let s = data.state_row(i);
                [s[x.dim], s[y.dim], f64::from(data.action[i])]
            })
            .collect();
        Ok(Coverage {
            dataset: id.to_string(),
            x,
            y,
            grid: req.grid,
            at,
            estimator,
            actions: info.schema.actions.iter().map(|a| a.name.clone()).collect(),
            total: data.len,
            points,
            cells,
        })
    }

    /// A policy's value and action over a slice of its support (docs/design.md §5.5).
    pub async fn policy_slice(
        &self,
        r: &PolicyRef,
        req: &SliceRequest,
    ) -> Result<PolicySlice, ServiceError> {
        let policy = self.resolve(r).await?;
        let meta = &policy.meta;
        let model = &policy.model;
        let d = meta.state_names.len();
        let dc = meta.feature_names.len();
        let support_ranges = column_ranges(model.support(), d);
        let n = model.len().max(1) as f64;
        let mut default_at: Vec<f64> = support_ranges.iter().map(|r| midpoint(*r)).collect();
        for k in 0..dc {
            let mean = model
                .support_feature()
                .iter()
                .skip(k)
                .step_by(dc)
                .sum::<f64>()
                / n;
            default_at.push(mean);
        }
        let (x, y, at) = axes(
            req,
            &meta.state_names,
            dc,
            |k| support_ranges[k],
            default_at,
        )?;
        let rows = grid_points(req, &x, &y, &at);
        let (states, features): (Vec<f64>, Vec<f64>) = {
            let mut s = Vec::with_capacity(rows.len() * d);
            let mut c = Vec::with_capacity(rows.len() * dc);
            for p in &rows {
                s.extend_from_slice(&p[..d]);
                c.extend_from_slice(&p[d..]);
            }
            (s, c)
        };
        let served = policy.clone();
        let answers =
            tokio::task::spawn_blocking(move || served.model.actions_batch(&states, &features))
                .await
                .map_err(|e| ServiceError::Internal {
                    reason: format!("policy worker: {e}"),
                })?;
        let cells = answers.len();
        let (mut action, mut value) = (Vec::with_capacity(cells), Vec::with_capacity(cells));
        let (mut out, mut partial) = (Vec::with_capacity(cells), Vec::with_capacity(cells));
        for a in answers {
            match a {
                Ok(a) if a.value.is_finite() => {
                    action.push(Some(a.action));
                    value.push(Some(a.value));
                    out.push(a.out_of_support);
                    partial.push(a.q_values.iter().any(|q| !q.is_finite()));
                }
                // The grid points are valid by construction, so a refusal here means the policy
                // has no finite answer at that state: masked, not an error of the request.
                _ => {
                    action.push(None);
                    value.push(None);
                    out.push(true);
                    partial.push(true);
                }
            }
        }
        let support = model
            .support()
            .chunks_exact(d.max(1))
            .map(|s| [s[x.dim], s[y.dim]])
            .collect();
        Ok(PolicySlice {
            name: meta.name.clone(),
            version: meta.version.into(),
            x,
            y,
            grid: req.grid,
            at,
            state_names: meta.state_names.clone(),
            feature_names: meta.feature_names.clone(),
            actions: meta.actions.clone(),
            action,
            value,
            out_of_support: out,
            partial,
            support,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(d: usize) -> Vec<String> {
        (0..d).map(|k| format!("s{k}")).collect()
    }

    #[test]
    fn grid_points_are_cell_centres_row_major_from_the_bottom() {
        let req = SliceRequest {
            x: 0,
            y: 2,
            grid: 2,
            at: None,
        };
        let (x, y, at) =
            axes(&req, &names(3), 1, |_| [0.0, 4.0], vec![9.0, 7.0, 9.0, 5.0]).unwrap();
        let rows = grid_points(&req, &x, &y, &at);
        assert_eq!(
            rows,
            vec![
                vec![1.0, 7.0, 1.0, 5.0],
                vec![3.0, 7.0, 1.0, 5.0],
                vec![1.0, 7.0, 3.0, 5.0],
                vec![3.0, 7.0, 3.0, 5.0],
            ]
        );
    }

    #[test]
    fn bad_slices_are_refused_by_field() {
        let ok = SliceRequest {
            x: 0,
            y: 1,
            grid: 8,
            at: None,
        };
        let field_of =
            |req: SliceRequest| match axes(&req, &names(2), 1, |_| [0.0, 1.0], vec![0.0; 3]) {
                Err(ServiceError::InvalidArgument { field, .. }) => field,
                other => panic!("expected an invalid argument, got {other:?}"),
            };
        assert_eq!(field_of(SliceRequest { x: 2, ..ok.clone() }), "x");
        assert_eq!(field_of(SliceRequest { y: 0, ..ok.clone() }), "y");
        assert_eq!(
            field_of(SliceRequest {
                grid: 1,
                ..ok.clone()
            }),
            "grid"
        );
        assert_eq!(
            field_of(SliceRequest {
                grid: 65,
                ..ok.clone()
            }),
            "grid"
        );
        assert_eq!(
            field_of(SliceRequest {
                at: Some(vec![0.0; 2]),
                ..ok.clone()
            }),
            "at"
        );
        assert_eq!(
            field_of(SliceRequest {
                at: Some(vec![0.0, f64::NAN, 0.0]),
                ..ok
            }),
            "at"
        );
    }

    #[test]
    fn a_flat_dimension_gets_a_unit_span() {
        let req = SliceRequest {
            x: 0,
            y: 1,
            grid: 4,
            at: None,
        };
        let (x, _, _) = axes(&req, &names(2), 0, |_| [2.0, 2.0], vec![2.0, 2.0]).unwrap();
        assert_eq!((x.min, x.max), (1.5, 2.5));
    }
}
