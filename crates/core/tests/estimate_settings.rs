#![allow(clippy::needless_range_loop)]
//! Settings validation: one test per broken rule, plus defaults and resolution (§3).
use causalnav_core::estimate::synthetic::SyntheticSpec;
use causalnav_core::estimate::{EstimatorSettings, Schema, SettingsError, ShiftFrame};

fn schema() -> Schema {
    SyntheticSpec::reference(0).model().schema()
}

fn err(s: EstimatorSettings) -> SettingsError {
    s.validate(&schema()).unwrap_err()
}

#[test]
fn defaults_follow_design_and_resolve_body_frame_with_pose() {
    let d = EstimatorSettings::default();
    assert_eq!((d.k, d.k_reg, d.bandwidth, d.clip), (64, 16, 0.5, 0.02));
    let v = d.validate(&schema()).unwrap();
    assert_eq!(v.frame(), ShiftFrame::Body);
    let mut no_pose = schema();
    no_pose.pose = None;
    assert_eq!(d.validate(&no_pose).unwrap().frame(), ShiftFrame::World);
    let parsed: EstimatorSettings =
        serde_json::from_str(r#"{"estimator":"ipw","normalization":"horvitz_thompson"}"#).unwrap();
    assert_eq!(parsed.k, 64);
    assert!(serde_json::from_str::<EstimatorSettings>(r#"{"kk":1}"#).is_err());
}

#[test]
fn k_zero() {
    assert_eq!(
        err(EstimatorSettings {
            k: 0,
            ..Default::default()
        }),
        SettingsError::KZero
    );
}

#[test]
fn k_reg_zero() {
    let e = err(EstimatorSettings {
        k_reg: 0,
        ..Default::default()
    });
    assert_eq!(e, SettingsError::KRegZero);
}

#[test]
fn bandwidth_not_positive_or_not_finite() {
    for h in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let e = err(EstimatorSettings {
            bandwidth: h,
            ..Default::default()
        });
        assert!(matches!(e, SettingsError::Bandwidth(_)), "{h}: {e:?}");
    }
}

#[test]
fn clip_outside_unit_interval() {
    for c in [0.0, -0.1, 1.5, f64::NAN] {
        let e = err(EstimatorSettings {
            clip: c,
            ..Default::default()
        });
        assert!(matches!(e, SettingsError::Clip(_)), "{c}: {e:?}");
    }
    assert!(EstimatorSettings {
        clip: 1.0,
        ..Default::default()
    }
    .validate(&schema())
    .is_ok());
}

#[test]
fn body_frame_without_pose() {
    let mut s = schema();
    s.pose = None;
    let e = EstimatorSettings {
        frame: Some(ShiftFrame::Body),
        ..Default::default()
    }
    .validate(&s)
    .unwrap_err();
    assert_eq!(e, SettingsError::BodyFrameWithoutPose);
}

#[test]
fn scale_wrong_length() {
    let e = err(EstimatorSettings {
        scale: Some(vec![1.0; 3]),
        ..Default::default()
    });
    assert_eq!(
        e,
        SettingsError::ScaleLength {
            expected: 4,
            got: 3
        }
    );
}

#[test]
fn scale_not_positive() {
    let e = err(EstimatorSettings {
        scale: Some(vec![1.0, 1.0, 0.0, 1.0]),
        ..Default::default()
    });
    assert_eq!(
        e,
        SettingsError::Scale {
            dim: "heading".into(),
            value: 0.0
        }
    );
}

#[test]
fn exclude_unknown_dim() {
    let e = err(EstimatorSettings {
        exclude: vec!["z".into()],
        ..Default::default()
    });
    assert_eq!(e, SettingsError::UnknownExcludedDim("z".into()));
}

#[test]
fn exclude_duplicate_dim() {
    let e = err(EstimatorSettings {
        exclude: vec!["heading".into(), "heading".into()],
        ..Default::default()
    });
    assert_eq!(e, SettingsError::DuplicateExcludedDim("heading".into()));
}

#[test]
fn exclude_everything() {
    let e = err(EstimatorSettings {
        exclude: ["x", "y", "heading", "friction"].map(String::from).to_vec(),
        ..Default::default()
    });
    assert_eq!(e, SettingsError::AllDimsExcluded);
}

#[test]
fn too_many_metric_dims() {
    let mut s = schema();
    for j in 0..6 {
        s.features
            .push(causalnav_core::estimate::FeatureDim::logged(format!(
                "f{j}"
            )));
    }
    let e = EstimatorSettings::default().validate(&s).unwrap_err();
    assert_eq!(e, SettingsError::TooManyMetricDims { got: 10, max: 8 });
    let ok = EstimatorSettings {
        exclude: vec!["f0".into(), "f1".into()],
        ..Default::default()
    };
    assert!(ok.validate(&s).is_ok());
}

#[test]
fn unknown_epsilon_not_positive() {
    for eps in [0.0, -1.0, f64::NAN] {
        let e = err(EstimatorSettings {
            unknown_epsilon: eps,
            ..Default::default()
        });
        assert!(
            matches!(e, SettingsError::UnknownEpsilon(_)),
            "{eps}: {e:?}"
        );
    }
}
