#![allow(clippy::needless_range_loop)]
//! Bad input gives a typed error naming the row and the field (§2), or the point and dimension.
use causalnav_core::estimate::synthetic::SyntheticSpec;
use causalnav_core::estimate::{
    DataError, Dataset, EstimateError, EstimatorSettings, MomentEstimator, PropensitySource,
    Transition,
};
use causalnav_core::{PointError, QueryPoints};
use std::sync::Arc;

fn good() -> Transition {
    Transition {
        episode: "e".into(),
        t: 0,
        state: vec![1.0, 2.0, 0.1],
        feature: vec![0.5],
        action: 3,
        next_state: vec![1.1, 2.0, 0.2],
        propensity: Some(0.5),
        reward: Some(1.0),
        terminal: None,
    }
}

/// Row 2 (1-based) is `bad`, rows 1 and 3 are fine.
fn load(bad: Transition) -> Result<Dataset, DataError> {
    let schema = SyntheticSpec::reference(0).model().schema();
    Dataset::from_transitions(schema, &[good(), bad, good()])
}

#[test]
fn nan_state_names_row_and_dimension() {
    let mut t = good();
    t.state[1] = f64::NAN;
    let e = load(t).unwrap_err();
    assert!(
        matches!(&e, DataError::NonFinite { row: 2, field, .. } if field == "y"),
        "{e:?}"
    );
    assert!(e.to_string().contains("row 2") && e.to_string().contains("`y`"));
}

#[test]
fn infinite_next_state_and_feature_name_their_columns() {
    let mut t = good();
    t.next_state[2] = f64::INFINITY;
    let e = load(t).unwrap_err();
    assert!(matches!(&e, DataError::NonFinite { row: 2, field, .. } if field == "next_heading"));
    let mut t = good();
    t.feature[0] = f64::NEG_INFINITY;
    let e = load(t).unwrap_err();
    assert!(matches!(&e, DataError::NonFinite { row: 2, field, .. } if field == "friction"));
}

#[test]
fn wrong_dimension_names_row_and_field() {
    let mut t = good();
    t.state.push(0.0);
    let e = load(t).unwrap_err();
    assert_eq!(
        e,
        DataError::WrongDimension {
            row: 2,
            field: "state".into(),
            expected: 3,
            got: 4
        }
    );
    let mut t = good();
    t.feature.clear();
    let e = load(t).unwrap_err();
    assert_eq!(
        e,
        DataError::WrongDimension {
            row: 2,
            field: "feature".into(),
            expected: 1,
            got: 0
        }
    );
}

#[test]
fn unknown_action_names_row() {
    let mut t = good();
    t.action = 25;
    assert_eq!(
        load(t).unwrap_err(),
        DataError::UnknownAction {
            row: 2,
            action: "25".into()
        }
    );
}

#[test]
fn propensity_outside_unit_interval_names_row() {
    for b in [0.0, -0.2, 1.0 + 1e-9] {
        let mut t = good();
        t.propensity = Some(b);
        assert_eq!(
            load(t).unwrap_err(),
            DataError::PropensityOutOfRange { row: 2, value: b }
        );
    }
    let mut t = good();
    t.propensity = Some(f64::NAN);
    let e = load(t).unwrap_err();
    assert!(matches!(&e, DataError::NonFinite { row: 2, field, .. } if field == "propensity"));
    let mut t = good();
    t.propensity = Some(1.0);
    assert!(load(t).is_ok());
}

#[test]
fn query_points_are_checked() {
    let data = Arc::new(
        SyntheticSpec {
            transitions: 300,
            ..SyntheticSpec::reference(1)
        }
        .generate()
        .unwrap()
        .dataset,
    );
    let s = EstimatorSettings {
        k: 16,
        ..Default::default()
    }
    .validate(&data.schema)
    .unwrap();
    let est = MomentEstimator::new(Arc::clone(&data), s).unwrap();
    // Points are checked once, when they are built, against the dataset's shape.
    assert!(matches!(
        est.query_points(&[1.0, 2.0, 0.0]).unwrap_err(),
        PointError::Length {
            expected: 4,
            got: 3,
            ..
        }
    ));
    assert_eq!(
        est.query_points(&[1.0, 2.0, 0.0, 0.5, 1.0, 2.0, 0.0, f64::NAN])
            .unwrap_err(),
        PointError::NotFinite {
            field: "points[1]".into(),
            index: 3
        }
    );
    assert!(matches!(
        est.query_points(&[1.0, 2.0, 0.0, 2e12]).unwrap_err(),
        PointError::TooLarge { index: 3, .. }
    ));
    // Points built for another shape are refused by the estimator.
    let other = QueryPoints::from_flat(vec![1.0, 2.0, 0.0], 3, 0).unwrap();
    assert_eq!(
        est.field(&other).unwrap_err(),
        EstimateError::PointsShape {
            got_state: 3,
            got_feature: 0,
            state: 3,
            feature: 1
        }
    );
    // Data-dependent settings rules.
    let s = EstimatorSettings {
        k: 301,
        ..Default::default()
    }
    .validate(&data.schema)
    .unwrap();
    assert_eq!(
        MomentEstimator::new(Arc::clone(&data), s).unwrap_err(),
        EstimateError::TooFewTransitions { k: 301, n: 300 }
    );
    let mut no_b = (*data).clone();
    no_b.propensity = None;
    no_b.reward = None;
    let s = EstimatorSettings {
        k: 16,
        propensity: PropensitySource::Logged,
        ..Default::default()
    }
    .validate(&data.schema)
    .unwrap();
    assert_eq!(
        MomentEstimator::new(Arc::new(no_b.clone()), s).unwrap_err(),
        EstimateError::NoLoggedPropensity
    );
    let s = EstimatorSettings {
        k: 16,
        ..Default::default()
    }
    .validate(&data.schema)
    .unwrap();
    let est = MomentEstimator::new(Arc::new(no_b), s).unwrap();
    assert_eq!(
        est.reward_field(&est.query_points(&[1.0, 2.0, 0.0, 0.5]).unwrap())
            .unwrap_err(),
        EstimateError::NoLoggedReward
    );
}
