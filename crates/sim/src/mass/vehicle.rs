//! A rigid-body car in rapier3d: a ray-cast vehicle on a flat ground plane (docs/design.md §6, `mass`).
//!
//! The chassis mass is the experiment's feature. The drive force, the brake force, the tyres' peak
//! force and the steering limit are the same for every mass, so a heavier chassis accelerates and
//! brakes more slowly and reaches its grip limit at a lower lateral acceleration.
//!
//! Frames: rapier's world is y-up. The planar frame used everywhere else in this module is
//! `(X, Y) = (x, −z)`, so that a positive yaw about +y turns the car counter-clockwise in the
//! plane, and the car's forward axis is its local +x.
use rand::Rng;
use rand_distr::{Distribution, Normal};
use rapier3d::control::{DynamicRayCastVehicleController, WheelTuning};
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Standard gravity, m/s².
pub const GRAVITY: f64 = 9.81;

/// Physical settings of the car; all SI units. Only `mass_kg` changes between runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VehicleParams {
    /// Chassis mass (the feature): 15, 20, 25 or 30 kg in the experiment.
    pub mass_kg: f64,
    /// Total drive force at full throttle, split over the two rear wheels.
    pub drive_force_n: f64,
    /// Total brake force at full brake, split over the four wheels.
    pub brake_force_n: f64,
    /// Peak tyre force per wheel (the friction circle's radius). Fixed across masses: the same
    /// tyres on a heavier chassis, the limiting case of tyre load sensitivity.
    pub tyre_peak_force_n: f64,
    /// Steering limit of the front wheels, rad.
    pub max_steer_rad: f64,
    /// Distance between the axles.
    pub wheelbase_m: f64,
    /// Distance between the left and right wheels.
    pub track_m: f64,
    /// Wheel radius.
    pub wheel_radius_m: f64,
    /// Aerodynamic drag `½ρC_dA`: drag force = this × v².
    pub drag_n_per_v2: f64,
    /// Rolling-resistance coefficient: force = this × m × g, against the motion.
    pub rolling_resistance: f64,
    /// Suspension stiffness per unit chassis mass (rapier's convention), 1/s².
    pub suspension_stiffness: f64,
    /// Physics time step.
    pub physics_dt: f64,
    /// Control period: one command is held for this long.
    pub control_period: f64,
}

impl Default for VehicleParams {
    /// A 1:5-scale car (about an RC buggy's size); see docs/experiments/mass.md for the reasoning.
    fn default() -> Self {
        Self {
            mass_kg: 20.0,
            drive_force_n: 50.0,
            brake_force_n: 80.0,
            // μ = 0.8 on a 20 kg chassis: 0.8 × 20 × 9.81 / 4.
            tyre_peak_force_n: 0.8 * 20.0 * GRAVITY / 4.0,
            max_steer_rad: 0.35,
            wheelbase_m: 0.6,
            track_m: 0.4,
            wheel_radius_m: 0.1,
            drag_n_per_v2: 0.35,
            rolling_resistance: 0.015,
            suspension_stiffness: 100.0,
            physics_dt: 1.0 / 60.0,
            control_period: 0.1,
        }
    }
}

/// Settings that cannot describe a car.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum VehicleError {
    /// A parameter is not finite or not positive.
    #[error("vehicle parameter `{name}` must be finite and > 0, got {value}")]
    NotPositive {
        /// The parameter's name.
        name: &'static str,
        /// The value given.
        value: f64,
    },
    /// The control period is not a whole number (≥ 1) of physics steps.
    #[error("control period {control_period} s is not a whole number of physics steps of {physics_dt} s")]
    ControlPeriod {
        /// The control period.
        control_period: f64,
        /// The physics step.
        physics_dt: f64,
    },
}

impl VehicleParams {
    /// Check that every parameter is physical; returns the number of physics steps per command.
    pub fn validate(&self) -> Result<usize, VehicleError> {
        let positive = [
            ("mass_kg", self.mass_kg),
            ("drive_force_n", self.drive_force_n),
            ("brake_force_n", self.brake_force_n),
            ("tyre_peak_force_n", self.tyre_peak_force_n),
            ("max_steer_rad", self.max_steer_rad),
            ("wheelbase_m", self.wheelbase_m),
            ("track_m", self.track_m),
            ("wheel_radius_m", self.wheel_radius_m),
            ("drag_n_per_v2", self.drag_n_per_v2),
            ("rolling_resistance", self.rolling_resistance),
            ("suspension_stiffness", self.suspension_stiffness),
            ("physics_dt", self.physics_dt),
            ("control_period", self.control_period),
        ];
        for (name, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(VehicleError::NotPositive { name, value });
            }
        }
        let ratio = self.control_period / self.physics_dt;
        let steps = ratio.round();
        if steps < 1.0 || (ratio - steps).abs() > 1e-6 {
            return Err(VehicleError::ControlPeriod {
                control_period: self.control_period,
                physics_dt: self.physics_dt,
            });
        }
        Ok(steps as usize)
    }

    /// Static suspension compression `g / (4 k)` (each wheel carries a quarter of the weight, and
    /// rapier's spring force is `k · compression · m`).
    fn static_compression(&self) -> f64 {
        GRAVITY / (4.0 * self.suspension_stiffness)
    }
}

/// A (throttle, steer) command: throttle in [−1, 1] (negative = brake), steer in rad.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Command {
    /// +1 full drive force, 0 coast, −1 full brake.
    pub throttle: f64,
    /// Front-wheel steering angle, rad; positive turns counter-clockwise (left).
    pub steer: f64,
}

/// Zero-mean Gaussian noise added to a command before it is executed (the paper's stochasticity).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ActionNoise {
    /// Standard deviation of the throttle noise.
    pub throttle_sd: f64,
    /// Standard deviation of the steering noise, rad.
    pub steer_sd: f64,
}

impl Default for ActionNoise {
    fn default() -> Self {
        Self {
            throttle_sd: 0.1,
            steer_sd: 0.03,
        }
    }
}

impl ActionNoise {
    /// The command actually executed: `cmd` plus noise drawn from `rng` (the caller seeds it).
    pub fn perturb<R: Rng + ?Sized>(&self, cmd: Command, rng: &mut R) -> Command {
        Command {
            throttle: cmd.throttle + gaussian(self.throttle_sd, rng),
            steer: cmd.steer + gaussian(self.steer_sd, rng),
        }
    }
}

fn gaussian<R: Rng + ?Sized>(sd: f64, rng: &mut R) -> f64 {
    // A non-positive or non-finite sd means "no noise"; Normal::new only fails for those.
    match Normal::new(0.0, sd) {
        Ok(n) if sd > 0.0 => n.sample(rng),
        _ => 0.0,
    }
}

/// The car's planar state, read from the rigid body.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlanarState {
    /// Planar x, m.
    pub x: f64,
    /// Planar y, m.
    pub y: f64,
    /// Heading of the forward axis, rad, in (−π, π].
    pub heading: f64,
    /// Signed forward speed, m/s.
    pub speed: f64,
    /// Yaw rate, rad/s (counter-clockwise positive).
    pub yaw_rate: f64,
    /// The chassis' up axis still points up (cos of the tilt > 0.5).
    pub upright: bool,
}

/// One car on a ground plane, stepped by rapier.
pub struct Vehicle {
    params: VehicleParams,
    substeps: usize,
    world: PhysicsWorld,
    controller: DynamicRayCastVehicleController,
    chassis: RigidBodyHandle,
}

impl std::fmt::Debug for Vehicle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Vehicle")
            .field("params", &self.params)
            .field("state", &self.state())
            .finish()
    }
}

const CHASSIS_HALF_HEIGHT: f64 = 0.06;
const SUSPENSION_REST: f64 = 0.15;
/// Wheel mounts sit this far below the chassis centre.
const MOUNT_DROP: f64 = 0.05;

impl Vehicle {
    /// A car at planar pose (x, y, heading) moving forward at `speed`, on its static suspension.
    pub fn new(
        params: VehicleParams,
        x: f64,
        y: f64,
        heading: f64,
        speed: f64,
    ) -> Result<Self, VehicleError> {
        let substeps = params.validate()?;
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, -GRAVITY as Real, 0.0);
        world.integration_parameters.dt = params.physics_dt as Real;
        // The ground: a large slab whose top face is y = 0.
        world.insert(
            RigidBodyBuilder::fixed().translation(Vector::new(0.0, -0.5, 0.0)),
            ColliderBuilder::cuboid(500.0, 0.5, 500.0).friction(0.8),
        );
        let height =
            MOUNT_DROP + SUSPENSION_REST - params.static_compression() + params.wheel_radius_m;
        let forward = planar_forward(heading);
        let (chassis, _) = world.insert(
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(x as Real, height as Real, -y as Real))
                .rotation(Vector::new(0.0, heading as Real, 0.0))
                .linvel(forward * speed as Real)
                .can_sleep(false),
            ColliderBuilder::cuboid(
                (0.5 * params.wheelbase_m + 0.15) as Real,
                CHASSIS_HALF_HEIGHT as Real,
                (0.5 * params.track_m - 0.02) as Real,
            )
            .mass(params.mass_kg as Real),
        );
        let mut controller = DynamicRayCastVehicleController::new(chassis);
        let tuning = WheelTuning {
            suspension_stiffness: params.suspension_stiffness as Real,
            // About 0.4–0.5 of critical damping (critical is 2√k per unit mass, quarter car).
            suspension_compression: (0.8 * params.suspension_stiffness.sqrt()) as Real,
            suspension_damping: (1.0 * params.suspension_stiffness.sqrt()) as Real,
            max_suspension_travel: 0.1,
            side_friction_stiffness: 1.0,
            // rapier's friction circle is suspension force × friction_slip; dividing the fixed
            // peak force by the static wheel load makes the peak force the same for every mass.
            friction_slip: (params.tyre_peak_force_n / (0.25 * params.mass_kg * GRAVITY)) as Real,
            max_suspension_force: 1.0e4,
        };
        let half_base = 0.5 * params.wheelbase_m;
        let half_track = 0.5 * params.track_m;
        for (fx, fz) in [
            (half_base, -half_track),
            (half_base, half_track),
            (-half_base, -half_track),
            (-half_base, half_track),
        ] {
            controller.add_wheel(
                Vector::new(fx as Real, -MOUNT_DROP as Real, fz as Real),
                Vector::new(0.0, -1.0, 0.0),
                Vector::new(0.0, 0.0, 1.0),
                SUSPENSION_REST as Real,
                params.wheel_radius_m as Real,
                &tuning,
            );
        }
        Ok(Self {
            params,
            substeps,
            world,
            controller,
            chassis,
        })
    }

    /// The parameters this car was built with.
    pub fn params(&self) -> &VehicleParams {
        &self.params
    }

    /// Hold `cmd` (clamped to the limits) for one control period.
    pub fn step(&mut self, cmd: Command) {
        let throttle = cmd.throttle.clamp(-1.0, 1.0);
        let steer = cmd
            .steer
            .clamp(-self.params.max_steer_rad, self.params.max_steer_rad);
        let dt = self.params.physics_dt;
        let drive = throttle.max(0.0) * self.params.drive_force_n / 2.0;
        // rapier's brake is a per-step impulse bound, so force × dt.
        let brake = (-throttle).max(0.0) * self.params.brake_force_n / 4.0 * dt;
        for (i, wheel) in self.controller.wheels_mut().iter_mut().enumerate() {
            let front = i < 2;
            wheel.steering = if front { steer as Real } else { 0.0 };
            wheel.engine_force = if front { 0.0 } else { drive as Real };
            wheel.brake = brake as Real;
        }
        for _ in 0..self.substeps {
            self.apply_resistance();
            let world = &mut self.world;
            let queries = world.broad_phase.as_query_pipeline_mut(
                world.narrow_phase.query_dispatcher(),
                &mut world.bodies,
                &mut world.colliders,
                QueryFilter::exclude_dynamic().exclude_rigid_body(self.chassis),
            );
            self.controller.update_vehicle(dt as Real, queries);
            self.world.step();
        }
    }

    /// Drag (∝ v²) and rolling resistance (∝ m g), applied as an impulse against the velocity.
    fn apply_resistance(&mut self) {
        let dt = self.params.physics_dt;
        let m = self.params.mass_kg;
        let (drag, roll) = (self.params.drag_n_per_v2, self.params.rolling_resistance);
        let Some(body) = self.world.bodies.get_mut(self.chassis) else {
            return;
        };
        let v = body.linvel();
        let planar = Vector::new(v.x, 0.0, v.z);
        let speed = planar.length() as f64;
        if speed < 1e-6 {
            return;
        }
        let force = drag * speed * speed + roll * m * GRAVITY;
        // Never reverse the motion within one step.
        let impulse = (force * dt).min(m * speed);
        body.apply_impulse(planar * (-(impulse / speed) as Real), true);
    }

    /// The planar state now.
    pub fn state(&self) -> PlanarState {
        let Some(body) = self.world.bodies.get(self.chassis) else {
            // The chassis handle is created in `new` and never removed.
            return PlanarState {
                x: f64::NAN,
                y: f64::NAN,
                heading: f64::NAN,
                speed: f64::NAN,
                yaw_rate: f64::NAN,
                upright: false,
            };
        };
        let t = body.translation();
        let rot = *body.rotation();
        let fwd = rot * Vector::new(1.0, 0.0, 0.0);
        let up = rot * Vector::new(0.0, 1.0, 0.0);
        let v = body.linvel();
        PlanarState {
            x: t.x as f64,
            y: -t.z as f64,
            heading: (-fwd.z as f64).atan2(fwd.x as f64),
            speed: v.dot(fwd) as f64,
            yaw_rate: body.angvel().y as f64,
            upright: up.y > 0.5,
        }
    }
}

/// The world-frame unit vector of planar heading `heading`.
fn planar_forward(heading: f64) -> Vector {
    Vector::new(heading.cos() as Real, 0.0, -heading.sin() as Real)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn coasting_car_stays_upright_and_slows_down() {
        let params = VehicleParams::default();
        let steps = (2.0 / params.control_period).round() as usize;
        let mut car = Vehicle::new(params, 0.0, 0.0, 0.3, 5.0).unwrap();
        for _ in 0..steps {
            car.step(Command {
                throttle: 0.0,
                steer: 0.0,
            });
        }
        let s = car.state();
        assert!(s.upright);
        assert!(s.speed > 2.0 && s.speed < 5.0, "speed {}", s.speed);
        // Straight ahead along heading 0.3 rad.
        assert!((s.heading - 0.3).abs() < 0.05, "heading {}", s.heading);
        assert!((s.y / s.x - 0.3f64.tan()).abs() < 0.05);
    }

    #[test]
    fn positive_steer_turns_left() {
        let params = VehicleParams::default();
        // One second of driving, whatever the control period.
        let steps = (1.0 / params.control_period).round() as usize;
        let mut car = Vehicle::new(params, 0.0, 0.0, 0.0, 3.0).unwrap();
        for _ in 0..steps {
            car.step(Command {
                throttle: 0.2,
                steer: 0.2,
            });
        }
        let s = car.state();
        assert!(s.heading > 0.3, "heading {}", s.heading);
        assert!(s.y > 0.0);
    }

    #[test]
    fn invalid_params_are_named() {
        let p = VehicleParams {
            mass_kg: -1.0,
            ..VehicleParams::default()
        };
        assert_eq!(
            p.validate(),
            Err(VehicleError::NotPositive {
                name: "mass_kg",
                value: -1.0
            })
        );
        let p = VehicleParams {
            control_period: 0.11,
            ..VehicleParams::default()
        };
        assert!(matches!(
            p.validate(),
            Err(VehicleError::ControlPeriod { .. })
        ));
    }

    #[test]
    fn noise_has_the_requested_spread() {
        let noise = ActionNoise {
            throttle_sd: 0.1,
            steer_sd: 0.03,
        };
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let n = 20_000;
        let cmd = Command {
            throttle: 0.5,
            steer: 0.0,
        };
        let draws: Vec<Command> = (0..n).map(|_| noise.perturb(cmd, &mut rng)).collect();
        let mean_t = draws.iter().map(|c| c.throttle).sum::<f64>() / n as f64;
        let var_s = draws.iter().map(|c| c.steer * c.steer).sum::<f64>() / n as f64;
        assert!((mean_t - 0.5).abs() < 0.005);
        assert!((var_s.sqrt() - 0.03).abs() < 0.001);
    }
}
