//! The terrain map: ice, pebble and concrete patches laid out randomly per seed.
//!
//! The track band is cut into `cells_along` equal arc-length segments and two lanes (inside and
//! outside the centreline). Exactly `round(ice_fraction · cells)` cells are ice; the others are
//! split evenly (by count, at random) between pebbles and concrete. The feature `c` of a state is
//! the friction coefficient of the cell under the car.
use super::track::{EllipseTrack, TrackPoint};
use rand::seq::SliceRandom;
use rand::Rng;

/// Friction coefficient of ice (tyre on wet ice is 0.05–0.15).
pub const MU_ICE: f64 = 0.1;
/// Friction coefficient of loose pebbles/gravel (0.4–0.6).
pub const MU_PEBBLES: f64 = 0.5;
/// Friction coefficient of dry concrete (0.8–1.0).
pub const MU_CONCRETE: f64 = 0.9;

/// One surface type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Surface {
    /// Ice, μ = 0.1.
    Ice,
    /// Pebbles, μ = 0.5.
    Pebbles,
    /// Concrete, μ = 0.9.
    Concrete,
}

impl Surface {
    /// The surface's friction coefficient.
    pub fn friction(self) -> f64 {
        match self {
            Surface::Ice => MU_ICE,
            Surface::Pebbles => MU_PEBBLES,
            Surface::Concrete => MU_CONCRETE,
        }
    }
}

/// The per-seed terrain map of one environment.
#[derive(Debug, Clone)]
pub struct Terrain {
    cells_along: usize,
    lap: f64,
    /// `cells[2 k + lane]`, lane 0 = inside the centreline, 1 = outside.
    cells: Vec<Surface>,
}

/// A terrain request that cannot be laid out.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TerrainError {
    /// The ice fraction is outside [0, 1].
    #[error("terrain: ice fraction must be in [0, 1], got {0}")]
    IceFraction(f64),
    /// Zero cells along the track.
    #[error("terrain: need at least one cell along the track")]
    NoCells,
}

impl Terrain {
    /// Lay out a random terrain with the given ice fraction (by cell count).
    pub fn random(
        track: &EllipseTrack,
        cells_along: usize,
        ice_fraction: f64,
        rng: &mut impl Rng,
    ) -> Result<Self, TerrainError> {
        if !(0.0..=1.0).contains(&ice_fraction) {
            return Err(TerrainError::IceFraction(ice_fraction));
        }
        if cells_along == 0 {
            return Err(TerrainError::NoCells);
        }
        let n = 2 * cells_along;
        let n_ice = (ice_fraction * n as f64).round() as usize;
        let n_pebbles = (n - n_ice) / 2;
        let mut cells: Vec<Surface> = (0..n)
            .map(|i| {
                if i < n_ice {
                    Surface::Ice
                } else if i < n_ice + n_pebbles {
                    Surface::Pebbles
                } else {
                    Surface::Concrete
                }
            })
            .collect();
        cells.shuffle(rng);
        Ok(Self {
            cells_along,
            lap: track.lap_length(),
            cells,
        })
    }

    /// A terrain of one surface everywhere (for tests and calibration).
    pub fn uniform(track: &EllipseTrack, surface: Surface) -> Self {
        Self {
            cells_along: 1,
            lap: track.lap_length(),
            cells: vec![surface; 2],
        }
    }

    /// The surface under a projected point (off-track points take the nearest lane's cell).
    pub fn surface_at(&self, p: &TrackPoint) -> Surface {
        let k = ((p.arc / self.lap * self.cells_along as f64).floor() as usize)
            .min(self.cells_along - 1);
        let lane = usize::from(p.lateral >= 0.0);
        self.cells[2 * k + lane]
    }

    /// The friction under a projected point: the feature `c` (docs/design.md §6).
    pub fn friction_at(&self, p: &TrackPoint) -> f64 {
        self.surface_at(p).friction()
    }

    /// Fraction of the track *area* that is ice (outside-lane cells are larger than inside ones).
    pub fn ice_area_fraction(&self, track: &EllipseTrack) -> f64 {
        // A band of width w/2 beside a closed convex curve of length L has area L·w/2 ± π(w/2)²,
        // shared between cells in proportion to their arc length (each cell spans 2π/cells of
        // the tangent turning only approximately, so integrate the curvature numerically).
        let hw = track.half_width();
        let steps = 64;
        let mut ice = 0.0;
        let mut total = 0.0;
        for k in 0..self.cells_along {
            for j in 0..steps {
                let arc = (k as f64 + (j as f64 + 0.5) / steps as f64) * self.lap
                    / self.cells_along as f64;
                let kappa = track.curvature(track.param_at(arc));
                let ds = self.lap / (self.cells_along * steps) as f64;
                // Area element of a lane: ∫ (1 ± κ d) dd over d ∈ [0, w/2].
                let inner = ds * (hw - 0.5 * kappa * hw * hw);
                let outer = ds * (hw + 0.5 * kappa * hw * hw);
                for (lane, area) in [(0, inner), (1, outer)] {
                    total += area;
                    if self.cells[2 * k + lane] == Surface::Ice {
                        ice += area;
                    }
                }
            }
        }
        ice / total
    }

    /// Number of cells of each surface: (ice, pebbles, concrete).
    pub fn counts(&self) -> (usize, usize, usize) {
        let c = |s| self.cells.iter().filter(|&&x| x == s).count();
        (c(Surface::Ice), c(Surface::Pebbles), c(Surface::Concrete))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::SeedableRng;

    #[test]
    fn ice_cell_count_matches_the_fraction() {
        let track = EllipseTrack::new(30.0, 18.0, 4.0).unwrap();
        for (f, want) in [(0.0, 0), (0.2, 10), (0.4, 19), (0.6, 29), (0.8, 38)] {
            let t = Terrain::random(&track, 24, f, &mut StdRng::seed_from_u64(3)).unwrap();
            let (ice, peb, con) = t.counts();
            assert_eq!(ice, want);
            assert_eq!(ice + peb + con, 48);
            assert!(peb.abs_diff(con) <= 1);
            let area = t.ice_area_fraction(&track);
            assert!((area - f).abs() < 0.06, "f = {f}: ice area {area}");
        }
    }

    #[test]
    fn layouts_differ_between_seeds_and_repeat_within_one() {
        let track = EllipseTrack::new(30.0, 18.0, 4.0).unwrap();
        let a = Terrain::random(&track, 24, 0.4, &mut StdRng::seed_from_u64(1)).unwrap();
        let b = Terrain::random(&track, 24, 0.4, &mut StdRng::seed_from_u64(1)).unwrap();
        let c = Terrain::random(&track, 24, 0.4, &mut StdRng::seed_from_u64(2)).unwrap();
        assert_eq!(a.cells, b.cells);
        assert_ne!(a.cells, c.cells);
        assert_eq!(
            Terrain::random(&track, 24, 1.5, &mut StdRng::seed_from_u64(1)).unwrap_err(),
            TerrainError::IceFraction(1.5)
        );
    }
}
