//! Elevation maps and the terrain features derived from them at a robot's pose
//! (docs/design.md §2.1): elevation, the gradient, the grade along and across the heading, and
//! roughness, each interpolated bilinearly between the map's nodes.
//!
//! The map is a regular grid of heights at nodes `(origin_x + i·res, origin_y + j·res)` for
//! `i < cols`, `j < rows`, stored row by row (row `j` holds every `i` at one `y`) as `f32`, the
//! precision mapping stacks publish. Every computation here is in `f64`.
mod derived;
mod geotiff;
mod raster;

pub use derived::{DerivedError, DerivedFeatures, DERIVED_TOLERANCE};
pub use geotiff::encode_geotiff;
pub use raster::{encode_raw, RasterDecoder, RasterFormat, RAW_MAGIC};

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Most nodes a map may hold: 2^28 (1 GiB of `f32`), so that `cols · rows` and every node
/// index fit in `u32` arithmetic with room, whatever a server's own, smaller, cap.
pub const MAX_MAP_NODES: u64 = 1 << 28;

/// Default half-width of the roughness window: 5 × 5 nodes.
pub const DEFAULT_ROUGHNESS_HALF_WINDOW: usize = 2;

/// Largest roughness half-width: a 33 × 33 window, 1089 nodes per node.
pub const MAX_ROUGHNESS_HALF_WINDOW: usize = 16;

/// Node spacings accepted, from a micrometre to a thousand kilometres: within them every
/// difference quotient of heights up to [`MAX_HEIGHT`] stays far from overflow.
pub const RESOLUTION_RANGE: std::ops::RangeInclusive<f64> = 1e-6..=1e6;

/// Largest |height| accepted (10⁹: metres, or millimetres written as floats, with room).
pub const MAX_HEIGHT: f32 = 1e9;

/// Where a map lies: its first node, the node spacing and the node counts (docs/design.md §2.1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapGeometry {
    /// x of node (0, 0), in the state's units (metres).
    pub origin_x: f64,
    /// y of node (0, 0).
    pub origin_y: f64,
    /// Spacing of the nodes along both axes; positive.
    pub resolution: f64,
    /// Nodes along x (per row); at least 2.
    pub cols: u32,
    /// Nodes along y (rows); at least 2.
    pub rows: u32,
}

impl MapGeometry {
    /// Nodes in the map.
    pub fn nodes(&self) -> usize {
        self.cols as usize * self.rows as usize
    }

    /// The map's extent `[x_min, x_max] × [y_min, y_max]`, the rectangle spanned by its nodes.
    pub fn extent(&self) -> [f64; 4] {
        [
            self.origin_x,
            self.origin_x + f64::from(self.cols - 1) * self.resolution,
            self.origin_y,
            self.origin_y + f64::from(self.rows - 1) * self.resolution,
        ]
    }

    /// Check the rules of docs/design.md §2.1: finite origin, positive finite resolution, at
    /// least 2 × 2 nodes, at most [`MAX_MAP_NODES`], an origin within
    /// ±`MAX_QUERY_MAGNITUDE` and a resolution in [`RESOLUTION_RANGE`] (so every extent and
    /// difference quotient stays finite).
    pub fn validate(&self) -> Result<(), MapError> {
        let m = crate::MAX_QUERY_MAGNITUDE;
        if !(self.origin_x.abs() <= m && self.origin_y.abs() <= m) {
            return Err(MapError::Geometry(format!(
                "`origin_x` and `origin_y` must be finite and within ±{m:e}, got ({}, {})",
                self.origin_x, self.origin_y
            )));
        }
        if !RESOLUTION_RANGE.contains(&self.resolution) {
            return Err(MapError::Geometry(format!(
                "`resolution` must be in [{:e}, {:e}], got {}",
                RESOLUTION_RANGE.start(),
                RESOLUTION_RANGE.end(),
                self.resolution
            )));
        }
        if self.cols < 2 || self.rows < 2 {
            return Err(MapError::Geometry(format!(
                "a map needs at least 2 × 2 nodes, got {} × {}",
                self.cols, self.rows
            )));
        }
        let nodes = u64::from(self.cols) * u64::from(self.rows);
        if nodes > MAX_MAP_NODES {
            return Err(MapError::TooLarge {
                nodes,
                max: MAX_MAP_NODES,
            });
        }
        Ok(())
    }
}

/// A map that breaks a rule of docs/design.md §2.1.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum MapError {
    /// The origin, resolution or node counts are unusable.
    #[error("map: {0}")]
    Geometry(String),
    /// More nodes than the cap allows.
    #[error("map: {nodes} nodes exceed the limit of {max}")]
    TooLarge {
        /// Nodes the map declares.
        nodes: u64,
        /// The cap.
        max: u64,
    },
    /// The heights given are not the number the geometry needs (a body that ends early).
    #[error("map: expected {expected} heights ({cols} × {rows}), got {got}")]
    WrongSize {
        /// Heights the geometry needs.
        expected: u64,
        /// Whole heights given.
        got: u64,
        /// Nodes per row.
        cols: u32,
        /// Rows.
        rows: u32,
    },
    /// The body holds bytes after the last height its geometry needs.
    #[error("map: the body runs past the {expected} heights ({cols} × {rows}) it declares")]
    TooLong {
        /// Heights the geometry needs.
        expected: u64,
        /// Nodes per row.
        cols: u32,
        /// Rows.
        rows: u32,
    },
    /// A height is NaN, infinite or beyond ±[`MAX_HEIGHT`].
    #[error("map: the height at column {col}, row {row} is not finite or beyond ±1e9 ({value})")]
    BadHeight {
        /// Column (x index) of the node.
        col: u32,
        /// Row (y index) of the node.
        row: u32,
        /// What was there.
        value: f32,
    },
    /// The body does not follow its format.
    #[error("map: {0}")]
    Format(String),
}

/// One scalar a map yields at a pose (docs/design.md §2.1). Grades are rise over run
/// (dimensionless): `atan` of one is the pitch or roll angle of a vehicle lying flat on the
/// surface.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", try_from = "MapFeatureJson")]
pub enum MapFeature {
    /// Height of the surface.
    Elevation,
    /// ∂h/∂x.
    GradientX,
    /// ∂h/∂y.
    GradientY,
    /// |∇h|, the steepest grade whatever the heading.
    Slope,
    /// ∇h · (cos θ, sin θ): positive when driving uphill (pitch-like).
    GradeAlong,
    /// ∇h · (−sin θ, cos θ): positive when the vehicle's left side is higher (roll-like).
    GradeAcross,
    /// Standard deviation of the heights about their least-squares plane over a window of
    /// `(2·half_window + 1)²` nodes: bumps, not slope (a tilted plane has roughness 0).
    Roughness {
        /// Half-width of the window in nodes, 1 ..= [`MAX_ROUGHNESS_HALF_WINDOW`].
        half_window: usize,
    },
}

/// The JSON form of a [`MapFeature`], `{"kind": …, "half_window": …}`. serde's internally
/// tagged enums ignore unknown fields beside a unit variant's tag, so the enum is read through
/// this struct, which refuses them by name.
#[derive(Debug, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[cfg_attr(feature = "openapi", schema(as = MapFeature))]
#[serde(deny_unknown_fields)]
pub(crate) struct MapFeatureJson {
    /// Which feature.
    kind: MapFeatureKind,
    /// Roughness only: half-width of the window in nodes (default 2, at most 16).
    #[serde(default)]
    half_window: Option<usize>,
}

/// The `kind` names of [`MapFeature`].
#[derive(Debug, Clone, Copy, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub(crate) enum MapFeatureKind {
    Elevation,
    GradientX,
    GradientY,
    Slope,
    GradeAlong,
    GradeAcross,
    Roughness,
}

impl TryFrom<MapFeatureJson> for MapFeature {
    type Error = String;

    fn try_from(j: MapFeatureJson) -> Result<Self, String> {
        use MapFeatureKind as K;
        let f = match j.kind {
            K::Roughness => {
                return Ok(Self::Roughness {
                    half_window: j.half_window.unwrap_or(DEFAULT_ROUGHNESS_HALF_WINDOW),
                })
            }
            K::Elevation => Self::Elevation,
            K::GradientX => Self::GradientX,
            K::GradientY => Self::GradientY,
            K::Slope => Self::Slope,
            K::GradeAlong => Self::GradeAlong,
            K::GradeAcross => Self::GradeAcross,
        };
        match j.half_window {
            Some(_) => Err("`half_window` applies only to `roughness`".into()),
            None => Ok(f),
        }
    }
}

impl MapFeature {
    /// Every feature once, roughness with the default window.
    pub const ALL: [MapFeature; 7] = [
        Self::Elevation,
        Self::GradientX,
        Self::GradientY,
        Self::Slope,
        Self::GradeAlong,
        Self::GradeAcross,
        Self::Roughness {
            half_window: DEFAULT_ROUGHNESS_HALF_WINDOW,
        },
    ];

    /// Whether the feature depends on the heading as well as the position.
    pub fn needs_heading(&self) -> bool {
        matches!(self, Self::GradeAlong | Self::GradeAcross)
    }

    /// Check the feature's own parameters.
    pub fn validate(&self) -> Result<(), MapError> {
        if let Self::Roughness { half_window } = *self {
            if !(1..=MAX_ROUGHNESS_HALF_WINDOW).contains(&half_window) {
                return Err(MapError::Geometry(format!(
                    "roughness `half_window` must be in 1..={MAX_ROUGHNESS_HALF_WINDOW}, got {half_window}"
                )));
            }
        }
        Ok(())
    }
}

/// A position outside the map's extent (docs/design.md §2.1: features there are undefined,
/// never extrapolated).
#[derive(Debug, Clone, Copy, PartialEq, Error)]
#[error(
    "({x}, {y}) is outside the map, which spans x ∈ [{x_min}, {x_max}], y ∈ [{y_min}, {y_max}]"
)]
pub struct OutOfMap {
    /// The x asked about.
    pub x: f64,
    /// The y asked about.
    pub y: f64,
    /// The map's smallest x.
    pub x_min: f64,
    /// The map's largest x.
    pub x_max: f64,
    /// The map's smallest y.
    pub y_min: f64,
    /// The map's largest y.
    pub y_max: f64,
}

/// The cell holding a position and its bilinear weights.
#[derive(Debug, Clone, Copy)]
struct Cell {
    i: usize,
    j: usize,
    /// Fractions of the way from node i to i + 1 and from j to j + 1, in [0, 1].
    fx: f64,
    fy: f64,
}

/// An elevation map (docs/design.md §2.1).
#[derive(Debug, Clone, PartialEq)]
pub struct ElevationMap {
    geometry: MapGeometry,
    heights: Vec<f32>,
}

impl ElevationMap {
    /// A map from its geometry and `cols · rows` heights, row by row.
    pub fn new(geometry: MapGeometry, heights: Vec<f32>) -> Result<Self, MapError> {
        geometry.validate()?;
        if heights.len() as u64 != geometry.nodes() as u64 {
            return Err(MapError::WrongSize {
                expected: geometry.nodes() as u64,
                got: heights.len() as u64,
                cols: geometry.cols,
                rows: geometry.rows,
            });
        }
        if let Some(n) = heights.iter().position(|h| !(h.abs() <= MAX_HEIGHT)) {
            return Err(MapError::BadHeight {
                col: (n % geometry.cols as usize) as u32,
                row: (n / geometry.cols as usize) as u32,
                value: heights[n],
            });
        }
        Ok(Self { geometry, heights })
    }

    /// Where the map lies.
    pub fn geometry(&self) -> &MapGeometry {
        &self.geometry
    }

    /// The heights, row by row.
    pub fn heights(&self) -> &[f32] {
        &self.heights
    }

    #[inline]
    fn h(&self, i: usize, j: usize) -> f64 {
        f64::from(self.heights[j * self.geometry.cols as usize + i])
    }

    /// The cell of `(x, y)`, or where it lies outside the closed extent.
    #[inline]
    fn cell(&self, x: f64, y: f64) -> Result<Cell, OutOfMap> {
        let g = &self.geometry;
        let [x_min, x_max, y_min, y_max] = g.extent();
        // The test is on the extent itself, as `OutOfMap` reports it: its corners must be
        // inside even where (x − origin) / res rounds past the last node. `!(a <= b)` rejects
        // NaN with the out-of-range values.
        if !(x >= x_min && x <= x_max && y >= y_min && y <= y_max) {
            return Err(OutOfMap {
                x,
                y,
                x_min,
                x_max,
                y_min,
                y_max,
            });
        }
        let (ci, cj) = (f64::from(g.cols - 1), f64::from(g.rows - 1));
        let u = ((x - g.origin_x) / g.resolution).clamp(0.0, ci);
        let v = ((y - g.origin_y) / g.resolution).clamp(0.0, cj);
        // The last node belongs to the last cell, so i + 1 always exists.
        let i = (u.floor() as usize).min(g.cols as usize - 2);
        let j = (v.floor() as usize).min(g.rows as usize - 2);
        Ok(Cell {
            i,
            j,
            fx: u - i as f64,
            fy: v - j as f64,
        })
    }

    #[inline]
    fn blend(c: &Cell, f: impl Fn(usize, usize) -> f64) -> f64 {
        let (i, j) = (c.i, c.j);
        let bottom = f(i, j) * (1.0 - c.fx) + f(i + 1, j) * c.fx;
        let top = f(i, j + 1) * (1.0 - c.fx) + f(i + 1, j + 1) * c.fx;
        bottom * (1.0 - c.fy) + top * c.fy
    }

    /// ∂h/∂x at a node: the central difference, one-sided on the map's edge.
    #[inline]
    fn node_gx(&self, i: usize, j: usize) -> f64 {
        let last = self.geometry.cols as usize - 1;
        let (a, b) = (i.saturating_sub(1), (i + 1).min(last));
        (self.h(b, j) - self.h(a, j)) / ((b - a) as f64 * self.geometry.resolution)
    }

    /// ∂h/∂y at a node, as [`Self::node_gx`].
    #[inline]
    fn node_gy(&self, i: usize, j: usize) -> f64 {
        let last = self.geometry.rows as usize - 1;
        let (a, b) = (j.saturating_sub(1), (j + 1).min(last));
        (self.h(i, b) - self.h(i, a)) / ((b - a) as f64 * self.geometry.resolution)
    }

    /// Roughness at a node: the RMS residual of the least-squares plane over the window
    /// centred on it, shifted inward on the map's edges so that it is always whole (or the
    /// whole axis, on a map narrower than the window).
    fn node_roughness(&self, i: usize, j: usize, half: usize) -> f64 {
        let window = |at: usize, n: usize| -> (usize, usize) {
            let len = (2 * half + 1).min(n);
            let start = at.saturating_sub(half).min(n - len);
            (start, len)
        };
        let (i0, nx) = window(i, self.geometry.cols as usize);
        let (j0, ny) = window(j, self.geometry.rows as usize);
        // Offsets from the window's middle: on a whole, regular window 1, dx and dy are
        // orthogonal, so the plane's three coefficients separate.
        let (mx, my) = ((nx - 1) as f64 / 2.0, (ny - 1) as f64 / 2.0);
        let (mut s, mut s2, mut sx, mut sy) = (0.0, 0.0, 0.0, 0.0);
        // Heights relative to the window's first node keep the sums' cancellation small.
        let base = self.h(i0, j0);
        let cols = self.geometry.cols as usize;
        for b in 0..ny {
            // One slice per row: the inner loop then runs without per-node index checks,
            // and y's moment needs only the row's sum.
            let start = (j0 + b) * cols + i0;
            let (mut rs, mut rs2, mut rsx) = (0.0, 0.0, 0.0);
            for (a, &h) in self.heights[start..start + nx].iter().enumerate() {
                let h = f64::from(h) - base;
                rs += h;
                rs2 += h * h;
                rsx += (a as f64 - mx) * h;
            }
            s += rs;
            s2 += rs2;
            sx += rsx;
            sy += (b as f64 - my) * rs;
        }
        let n = (nx * ny) as f64;
        // Σdx² over the window: ny · Σ_a (a − mx)² = ny · nx (nx² − 1) / 12.
        let sxx = n * ((nx * nx - 1) as f64) / 12.0;
        let syy = n * ((ny * ny - 1) as f64) / 12.0;
        let mut rss = s2 - s * s / n;
        if sxx > 0.0 {
            rss -= sx * sx / sxx;
        }
        if syy > 0.0 {
            rss -= sy * sy / syy;
        }
        (rss.max(0.0) / n).sqrt()
    }

    /// Bilinear height at `(x, y)`.
    pub fn elevation(&self, x: f64, y: f64) -> Result<f64, OutOfMap> {
        let c = self.cell(x, y)?;
        Ok(Self::blend(&c, |i, j| self.h(i, j)))
    }

    /// `(∂h/∂x, ∂h/∂y)` at `(x, y)`: the nodes' central differences, interpolated bilinearly,
    /// so that the gradient is continuous across cells (exact on planes and on quadratics
    /// away from the edge).
    pub fn gradient(&self, x: f64, y: f64) -> Result<[f64; 2], OutOfMap> {
        Ok(self.cell_gradient(&self.cell(x, y)?))
    }

    #[inline]
    fn cell_gradient(&self, c: &Cell) -> [f64; 2] {
        [
            Self::blend(c, |i, j| self.node_gx(i, j)),
            Self::blend(c, |i, j| self.node_gy(i, j)),
        ]
    }

    /// Roughness at `(x, y)` over windows of `(2·half_window + 1)²` nodes, interpolated
    /// bilinearly from the four surrounding nodes.
    pub fn roughness(&self, x: f64, y: f64, half_window: usize) -> Result<f64, OutOfMap> {
        let c = self.cell(x, y)?;
        Ok(Self::blend(&c, |i, j| {
            self.node_roughness(i, j, half_window)
        }))
    }

    /// Every feature of `features` at pose `(x, y, heading)`, into `out` (one value each).
    /// The cell and the gradient are found once, whatever the number of features.
    pub fn features_at(
        &self,
        features: &[MapFeature],
        x: f64,
        y: f64,
        heading: f64,
        out: &mut [f64],
    ) -> Result<(), OutOfMap> {
        debug_assert!(out.len() >= features.len(), "one output per feature");
        let c = self.cell(x, y)?;
        let needs_gradient = features
            .iter()
            .any(|f| !matches!(f, MapFeature::Elevation | MapFeature::Roughness { .. }));
        let g = if needs_gradient {
            self.cell_gradient(&c)
        } else {
            [0.0; 2]
        };
        let (sin, cos) = heading.sin_cos();
        for (o, f) in out.iter_mut().zip(features) {
            *o = match *f {
                MapFeature::Elevation => Self::blend(&c, |i, j| self.h(i, j)),
                MapFeature::GradientX => g[0],
                MapFeature::GradientY => g[1],
                MapFeature::Slope => g[0].hypot(g[1]),
                MapFeature::GradeAlong => g[0] * cos + g[1] * sin,
                MapFeature::GradeAcross => -g[0] * sin + g[1] * cos,
                MapFeature::Roughness { half_window } => {
                    Self::blend(&c, |i, j| self.node_roughness(i, j, half_window))
                }
            };
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
