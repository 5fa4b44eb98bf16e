//! Job specs, the body of `POST /jobs` (docs/design.md §5.1): `{kind, dataset, estimator, planner,
//! publish_as, ...}`, validated against the dataset's schema before a job is enqueued.
use crate::store::JobKind;
use causalnav_core::estimate::{EstimatorSettings, Schema, SettingsError};
use causalnav_core::pipeline::{effective_estimator, SupportFeature};
use causalnav_core::plan::{PlanError, PlannerSettings};
use causalnav_core::points::{check_vector, PointError, QueryPoints};
use serde::{Deserialize, Serialize};
use thiserror::Error;
use uuid::Uuid;

/// A job to run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum JobSpec {
    /// Estimate the moment field at a set of points and store it.
    Estimate(EstimateJob),
    /// Estimate at the supporting states, solve the policy and publish it.
    Plan(PlanJob),
}

/// `kind: "estimate"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct EstimateJob {
    /// The dataset to learn from.
    pub dataset: Uuid,
    /// Estimator settings; defaults per docs/design.md §3.
    #[serde(default)]
    pub estimator: EstimatorSettings,
    /// Query points `(s, c)`, one row each; when absent, the planner's supporting states.
    #[serde(default)]
    pub points: Option<Vec<Vec<f64>>>,
    /// Planner settings, used for the supporting states when `points` is absent.
    #[serde(default)]
    pub planner: PlannerSettings,
    /// The feature at the supporting states when `points` is absent.
    #[serde(default)]
    pub feature: SupportFeature,
}

/// `kind: "plan"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PlanJob {
    /// The dataset to learn from.
    pub dataset: Uuid,
    /// Estimator settings; defaults per docs/design.md §3.
    #[serde(default)]
    pub estimator: EstimatorSettings,
    /// Planner settings; defaults per docs/design.md §4.
    #[serde(default)]
    pub planner: PlannerSettings,
    /// The policy name the new version is published under.
    pub publish_as: String,
    /// The feature at the supporting states.
    #[serde(default)]
    pub feature: SupportFeature,
}

/// Each variant wraps a struct that denies unknown fields, so `kind` is merged into its object
/// (`causalnav_core::openapi::tagged`).
impl utoipa::PartialSchema for JobSpec {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use causalnav_core::openapi::{one_of, tagged};
        one_of(
            "A job to run (docs/design.md §5.1a).",
            [
                tagged(
                    "kind",
                    "estimate",
                    "Estimate the moment field at a set of points and store it.",
                    <EstimateJob as utoipa::PartialSchema>::schema(),
                ),
                tagged(
                    "kind",
                    "plan",
                    "Estimate at the supporting states, solve the policy and publish it.",
                    <PlanJob as utoipa::PartialSchema>::schema(),
                ),
            ],
        )
    }
}

impl utoipa::ToSchema for JobSpec {
    fn schemas(
        schemas: &mut Vec<(
            String,
            utoipa::openapi::RefOr<utoipa::openapi::schema::Schema>,
        )>,
    ) {
        <EstimateJob as utoipa::ToSchema>::schemas(schemas);
        <PlanJob as utoipa::ToSchema>::schemas(schemas);
    }
}

/// A job spec that cannot run on its dataset.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SpecError {
    /// The JSON does not match the spec's shape.
    #[error("invalid job spec: {0}")]
    Shape(String),
    /// `publish_as` is empty, too long, or has characters outside `[A-Za-z0-9._-]`.
    #[error("`publish_as` `{name}`: {reason}")]
    PolicyName {
        /// The name given.
        name: String,
        /// What is wrong.
        reason: &'static str,
    },
    /// `points` is empty, or a point has the wrong length or a value that is not finite or
    /// beyond the query limit (docs/design.md §2).
    #[error("{0}")]
    Points(PointError),
    /// `feature: {kind: "map"}` on a dataset that derives no feature from a map.
    #[error("{0}")]
    MapFeature(String),
    /// The constant feature has the wrong length or a value that is not a valid query value.
    #[error("{0}")]
    ConstantFeature(PointError),
    /// The estimator settings break a rule for this schema (docs/design.md §3).
    #[error("estimator: {0}")]
    Estimator(#[from] SettingsError),
    /// The planner settings break a rule (docs/design.md §4).
    #[error("planner: {0}")]
    Planner(#[from] PlanError),
    /// The reward does not compile against the dataset's names (docs/design.md §4.6).
    #[error("planner.reward: {0}")]
    Reward(PlanError),
}

impl JobSpec {
    /// Parse a submitted spec.
    pub fn from_json(v: &serde_json::Value) -> Result<Self, SpecError> {
        serde_json::from_value(v.clone()).map_err(|e| SpecError::Shape(e.to_string()))
    }

    /// The spec as stored JSON.
    pub fn to_json(&self) -> serde_json::Value {
        // A derived Serialize of plain data into a Value cannot fail.
        serde_json::to_value(self).unwrap_or(serde_json::Value::Null)
    }

    /// Estimate or plan.
    pub fn kind(&self) -> JobKind {
        match self {
            JobSpec::Estimate(_) => JobKind::Estimate,
            JobSpec::Plan(_) => JobKind::Plan,
        }
    }

    /// Where the job's supporting-state features come from.
    pub fn feature(&self) -> &SupportFeature {
        match self {
            JobSpec::Estimate(e) => &e.feature,
            JobSpec::Plan(p) => &p.feature,
        }
    }

    /// The dataset the job reads.
    pub fn dataset(&self) -> Uuid {
        match self {
            JobSpec::Estimate(e) => e.dataset,
            JobSpec::Plan(p) => p.dataset,
        }
    }

    /// The supporting states the job will build, when it plans or estimates at the support
    /// (docs/design.md §4.1); `None` for an estimate at given points.
    pub fn support_states(&self) -> Option<usize> {
        match self {
            JobSpec::Estimate(e) if e.points.is_some() => None,
            JobSpec::Estimate(e) => Some(e.planner.support.requested_states()),
            JobSpec::Plan(p) => Some(p.planner.support.requested_states()),
        }
    }

    /// Check everything that can be checked against the schema before the job runs.
    pub fn validate(&self, schema: &Schema) -> Result<(), SpecError> {
        let (estimator, planner, feature) = match self {
            JobSpec::Estimate(e) => {
                if let Some(points) = &e.points {
                    QueryPoints::from_rows(points, schema.state_dim(), schema.feature_dim())
                        .map_err(SpecError::Points)?;
                }
                (&e.estimator, &e.planner, &e.feature)
            }
            JobSpec::Plan(p) => {
                validate_policy_name(&p.publish_as)?;
                (&p.estimator, &p.planner, &p.feature)
            }
        };
        planner.validate().map_err(PlanError::from)?;
        // Compiled here, against the dataset's names, so that a typo is a 400 at submission
        // rather than a job that fails when it runs.
        causalnav_core::plan::CompiledReward::compile(
            &planner.reward,
            &schema
                .state
                .iter()
                .map(|d| d.name.clone())
                .collect::<Vec<_>>(),
            &schema
                .features
                .iter()
                .map(|f| f.name.clone())
                .collect::<Vec<_>>(),
            &schema.action_params,
            &schema.angle_mask(),
        )
        .map_err(SpecError::Reward)?;
        // The pessimism rule's ε and n_min reach the estimator, so check them together.
        effective_estimator(estimator, planner).validate(schema)?;
        match feature {
            SupportFeature::Constant { value: c } => {
                check_vector("feature.value", c, schema.feature_dim())
                    .map_err(SpecError::ConstantFeature)?;
            }
            SupportFeature::Map { value: c } => {
                if schema.map.is_none() {
                    return Err(SpecError::MapFeature(
                        "`kind: map` needs a dataset whose schema derives features from a map \
                         (`features[i].map` and `map`)"
                            .into(),
                    ));
                }
                check_vector("feature.value", c, schema.logged_feature_dim())
                    .map_err(SpecError::ConstantFeature)?;
            }
            SupportFeature::FromData {} | SupportFeature::Given(_) => {}
        }
        Ok(())
    }
}

/// Policy names are path segments and the `name` of `name@version`, so keep them plain.
pub fn validate_policy_name(name: &str) -> Result<(), SpecError> {
    crate::store::check_name(name).map_err(|reason| SpecError::PolicyName {
        name: name.to_string(),
        reason,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn plan_spec_parses_with_defaults_and_rejects_unknown_fields() {
        let id = Uuid::new_v4();
        let spec =
            JobSpec::from_json(&json!({"kind": "plan", "dataset": id, "publish_as": "track"}))
                .unwrap();
        let JobSpec::Plan(p) = &spec else {
            panic!("expected a plan spec");
        };
        assert_eq!(p.feature, SupportFeature::FromData {});
        assert_eq!(spec.kind(), JobKind::Plan);
        assert_eq!(JobSpec::from_json(&spec.to_json()).unwrap(), spec);
        let typo = json!({"kind": "plan", "dataset": id, "publishAs": "x"});
        assert!(matches!(
            JobSpec::from_json(&typo),
            Err(SpecError::Shape(_))
        ));
        let constant = json!({"kind": "estimate", "dataset": id,
            "feature": {"kind": "constant", "value": [2.0]}, "estimator": {"k": 8}});
        let JobSpec::Estimate(e) = JobSpec::from_json(&constant).unwrap() else {
            panic!("expected an estimate spec");
        };
        assert_eq!(e.feature, SupportFeature::Constant { value: vec![2.0] });
        assert_eq!(e.estimator.k, 8);
    }

    #[test]
    fn unknown_fields_beside_a_tag_are_refused_in_every_variant() {
        let id = Uuid::new_v4();
        let plan = |extra: serde_json::Value| {
            let mut v = json!({"kind": "plan", "dataset": id, "publish_as": "track"});
            v.as_object_mut()
                .unwrap()
                .extend(extra.as_object().unwrap().clone());
            JobSpec::from_json(&v)
        };
        for (extra, field) in [
            (
                json!({"feature": {"kind": "from_data", "radius": 2}}),
                "radius",
            ),
            (
                json!({"feature": {"kind": "constant", "value": [1.0], "valu": [2.0]}}),
                "valu",
            ),
            (
                json!({"planner": {"reward": {"kind": "logged", "scale": 2}}}),
                "scale",
            ),
            (
                json!({"planner": {"reward": {"kind": "expression", "expr": "x", "weight": 2}}}),
                "weight",
            ),
        ] {
            match plan(extra.clone()) {
                Err(SpecError::Shape(msg)) => {
                    assert!(
                        msg.contains(&format!("unknown field `{field}`")),
                        "{extra}: {msg}"
                    )
                }
                other => panic!("{extra} was not refused: {other:?}"),
            }
        }
        // The same objects without the extra field are accepted and round-trip.
        let ok = plan(json!({"feature": {"kind": "from_data"},
            "planner": {"reward": {"kind": "logged"}}}))
        .unwrap();
        assert_eq!(JobSpec::from_json(&ok.to_json()).unwrap(), ok);
        assert_eq!(
            serde_json::to_value(SupportFeature::default()).unwrap(),
            json!({"kind": "from_data"})
        );
    }

    #[test]
    fn policy_names_are_plain() {
        assert!(validate_policy_name("track-v2.1_a").is_ok());
        for bad in ["", "a@3", "a/b", "sp ace"] {
            assert!(
                matches!(validate_policy_name(bad), Err(SpecError::PolicyName { .. })),
                "{bad}"
            );
        }
    }
}
