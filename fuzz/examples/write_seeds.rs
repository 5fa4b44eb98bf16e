//! Writes the committed seed corpora under `fuzz/seeds/<target>/` (docs/design.md §7.1
//! "Fuzzing"): real uploads in the three formats, schemas, job specs and encoded policies, so
//! that each target starts from inputs that reach deep into its parser. Run from `fuzz/`:
//! `cargo run --release --example write_seeds`.
use causalnav_core::estimate::synthetic::{Logging, SyntheticSpec};
use causalnav_core::estimate::{EstimatorSettings, Transition};
use causalnav_core::pipeline::{learn_and_plan, SupportFeature};
use causalnav_core::plan::{Evaluation, PlannerSettings, SupportSpec};
use causalnav_core::terrain::{encode_geotiff, encode_raw, ElevationMap, MapGeometry};
use causalnav_core::CancelFlag;
use causalnav_fuzz::{ndjson, schema, transition_json};
use serde_json::json;
use std::path::Path;
use std::sync::Arc;

fn write(target: &str, name: &str, bytes: &[u8]) {
    let dir = Path::new("seeds").join(target);
    std::fs::create_dir_all(&dir).expect("create the seed folder");
    std::fs::write(dir.join(name), bytes).expect("write a seed");
}

fn csv(rows: &[Transition], with_optional: bool) -> Vec<u8> {
    let mut out = String::from("episode,t,x,y,heading,friction,action,next_x,next_y,next_heading");
    if with_optional {
        out.push_str(",propensity,reward");
    }
    out.push('\n');
    for tr in rows {
        let mut fields = vec![format!("\"{}\"", tr.episode), tr.t.to_string()];
        fields.extend(tr.state.iter().map(f64::to_string));
        fields.extend(tr.feature.iter().map(f64::to_string));
        fields.push(tr.action.to_string());
        fields.extend(tr.next_state.iter().map(f64::to_string));
        if with_optional {
            fields.push(tr.propensity.unwrap_or(1.0).to_string());
            fields.push(tr.reward.unwrap_or(0.0).to_string());
        }
        out.push_str(&fields.join(","));
        out.push_str("\r\n");
    }
    out.into_bytes()
}

fn main() {
    let spec = SyntheticSpec {
        transitions: 4000,
        speeds: vec![0.5, 2.0],
        turn_rates: vec![-1.0, 1.0],
        logging: Logging::Confounded { strength: 6.0 },
        noise: 0.05,
        extent: 6.0,
        dt: 0.5,
        seed: 7,
    };
    let data = spec
        .generate()
        .expect("the synthetic spec is valid")
        .dataset;
    let schema = schema();
    let rows: Vec<Transition> = (0..12).map(|i| data.transition(i)).collect();
    let bare: Vec<Transition> = rows
        .iter()
        .cloned()
        .map(|mut tr| {
            tr.propensity = None;
            tr.reward = None;
            tr
        })
        .collect();

    write("upload_ndjson", "rows", &ndjson(&schema, &rows));
    write("upload_ndjson", "bare-rows", &ndjson(&schema, &bare));
    write(
        "upload_ndjson",
        "index-and-integer-episode",
        b"{\"episode\":3,\"t\":0,\"state\":[0,0,3.1],\"feature\":[0.5],\"action\":2,\"next_state\":[0.1,0,-3.1]}\n",
    );
    write(
        "upload_ndjson",
        "optional-mismatch",
        &[ndjson(&schema, &rows[..2]), ndjson(&schema, &bare[..2])].concat(),
    );
    let array: Vec<_> = rows.iter().map(|tr| transition_json(&schema, tr)).collect();
    write(
        "upload_json_array",
        "rows",
        json!(array).to_string().as_bytes(),
    );
    let pretty = serde_json::to_string_pretty(&json!(&array[..3])).expect("rows serialise");
    write("upload_json_array", "pretty", pretty.as_bytes());
    write("upload_json_array", "empty", b"[ ]");
    write("upload_csv", "rows", &csv(&rows, true));
    write("upload_csv", "bare-rows", &csv(&bare, false));
    write(
        "upload_csv",
        "quoted-reordered",
        b"action,episode,t,x,y,heading,friction,next_x,next_y,next_heading\n\"fast-left\",\"a,\"\"b\",1,0,0,0,0.5,1,0,0\n",
    );

    let schema_json = serde_json::to_vec_pretty(&schema).expect("the schema serialises");
    write("dataset_schema", "pose", &schema_json);
    write(
        "dataset_schema",
        "plain",
        br#"{"state":[{"name":"x","kind":"linear"}],"actions":[{"name":"a","params":[]}]}"#,
    );
    write(
        "dataset_schema",
        "synthetic",
        &serde_json::to_vec(&data.schema).expect("the schema serialises"),
    );

    let dataset = "2b8f9c1e-4d3a-4e5f-9a6b-7c8d9e0f1a2b";
    let plan = json!({"kind": "plan", "dataset": dataset, "publish_as": "track",
        "estimator": {"estimator": "dr", "k": 48, "k_reg": 12, "propensity_on": "state_feature"},
        "planner": {"gamma": 0.95, "support": {"layout": "grid", "shape": [8, 8, 8]},
                    "reward": {"kind": "expression", "expr": "v - 0.1*abs(w) - 0.01*(x*x + y*y)"},
                    "pessimism": {"epsilon": 0.6, "n_min": 4, "kappa": 2.0},
                    "chain": {"max_hold": 4, "solver": "gauss_seidel", "clamp": [false, false, false]}},
        "feature": {"kind": "constant", "value": [0.5]}});
    write("job_spec", "plan", plan.to_string().as_bytes());
    let estimate = json!({"kind": "estimate", "dataset": dataset,
        "estimator": {"estimator": "ipw", "normalization": "horvitz_thompson", "clip": 0.05},
        "points": [[0.0, 0.0, 0.0, 0.5], [1.0, -1.0, 3.0, 0.2]]});
    write(
        "job_spec",
        "estimate-points",
        estimate.to_string().as_bytes(),
    );
    let support = json!({"kind": "estimate", "dataset": dataset,
        "planner": {"support": {"layout": "data", "n": 512, "data_margin": 1},
                    "evaluation": "collocation", "lambda": 0.01},
        "feature": {"kind": "from_data"}});
    write(
        "job_spec",
        "estimate-support",
        support.to_string().as_bytes(),
    );

    let data = Arc::new(data);
    for (name, evaluation) in [
        ("chain", Evaluation::Chain),
        ("collocation", Evaluation::Collocation),
    ] {
        let planner = PlannerSettings {
            evaluation,
            // Eight states keep a seed near 5 KB, so that mutants decode in well under a
            // millisecond and a campaign reaches its 10⁶ executions.
            support: SupportSpec {
                shape: Some(vec![2, 2, 2]),
                ..SupportSpec::default()
            },
            max_iterations: 10,
            ..PlannerSettings::default()
        };
        let outcome = learn_and_plan(
            data.clone(),
            &EstimatorSettings::default(),
            &planner,
            &SupportFeature::FromData {},
            None,
            &|_, _| {},
            &CancelFlag::never(),
        )
        .expect("the seed policy plans");
        write("policy_decode", name, &outcome.policy.to_bytes());
    }
    let v1 = std::fs::read("../crates/core/tests/fixtures/policy-v1.bin")
        .expect("read the format-1 policy fixture");
    write("policy_decode", "format-1", &v1);
    // A format-2 policy (moment fields before overlap classes and standard errors), so the
    // campaigns keep the upgrade path in reach.
    let v2 = std::fs::read("../crates/core/tests/fixtures/policy-v2-chain.bin")
        .expect("read the format-2 policy fixture");
    write("policy_decode", "format-2", &v2);

    // Elevation rasters: a small hill in the raw layout and as .npy (float32 and float64); the
    // first byte picks the format (even = raw) and the piece length (docs/design.md §2.1).
    let geometry = MapGeometry {
        origin_x: -1.0,
        origin_y: 2.0,
        resolution: 0.5,
        cols: 6,
        rows: 5,
    };
    let heights: Vec<f32> = (0..30)
        .map(|n| {
            let (i, j) = ((n % 6) as f32, (n / 6) as f32);
            2.0 - 0.1 * ((i - 2.5) * (i - 2.5) + (j - 2.0) * (j - 2.0))
        })
        .collect();
    let map = ElevationMap::new(geometry, heights).expect("the seed map is valid");
    let seed = |control: u8, body: &[u8]| [&[control][..], body].concat();
    write("map_raster", "raw-whole", &seed(0x7e, &encode_raw(&map)));
    write("map_raster", "raw-bytes", &seed(0x00, &encode_raw(&map)));
    let f4: Vec<u8> = map.heights().iter().flat_map(|h| h.to_le_bytes()).collect();
    let f8: Vec<u8> = map
        .heights()
        .iter()
        .flat_map(|&h| f64::from(h).to_le_bytes())
        .collect();
    write("map_raster", "npy-f4", &seed(0x0b, &npy("<f4", 5, 6, &f4)));
    write("map_raster", "npy-f8", &seed(0x01, &npy("<f8", 5, 6, &f8)));
    let tif = encode_geotiff(&map).expect("the seed map encodes");
    write("map_raster", "geotiff", &seed(0x81, &tif));
}

/// A version-1 `.npy` file as NumPy writes it: the header dict padded with spaces so that the
/// data starts at a multiple of 64, and ended by a newline.
fn npy(descr: &str, rows: u32, cols: u32, body: &[u8]) -> Vec<u8> {
    let mut header =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': ({rows}, {cols}), }}")
            .into_bytes();
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(b' ');
    }
    header.push(b'\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(&header);
    out.extend_from_slice(body);
    out
}
