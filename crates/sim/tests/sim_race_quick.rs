//! `experiment race-track --study --quick` end to end (issues 5 and 15): every option of the
//! overlap study runs (two veto probabilities, three propensity models, two terrains per ice
//! level) and writes every file; the logged overlap behaves as the soft veto says.
use causalnav_sim::race::experiment::{run, RaceSettings};
use causalnav_sim::race::{Method, PropensityModel};

#[test]
fn quick_study_produces_all_files_and_the_overlap_the_veto_allows() {
    let dir = tempfile::tempdir().unwrap();
    let mut settings = RaceSettings::study_quick(7);
    settings.show_progress = false;
    let out = run(&settings, dir.path()).unwrap();
    // Shown with --nocapture: the quick numbers and the per-plan diagnostics.
    println!("{}", out.table);

    let levels = settings.ice_levels.len();
    let (p_n, m_n) = (settings.p_veto.len(), settings.propensity_models.len());
    assert_eq!((p_n, m_n), (2, 3));
    let per_terrain = settings.plans_per_terrain();
    assert_eq!(per_terrain, 1 + p_n * (1 + 2 * m_n));
    let terrains = levels * settings.replicates;
    assert_eq!(
        out.records.len(),
        per_terrain * terrains * settings.trials_per_replicate
    );
    assert_eq!(out.plans.len(), per_terrain * terrains);
    // Cells: per p_veto and ice, Regression + IPW and DR per model; the Randomized
    // Experiment once per ice level.
    assert_eq!(out.cells.len(), levels * (p_n * (1 + 2 * m_n) + 1));
    assert!(out.cells.iter().all(|c| c.terrains == settings.replicates));
    assert_eq!(out.comparisons.len(), levels * p_n * 2 * m_n);
    let mut names = vec![
        "trials.csv".to_string(),
        "summary.csv".into(),
        "plans.csv".into(),
        "comparison.csv".into(),
        "overlap.csv".into(),
        "table.txt".into(),
        "settings.txt".into(),
    ];
    for p in &settings.p_veto {
        for m in &settings.propensity_models {
            for fig in [
                "reward",
                "crashes",
                "aggressive",
                "linear_speed",
                "angular_speed",
            ] {
                names.push(format!("{fig}-pveto{p}-{}.svg", m.key()));
            }
        }
    }
    assert_eq!(out.files.len(), names.len());
    for name in &names {
        let p = dir.path().join(name);
        let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(!text.is_empty(), "{name} is empty");
        if name.ends_with(".svg") {
            // Regression, the model's IPW and DR, and the Randomized Experiment.
            assert_eq!(text.matches("<polyline").count(), 4, "{name}");
        }
    }
    let trials_csv = std::fs::read_to_string(dir.path().join("trials.csv")).unwrap();
    assert_eq!(trials_csv.lines().count(), 1 + out.records.len());
    for r in &out.records {
        let m = &r.metrics;
        assert_eq!(m.steps, settings.steps_per_trial);
        assert!((0.0..=1.0).contains(&m.aggressive_frequency));
        assert!((2.0..=10.0).contains(&m.mean_linear_speed));
        assert!(m.reward <= 1.6 * 10.0 * settings.vehicle.dt * m.steps as f64);
        assert_eq!(r.p_veto.is_none(), r.method == Method::Randomized);
    }

    // The logged overlap the veto leaves on ice (ε = 0.3, 25 actions): under the hard veto
    // every aggressive row on ice was safe, proposed with at least ε/25; under p_veto = 0.7
    // an unsafe one runs with (1 − 0.7)·ε/25 when only the ε part proposed it.
    let eps_share = settings.behaviour_epsilon / 25.0;
    for plan in out.plans.iter().filter(|p| p.ice > 0.0) {
        let b = plan.min_propensity_aggressive_on_ice;
        match plan.p_veto {
            Some(1.0) => assert!(b >= eps_share - 1e-12, "{plan:?}"),
            Some(p) if plan.logged_aggressive_on_ice > 0 => {
                assert!(b >= (1.0 - p) * eps_share - 1e-12, "{plan:?}")
            }
            _ => {}
        }
        let o = plan.ice_overlap;
        // Logged propensities are exact: never clipped. Only DR falls back.
        if plan.method.propensity() == Some(PropensityModel::Logged) {
            assert_eq!(o.clipped, 0.0, "{plan:?}");
        }
        if !matches!(plan.method, Method::Dr(_)) {
            assert_eq!(o.fallback, 0.0, "{plan:?}");
        } else {
            assert!((o.fallback - o.none).abs() < 1e-12, "{plan:?}");
        }
    }
    // Only a soft veto lets an unsafe aggressive command on ice run: its rows, at (1 − p)·ε/25,
    // are below every propensity the hard veto can log.
    let smallest = |p: f64| -> f64 {
        out.plans
            .iter()
            .filter(|r| r.p_veto == Some(p) && r.ice > 0.0)
            .map(|r| r.min_propensity_aggressive_on_ice)
            .fold(f64::INFINITY, f64::min)
    };
    assert!(smallest(1.0) >= eps_share - 1e-12);
    assert!(
        (smallest(0.7) - 0.3 * eps_share).abs() < 1e-12,
        "{}",
        smallest(0.7)
    );
    for level in &settings.ice_levels {
        assert!(out.table.contains(&format!("{:.0}%", 100.0 * level)));
    }
}
