//! `causalnav experiment offroad --quick`, end to end: every output, counts that match the
//! settings, metrics in range, and a hazard that is real in the simulator.
use causalnav_sim::offroad::experiment::{run, OffroadSettings, METHODS};

#[test]
fn quick_run_writes_every_output_and_the_hazard_is_real() {
    let tmp = tempfile::tempdir().unwrap();
    // OFFROAD_QUICK_OUT keeps the outputs for a look (CI leaves it unset).
    let kept = std::env::var_os("OFFROAD_QUICK_OUT").map(std::path::PathBuf::from);
    let dir = kept.as_deref().unwrap_or(tmp.path());
    let s = OffroadSettings::quick(1);
    let started = std::time::Instant::now();
    let out = run(&s, dir, &|_| {}).unwrap();
    eprintln!(
        "offroad quick run: {:.1} s",
        started.elapsed().as_secs_f64()
    );
    for f in [
        "trials.csv",
        "hazard.csv",
        "table.md",
        "settings.json",
        "logs.json",
        "plans.json",
        "terrain.svg",
        "success.svg",
        "time.svg",
        "pitch.svg",
    ] {
        let path = dir.join(f);
        assert!(path.is_file(), "{f} missing");
        assert!(std::fs::metadata(&path).unwrap().len() > 50, "{f} is empty");
    }
    let legs = s.terrain.waypoints.len() - 1;
    assert!(legs >= 3);
    assert_eq!(
        out.trials.len(),
        s.terrains * legs * METHODS.len() * s.trials_per_leg
    );
    let csv = std::fs::read_to_string(dir.join("trials.csv")).unwrap();
    assert_eq!(csv.lines().count(), out.trials.len() + 1);
    assert_eq!(out.table.cells.len(), legs);
    for row in &out.table.cells {
        assert_eq!(row.len(), METHODS.len());
        for c in row {
            assert_eq!(c.success.n, s.terrains * s.trials_per_leg);
            assert!((0.0..=1.0).contains(&c.success.mean));
            if c.time.n > 0 {
                assert!(c.time.mean > 0.0 && c.time.mean <= s.max_time_s);
                assert!(c.pitch.mean.is_finite() && (0.0..45.0).contains(&c.pitch.mean));
            }
        }
    }
    for r in &out.trials {
        assert_eq!(r.success, r.failure.is_empty(), "{r:?}");
        assert!(r.max_tilt_deg.is_finite());
    }
    // The logs are biased as the issue asks: fast driving is common overall but rare on steep
    // ground, and the operator seldom fails.
    for l in &out.logs {
        assert!(l.rows > 1000 && l.steep_rows > 50, "{l:?}");
        let fast_overall = l.fast_rows as f64 / l.rows as f64;
        let fast_steep = l.fast_steep_rows as f64 / l.steep_rows as f64;
        assert!(fast_overall > 0.15, "{l:?}");
        assert!(fast_steep < 0.5 * fast_overall, "{l:?}");
        assert!(l.tipped + l.stalled < l.episodes / 5, "{l:?}");
    }
    // The hazard is real: the direct route driven fast fails often, the operator's slow and
    // gentle driving rarely does.
    let rate =
        |name: &str, pred: &dyn Fn(&causalnav_sim::offroad::report::HazardRecord) -> bool| {
            let rows: Vec<_> = out.hazard.iter().filter(|r| r.method == name).collect();
            assert_eq!(rows.len(), s.terrains * legs * s.hazard_trials);
            rows.iter().filter(|r| pred(r)).count() as f64 / rows.len() as f64
        };
    let fast_fail = rate("direct_fast", &|r| !r.success);
    let fast_tip = rate("direct_fast", &|r| r.failure == "tipped");
    let operator_fail = rate("operator", &|r| !r.success && r.failure != "timeout");
    assert!(fast_fail >= 0.3, "direct fast fails only {fast_fail}");
    assert!(fast_tip >= 0.25, "direct fast tips only {fast_tip}");
    assert!(operator_fail <= 0.1, "the operator fails {operator_fail}");
    assert!(fast_fail >= operator_fail + 0.25);
    // ... and it is the speed: the same straight line at a crawl tips less often.
    let slow_tip = rate("direct_slow", &|r| r.failure == "tipped");
    assert!(slow_tip < fast_tip, "slow {slow_tip} ≥ fast {fast_tip}");
    // The logs' tips and stalls reach the planner as learned failure probabilities (§3.6): every
    // plan models them, at the failure value, and they lie in [0, 1].
    assert!(out.logs.iter().any(|l| l.tipped + l.stalled > 0));
    for p in &out.plans {
        let f = &p.failure;
        assert_eq!(f.failure_value, Some(s.planning.failure_value), "{p:?}");
        assert!(f.steep_states > 0, "{p:?}");
        for x in [f.fast_steep, f.slow_steep, f.fast_flat, f.mean_failure_mass] {
            assert!((0.0..=1.0).contains(&x), "{p:?}");
        }
        assert!(f.max_failure_mass >= f.mean_failure_mass, "{p:?}");
    }
    let table = std::fs::read_to_string(dir.join("table.md")).unwrap();
    assert!(table.contains("Learned failure probability"));
    assert!(
        table.contains("23.73 ± 1.28"),
        "the paper's numbers are beside ours"
    );
}
