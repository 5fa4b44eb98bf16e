//! The biased operator's logs (docs/design.md §6 `offroad`): the paper's field data came from a
//! person driving the robot, who drives fast on flat ground, slowly and straight up gentle
//! slopes, and steers away from steep ones. The logs therefore rarely show fast driving on steep
//! ground, and which action was taken depends on the slope (the feature): the confounding that
//! IPW and DR correct and Regression does not. Every row carries its exact propensity.
use super::env::{slope_at, state_vector, Drive, FieldRules};
use super::terrain::Terrain;
use super::vehicle::{GroundShape, OffroadVehicleError};
use causalnav_core::estimate::{
    ActionSpec, DataError, Dataset, DatasetBuilder, DimKind, FeatureDim, Pose, Schema, StateDim,
    Terminal, Transition,
};
use causalnav_core::terrain::{DerivedFeatures, MapFeature};
use rand::Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// How the operator drives (docs/design.md §6 `offroad`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OperatorSettings {
    /// Slope above which ground counts as gentle (drive slowly and straight).
    pub gentle_slope: f64,
    /// Slope above which ground counts as steep (steer away).
    pub steep_slope: f64,
    /// How far ahead the operator looks for slope, m (three samples up to this distance).
    pub look_ahead_m: f64,
    /// On flat ground, the probability of the fast speed (else the middle one).
    pub fast_on_flat: f64,
    /// On steep ground in `Avoid` mode, the probability of steering away (else crawl on).
    pub avoid_steep: f64,
    /// Probability that an errand is driven in `Crawl` mode (straight across steep ground at
    /// the slow speed) rather than `Avoid`.
    pub crawl_across: f64,
    /// Probability that an errand is driven in `Hurry` mode (fast whatever the slope): the
    /// rare source of fast driving on steep ground in the logs.
    pub hurry: f64,
    /// Probability of a uniformly random action instead (the only way fast driving reaches
    /// steep ground, so it is rare there).
    pub explore: f64,
    /// Heading error beyond which the operator turns towards its target, rad.
    pub turn_threshold: f64,
    /// Probability that a new target is on the far side of a mound (the operator's errands
    /// cross the hills, so that the logs hold slow passes over steep ground).
    pub target_across_mound: f64,
}

impl Default for OperatorSettings {
    fn default() -> Self {
        Self {
            gentle_slope: 0.08,
            steep_slope: 0.2,
            look_ahead_m: 2.0,
            fast_on_flat: 0.7,
            avoid_steep: 0.9,
            crawl_across: 0.4,
            hurry: 0.02,
            explore: 0.1,
            turn_threshold: 0.25,
            target_across_mound: 0.5,
        }
    }
}

/// Logging failed (docs/design.md §2).
#[derive(Debug, Error)]
pub enum LogError {
    /// The vehicle could not be built.
    #[error(transparent)]
    Vehicle(#[from] OffroadVehicleError),
    /// A row broke the schema.
    #[error(transparent)]
    Data(#[from] DataError),
    /// The schema derives no feature from the map (cannot happen with [`schema`]).
    #[error("the offroad schema derives no map feature")]
    Schema,
}

/// The experiment's dataset schema: state (x, y, heading, v), the map's slope as the one
/// feature (derived from the terrain's map, docs/design.md §2.2), and the (v_cmd, omega) actions.
pub fn schema(rules: &FieldRules, map_name: &str) -> Schema {
    let lin = |n: &str| StateDim {
        name: n.into(),
        kind: DimKind::Linear,
    };
    Schema {
        state: vec![
            lin("x"),
            lin("y"),
            StateDim {
                name: "heading".into(),
                kind: DimKind::Angle,
            },
            lin("v"),
        ],
        features: vec![FeatureDim {
            name: "slope".into(),
            map: Some(MapFeature::Slope),
        }],
        action_params: vec!["v_cmd".into(), "omega".into()],
        actions: rules
            .actions()
            .iter()
            .enumerate()
            .map(|(i, c)| ActionSpec {
                name: format!("a{i}"),
                params: vec![c.speed, c.turn_rate],
            })
            .collect(),
        pose: Some(Pose {
            x: "x".into(),
            y: "y".into(),
            heading: "heading".into(),
        }),
        map: Some(map_name.into()),
    }
}

/// How the operator drives one errand (drawn per target; not in the logged state; §6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Mode {
    /// Steer away from steep ground (the usual).
    Avoid,
    /// Crawl straight across steep ground.
    Crawl,
    /// Drive fast whatever the ground.
    Hurry,
}

impl Mode {
    /// Draw an errand's mode.
    pub fn draw<R: Rng + ?Sized>(op: &OperatorSettings, rng: &mut R) -> Self {
        let u = rng.random::<f64>();
        if u < op.hurry {
            Self::Hurry
        } else if u < op.hurry + op.crawl_across {
            Self::Crawl
        } else {
            Self::Avoid
        }
    }
}

/// The operator's action distribution at body state `s` heading for `target` in `mode`
/// (the logged propensity, docs/design.md §3.3).
pub fn operator_distribution(
    op: &OperatorSettings,
    rules: &FieldRules,
    terrain: &Terrain,
    s: [f64; 4],
    target: [f64; 2],
    mode: Mode,
) -> Vec<f64> {
    let n = rules.speeds.len() * rules.turn_rates.len();
    let (fast, mid, slow) = (rules.speeds.len() - 1, rules.speeds.len() / 2, 0);
    let (right, straight, left) = (0, rules.turn_rates.len() / 2, rules.turn_rates.len() - 1);
    let (x, y, h) = (s[0], s[1], s[2]);
    let ahead = |d: f64, dh: f64| slope_at(terrain, x + d * (h + dh).cos(), y + d * (h + dh).sin());
    let look = op.look_ahead_m;
    let slope = [0.0, look / 2.0, look]
        .iter()
        .filter_map(|&d| ahead(d, 0.0))
        .fold(0.0, f64::max);
    let err = angle_diff((target[1] - y).atan2(target[0] - x), h);
    let towards = if err > op.turn_threshold {
        left
    } else if err < -op.turn_threshold {
        right
    } else {
        straight
    };
    let mut p = vec![op.explore / n as f64; n];
    let mut put = |speed: usize, turn: usize, w: f64| {
        p[rules.action_index(speed, turn)] += (1.0 - op.explore) * w;
    };
    if mode == Mode::Hurry {
        put(fast, towards, 1.0);
    } else if slope > op.steep_slope && mode == Mode::Crawl {
        put(slow, towards, 1.0);
    } else if slope > op.steep_slope {
        // Steer away towards the side that is less steep ahead.
        let l = ahead(look / 2.0, 0.6).unwrap_or(f64::INFINITY);
        let r = ahead(look / 2.0, -0.6).unwrap_or(f64::INFINITY);
        put(slow, if l < r { left } else { right }, op.avoid_steep);
        put(slow, straight, 1.0 - op.avoid_steep);
    } else if slope > op.gentle_slope {
        // Slowly, and straight up the slope unless far off course.
        let turn = if err.abs() > 3.0 * op.turn_threshold {
            towards
        } else {
            straight
        };
        put(slow, turn, 1.0);
    } else {
        put(fast, towards, op.fast_on_flat);
        put(mid, towards, 1.0 - op.fast_on_flat);
    }
    p
}

/// Wrapped a − b in (−π, π] (angles as in docs/design.md §3.1).
pub fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    if d > std::f64::consts::PI {
        d - std::f64::consts::TAU
    } else {
        d
    }
}

/// Draw an index from a discrete distribution (the operator's action, §6).
pub fn draw<R: Rng + ?Sized>(p: &[f64], rng: &mut R) -> usize {
    let total: f64 = p.iter().sum();
    let mut u = rng.random::<f64>() * total;
    for (i, &w) in p.iter().enumerate() {
        if u < w {
            return i;
        }
        u -= w;
    }
    p.len().saturating_sub(1)
}

/// A random point on gentle ground (slope < `max_slope`, §2.1) at least `margin` inside the
/// map.
pub fn gentle_point<R: Rng + ?Sized>(
    terrain: &Terrain,
    max_slope: f64,
    margin: f64,
    rng: &mut R,
) -> [f64; 2] {
    let [x0, x1, y0, y1] = terrain.map.geometry().extent();
    let mut best = [0.5 * (x0 + x1), 0.5 * (y0 + y1)];
    for _ in 0..200 {
        let p = [
            rng.random_range(x0 + margin..x1 - margin),
            rng.random_range(y0 + margin..y1 - margin),
        ];
        best = p;
        if slope_at(terrain, p[0], p[1]).is_some_and(|s| s < max_slope) {
            break;
        }
    }
    best
}

/// The operator's next target from `at`: with probability `target_across_mound` the point
/// mirrored through a random mound (so the straight line crosses it), else anywhere.
fn next_target<R: Rng + ?Sized>(
    terrain: &Terrain,
    op: &OperatorSettings,
    at: [f64; 2],
    rng: &mut R,
) -> [f64; 2] {
    let [x0, x1, y0, y1] = terrain.map.geometry().extent();
    if !terrain.mounds.is_empty() && rng.random::<f64>() < op.target_across_mound {
        let m = terrain.mounds[rng.random_range(0..terrain.mounds.len())];
        let p = [2.0 * m.x - at[0], 2.0 * m.y - at[1]];
        let m3 = 3.0;
        return [p[0].clamp(x0 + m3, x1 - m3), p[1].clamp(y0 + m3, y1 - m3)];
    }
    gentle_point(terrain, 1.0, 3.0, rng)
}

/// Counts of what the logs contain, for the report (docs/design.md §6).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LogSummary {
    /// The terrain's seed.
    pub terrain: u64,
    /// The terrain's mounds.
    pub mounds: Vec<super::terrain::Mound>,
    /// Per leg, the steepest |∇h| on the straight route.
    pub direct_route_max_slope: Vec<f64>,
    /// Rows.
    pub rows: usize,
    /// Episodes.
    pub episodes: usize,
    /// Rows at slope > the operator's steep threshold.
    pub steep_rows: usize,
    /// Of those, rows with the fastest speed command.
    pub fast_steep_rows: usize,
    /// Rows with the fastest speed command.
    pub fast_rows: usize,
    /// Episodes that ended in a tip-over.
    pub tipped: usize,
    /// Episodes that ended in a stall.
    pub stalled: usize,
}

/// `episodes` operator episodes of at most `steps` control steps on `terrain`, stream `seed`.
/// A failed step (tip or stall) is logged with the vehicle's state after the step as its next
/// state, marked `terminal: Failure` (docs/design.md §3.6), and ends the episode. Leaving the
/// map is not a failure of the action: that row is logged as an ordinary step and ends it too.
#[allow(clippy::too_many_arguments)]
pub fn log_operator(
    terrain: &Terrain,
    ground: &GroundShape,
    rules: &FieldRules,
    op: &OperatorSettings,
    map_name: &str,
    episodes: usize,
    steps: usize,
    seed: u64,
) -> Result<(Dataset, LogSummary), LogError> {
    let fastest = rules.speeds.len() - 1;
    let schema = schema(rules, map_name);
    // The rows' features come from the map as the service derives them for an upload that
    // leaves them out (docs/design.md §2.2).
    let derived = DerivedFeatures::of(&schema).ok_or(LogError::Schema)?;
    let per_episode: Vec<(Vec<Transition>, Option<super::env::Failure>)> = (0..episodes)
        .into_par_iter()
        .map(|e| -> Result<_, LogError> {
            let mut rng = crate::mass::stream_rng(seed, 41, e as u64);
            let start = gentle_point(terrain, op.gentle_slope, 3.0, &mut rng);
            let heading = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            let mut drive = Drive::start(terrain, ground, rules, [start[0], start[1], heading])?;
            let mut target = next_target(terrain, op, [start[0], start[1]], &mut rng);
            let mut mode = Mode::draw(op, &mut rng);
            let mut rows = Vec::with_capacity(steps);
            let mut failed = None;
            for t in 0..steps {
                let s = state_vector(&drive.body());
                if (s[0] - target[0]).hypot(s[1] - target[1]) < 1.5 {
                    target = next_target(terrain, op, [s[0], s[1]], &mut rng);
                    mode = Mode::draw(op, &mut rng);
                }
                let Ok(feature) = derived.complete(&terrain.map, &s, &[]) else {
                    break;
                };
                let p = operator_distribution(op, rules, terrain, s, target, mode);
                let a = draw(&p, &mut rng);
                let step = drive.step(a, &mut rng);
                // The real next state: μ and σ are learned over every row, failures included
                // (§3.6), and the failure itself is counted once, by the terminal mark.
                let next = state_vector(&step.body);
                let terminal = matches!(
                    step.failure,
                    Some(super::env::Failure::Tipped | super::env::Failure::Stalled)
                )
                .then_some(Terminal::Failure);
                rows.push(Transition {
                    episode: format!("op{e}"),
                    t: t as i64,
                    state: s.to_vec(),
                    feature,
                    action: a,
                    next_state: next.to_vec(),
                    propensity: Some(p[a] / p.iter().sum::<f64>()),
                    reward: None,
                    terminal,
                });
                if step.failure.is_some() {
                    failed = step.failure;
                    break;
                }
            }
            Ok((rows, failed))
        })
        .collect::<Result<_, _>>()?;
    let mut b = DatasetBuilder::new(schema)?;
    let mut sum = LogSummary {
        terrain: terrain.seed,
        mounds: terrain.mounds.clone(),
        direct_route_max_slope: (0..terrain.legs().len())
            .map(|l| terrain.direct_route_max_slope(l))
            .collect(),
        episodes,
        ..LogSummary::default()
    };
    for (rows, failed) in &per_episode {
        match failed {
            Some(super::env::Failure::Tipped) => sum.tipped += 1,
            Some(super::env::Failure::Stalled) => sum.stalled += 1,
            _ => {}
        }
        for r in rows {
            let fast = r.action / rules.turn_rates.len() == fastest;
            let steep = r.feature[0] > op.steep_slope;
            sum.rows += 1;
            sum.fast_rows += usize::from(fast);
            sum.steep_rows += usize::from(steep);
            sum.fast_steep_rows += usize::from(fast && steep);
            b.push(r)?;
        }
    }
    Ok((b.finish()?, sum))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::offroad::terrain::TerrainSettings;

    #[test]
    fn the_operator_is_slow_on_steep_ground_and_fast_on_flat() {
        let rules = FieldRules::default();
        let op = OperatorSettings::default();
        let t = Terrain::generate(&TerrainSettings::default(), 2).unwrap();
        let m = t.mounds[0];
        let fast = |p: &[f64]| p[rules.action_index(2, 0)..].iter().sum::<f64>();
        // Facing the mound's flank from its foot.
        let at = [m.x - 1.5 * m.sigma, m.y, 0.0, 0.5];
        for mode in [Mode::Avoid, Mode::Crawl] {
            let p = operator_distribution(&op, &rules, &t, at, [m.x + 8.0, m.y], mode);
            assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            // Only exploration drives fast here.
            assert!(
                (fast(&p) - op.explore / 3.0).abs() < 1e-12,
                "{mode:?} {p:?}"
            );
        }
        let p = operator_distribution(&op, &rules, &t, at, [m.x + 8.0, m.y], Mode::Hurry);
        assert!(fast(&p) > 0.9);
        // On flat ground, heading at the target: mostly fast.
        let flat = Terrain::generate(
            &TerrainSettings {
                gentle_hills: 0,
                mound_height_m: 0.0,
                bump_amplitude_m: 0.0,
                ..TerrainSettings::default()
            },
            2,
        )
        .unwrap();
        let p = operator_distribution(
            &op,
            &rules,
            &flat,
            [10.0, 10.0, 0.0, 1.0],
            [20.0, 10.0],
            Mode::Avoid,
        );
        let expect = (1.0 - op.explore) * op.fast_on_flat + op.explore / 3.0;
        assert!((fast(&p) - expect).abs() < 1e-12, "{p:?}");
    }

    #[test]
    fn angle_diff_wraps() {
        assert!((angle_diff(3.0, -3.0) - (6.0 - std::f64::consts::TAU)).abs() < 1e-12);
        assert!((angle_diff(0.5, 0.2) - 0.3).abs() < 1e-12);
    }
}
