//! Query points: a state and a feature, checked once where they enter the core, so that the
//! estimator and the policy work on values they can trust (docs/design.md §2, query points).
use thiserror::Error;

/// The largest magnitude a query value may have (docs/design.md §2): no state in metres or
/// radians comes near it, and its square stays far from overflow.
pub const MAX_QUERY_MAGNITUDE: f64 = 1e12;

/// Why a query point was refused; `field` names the value as the caller sent it.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PointError {
    /// A batch of points holds none.
    #[error("`points` is empty")]
    Empty,
    /// A state, a feature or a whole point has the wrong number of values.
    #[error("`{field}` has {got} values, expected {expected}{layout}")]
    Length {
        /// `state`, `feature`, `points[i]`, ...
        field: String,
        /// Values required.
        expected: usize,
        /// Values given.
        got: usize,
        /// How the expected values are laid out, when that helps (a point is the state then
        /// the feature).
        layout: String,
    },
    /// A value is NaN or infinite.
    #[error("`{field}[{index}]` is not finite")]
    NotFinite {
        /// The vector holding the value.
        field: String,
        /// 0-based index of the value in it.
        index: usize,
    },
    /// A value is finite but beyond [`MAX_QUERY_MAGNITUDE`].
    #[error("`{field}[{index}]` = {value:e} is beyond the query limit of ±{limit:e}", limit = MAX_QUERY_MAGNITUDE)]
    TooLarge {
        /// The vector holding the value.
        field: String,
        /// 0-based index of the value in it.
        index: usize,
        /// The value given.
        value: f64,
    },
}

/// Check that `values` has `expected` entries, each finite and within [`MAX_QUERY_MAGNITUDE`].
/// The one rule behind [`QueryPoint`] and [`QueryPoints`], and for lone vectors such as a
/// constant feature.
pub fn check_vector(field: &str, values: &[f64], expected: usize) -> Result<(), PointError> {
    check_length(field, values, expected, "")?;
    check_values(|| field.to_owned(), values)
}

fn check_length(
    field: &str,
    values: &[f64],
    expected: usize,
    layout: &str,
) -> Result<(), PointError> {
    if values.len() == expected {
        Ok(())
    } else {
        Err(PointError::Length {
            field: field.to_owned(),
            expected,
            got: values.len(),
            layout: layout.to_owned(),
        })
    }
}

/// Finite and within bounds; `!(|v| <= limit)` also catches NaN in the same comparison, so the
/// usual case costs one compare per value. `field` is called only to name a refused value.
fn check_values(field: impl Fn() -> String, values: &[f64]) -> Result<(), PointError> {
    match values
        .iter()
        .position(|v| !(v.abs() <= MAX_QUERY_MAGNITUDE))
    {
        None => Ok(()),
        Some(index) if values[index].is_finite() => Err(PointError::TooLarge {
            field: field(),
            index,
            value: values[index],
        }),
        Some(index) => Err(PointError::NotFinite {
            field: field(),
            index,
        }),
    }
}

/// One query (s, c), borrowed: the state and the feature have the expected lengths and every
/// value is finite and within [`MAX_QUERY_MAGNITUDE`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QueryPoint<'a> {
    state: &'a [f64],
    feature: &'a [f64],
}

impl<'a> QueryPoint<'a> {
    /// Check a state of `state_dim` values and a feature of `feature_dim` values: both lengths
    /// first, then the values, so a caller with a wrong shape hears of the shape.
    pub fn new(
        state: &'a [f64],
        feature: &'a [f64],
        state_dim: usize,
        feature_dim: usize,
    ) -> Result<Self, PointError> {
        check_length("state", state, state_dim, "")?;
        check_length("feature", feature, feature_dim, "")?;
        check_values(|| "state".into(), state)?;
        check_values(|| "feature".into(), feature)?;
        Ok(Self { state, feature })
    }

    /// The state s.
    pub fn state(&self) -> &'a [f64] {
        self.state
    }

    /// The feature c.
    pub fn feature(&self) -> &'a [f64] {
        self.feature
    }
}

/// A non-empty batch of query points, row-major: each row the state then the feature, every
/// value finite and within [`MAX_QUERY_MAGNITUDE`].
#[derive(Debug, Clone, PartialEq)]
pub struct QueryPoints {
    values: Vec<f64>,
    state_dim: usize,
    feature_dim: usize,
}

impl QueryPoints {
    /// Points as a caller sends them, one `state ++ feature` vector each.
    pub fn from_rows(
        rows: &[Vec<f64>],
        state_dim: usize,
        feature_dim: usize,
    ) -> Result<Self, PointError> {
        let row = state_dim + feature_dim;
        if let Some(i) = rows.iter().position(|p| p.len() != row) {
            let layout = format!(" (the state's {state_dim} then the feature's {feature_dim})");
            check_length(&format!("points[{i}]"), &rows[i], row, &layout)?;
        }
        let values = rows.iter().flatten().copied().collect();
        Self::from_flat(values, state_dim, feature_dim)
    }

    /// Points as one row-major buffer of `state_dim + feature_dim` values per point.
    pub fn from_flat(
        values: Vec<f64>,
        state_dim: usize,
        feature_dim: usize,
    ) -> Result<Self, PointError> {
        let row = state_dim + feature_dim;
        if values.is_empty() {
            return Err(PointError::Empty);
        }
        if row == 0 || !values.len().is_multiple_of(row) {
            return Err(PointError::Length {
                field: "points".into(),
                expected: row * values.len().div_ceil(row.max(1)),
                got: values.len(),
                layout: format!(
                    " (whole points of the state's {state_dim} then the feature's {feature_dim})"
                ),
            });
        }
        for (i, p) in values.chunks_exact(row).enumerate() {
            check_values(|| format!("points[{i}]"), p)?;
        }
        Ok(Self {
            values,
            state_dim,
            feature_dim,
        })
    }

    /// Points that the core generated itself and knows to be valid (finite, bounded, whole
    /// rows); checked again in debug builds.
    pub(crate) fn from_generated(values: Vec<f64>, state_dim: usize, feature_dim: usize) -> Self {
        debug_assert!(Self::from_flat(values.clone(), state_dim, feature_dim).is_ok());
        Self {
            values,
            state_dim,
            feature_dim,
        }
    }

    /// Points from N states (N × `state_dim`) and their features (N × `feature_dim`).
    pub fn from_parts(
        states: &[f64],
        features: &[f64],
        state_dim: usize,
        feature_dim: usize,
    ) -> Result<Self, PointError> {
        let n = states.len() / state_dim.max(1);
        check_length("states", states, n * state_dim, "")?;
        check_length("features", features, n * feature_dim, "")?;
        let mut values = Vec::with_capacity(n * (state_dim + feature_dim));
        for i in 0..n {
            values.extend_from_slice(&states[i * state_dim..(i + 1) * state_dim]);
            values.extend_from_slice(&features[i * feature_dim..(i + 1) * feature_dim]);
        }
        Self::from_flat(values, state_dim, feature_dim)
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.values.len() / self.row_len()
    }

    /// Always false: a batch holds at least one point.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// Values per state.
    pub fn state_dim(&self) -> usize {
        self.state_dim
    }

    /// Values per feature.
    pub fn feature_dim(&self) -> usize {
        self.feature_dim
    }

    /// Values per point: the state's then the feature's.
    pub fn row_len(&self) -> usize {
        self.state_dim + self.feature_dim
    }

    /// Point `i` as one `state ++ feature` slice.
    pub fn row(&self, i: usize) -> &[f64] {
        let r = self.row_len();
        &self.values[i * r..(i + 1) * r]
    }

    /// All points, row-major.
    pub fn as_flat(&self) -> &[f64] {
        &self.values
    }

    /// The row-major buffer, for a caller that keeps it.
    pub fn into_flat(self) -> Vec<f64> {
        self.values
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_query_point_checks_lengths_before_values() {
        let e = QueryPoint::new(&[f64::NAN], &[], 2, 0).unwrap_err();
        assert!(
            matches!(&e, PointError::Length { field, expected: 2, got: 1, .. } if field == "state")
        );
        assert_eq!(e.to_string(), "`state` has 1 values, expected 2");
        let e = QueryPoint::new(&[0.0], &[1.0, f64::INFINITY], 1, 2).unwrap_err();
        assert_eq!(e.to_string(), "`feature[1]` is not finite");
        let e = QueryPoint::new(&[-2e12], &[], 1, 0).unwrap_err();
        assert!(matches!(e, PointError::TooLarge { index: 0, value, .. } if value == -2e12));
        let q = QueryPoint::new(&[MAX_QUERY_MAGNITUDE, -1.0], &[0.5], 2, 1).unwrap();
        assert_eq!((q.state(), q.feature()), (&[1e12, -1.0][..], &[0.5][..]));
    }

    #[test]
    fn rows_name_the_point_and_the_layout() {
        let rows = vec![vec![0.0, 1.0, 2.0], vec![0.0, 1.0]];
        let e = QueryPoints::from_rows(&rows, 2, 1).unwrap_err();
        assert_eq!(
            e.to_string(),
            "`points[1]` has 2 values, expected 3 (the state's 2 then the feature's 1)"
        );
        let rows = vec![vec![0.0, 1.0, 2.0], vec![0.0, f64::NAN, 2.0]];
        let e = QueryPoints::from_rows(&rows, 2, 1).unwrap_err();
        assert_eq!(
            e,
            PointError::NotFinite {
                field: "points[1]".into(),
                index: 1
            }
        );
        assert_eq!(
            QueryPoints::from_rows(&[], 2, 1).unwrap_err(),
            PointError::Empty
        );
    }

    #[test]
    fn parts_interleave_states_and_features() {
        let p = QueryPoints::from_parts(&[1.0, 2.0, 3.0, 4.0], &[9.0, 8.0], 2, 1).unwrap();
        assert_eq!(p.as_flat(), &[1.0, 2.0, 9.0, 3.0, 4.0, 8.0]);
        assert_eq!((p.len(), p.row(1)), (2, &[3.0, 4.0, 8.0][..]));
        let e = QueryPoints::from_parts(&[1.0, 2.0], &[], 2, 1).unwrap_err();
        assert!(matches!(
            e,
            PointError::Length {
                expected: 1,
                got: 0,
                ..
            }
        ));
    }

    #[test]
    fn a_ragged_flat_buffer_is_refused() {
        let e = QueryPoints::from_flat(vec![0.0; 5], 2, 1).unwrap_err();
        assert!(matches!(
            e,
            PointError::Length {
                expected: 6,
                got: 5,
                ..
            }
        ));
        assert!(QueryPoints::from_flat(vec![0.0; 6], 2, 1).is_ok());
    }
}
