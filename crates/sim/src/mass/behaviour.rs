//! Biased logs: a human-like operator plus a mass-dependent safety rule (the paper's data
//! collection), and the randomised logs behind the ground-truth policy R*.
//!
//! The operator steers back to the centre line and holds a target speed. Operators drive light
//! cars hard and heavy cars gently: the target speed falls with the mass, and a safety rule
//! vetoes aggressive commands (full steering lock, or full throttle above a speed) with a
//! probability that grows with the mass. The vetoed command is replaced by its gentle version.
//! Which actions appear in the logs therefore depends on the mass (the feature) and the state,
//! the confounding that IPW and DR correct. Every logged row carries its exact propensity.
use super::course::{ActionGrid, RingCourse, RingEnv, TrackState};
use super::vehicle::{ActionNoise, VehicleError, VehicleParams};
use causalnav_core::estimate::{DataError, Dataset, DatasetBuilder, Transition};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The operator and safety-rule settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OperatorSettings {
    /// Mass at which the operator drives hardest (the lightest in the fleet).
    pub light_mass: f64,
    /// Mass at which the operator drives most gently (the heaviest).
    pub heavy_mass: f64,
    /// Target speed for the light car, m/s.
    pub light_target_speed: f64,
    /// Target speed for the heavy car, m/s (linear in mass between the two).
    pub heavy_target_speed: f64,
    /// Dead band around the target speed in which the operator coasts, m/s.
    pub speed_band: f64,
    /// Steering gain on the lateral offset, rad per m.
    pub gain_offset: f64,
    /// Steering gain on the heading error, rad per rad.
    pub gain_heading: f64,
    /// Probability that the operator tries a uniformly random command instead.
    pub explore: f64,
    /// Veto probability of an aggressive command at the light mass.
    pub light_veto: f64,
    /// Veto probability of an aggressive command at the heavy mass.
    pub heavy_veto: f64,
    /// Full throttle above this speed counts as aggressive, m/s.
    pub aggressive_speed: f64,
}

impl Default for OperatorSettings {
    fn default() -> Self {
        Self {
            light_mass: 15.0,
            heavy_mass: 30.0,
            light_target_speed: 8.0,
            heavy_target_speed: 5.0,
            speed_band: 0.5,
            gain_offset: 0.25,
            gain_heading: 0.8,
            explore: 0.3,
            light_veto: 0.0,
            heavy_veto: 0.9,
            aggressive_speed: 4.0,
        }
    }
}

/// The logging policy at one mass: a distribution over the action grid for each state.
#[derive(Debug, Clone)]
pub struct BehaviourPolicy {
    settings: OperatorSettings,
    grid: ActionGrid,
    course: RingCourse,
    max_steer: f64,
    wheelbase: f64,
}

impl BehaviourPolicy {
    /// The operator for cars with steering limit `max_steer` and wheelbase `wheelbase` on `course`.
    pub fn new(
        settings: OperatorSettings,
        grid: ActionGrid,
        course: RingCourse,
        max_steer: f64,
        wheelbase: f64,
    ) -> Self {
        Self {
            settings,
            grid,
            course,
            max_steer,
            wheelbase,
        }
    }

    /// Linear interpolation from the light to the heavy setting, clamped.
    fn by_mass(&self, mass: f64, light: f64, heavy: f64) -> f64 {
        let s = &self.settings;
        let t = ((mass - s.light_mass) / (s.heavy_mass - s.light_mass)).clamp(0.0, 1.0);
        light + t * (heavy - light)
    }

    /// The operator's target speed at `mass`.
    pub fn target_speed(&self, mass: f64) -> f64 {
        let s = &self.settings;
        self.by_mass(mass, s.light_target_speed, s.heavy_target_speed)
    }

    /// The probability that the safety rule vetoes an aggressive command at `mass`.
    pub fn veto_probability(&self, mass: f64) -> f64 {
        let s = &self.settings;
        self.by_mass(mass, s.light_veto, s.heavy_veto)
            .clamp(0.0, 1.0)
    }

    /// The operator's intended action before exploration and the safety rule.
    pub fn nominal(&self, s: &TrackState, mass: f64) -> usize {
        let st = &self.settings;
        let feedforward = (self.wheelbase / self.course.radius).atan();
        let steer = feedforward + st.gain_offset * s.d - st.gain_heading * s.psi;
        let target = self.target_speed(mass);
        let throttle = if s.v < target - st.speed_band {
            1.0
        } else if s.v > target + st.speed_band {
            -1.0
        } else {
            0.0
        };
        self.grid.nearest(throttle, steer, self.max_steer)
    }

    /// Is `action` aggressive in state `s`?
    pub fn aggressive(&self, action: usize, s: &TrackState) -> bool {
        let Some(c) = self.grid.commands.get(action) else {
            return false;
        };
        c.steer.abs() >= self.max_steer - 1e-9
            || (c.throttle >= 1.0 - 1e-9 && s.v > self.settings.aggressive_speed)
    }

    /// The gentle replacement of a vetoed command: no throttle, steering capped at a third.
    fn gentle(&self, action: usize) -> usize {
        let Some(c) = self.grid.commands.get(action) else {
            return action;
        };
        let cap = self.max_steer / 3.0;
        self.grid.nearest(
            c.throttle.min(0.0),
            c.steer.clamp(-cap, cap),
            self.max_steer,
        )
    }

    /// The full action distribution π_b(· | s, mass) after exploration and the safety rule.
    pub fn distribution(&self, s: &TrackState, mass: f64) -> Vec<f64> {
        let n = self.grid.len();
        let eps = self.settings.explore.clamp(0.0, 1.0);
        let mut proposal = vec![eps / n as f64; n];
        proposal[self.nominal(s, mass)] += 1.0 - eps;
        let veto = self.veto_probability(mass);
        let mut out = vec![0.0; n];
        for (a, &p) in proposal.iter().enumerate() {
            if self.aggressive(a, s) {
                out[a] += p * (1.0 - veto);
                out[self.gentle(a)] += p * veto;
            } else {
                out[a] += p;
            }
        }
        out
    }

    /// Sample an action and return it with its propensity.
    pub fn sample<R: Rng + ?Sized>(&self, s: &TrackState, mass: f64, rng: &mut R) -> (usize, f64) {
        let dist = self.distribution(s, mass);
        sample_index(&dist, rng)
    }
}

/// Draw an index from a discrete distribution; returns it with its probability.
pub fn sample_index<R: Rng + ?Sized>(dist: &[f64], rng: &mut R) -> (usize, f64) {
    let total: f64 = dist.iter().sum();
    let mut u = rng.random::<f64>() * total;
    for (i, &p) in dist.iter().enumerate() {
        if u < p {
            return (i, p / total);
        }
        u -= p;
    }
    // Rounding left u ≥ 0 past the end: take the last index with positive mass.
    let last = dist.iter().rposition(|&p| p > 0.0).unwrap_or(0);
    (last, dist.get(last).copied().unwrap_or(0.0) / total)
}

/// Why logs could not be made.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum LogError {
    /// The vehicle parameters are invalid.
    #[error(transparent)]
    Vehicle(#[from] VehicleError),
    /// A logged transition broke the dataset rules (a bug, reported rather than hidden).
    #[error(transparent)]
    Data(#[from] DataError),
}

/// The simulated world the logs come from (everything but the mass and the policy).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct World {
    /// The road.
    pub course: RingCourse,
    /// The action grid.
    pub grid: ActionGrid,
    /// Action noise.
    pub noise: ActionNoise,
    /// The car (its `mass_kg` is overridden per run).
    pub vehicle: VehicleParams,
}

impl World {
    /// The defaults of docs/experiments/mass.md.
    pub fn standard() -> Self {
        let vehicle = VehicleParams::default();
        Self {
            course: RingCourse::default(),
            grid: ActionGrid::standard(vehicle.max_steer_rad),
            noise: ActionNoise::default(),
            vehicle,
        }
    }

    /// The vehicle parameters at `mass`.
    pub fn at_mass(&self, mass: f64) -> VehicleParams {
        VehicleParams {
            mass_kg: mass,
            ..self.vehicle.clone()
        }
    }

    /// A fresh environment at `mass` from `start` at polar angle `phi`.
    pub fn env(&self, mass: f64, start: TrackState, phi: f64) -> Result<RingEnv, VehicleError> {
        RingEnv::new(
            self.course.clone(),
            self.grid.clone(),
            self.noise,
            self.at_mass(mass),
            start,
            phi,
        )
    }

    /// The operator policy for this world.
    pub fn operator(&self, settings: OperatorSettings) -> BehaviourPolicy {
        BehaviourPolicy::new(
            settings,
            self.grid.clone(),
            self.course.clone(),
            self.vehicle.max_steer_rad,
            self.vehicle.wheelbase_m,
        )
    }

    /// A start near the centre line, near rest (the evaluation and logging start).
    pub fn start_state<R: Rng + ?Sized>(&self, rng: &mut R) -> (TrackState, f64) {
        (
            TrackState {
                d: rng.random_range(-0.3..0.3),
                psi: rng.random_range(-0.05..0.05),
                v: rng.random_range(0.0..1.0),
            },
            rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
        )
    }
}

/// One stream of independent randomness per (seed, stream, index), so that logs do not depend
/// on thread scheduling.
pub fn stream_rng(seed: u64, stream: u64, index: u64) -> StdRng {
    // SplitMix-style mixing keeps nearby seeds far apart.
    let mut z = seed
        ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ index.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    StdRng::seed_from_u64(z ^ (z >> 31))
}

/// Operator logs at every mass in `masses`, pooled into one dataset: `episodes` episodes per mass
/// of at most `steps` steps each, ending early on a crash.
pub fn log_operator(
    world: &World,
    operator: &BehaviourPolicy,
    masses: &[f64],
    episodes: usize,
    steps: usize,
    seed: u64,
) -> Result<Dataset, LogError> {
    let jobs: Vec<(usize, usize)> = (0..masses.len())
        .flat_map(|m| (0..episodes).map(move |e| (m, e)))
        .collect();
    let chunks: Vec<Result<Vec<Transition>, LogError>> = jobs
        .par_iter()
        .map(|&(mi, e)| {
            let mass = masses[mi];
            let mut rng = stream_rng(seed, 1 + mi as u64, e as u64);
            let (start, phi) = world.start_state(&mut rng);
            let mut env = world.env(mass, start, phi)?;
            let mut out = Vec::with_capacity(steps);
            for t in 0..steps {
                let s = env.state();
                let (a, b) = operator.sample(&s, mass, &mut rng);
                let o = env.step(a, &mut rng);
                out.push(transition(
                    format!("m{mass}-e{e}"),
                    t,
                    &s,
                    mass,
                    a,
                    &o.next,
                    Some(b),
                    o.reward,
                ));
                if o.crashed {
                    break;
                }
            }
            Ok(out)
        })
        .collect();
    build(world, chunks)
}

/// Randomised logs at one mass: bursts of `burst` uniformly random actions from states drawn
/// uniformly over the road (|d| ≤ 0.95 w, |ψ| ≤ `max_psi`, 0 ≤ v ≤ `max_speed`), until `n` rows.
pub fn log_randomised(
    world: &World,
    mass: f64,
    n: usize,
    burst: usize,
    max_psi: f64,
    max_speed: f64,
    seed: u64,
) -> Result<Dataset, LogError> {
    let burst = burst.max(1);
    let bursts = n.div_ceil(burst);
    let a_count = world.grid.len();
    let w = 0.95 * world.course.half_width;
    let chunks: Vec<Result<Vec<Transition>, LogError>> = (0..bursts)
        .into_par_iter()
        .map(|e| {
            let mut rng = stream_rng(seed, 100 + (mass * 1000.0).round() as u64, e as u64);
            let start = TrackState {
                d: rng.random_range(-w..w),
                psi: rng.random_range(-max_psi..max_psi),
                v: rng.random_range(0.0..max_speed),
            };
            let phi = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            let mut env = world.env(mass, start, phi)?;
            let mut out = Vec::with_capacity(burst);
            for t in 0..burst {
                let s = env.state();
                let a = rng.random_range(0..a_count);
                let o = env.step(a, &mut rng);
                out.push(transition(
                    format!("rand-m{mass}-b{e}"),
                    t,
                    &s,
                    mass,
                    a,
                    &o.next,
                    Some(1.0 / a_count as f64),
                    o.reward,
                ));
                if o.crashed {
                    break;
                }
            }
            Ok(out)
        })
        .collect();
    build(world, chunks)
}

#[allow(clippy::too_many_arguments)]
fn transition(
    episode: String,
    t: usize,
    s: &TrackState,
    mass: f64,
    action: usize,
    next: &TrackState,
    propensity: Option<f64>,
    reward: f64,
) -> Transition {
    Transition {
        episode,
        t: t as i64,
        state: s.to_vec(),
        feature: vec![mass],
        action,
        next_state: next.to_vec(),
        propensity,
        reward: Some(reward),
        terminal: None,
    }
}

fn build(
    world: &World,
    chunks: Vec<Result<Vec<Transition>, LogError>>,
) -> Result<Dataset, LogError> {
    let mut b = DatasetBuilder::new(world.course.schema(&world.grid))?;
    for chunk in chunks {
        for tr in chunk? {
            b.push(&tr)?;
        }
    }
    Ok(b.finish()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distribution_sums_to_one_and_veto_grows_with_mass() {
        let w = World::standard();
        let op = w.operator(OperatorSettings::default());
        let s = TrackState {
            d: 0.0,
            psi: 0.0,
            v: 6.0,
        };
        let agg: Vec<usize> = (0..w.grid.len())
            .filter(|&a| op.aggressive(a, &s))
            .collect();
        assert!(!agg.is_empty());
        let mut last = f64::INFINITY;
        for m in [15.0, 20.0, 25.0, 30.0] {
            let d = op.distribution(&s, m);
            assert!((d.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            let p_agg: f64 = agg.iter().map(|&a| d[a]).sum();
            assert!(p_agg < last, "aggressive mass {p_agg} at {m} kg");
            last = p_agg;
        }
    }

    #[test]
    fn sampled_propensity_matches_distribution() {
        let w = World::standard();
        let op = w.operator(OperatorSettings::default());
        let s = TrackState {
            d: 0.4,
            psi: 0.1,
            v: 2.0,
        };
        let d = op.distribution(&s, 25.0);
        let mut rng = StdRng::seed_from_u64(9);
        for _ in 0..100 {
            let (a, b) = op.sample(&s, 25.0, &mut rng);
            assert!((b - d[a]).abs() < 1e-12);
        }
    }
}
