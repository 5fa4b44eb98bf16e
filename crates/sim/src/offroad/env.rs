//! One drive on one terrain: the vehicle, the discrete (speed, turn rate) actions, command
//! noise and the failure rules (tip, stall, off the map) shared by the operator's logs and the
//! closed-loop trials (docs/design.md §6 `offroad`).
use super::terrain::Terrain;
use super::vehicle::{
    BodyState, DriveCommand, GroundShape, OffroadVehicle, OffroadVehicleError, OffroadVehicleParams,
};
use causalnav_core::terrain::MapFeature;
use rand::Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// The world every drive shares: actions, noise, failure rules and the vehicle (§6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FieldRules {
    /// Commanded speeds, m/s (slow to fast).
    pub speeds: Vec<f64>,
    /// Commanded turn rates, rad/s.
    pub turn_rates: Vec<f64>,
    /// Standard deviation of the speed command's noise, m/s.
    pub speed_noise: f64,
    /// Standard deviation of the turn-rate command's noise, rad/s.
    pub turn_noise: f64,
    /// The body tilts past this (rad) = tipped over (a Jackal-sized robot's tip-over envelope).
    pub tip_tilt_rad: f64,
    /// Stalled: moved less than `stall_distance_m` over the last `stall_time_s`.
    pub stall_time_s: f64,
    /// See `stall_time_s`, m.
    pub stall_distance_m: f64,
    /// The vehicle.
    pub vehicle: OffroadVehicleParams,
}

impl Default for FieldRules {
    fn default() -> Self {
        Self {
            speeds: vec![0.5, 1.0, 2.0],
            turn_rates: vec![-0.6, 0.0, 0.6],
            speed_noise: 0.05,
            turn_noise: 0.05,
            tip_tilt_rad: 25f64.to_radians(),
            stall_time_s: 5.0,
            stall_distance_m: 0.3,
            vehicle: OffroadVehicleParams::default(),
        }
    }
}

impl FieldRules {
    /// The action set, speed-major: action `i · |turn_rates| + j` is (speeds[i], turn_rates[j]).
    pub fn actions(&self) -> Vec<DriveCommand> {
        self.speeds
            .iter()
            .flat_map(|&speed| {
                self.turn_rates
                    .iter()
                    .map(move |&turn_rate| DriveCommand { speed, turn_rate })
            })
            .collect()
    }

    /// Index of (speed index, turn index).
    pub fn action_index(&self, speed: usize, turn: usize) -> usize {
        speed * self.turn_rates.len() + turn
    }
}

/// Why a drive ended early (§6 `offroad`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Failure {
    /// Tilted past the tip-over angle.
    Tipped,
    /// No progress for the stall time.
    Stalled,
    /// Left the map.
    OffMap,
}

/// One control step's result (§6 `offroad`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// The body after the step.
    pub body: BodyState,
    /// The drive failed during this step.
    pub failure: Option<Failure>,
}

/// A drive in progress (docs/design.md §6 `offroad`).
pub struct Drive<'a> {
    terrain: &'a Terrain,
    rules: &'a FieldRules,
    actions: Vec<DriveCommand>,
    vehicle: OffroadVehicle,
    recent: VecDeque<(f64, f64)>,
    window: usize,
    /// Control steps driven.
    pub steps: usize,
}

impl std::fmt::Debug for Drive<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Drive")
            .field("steps", &self.steps)
            .field("vehicle", &self.vehicle)
            .finish_non_exhaustive()
    }
}

/// The planner's state vector (x, y, heading, speed) of a body (docs/design.md §2.2: speed
/// is in the state because the hazard depends on it).
pub fn state_vector(b: &BodyState) -> [f64; 4] {
    [b.x, b.y, b.heading, b.speed]
}

/// The map's slope |∇h| at a position (the planner's feature, docs/design.md §2.1).
pub fn slope_at(terrain: &Terrain, x: f64, y: f64) -> Option<f64> {
    let mut out = [0.0];
    terrain
        .map
        .features_at(&[MapFeature::Slope], x, y, 0.0, &mut out)
        .ok()
        .map(|()| out[0])
}

impl<'a> Drive<'a> {
    /// Start at rest at pose (x, y, heading).
    pub fn start(
        terrain: &'a Terrain,
        ground: &GroundShape,
        rules: &'a FieldRules,
        pose: [f64; 3],
    ) -> Result<Self, OffroadVehicleError> {
        let vehicle = OffroadVehicle::new(
            rules.vehicle.clone(),
            ground,
            &terrain.map,
            pose[0],
            pose[1],
            pose[2],
            0.0,
        )?;
        let window = (rules.stall_time_s / rules.vehicle.control_period).round() as usize;
        let mut d = Self {
            terrain,
            rules,
            actions: rules.actions(),
            vehicle,
            recent: VecDeque::with_capacity(window + 1),
            window: window.max(1),
            steps: 0,
        };
        // Settle on the suspension (half a second at a standstill), not counted as driving.
        for _ in 0..((0.5 / rules.vehicle.control_period).round() as usize).max(1) {
            d.vehicle.step(DriveCommand {
                speed: 0.0,
                turn_rate: 0.0,
            });
        }
        Ok(d)
    }

    /// The body now.
    pub fn body(&self) -> BodyState {
        self.vehicle.state()
    }

    /// Hold action `a` (plus command noise) for one control period.
    pub fn step<R: Rng + ?Sized>(&mut self, a: usize, rng: &mut R) -> Step {
        let cmd = self.actions.get(a).copied().unwrap_or(DriveCommand {
            speed: 0.0,
            turn_rate: 0.0,
        });
        let noisy = DriveCommand {
            speed: cmd.speed + gaussian(self.rules.speed_noise, rng),
            turn_rate: cmd.turn_rate + gaussian(self.rules.turn_noise, rng),
        };
        self.vehicle.step(noisy);
        self.steps += 1;
        let body = self.vehicle.state();
        let failure = self.failure(&body);
        Step { body, failure }
    }

    fn failure(&mut self, b: &BodyState) -> Option<Failure> {
        if !(b.tilt <= self.rules.tip_tilt_rad) {
            return Some(Failure::Tipped);
        }
        let [x0, x1, y0, y1] = self.terrain.map.geometry().extent();
        if !(b.x > x0 + 0.5 && b.x < x1 - 0.5 && b.y > y0 + 0.5 && b.y < y1 - 0.5) {
            return Some(Failure::OffMap);
        }
        self.recent.push_back((b.x, b.y));
        if self.recent.len() > self.window {
            if let Some((x, y)) = self.recent.pop_front() {
                if (b.x - x).hypot(b.y - y) < self.rules.stall_distance_m {
                    return Some(Failure::Stalled);
                }
            }
        }
        None
    }
}

fn gaussian<R: Rng + ?Sized>(sd: f64, rng: &mut R) -> f64 {
    match Normal::new(0.0, sd) {
        Ok(n) if sd > 0.0 => n.sample(rng),
        _ => 0.0,
    }
}
