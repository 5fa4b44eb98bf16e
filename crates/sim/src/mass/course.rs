//! The task: lap a ring road fast without leaving it (docs/design.md §6, `mass`).
//!
//! The course is a circular road (centre-line radius `radius`, half-width `half_width`) driven
//! counter-clockwise. The dynamics are the same at every point of a ring, so the state is the
//! car's planar pose relative to the centre line (Frenet frame) plus its speed:
//! `d` (lateral offset, + outwards), `psi` (heading error, wrapped) and `v` (forward speed).
//! The reward is the progress along the centre line in metres; leaving the road (|d| > half-width)
//! or rolling over is a crash: a penalty and the end of the episode.
use super::vehicle::{ActionNoise, Command, PlanarState, Vehicle, VehicleError, VehicleParams};
use causalnav_core::estimate::{ActionSpec, DimKind, FeatureDim, Schema, StateDim};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

pub use causalnav_core::angle::wrap_angle;

/// The ring road and its reward.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RingCourse {
    /// Centre-line radius, m.
    pub radius: f64,
    /// Half the road's width, m.
    pub half_width: f64,
    /// Reward on a crash (negative), in the progress unit (m).
    pub crash_penalty: f64,
}

impl Default for RingCourse {
    fn default() -> Self {
        Self {
            radius: 10.0,
            half_width: 1.5,
            crash_penalty: -50.0,
        }
    }
}

/// The track-relative state `(d, psi, v)` (the planner's and the dataset's state).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackState {
    /// Lateral offset from the centre line, m (+ outwards).
    pub d: f64,
    /// Heading error against the counter-clockwise tangent, rad in (−π, π].
    pub psi: f64,
    /// Forward speed, m/s.
    pub v: f64,
}

impl TrackState {
    /// As a state vector in schema order.
    pub fn to_vec(self) -> Vec<f64> {
        vec![self.d, self.psi, self.v]
    }
}

impl RingCourse {
    /// The dataset schema: state (d, psi, v), feature `mass`, the action grid.
    pub fn schema(&self, grid: &ActionGrid) -> Schema {
        Schema {
            state: vec![
                StateDim {
                    name: "d".into(),
                    kind: DimKind::Linear,
                },
                StateDim {
                    name: "psi".into(),
                    kind: DimKind::Angle,
                },
                StateDim {
                    name: "v".into(),
                    kind: DimKind::Linear,
                },
            ],
            features: vec![FeatureDim::logged("mass")],
            action_params: vec!["throttle".into(), "steer".into()],
            actions: grid
                .commands
                .iter()
                .map(|c| ActionSpec {
                    name: format!("t{:+.1}_s{:+.2}", c.throttle, c.steer),
                    params: vec![c.throttle, c.steer],
                })
                .collect(),
            pose: None,
            map: None,
        }
    }

    /// Track-relative state and the polar angle φ of the car (for progress).
    pub fn frenet(&self, p: &PlanarState) -> (TrackState, f64) {
        let r = p.x.hypot(p.y);
        let phi = p.y.atan2(p.x);
        let tangent = phi + 0.5 * PI;
        (
            TrackState {
                d: r - self.radius,
                psi: wrap_angle(p.heading - tangent),
                v: p.speed,
            },
            phi,
        )
    }

    /// The planar pose (x, y, heading) of track state `s` at polar angle `phi`.
    pub fn pose(&self, s: &TrackState, phi: f64) -> (f64, f64, f64) {
        let r = self.radius + s.d;
        (
            r * phi.cos(),
            r * phi.sin(),
            wrap_angle(phi + 0.5 * PI + s.psi),
        )
    }

    /// Off the road?
    pub fn off_road(&self, d: f64) -> bool {
        d.abs() > self.half_width
    }

    /// Is a state-vector (d, psi, v) terminal (a crash state)? Used for the planner's Dirichlet
    /// rows and by the baselines to stop bootstrapping.
    pub fn is_crash_state(&self, state: &[f64]) -> bool {
        state.first().is_some_and(|&d| self.off_road(d))
    }

    /// The planner's reward R(s, a): expected progress in one control period, `v cos ψ · R/(R+d) · Δt`
    /// (the centre-line speed of a car at offset d), as an evalexpr formula over the schema names.
    pub fn reward_expression(&self, control_period: f64) -> String {
        format!(
            "v * math::cos(psi) * {r} / ({r} + d) * {dt}",
            r = self.radius,
            dt = control_period
        )
    }
}

/// The discrete (throttle, steer) command grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActionGrid {
    /// Commands in action-index order.
    pub commands: Vec<Command>,
}

impl ActionGrid {
    /// Throttle {−1, 0, +1} × steer {−s, −s/3, 0, s/3, s} with s the steering limit: 15 actions.
    pub fn standard(max_steer: f64) -> Self {
        let mut commands = Vec::new();
        for &throttle in &[-1.0, 0.0, 1.0] {
            for &k in &[-1.0, -1.0 / 3.0, 0.0, 1.0 / 3.0, 1.0] {
                commands.push(Command {
                    throttle,
                    steer: k * max_steer,
                });
            }
        }
        Self { commands }
    }

    /// Number of actions.
    pub fn len(&self) -> usize {
        self.commands.len()
    }

    /// Is the grid empty?
    pub fn is_empty(&self) -> bool {
        self.commands.is_empty()
    }

    /// Index of the command closest to (throttle, steer), steer measured in units of `max_steer`.
    pub fn nearest(&self, throttle: f64, steer: f64, max_steer: f64) -> usize {
        let mut best = (f64::INFINITY, 0);
        for (i, c) in self.commands.iter().enumerate() {
            let e = (c.throttle - throttle).powi(2) + ((c.steer - steer) / max_steer).powi(2);
            if e < best.0 {
                best = (e, i);
            }
        }
        best.1
    }
}

/// What one control step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// The state after the step.
    pub next: TrackState,
    /// Progress in metres, or the crash penalty.
    pub reward: f64,
    /// The car left the road or rolled over; the episode is over.
    pub crashed: bool,
}

/// One car on the ring: the environment the experiment steps.
#[derive(Debug)]
pub struct RingEnv {
    course: RingCourse,
    grid: ActionGrid,
    noise: ActionNoise,
    car: Vehicle,
    state: TrackState,
    phi: f64,
}

impl RingEnv {
    /// A car of `params` placed at track state `start`, at polar angle `phi`.
    pub fn new(
        course: RingCourse,
        grid: ActionGrid,
        noise: ActionNoise,
        params: VehicleParams,
        start: TrackState,
        phi: f64,
    ) -> Result<Self, VehicleError> {
        let (x, y, heading) = course.pose(&start, phi);
        let car = Vehicle::new(params, x, y, heading, start.v)?;
        let (state, phi) = course.frenet(&car.state());
        Ok(Self {
            course,
            grid,
            noise,
            car,
            state,
            phi,
        })
    }

    /// The current track state.
    pub fn state(&self) -> TrackState {
        self.state
    }

    /// Execute action `action` (plus seeded noise from `rng`) for one control period.
    /// An index outside the grid is treated as the coast-straight command (never produced by the
    /// experiment's policies, which choose from the same grid).
    pub fn step<R: Rng + ?Sized>(&mut self, action: usize, rng: &mut R) -> StepOutcome {
        let cmd = self.grid.commands.get(action).copied().unwrap_or(Command {
            throttle: 0.0,
            steer: 0.0,
        });
        self.car.step(self.noise.perturb(cmd, rng));
        let planar = self.car.state();
        let (next, phi) = self.course.frenet(&planar);
        let dphi = wrap_angle(phi - self.phi);
        self.phi = phi;
        self.state = next;
        let crashed = self.course.off_road(next.d) || !planar.upright || !next.v.is_finite();
        let reward = if crashed {
            self.course.crash_penalty
        } else {
            self.course.radius * dphi
        };
        StepOutcome {
            next,
            reward,
            crashed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frenet_and_pose_round_trip() {
        let c = RingCourse::default();
        let s = TrackState {
            d: 0.7,
            psi: -0.2,
            v: 3.0,
        };
        let (x, y, h) = c.pose(&s, 2.5);
        let p = PlanarState {
            x,
            y,
            heading: h,
            speed: 3.0,
            yaw_rate: 0.0,
            upright: true,
        };
        let (back, phi) = c.frenet(&p);
        assert!((back.d - 0.7).abs() < 1e-12);
        assert!((back.psi + 0.2).abs() < 1e-12);
        assert!((phi - 2.5).abs() < 1e-12);
    }

    #[test]
    fn grid_is_15_actions_and_nearest_finds_them() {
        let g = ActionGrid::standard(0.35);
        assert_eq!(g.len(), 15);
        for (i, c) in g.commands.iter().enumerate() {
            assert_eq!(g.nearest(c.throttle, c.steer, 0.35), i);
        }
    }
}
