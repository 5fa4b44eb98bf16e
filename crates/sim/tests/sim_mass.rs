//! The `mass` experiment's physics, noise and baselines (issue 6's tests).
use causalnav_core::estimate::Dataset;
use causalnav_core::estimate::{ActionSpec, DimKind, FeatureDim, Schema, StateDim, Transition};
use causalnav_sim::mass::stream_rng;
use causalnav_sim::mass::{
    ActionNoise, BehaviourCloning, CloningSettings, Command, FittedQ, FittedQSettings, TrackState,
    Vehicle, VehicleParams, World,
};
use rand::SeedableRng;

/// Distance covered from 6 m/s under full brake until the car stops.
fn braking_distance(mass: f64) -> f64 {
    let params = VehicleParams {
        mass_kg: mass,
        ..VehicleParams::default()
    };
    let mut car = Vehicle::new(params, 0.0, 0.0, 0.0, 6.0).unwrap();
    let start = car.state();
    for _ in 0..100 {
        car.step(Command {
            throttle: -1.0,
            steer: 0.0,
        });
        if car.state().speed < 0.05 {
            break;
        }
    }
    let end = car.state();
    assert!(end.speed < 0.05, "{mass} kg did not stop: {}", end.speed);
    assert!(end.upright);
    (end.x - start.x).hypot(end.y - start.y)
}

#[test]
fn heavier_chassis_brakes_over_a_longer_distance() {
    let d: Vec<f64> = [15.0, 20.0, 25.0, 30.0]
        .iter()
        .map(|&m| braking_distance(m))
        .collect();
    for w in d.windows(2) {
        assert!(w[1] > w[0] * 1.1, "braking distances {d:?}");
    }
    // Brake-limited: a = F/m plus the resistances, so the 30 kg car needs clearly more distance.
    // Closed form without resistances: v²m/(2F) = 36·m/160 → 3.4 m at 15 kg, 6.75 m at 30 kg.
    assert!(d[0] > 2.0 && d[0] < 3.6, "15 kg: {}", d[0]);
    assert!(d[3] > 4.5 && d[3] < 6.9, "30 kg: {}", d[3]);
}

#[test]
fn heavier_chassis_accelerates_more_slowly() {
    let speed_after = |mass: f64| {
        let params = VehicleParams {
            mass_kg: mass,
            ..VehicleParams::default()
        };
        let steps = (1.0 / params.control_period).round() as usize;
        let mut car = Vehicle::new(params, 0.0, 0.0, 0.0, 0.0).unwrap();
        for _ in 0..steps {
            car.step(Command {
                throttle: 1.0,
                steer: 0.0,
            });
        }
        car.state().speed
    };
    let (light, heavy) = (speed_after(15.0), speed_after(30.0));
    // One second at 50 N: ≈ 3.3 m/s at 15 kg, ≈ 1.7 m/s at 30 kg, less the resistances.
    assert!(light > 2.5 && light < 3.4, "15 kg: {light}");
    assert!(heavy > 1.2 && heavy < 1.7, "30 kg: {heavy}");
}

fn drive(seed: u64) -> Vec<TrackState> {
    let world = World::standard();
    let mut rng = stream_rng(seed, 0, 0);
    let start = TrackState {
        d: 0.0,
        psi: 0.0,
        v: 4.0,
    };
    let mut env = world.env(20.0, start, 0.0).unwrap();
    (0..15)
        .map(|t| env.step(if t % 2 == 0 { 12 } else { 7 }, &mut rng).next)
        .collect()
}

#[test]
fn noise_injection_obeys_the_seed() {
    let noise = ActionNoise::default();
    let cmd = Command {
        throttle: 0.5,
        steer: 0.1,
    };
    let draw = |seed| {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        (0..50)
            .map(|_| noise.perturb(cmd, &mut rng))
            .collect::<Vec<_>>()
    };
    assert_eq!(draw(7), draw(7));
    assert_ne!(draw(7), draw(8));
    // The executed commands differ from the nominal one.
    assert!(draw(7).iter().all(|c| c != &cmd));
    // And whole simulated trajectories: same seed, same states; another seed, other states.
    assert_eq!(drive(1), drive(1));
    assert_ne!(drive(1), drive(2));
    // Without noise the trajectory does not depend on the seed at all.
    let quiet = World {
        noise: ActionNoise {
            throttle_sd: 0.0,
            steer_sd: 0.0,
        },
        ..World::standard()
    };
    let run = |seed| {
        let mut rng = stream_rng(seed, 0, 0);
        let mut env = quiet
            .env(
                20.0,
                TrackState {
                    d: 0.0,
                    psi: 0.0,
                    v: 4.0,
                },
                0.0,
            )
            .unwrap();
        (0..10)
            .map(|_| env.step(12, &mut rng).next)
            .collect::<Vec<_>>()
    };
    assert_eq!(run(1), run(2));
}

/// A 1-D chain with two actions. From s = 0, action 0 ("invest") pays 0 and leads to s = 1, where
/// action 0 pays 10 and ends the episode; action 1 ("grab") pays 1 and ends the episode at once.
/// With γ = 0.9 the optimum at s = 0 is action 0 (0 + 0.9·10 = 9 > 1). The logs take action 1 at
/// s = 0 most of the time, so the behaviour majority there is action 1.
fn chain_dataset() -> Dataset {
    let schema = Schema {
        state: vec![StateDim {
            name: "s".into(),
            kind: DimKind::Linear,
        }],
        features: vec![FeatureDim::logged("c")],
        action_params: vec![],
        actions: vec![
            ActionSpec {
                name: "invest".into(),
                params: vec![],
            },
            ActionSpec {
                name: "grab".into(),
                params: vec![],
            },
        ],
        pose: None,
        map: None,
    };
    let mut rows = Vec::new();
    let mut push = |s: f64, a: usize, next: f64, r: f64| {
        rows.push(Transition {
            episode: format!("e{}", rows.len()),
            t: 0,
            state: vec![s],
            feature: vec![0.0],
            action: a,
            next_state: vec![next],
            propensity: None,
            reward: Some(r),
            terminal: None,
        })
    };
    for _ in 0..3 {
        push(0.0, 0, 1.0, 0.0);
    }
    for _ in 0..7 {
        push(0.0, 1, 9.0, 1.0);
    }
    for _ in 0..5 {
        push(1.0, 0, 9.0, 10.0);
        push(1.0, 1, 9.0, 1.0);
    }
    Dataset::from_transitions(schema, &rows).unwrap()
}

#[test]
fn fitted_q_finds_the_optimal_action_from_the_dataset_alone() {
    let data = chain_dataset();
    let settings = FittedQSettings {
        k: 3,
        gamma: 0.9,
        ..FittedQSettings::default()
    };
    // The only inputs: the dataset, settings and which next states are terminal (s = 9).
    let q = FittedQ::fit(&data, &settings, &|s: &[f64]| s[0] > 5.0).unwrap();
    let v = q.q_values(&[0.0], &[0.0]).unwrap();
    assert!((v[0] - 9.0).abs() < 1e-6, "Q(0, invest) = {}", v[0]);
    assert!((v[1] - 1.0).abs() < 1e-6, "Q(0, grab) = {}", v[1]);
    assert_eq!(q.action(&[0.0], &[0.0]).unwrap(), 0);
    assert_eq!(q.action(&[1.0], &[0.0]).unwrap(), 0);
}

#[test]
fn behaviour_cloning_reproduces_the_logged_majority() {
    let data = chain_dataset();
    let bc = BehaviourCloning::fit(&data, &CloningSettings { k: 9 }).unwrap();
    assert_eq!(bc.len(), data.len);
    // At s = 0 the logs chose "grab" 7 times in 10: the clone does too, whatever it is worth.
    assert_eq!(bc.action(&[0.0], &[0.0]).unwrap(), 1);
    assert!(bc.action(&[0.0], &[]).is_err());
}
