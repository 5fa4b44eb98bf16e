//! The vehicle: a first-order kinematic unicycle with a friction circle.
//!
//! Each control step (`dt`) a low-level controller tracks the command (v, ω); the ground delivers
//! what friction allows:
//! - **Longitudinal slip.** The wheels slip by a mean ratio that grows as friction falls
//!   (2% on concrete to 20% on ice), with multiplicative speed noise (2% to 10%).
//! - **Friction circle.** At forward speed `v_f` the lateral acceleration `v_f·ω` cannot exceed
//!   `μ g`, so the achieved yaw rate is `ω_a = clip(ω, ±μ g / v_f)`.
//! - **Side-slip.** The unmet part `e = |ω| − |ω_a|` of the command becomes a random sideways
//!   slide of standard deviation `spin · ½ v_f e dt²` (the displacement the missing centripetal
//!   acceleration stands for) and extra yaw noise of `spin · e`: a car that asks more of its
//!   tyres than they give runs wide of its intended arc (the friction-limited arc is all it
//!   gets, as for a point mass at the friction limit) and becomes unpredictable.
//! - Noise in yaw (0.05 to 0.20 rad/s) and lateral position (1% to 5% of the distance travelled)
//!   also grows as friction falls. All "concrete → ice" ranges interpolate linearly in μ.
//!
//! The model has no velocity memory: the state the planner sees, (x, y, heading), is Markov.
use super::actions::Command;
use super::terrain::{MU_CONCRETE, MU_ICE};
use super::track::wrap_angle;
use rand::Rng;
use rand_distr::StandardNormal;

/// Physical and noise settings of the vehicle (see the module doc for the model).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleParams {
    /// Control period, s.
    pub dt: f64,
    /// Gravitational acceleration, m/s².
    pub g: f64,
    /// Mean longitudinal slip ratio on concrete.
    pub slip_concrete: f64,
    /// Mean longitudinal slip ratio on ice.
    pub slip_ice: f64,
    /// Relative speed-noise standard deviation on concrete.
    pub speed_noise_concrete: f64,
    /// Relative speed-noise standard deviation on ice.
    pub speed_noise_ice: f64,
    /// Yaw-rate noise standard deviation on concrete, rad/s.
    pub yaw_noise_concrete: f64,
    /// Yaw-rate noise standard deviation on ice, rad/s.
    pub yaw_noise_ice: f64,
    /// Lateral noise standard deviation on concrete, as a fraction of the distance travelled.
    pub lateral_noise_concrete: f64,
    /// Lateral noise standard deviation on ice, as a fraction of the distance travelled.
    pub lateral_noise_ice: f64,
    /// Extra yaw-rate noise std per rad/s of unmet yaw command (skid unpredictability).
    pub spin: f64,
}

impl Default for VehicleParams {
    fn default() -> Self {
        Self {
            dt: 0.1,
            g: 9.81,
            slip_concrete: 0.02,
            slip_ice: 0.20,
            speed_noise_concrete: 0.02,
            speed_noise_ice: 0.10,
            yaw_noise_concrete: 0.05,
            yaw_noise_ice: 0.20,
            lateral_noise_concrete: 0.01,
            lateral_noise_ice: 0.05,
            spin: 0.3,
        }
    }
}

/// The result of one control step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// Pose after the step, (x, y, heading).
    pub pose: [f64; 3],
    /// Forward ground speed achieved, m/s.
    pub forward_speed: f64,
    /// Mean yaw rate the friction circle allowed, rad/s.
    pub achieved_yaw_rate: f64,
    /// `|ω| − |ω_a|`: the part of the yaw command the tyres could not deliver, rad/s.
    pub unmet_yaw_rate: f64,
}

impl VehicleParams {
    /// How loose the surface is: 0 on concrete, 1 on ice, linear in μ between them.
    pub fn looseness(&self, mu: f64) -> f64 {
        ((MU_CONCRETE - mu) / (MU_CONCRETE - MU_ICE)).clamp(0.0, 1.0)
    }

    /// The largest yaw rate the friction circle allows at forward speed `v` on friction `mu`.
    pub fn yaw_rate_limit(&self, mu: f64, v: f64) -> f64 {
        mu * self.g / v.max(1e-6)
    }

    /// Advance the pose by one control step under `cmd` on friction `mu`.
    pub fn step(&self, pose: [f64; 3], mu: f64, cmd: Command, rng: &mut impl Rng) -> StepOutcome {
        let lam = self.looseness(mu);
        let lerp = |c: f64, i: f64| c + lam * (i - c);
        let (xi_v, xi_w, xi_y): (f64, f64, f64) = (
            rng.sample(StandardNormal),
            rng.sample(StandardNormal),
            rng.sample(StandardNormal),
        );
        let slip = lerp(self.slip_concrete, self.slip_ice);
        let v_f = (cmd.v
            * (1.0 - slip)
            * (1.0 + lerp(self.speed_noise_concrete, self.speed_noise_ice) * xi_v))
            .max(0.0);
        let limit = self.yaw_rate_limit(mu, v_f);
        let w_a = cmd.w.clamp(-limit, limit);
        let unmet = cmd.w.abs() - w_a.abs();
        let dt = self.dt;
        let dist = v_f * dt;
        let theta = w_a * dt;
        // Exact arc for a constant yaw rate, in the body frame at the start of the step.
        let (forward, arc_lateral) = if theta.abs() > 1e-9 {
            (
                dist * theta.sin() / theta,
                dist * (1.0 - theta.cos()) / theta,
            )
        } else {
            (dist, 0.5 * dist * theta)
        };
        let slide = 0.5 * v_f * unmet * dt * dt;
        let lateral = arc_lateral
            + (lerp(self.lateral_noise_concrete, self.lateral_noise_ice) * dist
                + self.spin * slide)
                * xi_y;
        let dpsi = theta
            + (lerp(self.yaw_noise_concrete, self.yaw_noise_ice) + self.spin * unmet) * dt * xi_w;
        let (s, c) = pose[2].sin_cos();
        StepOutcome {
            pose: [
                pose[0] + forward * c - lateral * s,
                pose[1] + forward * s + lateral * c,
                wrap_angle(pose[2] + dpsi),
            ],
            forward_speed: v_f,
            achieved_yaw_rate: w_a,
            unmet_yaw_rate: unmet,
        }
    }
}
