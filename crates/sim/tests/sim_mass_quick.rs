//! `causalnav experiment mass --quick`, end to end (issue 6).
use causalnav_sim::mass::experiment::{run, MassSettings, GROUND_TRUTH, RANDOM};
use causalnav_sim::mass::{Method, TrialRecord};

#[test]
fn quick_run_writes_every_output_and_a_full_table() {
    let dir = tempfile::tempdir().unwrap();
    let s = MassSettings::quick(1);
    let out = run(&s, dir.path(), &|_, _, _| {}).unwrap();
    for f in [
        "trials.csv",
        "table.md",
        "scores.svg",
        "settings.json",
        "plans.json",
    ] {
        assert!(dir.path().join(f).is_file(), "{f} missing");
    }
    // Every (mass, method) cell holds `trials` scored trials, plus the two normalisers.
    assert_eq!(
        out.records.len(),
        s.masses.len() * (Method::ALL.len() + 2) * s.trials
    );
    for (row, &mass) in s.masses.iter().enumerate() {
        for cell in &out.table.cells[row] {
            assert_eq!(cell.n, s.trials);
            assert!(cell.mean.is_finite());
        }
        let mean = |m: &str, field: fn(&TrialRecord) -> f64| {
            let v: Vec<f64> = out
                .records
                .iter()
                .filter(|r| r.mass == mass && r.method == m)
                .map(field)
                .collect();
            v.iter().sum::<f64>() / v.len() as f64
        };
        let reward = |m: &str| mean(m, |r| r.reward);
        // The normalisation is meaningful only if the ground-truth planner beats random driving.
        assert!(
            reward(GROUND_TRUTH) > reward(RANDOM),
            "{mass} kg: R* ≤ R^rand"
        );
        // ... and actually drives: R* once crept at 0.02–0.3 m/s, which made every score
        // a ratio of near-zero progress (docs/experiments/mass.md).
        let speed = mean(GROUND_TRUTH, |r| r.mean_speed);
        assert!(speed > 2.0, "{mass} kg: R* drives at {speed:.2} m/s");
    }
    let csv = std::fs::read_to_string(dir.path().join("trials.csv")).unwrap();
    assert_eq!(csv.lines().count(), out.records.len() + 1);
}
