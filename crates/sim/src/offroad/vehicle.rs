//! The field-test vehicle in rapier3d (docs/design.md §6 `offroad`): a 4WD ray-cast vehicle on
//! a heightfield collider built from the terrain's `ElevationMap`, commanded like a
//! differential-drive robot by (speed, turn rate).
//!
//! Pitch, roll, progress and failure all come from the physics: the drive force is limited, so
//! a grade steeper than about `asin(max_drive / m g)` stalls it; the suspension cannot follow
//! the mound's rocks at speed, so the chassis bounces, loses contact and tips on the steep
//! flanks, while at a crawl the wheels follow every rock. Frames as in `mass::vehicle`: rapier
//! is y-up and the planar frame is `(X, Y) = (x, −z)`.
use causalnav_core::terrain::ElevationMap;
use rapier3d::control::{DynamicRayCastVehicleController, WheelTuning};
use rapier3d::parry::utils::Array2;
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Standard gravity, m/s².
pub const GRAVITY: f64 = 9.81;

/// Physical settings of the vehicle (SI units); a Jackal-sized robot (docs/design.md §6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OffroadVehicleParams {
    /// Chassis mass, kg.
    pub mass_kg: f64,
    /// Largest total drive force, N (limits the climbable grade: stall).
    pub max_drive_n: f64,
    /// Speed-loop gain: drive force per m/s of speed error, per kg.
    pub speed_gain: f64,
    /// Distance between the axles, m.
    pub wheelbase_m: f64,
    /// Distance between the left and right wheels, m.
    pub track_m: f64,
    /// Wheel radius, m.
    pub wheel_radius_m: f64,
    /// Steering limit used to realise the turn rate, rad.
    pub max_steer_rad: f64,
    /// Suspension stiffness per unit chassis mass (rapier's convention), 1/s².
    pub suspension_stiffness: f64,
    /// Suspension damping as a fraction of critical (2√k per unit mass): a lightly damped
    /// suspension rings when rocks pass at its natural frequency, which only fast driving hits.
    pub damping_ratio: f64,
    /// Tyre friction coefficient (rapier's friction slip).
    pub tyre_friction: f64,
    /// Physics time step, s.
    pub physics_dt: f64,
    /// Control period: one command is held this long, s.
    pub control_period: f64,
}

impl Default for OffroadVehicleParams {
    fn default() -> Self {
        Self {
            mass_kg: 20.0,
            // 0.7 m g: grades past about tan(asin 0.7) ≈ 1 cannot be climbed; the mound's
            // flanks (≈ 0.5) can, at a crawl.
            max_drive_n: 0.7 * 20.0 * GRAVITY,
            // Stiff enough that a 0.3 grade costs only 0.15 m/s of speed error.
            speed_gain: 20.0,
            wheelbase_m: 0.5,
            track_m: 0.44,
            wheel_radius_m: 0.11,
            max_steer_rad: 0.6,
            suspension_stiffness: 60.0,
            damping_ratio: 0.1,
            tyre_friction: 1.0,
            physics_dt: 0.02,
            control_period: 0.2,
        }
    }
}

/// Settings or a terrain that cannot be simulated (docs/design.md §6).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum OffroadVehicleError {
    /// A parameter is not finite or not positive.
    #[error("vehicle parameter `{name}` must be finite and > 0, got {value}")]
    NotPositive {
        /// The parameter's name.
        name: &'static str,
        /// The value given.
        value: f64,
    },
    /// The control period is not a whole number of physics steps.
    #[error("control period {0} s is not a whole number of physics steps")]
    ControlPeriod(f64),
    /// The start pose is off the map.
    #[error("start pose is off the map: {0}")]
    OffMap(String),
}

impl OffroadVehicleParams {
    /// Check the parameters; returns the physics steps per control period.
    pub fn validate(&self) -> Result<usize, OffroadVehicleError> {
        for (name, value) in [
            ("mass_kg", self.mass_kg),
            ("max_drive_n", self.max_drive_n),
            ("speed_gain", self.speed_gain),
            ("wheelbase_m", self.wheelbase_m),
            ("track_m", self.track_m),
            ("wheel_radius_m", self.wheel_radius_m),
            ("max_steer_rad", self.max_steer_rad),
            ("suspension_stiffness", self.suspension_stiffness),
            ("damping_ratio", self.damping_ratio),
            ("tyre_friction", self.tyre_friction),
            ("physics_dt", self.physics_dt),
            ("control_period", self.control_period),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(OffroadVehicleError::NotPositive { name, value });
            }
        }
        let ratio = self.control_period / self.physics_dt;
        let steps = ratio.round();
        if steps < 1.0 || (ratio - steps).abs() > 1e-6 {
            return Err(OffroadVehicleError::ControlPeriod(self.control_period));
        }
        Ok(steps as usize)
    }
}

/// A (speed, turn rate) command, the differential-drive interface (§6).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DriveCommand {
    /// Commanded forward speed, m/s.
    pub speed: f64,
    /// Commanded yaw rate, rad/s (counter-clockwise positive).
    pub turn_rate: f64,
}

/// What the vehicle's body is doing, read from the rigid body (§6).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BodyState {
    /// Planar x, m.
    pub x: f64,
    /// Planar y, m.
    pub y: f64,
    /// Heading of the forward axis projected on the plane, rad.
    pub heading: f64,
    /// Forward speed (velocity along the body's forward axis), m/s.
    pub speed: f64,
    /// Pitch: the forward axis' angle above the horizontal, rad (positive nose up).
    pub pitch: f64,
    /// Roll: the lateral axis' angle above the horizontal, rad.
    pub roll: f64,
    /// Tilt: the angle between the body's up axis and the vertical, rad.
    pub tilt: f64,
    /// Wheels whose ray hits the ground.
    pub wheels_in_contact: usize,
}

/// The terrain as a rapier heightfield shape, built once and shared by every episode on it
/// (docs/design.md §2.1 grid).
#[derive(Clone)]
pub struct GroundShape {
    shape: SharedShape,
    centre: Vector,
}

impl std::fmt::Debug for GroundShape {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GroundShape").finish_non_exhaustive()
    }
}

impl GroundShape {
    /// The heightfield of `map`: parry's rows run along z = −Y, its columns along x.
    pub fn of(map: &ElevationMap) -> Self {
        let g = map.geometry();
        let (cols, rows) = (g.cols as usize, g.rows as usize);
        let heights = map.heights();
        // Column-major (row index fastest); parry row r is map row rows − 1 − r (z = −Y).
        let mut data = Vec::with_capacity(cols * rows);
        for i in 0..cols {
            for r in 0..rows {
                let j = rows - 1 - r;
                data.push(heights[j * cols + i]);
            }
        }
        let sx = (cols - 1) as f64 * g.resolution;
        let sz = (rows - 1) as f64 * g.resolution;
        let shape = SharedShape::heightfield(
            Array2::new(rows, cols, data),
            Vector::new(sx as Real, 1.0, sz as Real),
        );
        let centre = Vector::new(
            (g.origin_x + 0.5 * sx) as Real,
            0.0,
            -(g.origin_y + 0.5 * sz) as Real,
        );
        Self { shape, centre }
    }
}

/// One vehicle on one terrain, stepped by rapier (docs/design.md §6 `offroad`).
pub struct OffroadVehicle {
    params: OffroadVehicleParams,
    substeps: usize,
    world: PhysicsWorld,
    controller: DynamicRayCastVehicleController,
    chassis: RigidBodyHandle,
}

impl std::fmt::Debug for OffroadVehicle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OffroadVehicle")
            .field("params", &self.params)
            .field("state", &self.state())
            .finish()
    }
}

const CHASSIS_HALF_HEIGHT: f64 = 0.08;
const SUSPENSION_REST: f64 = 0.12;
const MOUNT_DROP: f64 = 0.04;

impl OffroadVehicle {
    /// A vehicle at planar pose (x, y, heading) at rest-speed `speed` on `ground`, whose
    /// heights are `map`'s (for the start height).
    pub fn new(
        params: OffroadVehicleParams,
        ground: &GroundShape,
        map: &ElevationMap,
        x: f64,
        y: f64,
        heading: f64,
        speed: f64,
    ) -> Result<Self, OffroadVehicleError> {
        let substeps = params.validate()?;
        let ground_h = map
            .elevation(x, y)
            .map_err(|e| OffroadVehicleError::OffMap(e.to_string()))?;
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, -GRAVITY as Real, 0.0);
        world.integration_parameters.dt = params.physics_dt as Real;
        world.insert(
            RigidBodyBuilder::fixed().translation(ground.centre),
            ColliderBuilder::new(ground.shape.clone()).friction(0.9),
        );
        let static_compression = GRAVITY / (4.0 * params.suspension_stiffness);
        // A few centimetres of drop so that no wheel starts below the surface.
        let height = ground_h
            + MOUNT_DROP
            + SUSPENSION_REST
            + params.wheel_radius_m
            + CHASSIS_HALF_HEIGHT.min(0.05)
            - static_compression;
        let forward = Vector::new(heading.cos() as Real, 0.0, -heading.sin() as Real);
        let (chassis, _) = world.insert(
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(x as Real, height as Real, -y as Real))
                .rotation(Vector::new(0.0, heading as Real, 0.0))
                .linvel(forward * speed as Real)
                .can_sleep(false),
            ColliderBuilder::cuboid(
                (0.5 * params.wheelbase_m + 0.1) as Real,
                CHASSIS_HALF_HEIGHT as Real,
                (0.5 * params.track_m - 0.02) as Real,
            )
            .mass(params.mass_kg as Real)
            .friction(0.6),
        );
        let mut controller = DynamicRayCastVehicleController::new(chassis);
        let k = params.suspension_stiffness;
        let tuning = WheelTuning {
            suspension_stiffness: k as Real,
            suspension_compression: (1.6 * params.damping_ratio * k.sqrt()) as Real,
            suspension_damping: (2.0 * params.damping_ratio * k.sqrt()) as Real,
            max_suspension_travel: 0.1,
            side_friction_stiffness: 1.0,
            friction_slip: params.tyre_friction as Real,
            max_suspension_force: 1.0e4,
        };
        let (hb, ht) = (0.5 * params.wheelbase_m, 0.5 * params.track_m);
        for (fx, fz) in [(hb, -ht), (hb, ht), (-hb, -ht), (-hb, ht)] {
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

    /// Hold `cmd` for one control period.
    pub fn step(&mut self, cmd: DriveCommand) {
        let dt = self.params.physics_dt;
        let p = &self.params;
        for _ in 0..self.substeps {
            let v = self.state().speed;
            // Speed loop with a saturated drive force (the source of stalls on steep grades).
            let force =
                (p.speed_gain * p.mass_kg * (cmd.speed - v)).clamp(-p.max_drive_n, p.max_drive_n);
            // The turn rate through a bicycle model: tan δ = ω L / v, at a floor speed so that
            // the command still turns the wheels at a crawl.
            let steer = (cmd.turn_rate * p.wheelbase_m / v.abs().max(0.3))
                .atan()
                .clamp(-p.max_steer_rad, p.max_steer_rad);
            for (i, wheel) in self.controller.wheels_mut().iter_mut().enumerate() {
                wheel.steering = if i < 2 { steer as Real } else { 0.0 };
                wheel.engine_force = (force / 4.0) as Real;
                wheel.brake = 0.0;
            }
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

    /// The body's state now.
    pub fn state(&self) -> BodyState {
        let contacts = self
            .controller
            .wheels()
            .iter()
            .filter(|w| w.raycast_info().is_in_contact)
            .count();
        let Some(body) = self.world.bodies.get(self.chassis) else {
            // The chassis is created in `new` and never removed.
            return BodyState {
                x: f64::NAN,
                y: f64::NAN,
                heading: f64::NAN,
                speed: f64::NAN,
                pitch: f64::NAN,
                roll: f64::NAN,
                tilt: f64::NAN,
                wheels_in_contact: 0,
            };
        };
        let t = body.translation();
        let rot = *body.rotation();
        let fwd = rot * Vector::new(1.0, 0.0, 0.0);
        let up = rot * Vector::new(0.0, 1.0, 0.0);
        let side = rot * Vector::new(0.0, 0.0, 1.0);
        let v = body.linvel();
        BodyState {
            x: t.x as f64,
            y: -t.z as f64,
            heading: (-fwd.z as f64).atan2(fwd.x as f64),
            speed: v.dot(fwd) as f64,
            pitch: (fwd.y as f64).clamp(-1.0, 1.0).asin(),
            // Local +z is the planar right-hand side, so −z is left: left side up is positive.
            roll: (-side.y as f64).clamp(-1.0, 1.0).asin(),
            tilt: (up.y as f64).clamp(-1.0, 1.0).acos(),
            wheels_in_contact: contacts,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use causalnav_core::terrain::MapGeometry;

    /// A plane rising along x with grade `g`, 20 m square at 0.25 m.
    fn plane(g: f64) -> ElevationMap {
        let n = 81u32;
        let geometry = MapGeometry {
            origin_x: 0.0,
            origin_y: 0.0,
            resolution: 0.25,
            cols: n,
            rows: n,
        };
        let heights = (0..n * n)
            .map(|k| (g * f64::from(k % n) * 0.25) as f32)
            .collect();
        ElevationMap::new(geometry, heights).unwrap()
    }

    fn drive(map: &ElevationMap, heading: f64, cmd: DriveCommand, steps: usize) -> BodyState {
        let ground = GroundShape::of(map);
        let p = OffroadVehicleParams::default();
        let mut car = OffroadVehicle::new(p, &ground, map, 5.0, 10.0, heading, 0.0).unwrap();
        for _ in 0..steps {
            car.step(cmd);
        }
        car.state()
    }

    #[test]
    fn on_flat_ground_it_tracks_the_speed_and_stays_level() {
        let s = drive(
            &plane(0.0),
            0.0,
            DriveCommand {
                speed: 1.0,
                turn_rate: 0.0,
            },
            25,
        );
        assert!((s.speed - 1.0).abs() < 0.15, "speed {}", s.speed);
        assert!(s.tilt.to_degrees() < 2.0);
        assert!(s.x > 8.0 && (s.y - 10.0).abs() < 0.5, "({}, {})", s.x, s.y);
        assert_eq!(s.wheels_in_contact, 4);
    }

    #[test]
    fn pitch_follows_the_grade_uphill_and_the_turn_rate_turns_left() {
        let g = 0.2;
        let s = drive(
            &plane(g),
            0.0,
            DriveCommand {
                speed: 0.5,
                turn_rate: 0.0,
            },
            20,
        );
        // Nose up by about atan(0.2) ≈ 11.3° (the heightfield's x is the map's x).
        assert!(
            (s.pitch - g.atan()).abs() < 0.05,
            "pitch {}",
            s.pitch.to_degrees()
        );
        let s = drive(
            &plane(0.0),
            0.0,
            DriveCommand {
                speed: 1.0,
                turn_rate: 0.5,
            },
            10,
        );
        assert!(s.heading > 0.4 && s.heading < 1.4, "heading {}", s.heading);
    }

    #[test]
    fn invalid_params_are_named() {
        let p = OffroadVehicleParams {
            mass_kg: 0.0,
            ..OffroadVehicleParams::default()
        };
        assert_eq!(
            p.validate(),
            Err(OffroadVehicleError::NotPositive {
                name: "mass_kg",
                value: 0.0
            })
        );
        let p = OffroadVehicleParams {
            control_period: 0.21,
            ..OffroadVehicleParams::default()
        };
        assert!(matches!(
            p.validate(),
            Err(OffroadVehicleError::ControlPeriod(_))
        ));
    }
}
