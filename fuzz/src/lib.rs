//! The properties the fuzz targets check (docs/design.md §7.1), kept in one library so
//! that the seed writer and every target share the fixed schema and the encoders.
use causalnav::ingest::{decode_body, UploadFormat};
use causalnav::jobs::JobSpec;
use causalnav_core::estimate::{Schema, Transition};
use causalnav_core::plan::Policy;
use causalnav_core::terrain::{encode_raw, MapFeature, RasterDecoder, RasterFormat};
use serde_json::{json, Value};

/// The schema every upload and job-spec input is read against: a planar pose (x, y, heading),
/// one feature and four actions on (v, ω), so the angle and pose rules are exercised.
pub fn schema() -> Schema {
    let body = json!({
        "state": [{"name": "x", "kind": "linear"}, {"name": "y", "kind": "linear"},
                  {"name": "heading", "kind": "angle"}],
        "features": [{"name": "friction"}],
        "action_params": ["v", "w"],
        "actions": [{"name": "slow-left", "params": [0.5, 1.0]},
                    {"name": "slow-right", "params": [0.5, -1.0]},
                    {"name": "fast-left", "params": [2.0, 1.0]},
                    {"name": "fast-right", "params": [2.0, -1.0]}],
        "pose": {"x": "x", "y": "y", "heading": "heading"}
    });
    serde_json::from_value(body).expect("the fuzz schema is valid JSON for a Schema")
}

/// One transition in the NDJSON / JSON-array wire form (docs/design.md §5.1a).
pub fn transition_json(schema: &Schema, tr: &Transition) -> Value {
    let mut row = json!({
        "episode": tr.episode, "t": tr.t, "state": tr.state, "feature": tr.feature,
        "action": schema.actions[tr.action].name, "next_state": tr.next_state,
    });
    if let Some(b) = tr.propensity {
        row["propensity"] = json!(b);
    }
    if let Some(r) = tr.reward {
        row["reward"] = json!(r);
    }
    row
}

/// Rows as an NDJSON body.
pub fn ndjson(schema: &Schema, rows: &[Transition]) -> Vec<u8> {
    let mut out = Vec::new();
    for tr in rows {
        out.extend_from_slice(transition_json(schema, tr).to_string().as_bytes());
        out.push(b'\n');
    }
    out
}

/// A body decoded whole and decoded in pieces must give the same value, or errors with the
/// same message (by message: an error may hold a NaN, and NaN ≠ NaN).
fn assert_split_agrees<T, E>(whole: &Result<T, E>, split: &Result<T, E>)
where
    T: PartialEq + std::fmt::Debug,
    E: std::fmt::Display + std::fmt::Debug,
{
    match (whole, split) {
        (Ok(a), Ok(b)) => assert_eq!(a, b, "the result differs when the body is split"),
        (Err(a), Err(b)) => assert_eq!(
            a.to_string(),
            b.to_string(),
            "errors differ when the body is split"
        ),
        (a, b) => panic!("whole body gave {a:?}, split body gave {b:?}"),
    }
}

/// Decode `data` whole and again in pieces whose length the first byte picks (1 to 64 bytes):
/// the two must agree exactly, rows or error, since a network may split a body anywhere. Rows
/// that decode are written back as NDJSON and must decode to themselves, so the three decoders
/// agree with the encoder of docs/design.md §5.1a.
pub fn check_upload(format: UploadFormat, data: &[u8]) {
    let schema = schema();
    let whole = decode_body(format, &schema, [data]);
    let step = 1 + data.first().map_or(0, |b| usize::from(*b) % 64);
    let pieces = decode_body(format, &schema, data.chunks(step));
    assert_split_agrees(&whole, &pieces);
    if let Ok(rows) = whole {
        let again = decode_body(UploadFormat::Ndjson, &schema, [&ndjson(&schema, &rows)[..]])
            .unwrap_or_else(|e| panic!("re-encoded rows are refused: {e}"));
        assert_eq!(rows, again, "re-encoded rows decode differently");
    }
}

/// A schema the parser accepts and validation passes survives the JSON round trip the store
/// puts it through.
pub fn check_schema(data: &[u8]) {
    let Ok(schema) = serde_json::from_slice::<Schema>(data) else {
        return;
    };
    if schema.validate().is_err() {
        return;
    }
    let _ = schema.angle_mask();
    let stored = serde_json::to_string(&schema).expect("a Schema serialises");
    let back: Schema = serde_json::from_str(&stored)
        .unwrap_or_else(|e| panic!("a stored schema does not parse back: {e}"));
    assert_eq!(schema, back, "schema changed in its JSON round trip");
    assert!(back.validate().is_ok(), "a valid schema became invalid");
}

/// A spec that parses is validated against [`schema`] without panicking; one that validates
/// survives the JSON round trip of the job store and validates again.
pub fn check_job_spec(data: &[u8]) {
    let Ok(value) = serde_json::from_slice::<Value>(data) else {
        return;
    };
    let Ok(spec) = JobSpec::from_json(&value) else {
        return;
    };
    let _ = spec.support_states();
    let schema = schema();
    if spec.validate(&schema).is_err() {
        return;
    }
    let back = JobSpec::from_json(&spec.to_json())
        .unwrap_or_else(|e| panic!("a stored spec does not parse back: {e}"));
    assert_eq!(spec, back, "spec changed in its JSON round trip");
    assert!(
        back.validate(&schema).is_ok(),
        "a valid spec became invalid"
    );
}

/// Any bytes either decode or fail with an error; a decoded policy re-encodes to bytes that
/// decode to the same encoding, and a query at its first supporting state does not panic.
pub fn check_policy(data: &[u8]) {
    let Ok(policy) = Policy::from_bytes(data) else {
        return;
    };
    let bytes = policy.to_bytes();
    let again = Policy::from_bytes(&bytes)
        .unwrap_or_else(|e| panic!("a re-encoded policy does not decode: {e}"));
    assert_eq!(bytes, again.to_bytes(), "policy changed in its round trip");
    // The feature length is not public; every length up to 4 is asked, and all but the
    // policy's own must be refused with an error rather than a panic.
    let d = policy.support().len() / policy.len().max(1);
    if let Some(first) = policy.support().get(..d) {
        for dc in 0..=4 {
            let _ = policy.action(first, &vec![0.0; dc]);
        }
    }
}

/// Most nodes a fuzzed raster header may declare: enough for real shapes, small enough that
/// a header's allocation stays cheap.
const RASTER_NODES: u64 = 1 << 16;

/// The elevation-raster decoders (docs/design.md §2.1). The first byte picks the format (raw
/// or `.npy`) and the piece length (1 to 64 bytes); the rest is the body. Whole and split
/// bodies must agree, map or error; an accepted map re-encodes in the raw layout to itself,
/// and every feature at its corners and centre is finite (its heights are).
pub fn check_map_raster(data: &[u8]) {
    let Some((&first, body)) = data.split_first() else {
        return;
    };
    // Even: raw; odd with the top bit: GeoTIFF; other odd: .npy (the seeds' control bytes).
    let format = if first & 1 == 0 {
        RasterFormat::Raw
    } else if first & 0x80 != 0 {
        RasterFormat::GeoTiff
    } else {
        RasterFormat::Npy {
            origin_x: -1.0,
            origin_y: 2.0,
            resolution: 0.5,
        }
    };
    let step = 1 + usize::from(first >> 1) % 64;
    let decode = |pieces: &mut dyn Iterator<Item = &[u8]>| {
        let mut d = RasterDecoder::new(format, RASTER_NODES);
        for p in pieces {
            d.push(p)?;
        }
        d.finish()
    };
    let whole = decode(&mut std::iter::once(body));
    let split = decode(&mut body.chunks(step));
    assert_split_agrees(&whole, &split);
    let Ok(map) = whole else {
        return;
    };
    let mut again = RasterDecoder::new(RasterFormat::Raw, RASTER_NODES);
    again
        .push(&encode_raw(&map))
        .unwrap_or_else(|e| panic!("a re-encoded map is refused: {e}"));
    assert_eq!(again.finish().as_ref(), Ok(&map), "map changed in its round trip");
    let [x0, x1, y0, y1] = map.geometry().extent();
    let features = MapFeature::ALL;
    let mut out = [0.0; 7];
    for (x, y) in [(x0, y0), (x1, y1), (x0, y1), (0.5 * (x0 + x1), 0.5 * (y0 + y1))] {
        map.features_at(&features, x, y, 0.7, &mut out)
            .unwrap_or_else(|e| panic!("a point of the extent is refused: {e}"));
        assert!(out.iter().all(|v| v.is_finite()), "features at ({x}, {y}): {out:?}");
    }
}

