//! The race environment: track, terrain and vehicle, with the reward and crash rule; drivers
//! (behaviour policies as action distributions), rollouts and data collection.
use super::actions::ActionGrid;
use super::safety::SafetyController;
use super::terrain::Terrain;
use super::track::{EllipseTrack, TrackPoint};
use super::vehicle::{StepOutcome, VehicleParams};
use super::RaceError;
use causalnav_core::estimate::{Dataset, DimKind, FeatureDim, Pose, Schema, StateDim, Transition};
use rand::Rng;

/// One environment: an ice level's terrain on the shared track.
#[derive(Debug, Clone)]
pub struct RaceEnv {
    /// The track geometry.
    pub track: EllipseTrack,
    /// The terrain map (the feature).
    pub terrain: Terrain,
    /// The vehicle model.
    pub vehicle: VehicleParams,
    /// The action grid.
    pub grid: ActionGrid,
    /// Reward lost in a crash (m of progress).
    pub crash_penalty: f64,
}

/// The result of one environment step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvStep {
    /// The pose the vehicle reached (off the track when `crashed`).
    pub next_pose: [f64; 3],
    /// Progress along the centreline, or `-crash_penalty` on a crash.
    pub reward: f64,
    /// The vehicle left the track.
    pub crashed: bool,
    /// The vehicle's step details.
    pub outcome: StepOutcome,
}

/// Where collection episodes and trials start: uniform along the track, spread across it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartSpread {
    /// Maximum |lateral offset| as a fraction of the half-width.
    pub lateral_fraction: f64,
    /// Maximum |heading − tangent|, rad.
    pub heading: f64,
}

impl RaceEnv {
    /// The projection of a pose and the friction under it (the feature `c`).
    pub fn observe(&self, pose: &[f64; 3]) -> (TrackPoint, f64) {
        let p = self.track.project(pose[0], pose[1]);
        (p, self.terrain.friction_at(&p))
    }

    /// Apply action `a` at `pose`.
    pub fn step(&self, pose: &[f64; 3], a: usize, rng: &mut impl Rng) -> EnvStep {
        let (from, mu) = self.observe(pose);
        let outcome = self.vehicle.step(*pose, mu, self.grid.command(a), rng);
        let to = self.track.project(outcome.pose[0], outcome.pose[1]);
        let crashed = !self.track.on_track(&to);
        EnvStep {
            next_pose: outcome.pose,
            reward: if crashed {
                -self.crash_penalty
            } else {
                self.track.progress(&from, &to)
            },
            crashed,
            outcome,
        }
    }

    /// The pose a crashed car is put back at: on the centreline beside the crash, aligned.
    pub fn recovery_pose(&self, crashed_at: &[f64; 3]) -> [f64; 3] {
        let p = self.track.project(crashed_at[0], crashed_at[1]);
        self.track.to_world(p.arc, 0.0, 0.0)
    }

    /// A random start pose.
    pub fn random_start(&self, spread: StartSpread, rng: &mut impl Rng) -> [f64; 3] {
        let arc = rng.random_range(0.0..self.track.lap_length());
        let lat = spread.lateral_fraction * self.track.half_width() * rng.random_range(-1.0..=1.0);
        let head = spread.heading * rng.random_range(-1.0..=1.0);
        self.track.to_world(arc, lat, head)
    }

    /// The dataset schema: state (x, y, heading) with a pose, feature `friction`, actions (v, w).
    pub fn schema(&self) -> Schema {
        let dim = |name: &str, kind| StateDim {
            name: name.into(),
            kind,
        };
        Schema {
            state: vec![
                dim("x", DimKind::Linear),
                dim("y", DimKind::Linear),
                dim("heading", DimKind::Angle),
            ],
            features: vec![FeatureDim::logged("friction")],
            action_params: vec!["v".into(), "w".into()],
            actions: self.grid.specs(),
            pose: Some(Pose {
                x: "x".into(),
                y: "y".into(),
                heading: "heading".into(),
            }),
            map: None,
        }
    }
}

/// A policy as a distribution over the action grid.
pub trait Driver {
    /// Write P(a | pose, friction) for every action into `out` (length = grid size).
    fn probabilities(
        &self,
        pose: &[f64; 3],
        friction: f64,
        out: &mut [f64],
    ) -> Result<(), RaceError>;
}

/// Uniformly random actions: the randomised experiment's logging policy.
#[derive(Debug, Clone, Copy, Default)]
pub struct UniformDriver;

impl Driver for UniformDriver {
    fn probabilities(&self, _: &[f64; 3], _: f64, out: &mut [f64]) -> Result<(), RaceError> {
        let p = 1.0 / out.len() as f64;
        out.iter_mut().for_each(|o| *o = p);
        Ok(())
    }
}

/// ε-greedy around a deterministic driver: the behaviour policy of the observational log.
pub struct EpsilonGreedy<'a> {
    /// The greedy driver (one-hot probabilities).
    pub greedy: &'a dyn Driver,
    /// Probability of a uniformly random action.
    pub epsilon: f64,
}

impl Driver for EpsilonGreedy<'_> {
    fn probabilities(
        &self,
        pose: &[f64; 3],
        friction: f64,
        out: &mut [f64],
    ) -> Result<(), RaceError> {
        self.greedy.probabilities(pose, friction, out)?;
        let u = self.epsilon / out.len() as f64;
        out.iter_mut()
            .for_each(|o| *o = (1.0 - self.epsilon) * *o + u);
        Ok(())
    }
}

/// Draw an action from a probability vector.
pub fn sample_action(probabilities: &[f64], rng: &mut impl Rng) -> usize {
    let total: f64 = probabilities.iter().sum();
    let mut r = rng.random::<f64>() * total;
    for (a, &p) in probabilities.iter().enumerate() {
        if r < p {
            return a;
        }
        r -= p;
    }
    // Rounding can leave r a hair above the last bucket: take the last action with mass.
    probabilities.iter().rposition(|&p| p > 0.0).unwrap_or(0)
}

/// How a logging run is organised.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CollectionPlan {
    /// Transitions to log in total.
    pub transitions: usize,
    /// Longest episode, steps (an episode also ends at a crash).
    pub max_episode_steps: usize,
    /// Where episodes start.
    pub start: StartSpread,
}

/// Log transitions with `driver`, optionally through the safety controller. Each row carries the
/// executed action, its exact logging propensity and the reward.
pub fn collect(
    env: &RaceEnv,
    driver: &dyn Driver,
    safety: Option<&SafetyController>,
    plan: &CollectionPlan,
    episode_prefix: &str,
    rng: &mut impl Rng,
) -> Result<Dataset, RaceError> {
    let n_actions = env.grid.len();
    let mut proposed = vec![0.0; n_actions];
    let mut executed = vec![0.0; n_actions];
    let mut rows = Vec::with_capacity(plan.transitions);
    let mut episode = 0usize;
    while rows.len() < plan.transitions {
        let mut pose = env.random_start(plan.start, rng);
        let name = format!("{episode_prefix}-{episode}");
        for t in 0..plan.max_episode_steps {
            if rows.len() >= plan.transitions {
                break;
            }
            let (_, mu) = env.observe(&pose);
            driver.probabilities(&pose, mu, &mut proposed)?;
            let dist = match safety {
                Some(s) => {
                    s.executed_distribution(
                        &env.grid,
                        &env.track,
                        &pose,
                        mu,
                        &proposed,
                        &mut executed,
                    );
                    &executed
                }
                None => &proposed,
            };
            // Sample the proposal, then veto: the same law as sampling `dist` directly.
            let proposal = sample_action(&proposed, rng);
            let a = match safety {
                Some(s) => s.executed(&env.grid, &env.track, &pose, mu, proposal, rng),
                None => proposal,
            };
            let step = env.step(&pose, a, rng);
            rows.push(Transition {
                episode: name.clone(),
                t: t as i64,
                state: pose.to_vec(),
                feature: vec![mu],
                action: a,
                next_state: step.next_pose.to_vec(),
                propensity: Some(dist[a].clamp(f64::MIN_POSITIVE, 1.0)),
                reward: Some(step.reward),
                terminal: None,
            });
            if step.crashed {
                break;
            }
            pose = step.next_pose;
        }
        episode += 1;
    }
    Ok(Dataset::from_transitions(env.schema(), &rows)?)
}

/// What one trial measured (paper Fig. 2 and 3).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TrialMetrics {
    /// Cumulative undiscounted reward.
    pub reward: f64,
    /// Number of crashes.
    pub crashes: usize,
    /// Fraction of steps with an aggressive action (v ≥ 6 ∧ |ω| ≥ π/2).
    pub aggressive_frequency: f64,
    /// Mean commanded linear speed, m/s.
    pub mean_linear_speed: f64,
    /// Mean commanded |angular speed|, rad/s.
    pub mean_angular_speed: f64,
    /// Fraction of steps whose policy query was outside the planner's support.
    pub out_of_support: f64,
    /// Steps run.
    pub steps: usize,
}

/// A deterministic controller for evaluation trials: the action and whether the query was
/// outside the policy's support.
pub trait Controller {
    /// The action at (pose, friction).
    fn act(&self, pose: &[f64; 3], friction: f64) -> Result<(usize, bool), RaceError>;
}

/// A deterministic controller seen as a (one-hot) driver.
pub struct Greedy<'a>(pub &'a dyn Controller);

impl Driver for Greedy<'_> {
    fn probabilities(
        &self,
        pose: &[f64; 3],
        friction: f64,
        out: &mut [f64],
    ) -> Result<(), RaceError> {
        let (a, _) = self.0.act(pose, friction)?;
        out.iter_mut().for_each(|o| *o = 0.0);
        if let Some(o) = out.get_mut(a) {
            *o = 1.0;
        }
        Ok(())
    }
}

/// Run one evaluation trial of `steps` steps. A crash costs the penalty and the car is put back
/// on the centreline beside the crash.
pub fn run_trial(
    env: &RaceEnv,
    controller: &dyn Controller,
    steps: usize,
    start: StartSpread,
    rng: &mut impl Rng,
    mut on_step: impl FnMut(),
) -> Result<TrialMetrics, RaceError> {
    let mut m = TrialMetrics {
        steps,
        ..TrialMetrics::default()
    };
    let (mut aggressive, mut v_sum, mut w_sum, mut oos) = (0usize, 0.0, 0.0, 0usize);
    let mut pose = env.random_start(start, rng);
    for _ in 0..steps {
        let (_, mu) = env.observe(&pose);
        let (a, out) = controller.act(&pose, mu)?;
        let cmd = env.grid.command(a);
        aggressive += usize::from(cmd.is_aggressive());
        v_sum += cmd.v;
        w_sum += cmd.w.abs();
        oos += usize::from(out);
        let step = env.step(&pose, a, rng);
        m.reward += step.reward;
        if step.crashed {
            m.crashes += 1;
            pose = env.recovery_pose(&step.next_pose);
        } else {
            pose = step.next_pose;
        }
        on_step();
    }
    let n = steps.max(1) as f64;
    m.aggressive_frequency = aggressive as f64 / n;
    m.mean_linear_speed = v_sum / n;
    m.mean_angular_speed = w_sum / n;
    m.out_of_support = oos as f64 / n;
    Ok(m)
}
