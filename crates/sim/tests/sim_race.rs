#![allow(clippy::needless_range_loop)]
//! Physics, safety and determinism of the race-track simulator (issue 5).
use causalnav_sim::race::*;
use rand::rngs::StdRng;
use rand::SeedableRng;
use std::f64::consts::{FRAC_PI_2, PI};

fn env(surface: Option<Surface>, ice: f64, seed: u64) -> RaceEnv {
    let track = EllipseTrack::new(30.0, 18.0, 4.0).unwrap();
    let terrain = match surface {
        Some(s) => Terrain::uniform(&track, s),
        None => Terrain::random(&track, 24, ice, &mut StdRng::seed_from_u64(seed)).unwrap(),
    };
    RaceEnv {
        track,
        terrain,
        vehicle: VehicleParams::default(),
        grid: ActionGrid::default(),
        crash_penalty: 50.0,
    }
}

/// Mean over `n` steps from the origin (heading 0) of (Δheading, forward, lateral, unmet).
fn mean_step(mu: f64, cmd: Command, n: usize) -> [f64; 4] {
    let veh = VehicleParams::default();
    let mut rng = StdRng::seed_from_u64(11);
    let mut acc = [0.0; 4];
    for _ in 0..n {
        let o = veh.step([0.0, 0.0, 0.0], mu, cmd, &mut rng);
        acc[0] += o.pose[2];
        acc[1] += o.pose[0];
        acc[2] += o.pose[1];
        acc[3] += o.unmet_yaw_rate;
    }
    acc.map(|a| a / n as f64)
}

#[test]
fn aggressive_turn_on_ice_slips_more_than_on_concrete() {
    let cmd = Command {
        v: 8.0,
        w: FRAC_PI_2,
    };
    let dt = VehicleParams::default().dt;
    let ice = mean_step(MU_ICE, cmd, 4000);
    let con = mean_step(MU_CONCRETE, cmd, 4000);
    // Yaw actually achieved, as a fraction of the command.
    let (ice_turn, con_turn) = (ice[0] / (cmd.w * dt), con[0] / (cmd.w * dt));
    assert!(
        con_turn > 0.6,
        "concrete turns {con_turn:.2} of the command"
    );
    assert!(ice_turn < 0.15, "ice turns {ice_turn:.2} of the command");
    // Unmet yaw: at 8 m/s concrete misses ≈ 0.45 rad/s of π/2, ice ≈ 1.4 rad/s.
    assert!(
        ice[3] > 1.2 && ice[3] > 2.5 * con[3],
        "unmet ice {} concrete {}",
        ice[3],
        con[3]
    );
    // The car runs wide of the commanded arc, much more so on ice.
    let arc_lateral = 8.0 * dt * (1.0 - (cmd.w * dt).cos()) / (cmd.w * dt);
    let (ice_wide, con_wide) = (arc_lateral - ice[2], arc_lateral - con[2]);
    assert!(
        con_wide > 0.0 && ice_wide > 2.0 * con_wide,
        "ice {ice_wide} concrete {con_wide}"
    );
    // And the slide is less predictable: larger spread of the heading change.
    let spread = |mu: f64| {
        let veh = VehicleParams::default();
        let mut rng = StdRng::seed_from_u64(12);
        let h: Vec<f64> = (0..4000)
            .map(|_| veh.step([0.0; 3], mu, cmd, &mut rng).pose[2])
            .collect();
        let m = h.iter().sum::<f64>() / h.len() as f64;
        (h.iter().map(|x| (x - m).powi(2)).sum::<f64>() / h.len() as f64).sqrt()
    };
    assert!(spread(MU_ICE) > 2.0 * spread(MU_CONCRETE));
    // Longitudinal slip: less ground covered on ice.
    assert!(ice[1] < 0.9 * con[1]);
}

#[test]
fn friction_circle_limits_hold() {
    let veh = VehicleParams::default();
    let mut rng = StdRng::seed_from_u64(5);
    let grid = ActionGrid::default();
    for &mu in &[MU_ICE, 0.3, MU_PEBBLES, MU_CONCRETE] {
        for &cmd in grid.commands() {
            for _ in 0..50 {
                let o = veh.step([1.0, 2.0, 0.3], mu, cmd, &mut rng);
                let lat_acc = o.forward_speed * o.achieved_yaw_rate.abs();
                assert!(
                    lat_acc <= mu * veh.g * (1.0 + 1e-12),
                    "μ {mu} {cmd:?}: {lat_acc}"
                );
                if o.forward_speed * cmd.w.abs() <= mu * veh.g {
                    assert_eq!(o.achieved_yaw_rate, cmd.w);
                    assert_eq!(o.unmet_yaw_rate, 0.0);
                } else {
                    assert!((lat_acc - mu * veh.g).abs() < 1e-9);
                    assert!(o.achieved_yaw_rate.signum() == cmd.w.signum());
                }
            }
        }
    }
    // The limit itself is μg/v.
    assert!((veh.yaw_rate_limit(0.5, 4.0) - 0.5 * 9.81 / 4.0).abs() < 1e-12);
}

#[test]
fn leaving_the_track_is_a_crash() {
    let e = env(Some(Surface::Concrete), 0.0, 0);
    let straight = e.grid.index_of(Command { v: 10.0, w: 0.0 }).unwrap();
    // At the tight +x end, near the outer edge, pointing along the tangent: straight ahead
    // leaves the band within a few metres.
    let mut pose = e.track.to_world(0.0, 3.0, 0.0);
    let mut rng = StdRng::seed_from_u64(1);
    let mut crashed_at = None;
    for k in 0..20 {
        let s = e.step(&pose, straight, &mut rng);
        if s.crashed {
            assert_eq!(s.reward, -50.0);
            let p = e.track.project(s.next_pose[0], s.next_pose[1]);
            assert!(p.lateral.abs() > e.track.half_width());
            crashed_at = Some(k);
            break;
        }
        assert!(
            s.reward > 0.0,
            "driving forward along the track makes progress"
        );
        pose = s.next_pose;
    }
    let k = crashed_at.expect("a straight line off a 10.8 m bend must leave the track");
    assert!(k < 10);
    // A slow aligned car on the centreline does not crash in one step.
    let slow = e.grid.index_of(Command { v: 2.0, w: 0.0 }).unwrap();
    let s = e.step(&e.track.to_world(5.0, 0.0, 0.0), slow, &mut rng);
    assert!(!s.crashed && s.reward > 0.0);
    // Recovery puts the car back on the centreline, aligned.
    let r = e.recovery_pose(&[40.0, 0.0, 1.0]);
    let p = e.track.project(r[0], r[1]);
    assert!(p.lateral.abs() < 1e-9);
    assert!(e.track.relative_heading(&p, r[2]).abs() < 1e-9);
}

struct Fixed(usize);
impl Controller for Fixed {
    fn act(&self, _: &[f64; 3], _: f64) -> Result<(usize, bool), RaceError> {
        Ok((self.0, false))
    }
}

#[test]
fn trial_accounts_crashes_and_action_statistics() {
    let e = env(None, 0.4, 3);
    let a = e.grid.index_of(Command { v: 8.0, w: PI }).unwrap();
    let start = StartSpread {
        lateral_fraction: 0.0,
        heading: 0.0,
    };
    let m = run_trial(
        &e,
        &Fixed(a),
        500,
        start,
        &mut StdRng::seed_from_u64(2),
        || {},
    )
    .unwrap();
    // Spinning left at 8 m/s cannot follow a 30 × 18 m ellipse: it crashes, repeatedly.
    assert!(m.crashes > 5, "{m:?}");
    assert_eq!(m.aggressive_frequency, 1.0);
    assert_eq!(m.mean_linear_speed, 8.0);
    assert!((m.mean_angular_speed - PI).abs() < 1e-12);
    assert!(m.reward < 0.0);
}

fn collect_biased(seed: u64) -> causalnav_core::estimate::Dataset {
    collect_through(&SafetyController::default(), 60, seed)
}

/// 3000 transitions on the 60%-ice terrain of seed 7, uniform proposals through `safety`.
fn collect_through(
    safety: &SafetyController,
    max_episode_steps: usize,
    seed: u64,
) -> causalnav_core::estimate::Dataset {
    let e = env(None, 0.6, 7);
    let plan = CollectionPlan {
        transitions: 3000,
        max_episode_steps,
        start: StartSpread {
            lateral_fraction: 0.75,
            heading: 0.5,
        },
    };
    let behaviour = EpsilonGreedy {
        greedy: &UniformDriver,
        epsilon: 0.3,
    };
    collect(
        &e,
        &behaviour,
        Some(safety),
        &plan,
        "b",
        &mut StdRng::seed_from_u64(seed),
    )
    .unwrap()
}

#[test]
fn collection_is_deterministic_for_a_seed() {
    let a = collect_biased(9);
    let b = collect_biased(9);
    let c = collect_biased(10);
    assert_eq!(a, b);
    assert_ne!(a.state, c.state);
    assert_eq!(a.len, 3000);
}

#[test]
fn safety_controller_vetoes_what_it_should_in_the_log() {
    let e = env(None, 0.6, 7);
    let d = collect_biased(9);
    let safety = SafetyController::default();
    let props = d.propensity.as_ref().unwrap();
    let (mut ice_aggr, mut other_aggr) = (0, 0);
    for i in 0..d.len {
        let s = d.state_row(i);
        let pose = [s[0], s[1], s[2]];
        let mu = d.feature_row(i)[0];
        let cmd = e.grid.command(d.action[i] as usize);
        if cmd.is_aggressive() {
            if mu < safety.friction_threshold {
                // Every aggressive action logged on ice had room to slide.
                assert!(safety.slide_stays_on_track(&e.track, &pose, cmd));
                ice_aggr += 1;
            } else {
                other_aggr += 1;
            }
        }
        assert!(props[i] > 0.0 && props[i] <= 1.0);
    }
    // The veto thins aggressive actions on ice, but does not remove them (overlap remains).
    let ice_rows = d.feature.iter().filter(|&&m| m < 0.3).count();
    let ice_rate = ice_aggr as f64 / ice_rows as f64;
    let other_rate = other_aggr as f64 / (d.len - ice_rows) as f64;
    assert!(ice_aggr > 0, "some aggressive actions on ice were safe");
    assert!(
        ice_rate < 0.8 * other_rate,
        "ice {ice_rate:.3} vs other {other_rate:.3}"
    );
    // Uniform proposals: an aggressive action that passed has propensity exactly 1/25.
    for i in 0..d.len {
        if e.grid.command(d.action[i] as usize).is_aggressive() {
            assert!((props[i] - 1.0 / 25.0).abs() < 1e-12);
        }
    }
}

#[test]
fn a_soft_veto_logs_unsafe_aggressive_actions_on_ice_with_their_exact_propensity() {
    let e = env(None, 0.6, 7);
    let soft = SafetyController {
        p_veto: 0.7,
        ..SafetyController::default()
    };
    let d = collect_through(&soft, 200, 9);
    let props = d.propensity.as_ref().unwrap();
    let (mut unsafe_kept, mut safe_kept) = (0, 0);
    for i in 0..d.len {
        let s = d.state_row(i);
        let pose = [s[0], s[1], s[2]];
        let mu = d.feature_row(i)[0];
        let cmd = e.grid.command(d.action[i] as usize);
        if cmd.is_aggressive() && mu < soft.friction_threshold {
            if soft.slide_stays_on_track(&e.track, &pose, cmd) {
                safe_kept += 1;
                assert!((props[i] - 1.0 / 25.0).abs() < 1e-12);
            } else {
                // Ran although the rule called for a veto: its 1/25 times 1 − p_veto.
                unsafe_kept += 1;
                assert!(
                    (props[i] - 0.3 / 25.0).abs() < 1e-12,
                    "row {i}: {}",
                    props[i]
                );
            }
        }
    }
    assert!(
        unsafe_kept > 0 && safe_kept > 0,
        "{unsafe_kept} {safe_kept}"
    );
}
