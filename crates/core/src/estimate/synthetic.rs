//! Synthetic driving logs with a known motion model, for tests and benchmarks.
//!
//! A unicycle on a square with smoothly varying friction c(x, y) ∈ [0.1, 0.9]. The body-frame
//! shift of action (v, ω) depends only on the friction: fast actions slip on low friction
//! (less forward progress, outward skid, understeer) and get noisier. So `E[Δs | u, a]` is known
//! in closed form and heading-invariant in the body frame. The behaviour policy is either
//! uniform (randomised logging) or confounded: fast and sharp actions mostly on high friction,
//! which is what makes plain regression optimistic about fast actions on ice (docs/design.md §1).
use super::dataset::{DataError, Dataset, DatasetBuilder, Transition};
use super::frames::wrap_angle;
use super::schema::{ActionSpec, DimKind, FeatureDim, Pose, Schema, StateDim};
use crate::points::QueryPoints;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use std::f64::consts::PI;

/// How the logging policy picks actions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Logging {
    /// Uniformly at random, independent of the state.
    Randomised,
    /// `P(a | c) ∝ exp(strength · aggressiveness(a) · (c − 0.5))`: aggressive actions mostly on
    /// high friction.
    Confounded {
        /// The log-odds slope; 0 is uniform.
        strength: f64,
    },
}

/// The generator's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticSpec {
    /// Number of transitions.
    pub transitions: usize,
    /// Forward speeds v of the action grid.
    pub speeds: Vec<f64>,
    /// Turn rates ω of the action grid; actions are speeds × turn rates, speed-major.
    pub turn_rates: Vec<f64>,
    /// The logging policy.
    pub logging: Logging,
    /// Base standard deviation of the shift noise.
    pub noise: f64,
    /// Side of the square the states are drawn from.
    pub extent: f64,
    /// Time step.
    pub dt: f64,
    /// RNG seed.
    pub seed: u64,
}

impl SyntheticSpec {
    /// The reference scale of docs/design.md §7 and issue 2: 200k transitions, 25 actions
    /// (5 speeds × 5 turn rates), confounded logging.
    pub fn reference(seed: u64) -> Self {
        Self {
            transitions: 200_000,
            speeds: vec![0.5, 1.0, 1.5, 2.0, 2.5],
            turn_rates: vec![-1.0, -0.5, 0.0, 0.5, 1.0],
            logging: Logging::Confounded { strength: 6.0 },
            noise: 0.05,
            extent: 20.0,
            dt: 0.5,
            seed,
        }
    }

    /// The model behind the data (truth, behaviour, schema).
    pub fn model(&self) -> SyntheticModel {
        SyntheticModel { spec: self.clone() }
    }

    /// Draw the dataset. States are i.i.d. uniform (x, y, heading); episodes are consecutive
    /// blocks of 200 rows. Each row carries the logged propensity b and a reward equal to the
    /// forward progress in the body frame.
    pub fn generate(&self) -> Result<SyntheticData, DataError> {
        let model = self.model();
        let mut rng = StdRng::seed_from_u64(self.seed);
        let mut b = DatasetBuilder::new(model.schema())?;
        let mut probs = vec![0.0; model.action_count()];
        for i in 0..self.transitions {
            let x = rng.random::<f64>() * self.extent;
            let y = rng.random::<f64>() * self.extent;
            let h = wrap_angle(PI * (2.0 * rng.random::<f64>() - 1.0));
            let c = model.friction(x, y);
            model.behaviour_into(c, &mut probs);
            let a = sample_index(&probs, rng.random::<f64>());
            let m = model.mean_shift(c, a);
            let sd = model.noise_std(c, a);
            let body: [f64; 3] =
                std::array::from_fn(|j| m[j] + sd[j] * rng.sample::<f64, _>(StandardNormal));
            let (sin, cos) = h.sin_cos();
            let next = vec![
                x + cos * body[0] - sin * body[1],
                y + sin * body[0] + cos * body[1],
                wrap_angle(h + body[2]),
            ];
            b.push(&Transition {
                episode: format!("ep{}", i / 200),
                t: (i % 200) as i64,
                state: vec![x, y, h],
                feature: vec![c],
                action: a,
                next_state: next,
                propensity: Some(probs[a]),
                reward: Some(body[0]),
                terminal: None,
            })?;
        }
        Ok(SyntheticData {
            dataset: b.finish()?,
            model,
        })
    }
}

/// A generated dataset and the model that generated it.
#[derive(Debug, Clone)]
pub struct SyntheticData {
    /// The transitions.
    pub dataset: Dataset,
    /// The truth.
    pub model: SyntheticModel,
}

/// The known motion model and behaviour policy of a [`SyntheticSpec`].
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticModel {
    spec: SyntheticSpec,
}

impl SyntheticModel {
    /// The schema: state (x, y, heading) with a pose, feature `friction`, actions (v, ω).
    pub fn schema(&self) -> Schema {
        let lin = |n: &str| StateDim {
            name: n.into(),
            kind: DimKind::Linear,
        };
        let mut actions = Vec::new();
        for &v in &self.spec.speeds {
            for &w in &self.spec.turn_rates {
                actions.push(ActionSpec {
                    name: format!("v{v}_w{w}"),
                    params: vec![v, w],
                });
            }
        }
        Schema {
            state: vec![
                lin("x"),
                lin("y"),
                StateDim {
                    name: "heading".into(),
                    kind: DimKind::Angle,
                },
            ],
            features: vec![FeatureDim::logged("friction")],
            action_params: vec!["v".into(), "omega".into()],
            actions,
            pose: Some(Pose {
                x: "x".into(),
                y: "y".into(),
                heading: "heading".into(),
            }),
            map: None,
        }
    }

    /// Number of actions.
    pub fn action_count(&self) -> usize {
        self.spec.speeds.len() * self.spec.turn_rates.len()
    }

    /// `(v, ω)` of action `a`.
    pub fn action(&self, a: usize) -> (f64, f64) {
        let nw = self.spec.turn_rates.len();
        (self.spec.speeds[a / nw], self.spec.turn_rates[a % nw])
    }

    /// Friction at (x, y), smooth in space, in [0.1, 0.9].
    pub fn friction(&self, x: f64, y: f64) -> f64 {
        let l = self.spec.extent;
        0.5 + 0.4 * (1.5 * PI * x / l).sin() * (PI * y / l).cos()
    }

    /// Aggressiveness of an action in [0, 1.5]: relative speed plus half the relative turn rate.
    fn aggressiveness(&self, a: usize) -> f64 {
        let (v, w) = self.action(a);
        let vmax = self.spec.speeds.iter().fold(0.0f64, |m, &s| m.max(s.abs()));
        let wmax = self
            .spec
            .turn_rates
            .iter()
            .fold(0.0f64, |m, &s| m.max(s.abs()));
        let rel = |x: f64, m: f64| if m > 0.0 { x.abs() / m } else { 0.0 };
        rel(v, vmax) + 0.5 * rel(w, wmax)
    }

    /// Slip factor of action a on friction c: 0 on perfect grip, up to 0.7 at full speed on ice.
    fn slip(&self, c: f64, a: usize) -> f64 {
        let (v, _) = self.action(a);
        let vmax = self.spec.speeds.iter().fold(0.0f64, |m, &s| m.max(s.abs()));
        0.7 * (v.abs() / vmax) * (1.0 - c)
    }

    /// `E[Δs | c, a]` in the body frame: (forward, lateral, Δheading).
    pub fn mean_shift(&self, c: f64, a: usize) -> [f64; 3] {
        let (v, w) = self.action(a);
        let dt = self.spec.dt;
        let slip = self.slip(c, a);
        [
            v * dt * (1.0 - slip),
            0.3 * w * v * dt * (1.0 - c),
            w * dt * (1.0 - 0.6 * slip),
        ]
    }

    /// Standard deviation of each body-frame shift component (independent Gaussians).
    pub fn noise_std(&self, c: f64, a: usize) -> [f64; 3] {
        let g = self.spec.noise * (1.0 + 3.0 * self.slip(c, a));
        [g, g, 0.5 * g]
    }

    /// Raw second moment `E[Δs Δsᵀ | c, a]` in the body frame, row-major 3×3.
    pub fn second_moment(&self, c: f64, a: usize) -> [f64; 9] {
        let m = self.mean_shift(c, a);
        let s = self.noise_std(c, a);
        std::array::from_fn(|ij| {
            let (i, j) = (ij / 3, ij % 3);
            m[i] * m[j] + if i == j { s[i] * s[i] } else { 0.0 }
        })
    }

    /// The behaviour policy's action probabilities at friction c.
    pub fn behaviour_into(&self, c: f64, out: &mut [f64]) {
        let beta = match self.spec.logging {
            Logging::Randomised => 0.0,
            Logging::Confounded { strength } => strength,
        };
        let mut sum = 0.0;
        for (a, o) in out.iter_mut().enumerate() {
            *o = (beta * self.aggressiveness(a) * (c - 0.5)).exp();
            sum += *o;
        }
        out.iter_mut().for_each(|o| *o /= sum);
    }

    /// `n` query points (x, y, heading, friction) drawn uniformly inside the square less a
    /// margin of `margin` on each side.
    pub fn query_points(&self, n: usize, margin: f64, seed: u64) -> QueryPoints {
        let mut rng = StdRng::seed_from_u64(seed);
        let l = self.spec.extent;
        let mut out = Vec::with_capacity(n * 4);
        for _ in 0..n {
            let x = margin + rng.random::<f64>() * (l - 2.0 * margin);
            let y = margin + rng.random::<f64>() * (l - 2.0 * margin);
            let h = wrap_angle(PI * (2.0 * rng.random::<f64>() - 1.0));
            out.extend_from_slice(&[x, y, h, self.friction(x, y)]);
        }
        // Bounded by the square and (−π, π] by construction.
        QueryPoints::from_generated(out, 3, 1)
    }
}

fn sample_index(probs: &[f64], u: f64) -> usize {
    let mut acc = 0.0;
    for (i, &p) in probs.iter().enumerate() {
        acc += p;
        if u < acc {
            return i;
        }
    }
    probs.len() - 1
}
