//! Planner settings as a checked type (docs/design.md §4.9): one error variant per rule, each
//! tested here with the setting its message must name; the defaults and a JSON typo pass or
//! fail as a user expects.
use causalnav_core::plan::{
    PlannerSettings, PlannerSettingsError as E, RewardSpec, SupportLayout, ValidPlannerSettings,
};

/// Break one rule of the defaults with `mutate`; the error must match and name `field`.
fn broken(mutate: impl FnOnce(&mut PlannerSettings), field: &str) -> E {
    let mut s = PlannerSettings::default();
    mutate(&mut s);
    let err = s.validate().unwrap_err();
    assert!(
        err.to_string().contains(&format!("`{field}")),
        "`{err}` should name `{field}`"
    );
    err
}

macro_rules! rule {
    ($test:ident, $field:literal, $mutate:expr, $want:pat) => {
        #[test]
        fn $test() {
            let err = broken($mutate, $field);
            assert!(matches!(err, $want), "{err:?}");
        }
    };
}

rule!(
    support_n_zero,
    "support.n",
    |s| s.support.n = 0,
    E::SupportCount { got: 0, .. }
);
rule!(
    support_n_above_the_cap,
    "support.n",
    |s| s.support.n = causalnav_core::plan::MAX_SUPPORT + 1,
    E::SupportCount { .. }
);
rule!(
    support_shape_entry_below_two,
    "support.shape",
    |s| s.support.shape = Some(vec![16, 1, 8]),
    E::SupportShape { .. }
);
rule!(
    support_shape_with_halton,
    "support.shape",
    |s| {
        s.support.layout = SupportLayout::Halton;
        s.support.shape = Some(vec![8, 8]);
    },
    E::ShapeWithHalton
);
rule!(
    support_margin_negative,
    "support.margin",
    |s| s.support.margin = -0.1,
    E::SupportMargin(_)
);
rule!(
    data_margin_too_large,
    "support.data_margin",
    |s| s.support.data_margin = 17,
    E::DataMargin(17)
);
rule!(
    lengthscale_not_positive,
    "lengthscales[1]",
    |s| s.lengthscales = Some(vec![1.0, 0.0]),
    E::Lengthscale { index: 1, .. }
);
rule!(lambda_negative, "lambda", |s| s.lambda = -1.0, E::Lambda(_));
rule!(gamma_one, "gamma", |s| s.gamma = 1.0, E::Gamma(_));
rule!(gamma_nan, "gamma", |s| s.gamma = f64::NAN, E::Gamma(_));
rule!(
    improvement_tolerance_negative,
    "improvement_tolerance",
    |s| s.improvement_tolerance = -1.0,
    E::ImprovementTolerance(_)
);
rule!(
    max_iterations_zero,
    "max_iterations",
    |s| s.max_iterations = 0,
    E::MaxIterationsZero
);
rule!(
    truncation_zero,
    "truncation",
    |s| s.truncation = 0.0,
    E::Truncation(_)
);
rule!(
    interpolation_neighbours_zero,
    "interpolation_neighbours",
    |s| s.interpolation_neighbours = 0,
    E::InterpolationNeighboursZero
);
rule!(
    out_of_support_radius_infinite,
    "out_of_support_radius",
    |s| s.out_of_support_radius = f64::INFINITY,
    E::OutOfSupportRadius(_)
);
rule!(
    feature_scale_negative,
    "feature_scales[0]",
    |s| s.feature_scales = Some(vec![-2.0]),
    E::FeatureScale { index: 0, .. }
);
rule!(
    residual_tolerance_zero,
    "residual_tolerance",
    |s| s.residual_tolerance = 0.0,
    E::ResidualTolerance(_)
);
rule!(
    pessimism_epsilon_zero,
    "pessimism.epsilon",
    |s| s.pessimism = Some(pessimism(0.0, 5, 1.0)),
    E::PessimismEpsilon(_)
);
rule!(
    pessimism_n_min_zero,
    "pessimism.n_min",
    |s| s.pessimism = Some(pessimism(0.5, 0, 1.0)),
    E::PessimismCountZero
);
rule!(
    pessimism_kappa_infinite,
    "pessimism.kappa",
    |s| s.pessimism = Some(pessimism(0.5, 5, f64::INFINITY)),
    E::PessimismKappa(_)
);
rule!(
    max_hold_zero,
    "chain.max_hold",
    |s| s.chain.max_hold = 0,
    E::MaxHold { got: 0, .. }
);
rule!(
    max_hold_above_the_cap,
    "chain.max_hold",
    |s| s.chain.max_hold = 1000,
    E::MaxHold { got: 1000, .. }
);
rule!(
    threads_above_the_cap,
    "threads",
    |s| s.threads = 588_668_204,
    E::Threads {
        got: 588_668_204,
        max: 256
    }
);
rule!(
    out_value_not_finite,
    "chain.out_value",
    |s| s.chain.out_value = Some(f64::NEG_INFINITY),
    E::OutValue(_)
);
rule!(
    chain_spacing_zero,
    "chain.spacing[2]",
    |s| s.chain.spacing = Some(vec![1.0, 1.0, 0.0]),
    E::Spacing { index: 2, .. }
);
rule!(
    solver_tolerance_one,
    "chain.solver_tolerance",
    |s| s.chain.solver_tolerance = 1.0,
    E::SolverTolerance(_)
);
rule!(
    solver_iterations_zero,
    "chain.solver_max_iterations",
    |s| s.chain.solver_max_iterations = 0,
    E::SolverIterationsZero
);

fn pessimism(epsilon: f64, n_min: usize, kappa: f64) -> causalnav_core::plan::Pessimism {
    causalnav_core::plan::Pessimism {
        kind: causalnav_core::plan::PessimismKind::Morel,
        epsilon: Some(epsilon),
        n_min,
        kappa,
    }
}

#[test]
fn empty_reward_expression() {
    let s = PlannerSettings {
        reward: RewardSpec::Expression { expr: "  ".into() },
        ..PlannerSettings::default()
    };
    assert!(matches!(s.validate(), Err(E::Reward(m)) if m.contains("empty")));
}

#[test]
fn the_defaults_are_valid_and_the_checked_type_derefs_to_them() {
    let valid: ValidPlannerSettings = PlannerSettings::default().validate().unwrap();
    assert_eq!(valid.settings(), &PlannerSettings::default());
    assert_eq!(valid.gamma, 0.9);
}

#[test]
fn a_misspelt_setting_is_rejected_not_defaulted() {
    for body in [
        r#"{"gama": 0.95}"#,
        r#"{"support": {"layuot": "halton"}}"#,
        r#"{"chain": {"max_hold": 4, "out": -3}}"#,
    ] {
        let err = serde_json::from_str::<PlannerSettings>(body).unwrap_err();
        assert!(err.to_string().contains("unknown field"), "{body}: {err}");
    }
    let ok: PlannerSettings =
        serde_json::from_str(r#"{"evaluation": "collocation", "support": {"layout": "data"}}"#)
            .unwrap();
    assert_eq!(ok.support.layout, SupportLayout::Data);
}

/// A grid count too small for the state's dimension says so, with the smallest count that
/// works, instead of claiming the count is out of its range.
#[test]
fn a_grid_too_sparse_for_its_dimensions_names_the_smallest_count() {
    use causalnav_core::plan::{supporting_states, PlanError, SupportLayout, SupportSpec};
    let spec = SupportSpec {
        layout: SupportLayout::Grid,
        n: 6,
        bounds: Some(vec![[0.0, 1.0]; 3]),
        ..SupportSpec::default()
    };
    let err = supporting_states(&spec, &[], &[false; 3]).unwrap_err();
    assert!(err.to_string().contains("give n ≥ 8"), "{err}");
    match err {
        PlanError::Settings(E::GridTooSparse {
            n: 6,
            dims: 3,
            min: 8,
        }) => {}
        other => panic!("{other:?}"),
    }
    let ok = SupportSpec { n: 8, ..spec };
    assert_eq!(
        supporting_states(&ok, &[], &[false; 3]).unwrap().len(),
        8 * 3
    );
}
