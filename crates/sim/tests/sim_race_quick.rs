//! `experiment race-track --quick` end to end: it runs and writes every file (issue 5).
use causalnav_sim::race::experiment::{run, RaceSettings};
use causalnav_sim::race::Method;

#[test]
fn quick_run_produces_all_files() {
    let dir = tempfile::tempdir().unwrap();
    let mut settings = RaceSettings::quick(7);
    settings.show_progress = false;
    let out = run(&settings, dir.path()).unwrap();
    // Shown with --nocapture: the quick numbers and the per-plan diagnostics.
    println!("{}", out.table);
    println!(
        "{}",
        std::fs::read_to_string(dir.path().join("plans.csv")).unwrap()
    );

    let levels = settings.ice_levels.len();
    let trials = settings.replicates * settings.trials_per_replicate;
    assert_eq!(out.records.len(), Method::ALL.len() * levels * trials);
    assert_eq!(
        out.plans.len(),
        Method::ALL.len() * levels * settings.replicates
    );
    assert_eq!(out.cells.len(), Method::ALL.len() * levels);
    for name in [
        "trials.csv",
        "summary.csv",
        "plans.csv",
        "reward.svg",
        "aggressive.svg",
        "linear_speed.svg",
        "angular_speed.svg",
        "table.txt",
        "settings.txt",
    ] {
        let p = dir.path().join(name);
        let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(!text.is_empty(), "{name} is empty");
        if name.ends_with(".svg") {
            // One line per method, as in the paper's figures.
            assert_eq!(
                text.matches("<polyline").count(),
                Method::ALL.len(),
                "{name}"
            );
        }
    }
    let trials_csv = std::fs::read_to_string(dir.path().join("trials.csv")).unwrap();
    assert_eq!(trials_csv.lines().count(), 1 + out.records.len());
    // Metrics are physical: frequencies in [0, 1], speeds inside the command grid.
    for r in &out.records {
        let m = &r.metrics;
        assert_eq!(m.steps, settings.steps_per_trial);
        assert!((0.0..=1.0).contains(&m.aggressive_frequency));
        assert!((2.0..=10.0).contains(&m.mean_linear_speed));
        assert!((0.0..=std::f64::consts::PI).contains(&m.mean_angular_speed));
        // Progress is bounded by full speed all the time; an inside line gains at most the
        // ratio of centreline to inner-edge radius of curvature (10.8 / 6.8 m at the ends).
        assert!(m.reward <= 1.6 * 10.0 * settings.vehicle.dt * m.steps as f64);
    }
    for level in &settings.ice_levels {
        assert!(out.table.contains(&format!("{:.0}%", 100.0 * level)));
    }
}
