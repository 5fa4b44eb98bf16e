//! Procedural field-test terrain (docs/design.md §2.1, §6 `offroad`): gentle random hills, a
//! steep rocky mound across the middle of every waypoint leg, and the legs themselves.
//!
//! The mound is what makes the experiment mean something: it sits on the straight line
//! between two waypoints, so the fastest route climbs it, and its flanks are steep and bumpy,
//! so that driving them fast tips the vehicle while crawling over them does not (the hazard
//! is in the physics of `vehicle.rs`, not in any rule here). A detour around it is gentle.
use causalnav_core::terrain::{ElevationMap, MapError, MapGeometry};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// How a terrain is generated (everything but the seed; docs/design.md §2.1, §6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TerrainSettings {
    /// Side of the square map, m.
    pub size_m: f64,
    /// Node spacing, m (fine enough to carry the bumps: at least four nodes per wavelength).
    pub resolution_m: f64,
    /// Random gentle hills.
    pub gentle_hills: usize,
    /// Height of a gentle hill, m (range drawn uniformly from [0.5, 1] × this).
    pub gentle_height_m: f64,
    /// Width (σ) of a gentle hill, m (range [0.8, 1.2] × this).
    pub gentle_sigma_m: f64,
    /// Height of a hazard mound, m (range [0.9, 1.1] × this).
    pub mound_height_m: f64,
    /// Width (σ) of a hazard mound, m.
    pub mound_sigma_m: f64,
    /// Largest sideways shift of a mound off its leg's straight line, m.
    pub mound_offset_m: f64,
    /// Half-length of a mound's crest across the leg, m: a ridge, so that the straight route
    /// meets the same grade wherever it crosses (0 = a round mound).
    pub mound_half_length_m: f64,
    /// Amplitude of the rocks on a mound's flanks, m (scaled by the flank's share of the
    /// mound's steepest grade, so that flat ground has none).
    pub bump_amplitude_m: f64,
    /// Wavelength of the rocks, m.
    pub bump_wavelength_m: f64,
    /// The start and the waypoints, visited in order (leg k runs from point k to k + 1).
    pub waypoints: Vec<[f64; 2]>,
}

impl Default for TerrainSettings {
    fn default() -> Self {
        Self {
            size_m: 44.0,
            resolution_m: 0.25,
            gentle_hills: 10,
            gentle_height_m: 0.8,
            gentle_sigma_m: 5.0,
            mound_height_m: 1.4,
            mound_sigma_m: 2.6,
            mound_offset_m: 0.3,
            mound_half_length_m: 0.0,
            bump_amplitude_m: 0.04,
            bump_wavelength_m: 2.0,
            // S → A → B → C around the field, each leg about 26 m.
            waypoints: vec![[8.0, 8.0], [34.0, 9.0], [35.0, 35.0], [9.0, 34.0]],
        }
    }
}

/// One steep mound (the hazard, docs/design.md §6 `offroad`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Mound {
    /// Centre x, m.
    pub x: f64,
    /// Centre y, m.
    pub y: f64,
    /// Peak height above the surrounding terrain, m.
    pub height: f64,
    /// Gaussian width σ, m.
    pub sigma: f64,
    /// Half-length of the crest, m (along `crest_angle`).
    pub half_length: f64,
    /// Direction of the crest, rad (across the leg).
    pub crest_angle: f64,
}

impl Mound {
    /// Height of the mound at (x, y) and its flank weight in [0, 1] (the Gaussian's grade over
    /// its peak grade, for the rocks).
    fn at(&self, x: f64, y: f64) -> (f64, f64) {
        let (sin, cos) = self.crest_angle.sin_cos();
        let (dx, dy) = (x - self.x, y - self.y);
        let along = (dx * cos + dy * sin).abs();
        let across = -dx * sin + dy * cos;
        // Distance to the crest segment: a ridge with rounded ends.
        let beyond = (along - self.half_length).max(0.0);
        let q = (across * across + beyond * beyond) / (self.sigma * self.sigma);
        let h = self.height * (-0.5 * q).exp();
        // r/σ · e^{(1 − r²/σ²)/2}: 1 on the steepest flank, 0 on the crest and far away.
        let flank = q.sqrt() * (0.5 * (1.0 - q)).exp();
        (h, flank)
    }
}

/// A generated terrain: the map the planner reads and the simulator drives on (§2.1).
#[derive(Debug, Clone)]
pub struct Terrain {
    /// The elevation map (the features' source and the heightfield collider).
    pub map: ElevationMap,
    /// The hazard mounds, one per leg.
    pub mounds: Vec<Mound>,
    /// Start and waypoints.
    pub waypoints: Vec<[f64; 2]>,
    /// The seed it was generated from.
    pub seed: u64,
}

#[derive(Debug, Clone, Copy)]
struct Hill {
    x: f64,
    y: f64,
    h: f64,
    s: f64,
}

impl Terrain {
    /// Generate the terrain of `seed`.
    pub fn generate(settings: &TerrainSettings, seed: u64) -> Result<Self, MapError> {
        let mut rng = crate::mass::stream_rng(seed, 31, 0);
        let n = (settings.size_m / settings.resolution_m).round() as u32 + 1;
        let geometry = MapGeometry {
            origin_x: 0.0,
            origin_y: 0.0,
            resolution: settings.resolution_m,
            cols: n,
            rows: n,
        };
        let legs: Vec<([f64; 2], [f64; 2])> = settings
            .waypoints
            .windows(2)
            .map(|w| (w[0], w[1]))
            .collect();
        let mounds: Vec<Mound> = legs
            .iter()
            .map(|(a, b)| {
                let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
                let len = dx.hypot(dy).max(1e-9);
                let off = rng.random_range(-settings.mound_offset_m..=settings.mound_offset_m);
                let along = rng.random_range(0.45..=0.55);
                Mound {
                    x: a[0] + along * dx - off * dy / len,
                    y: a[1] + along * dy + off * dx / len,
                    height: settings.mound_height_m * rng.random_range(0.9..=1.1),
                    sigma: settings.mound_sigma_m,
                    half_length: settings.mound_half_length_m,
                    crest_angle: dy.atan2(dx) + std::f64::consts::FRAC_PI_2,
                }
            })
            .collect();
        // Gentle hills keep clear of the waypoints (the vehicle starts and stops on level-ish
        // ground) but may sit anywhere else, the detours included.
        let mut hills = Vec::new();
        let mut tries = 0;
        while hills.len() < settings.gentle_hills && tries < 1000 {
            tries += 1;
            let x = rng.random_range(0.0..settings.size_m);
            let y = rng.random_range(0.0..settings.size_m);
            let near_wp = settings
                .waypoints
                .iter()
                .any(|w| (w[0] - x).hypot(w[1] - y) < 4.0);
            if near_wp {
                continue;
            }
            hills.push(Hill {
                x,
                y,
                h: settings.gentle_height_m * rng.random_range(0.5..=1.0),
                s: settings.gentle_sigma_m * rng.random_range(0.8..=1.2),
            });
        }
        let phase = [
            rng.random_range(0.0..std::f64::consts::TAU),
            rng.random_range(0.0..std::f64::consts::TAU),
        ];
        let k = std::f64::consts::TAU / settings.bump_wavelength_m;
        let mut heights = Vec::with_capacity(geometry.nodes());
        for j in 0..n {
            for i in 0..n {
                let x = f64::from(i) * settings.resolution_m;
                let y = f64::from(j) * settings.resolution_m;
                let mut h = 0.0;
                for hl in &hills {
                    let r2 = (x - hl.x).powi(2) + (y - hl.y).powi(2);
                    h += hl.h * (-0.5 * r2 / (hl.s * hl.s)).exp();
                }
                for m in &mounds {
                    let (hm, flank) = m.at(x, y);
                    h += hm;
                    h += settings.bump_amplitude_m
                        * flank
                        * (k * x + phase[0]).sin()
                        * (k * y + phase[1]).sin();
                }
                heights.push(h as f32);
            }
        }
        Ok(Self {
            map: ElevationMap::new(geometry, heights)?,
            mounds,
            waypoints: settings.waypoints.clone(),
            seed,
        })
    }

    /// The legs as (from, to) pairs.
    pub fn legs(&self) -> Vec<([f64; 2], [f64; 2])> {
        self.waypoints.windows(2).map(|w| (w[0], w[1])).collect()
    }

    /// Largest |∇h| sampled along the straight segment of leg `leg` (every 0.1 m): how steep
    /// the direct route is.
    pub fn direct_route_max_slope(&self, leg: usize) -> f64 {
        let Some((a, b)) = self.legs().get(leg).copied() else {
            return f64::NAN;
        };
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        let steps = (len / 0.1).ceil().max(1.0) as usize;
        (0..=steps)
            .filter_map(|s| {
                let t = s as f64 / steps as f64;
                self.map
                    .gradient(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))
                    .ok()
            })
            .map(|g| g[0].hypot(g[1]))
            .fold(0.0, f64::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mound_sits_on_the_direct_route_and_is_steep() {
        let s = TerrainSettings::default();
        let t = Terrain::generate(&s, 3).unwrap();
        assert_eq!(t.mounds.len(), s.waypoints.len() - 1);
        for leg in 0..t.legs().len() {
            // The mound's flank grade is H/σ·e^{−1/2} ≈ 0.33; the rocks add to it.
            assert!(t.direct_route_max_slope(leg) > 0.3, "leg {leg}");
        }
        // The waypoints are on gentle ground.
        for w in &s.waypoints {
            let g = t.map.gradient(w[0], w[1]).unwrap();
            assert!(g[0].hypot(g[1]) < 0.2);
        }
    }

    #[test]
    fn same_seed_same_terrain() {
        let s = TerrainSettings::default();
        let a = Terrain::generate(&s, 5).unwrap();
        let b = Terrain::generate(&s, 5).unwrap();
        let c = Terrain::generate(&s, 6).unwrap();
        assert_eq!(a.map, b.map);
        assert_ne!(a.map, c.map);
    }
}
