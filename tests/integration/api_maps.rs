//! Elevation maps as a resource (docs/design.md §5.1f): the store keeps immutable versions in
//! chunks (SQLite and, with TEST_DATABASE_URL, PostgreSQL), and `PUT /v1/maps/{name}` takes the
//! raw layout and `.npy` through the real server, refusing bad bodies without storing anything.
use crate::common::{TestApp, ROBOT};
use crate::store_support;

use causalnav::store::*;
use causalnav_core::terrain::{encode_raw, ElevationMap, MapFeature, MapGeometry};
use reqwest::{Method, StatusCode};
use serde_json::Value;
use store_support::*;

/// A map of `cols × rows` nodes whose heights encode their node, so any misplaced chunk shows.
fn ramp(cols: u32, rows: u32, origin: (f64, f64), resolution: f64) -> ElevationMap {
    let g = MapGeometry {
        origin_x: origin.0,
        origin_y: origin.1,
        resolution,
        cols,
        rows,
    };
    let heights = (0..rows)
        .flat_map(|j| (0..cols).map(move |i| (i % 1000) as f32 * 0.01 + j as f32 * 0.5))
        .collect();
    ElevationMap::new(g, heights).unwrap()
}

/// A NumPy `.npy` (format 1.0) of `heights` as a `<f8` array of shape `(rows, cols)`.
fn npy_f64(rows: usize, cols: usize, heights: &[f64]) -> Vec<u8> {
    let mut header =
        format!("{{'descr': '<f8', 'fortran_order': False, 'shape': ({rows}, {cols}), }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for h in heights {
        out.extend_from_slice(&h.to_le_bytes());
    }
    out
}

async fn map_versions_are_immutable_and_chunks_reassemble(t: &TestStore) {
    assert!(matches!(
        t.store.get_map("hills", None).await,
        Err(StoreError::NotFound { what: "map", .. })
    ));
    // 1100 × 1000 nodes: two chunks of 2²⁰ nodes and a part, so the seams are exercised.
    let big = ramp(1100, 1000, (-5.0, 2.0), 0.25);
    let small = ramp(3, 2, (0.0, 0.0), 1.0);
    let v1 = t
        .store
        .put_map(NewMap {
            name: "hills",
            map: &big,
            sha256: "aa",
        })
        .await
        .unwrap();
    assert_eq!((v1.version, v1.latest), (1, true));
    assert_eq!(v1.size_bytes, 4 * 1_100_000);
    assert_eq!(v1.geometry, *big.geometry());
    let want_max = 999.0f32 * 0.01 + 999.0 * 0.5;
    assert_eq!(v1.height_range, [0.0, f64::from(want_max)]);
    let v2 = t
        .store
        .put_map(NewMap {
            name: "hills",
            map: &small,
            sha256: "bb",
        })
        .await
        .unwrap();
    assert_eq!(v2.version, 2);
    t.store
        .put_map(NewMap {
            name: "flat",
            map: &small,
            sha256: "cc",
        })
        .await
        .unwrap();
    let back = t.store.load_map("hills", 1).await.unwrap();
    assert_eq!(back.geometry(), big.geometry());
    assert_eq!(back.heights(), big.heights());
    assert_eq!(
        t.store.load_map("hills", 2).await.unwrap().heights(),
        small.heights()
    );
    let old = t.store.get_map("hills", Some(1)).await.unwrap();
    assert!(!old.latest);
    assert_eq!(old.sha256, "aa");
    assert_eq!(t.store.get_map("hills", None).await.unwrap().version, 2);
    let listed: Vec<(String, u32)> = t
        .store
        .list_maps()
        .await
        .unwrap()
        .into_iter()
        .map(|m| (m.name, m.version))
        .collect();
    assert_eq!(listed, vec![("flat".into(), 1), ("hills".into(), 2)]);
    let versions: Vec<u32> = t
        .store
        .list_map_versions("hills")
        .await
        .unwrap()
        .iter()
        .map(|m| m.version)
        .collect();
    assert_eq!(versions, vec![1, 2]);
    assert!(matches!(
        t.store.load_map("hills", 3).await,
        Err(StoreError::NotFound {
            what: "map version",
            ..
        })
    ));
    // A second connection pool (another replica) reads the same versions.
    let other = t.reopen().await;
    assert_eq!(
        other.load_map("hills", 1).await.unwrap().heights(),
        big.heights()
    );
}

store_suite!(map_versions_are_immutable_and_chunks_reassemble);

async fn put(
    app: &TestApp,
    name: &str,
    ct: &str,
    query: &str,
    body: Vec<u8>,
) -> (StatusCode, Value) {
    let path = if query.is_empty() {
        format!("/v1/maps/{name}")
    } else {
        format!("/v1/maps/{name}?{query}")
    };
    let resp = app
        .request(Method::PUT, &path)
        .header("content-type", ct)
        .body(body)
        .send()
        .await
        .unwrap();
    let status = resp.status();
    (status, resp.json().await.unwrap_or(Value::Null))
}

#[tokio::test]
async fn maps_upload_list_and_describe_through_the_server() {
    let app = TestApp::start().await;
    let map = ramp(40, 30, (100.0, -20.0), 0.5);
    let raw = encode_raw(&map);
    let (status, v1) = put(
        &app,
        "yard",
        "application/x-causalnav-elevation",
        "",
        raw.clone(),
    )
    .await;
    assert_eq!(status, StatusCode::CREATED, "{v1}");
    assert_eq!(v1["version"], 1);
    assert_eq!(
        (v1["cols"].as_u64(), v1["rows"].as_u64()),
        (Some(40), Some(30))
    );
    assert_eq!(v1["extent"], serde_json::json!([100.0, 119.5, -20.0, -5.5]));
    use sha2::Digest;
    let digest: String = sha2::Sha256::digest(&raw)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    assert_eq!(v1["sha256"], digest);

    // The same heights as .npy (f64), georeferenced in the query: version 2, same features.
    let heights: Vec<f64> = map.heights().iter().map(|&h| f64::from(h)).collect();
    let (status, v2) = put(
        &app,
        "yard",
        "application/x-npy",
        "origin_x=100&origin_y=-20&resolution=0.5",
        npy_f64(30, 40, &heights),
    )
    .await;
    assert_eq!(status, StatusCode::CREATED, "{v2}");
    assert_eq!(v2["version"], 2);
    assert_eq!(v2["height_range"], v1["height_range"]);

    let (status, listed) = app.get("/v1/maps").await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(listed.as_array().map(Vec::len), Some(1));
    assert_eq!(listed[0]["version"], 2);
    let (status, shown) = app.get("/v1/maps/yard@1").await;
    assert_eq!(status, StatusCode::OK, "{shown}");
    assert_eq!(
        (
            shown["map"]["version"].as_u64(),
            shown["map"]["latest"].as_bool()
        ),
        (Some(1), Some(false))
    );
    assert_eq!(shown["versions"].as_array().map(Vec::len), Some(2));
    let (status, body) = app.get("/v1/maps/yard@7").await;
    assert_eq!(
        (status, body["error"]["code"].as_str()),
        (StatusCode::NOT_FOUND, Some("not_found"))
    );
    let (status, _) = app.get("/v1/maps/nowhere").await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    // A reference that cannot name a map names none.
    for bad in ["a%20b", "yard@x"] {
        let (status, body) = app.get(&format!("/v1/maps/{bad}")).await;
        assert_eq!(
            (status, body["error"]["kind"].as_str()),
            (StatusCode::NOT_FOUND, Some("map")),
            "{bad}"
        );
    }

    // What the service loads is what was uploaded, feature for feature.
    let r = MapRef::parse("yard@2").unwrap();
    let (_, loaded) = app.service().load_map(&r).await.unwrap();
    let at = |m: &ElevationMap| {
        let mut out = [0.0; 7];
        m.features_at(&MapFeature::ALL, 105.3, -12.1, 0.7, &mut out)
            .unwrap();
        out
    };
    assert_eq!(at(&loaded), at(&map));

    // A robot token may not upload.
    let resp = app
        .token(Some(ROBOT))
        .request(Method::PUT, "/v1/maps/yard")
        .header("content-type", "application/x-causalnav-elevation")
        .body(raw)
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), StatusCode::FORBIDDEN);
    app.finish().await;
}

#[tokio::test]
async fn bad_map_bodies_are_refused_by_name_and_store_nothing() {
    let app = TestApp::start_with(|c| c.max_upload_bytes = 1 << 16).await;
    let map = ramp(8, 6, (0.0, 0.0), 1.0);
    let (status, _) = put(
        &app,
        "m",
        "application/x-causalnav-elevation",
        "",
        encode_raw(&map),
    )
    .await;
    assert_eq!(status, StatusCode::CREATED);
    let code = |b: &Value| b["error"]["code"].as_str().unwrap_or("").to_owned();
    let message = |b: &Value| b["error"]["message"].as_str().unwrap_or("").to_owned();

    // A NaN at column 3, row 2: named by node.
    let mut raw = encode_raw(&map);
    let at = 40 + 4 * (2 * 8 + 3);
    raw[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    let (status, body) = put(&app, "m", "application/x-causalnav-elevation", "", raw).await;
    assert_eq!(
        (status, code(&body).as_str()),
        (StatusCode::BAD_REQUEST, "invalid_map"),
        "{body}"
    );
    assert!(message(&body).contains("column 3, row 2"), "{body}");

    // A body that ends early.
    let mut short = encode_raw(&map);
    short.truncate(short.len() - 6);
    let (status, body) = put(&app, "m", "application/x-causalnav-elevation", "", short).await;
    assert_eq!(
        (status, code(&body).as_str()),
        (StatusCode::BAD_REQUEST, "invalid_map")
    );
    assert!(message(&body).contains("expected 48 heights"), "{body}");

    // .npy without its georeference, or with an unknown parameter.
    let npy = npy_f64(6, 8, &vec![1.0; 48]);
    let (status, body) = put(
        &app,
        "m",
        "application/x-npy",
        "origin_x=0&origin_y=0",
        npy.clone(),
    )
    .await;
    assert_eq!(
        (status, code(&body).as_str()),
        (StatusCode::BAD_REQUEST, "bad_request")
    );
    assert!(message(&body).contains("resolution"), "{body}");
    let (status, body) = put(
        &app,
        "m",
        "application/x-npy",
        "origin_x=0&origin_y=0&resolution=1&crs=4326",
        npy,
    )
    .await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{body}");
    assert!(message(&body).contains("crs"), "{body}");

    // Unknown content type, bad name, and a body over --max-upload-bytes.
    let (status, body) = put(&app, "m", "image/png", "", vec![0; 16]).await;
    assert_eq!(
        (status, code(&body).as_str()),
        (StatusCode::UNSUPPORTED_MEDIA_TYPE, "unsupported_media_type")
    );
    let (status, body) = put(
        &app,
        "a%20b",
        "application/x-causalnav-elevation",
        "",
        encode_raw(&map),
    )
    .await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{body}");
    let big = ramp(200, 100, (0.0, 0.0), 1.0);
    let (status, body) = put(
        &app,
        "m",
        "application/x-causalnav-elevation",
        "",
        encode_raw(&big),
    )
    .await;
    assert_eq!(status, StatusCode::PAYLOAD_TOO_LARGE, "{body}");

    // Nothing of the refused bodies was stored.
    let (_, shown) = app.get("/v1/maps/m").await;
    assert_eq!(
        shown["versions"].as_array().map(Vec::len),
        Some(1),
        "{shown}"
    );
    app.finish().await;
}

#[tokio::test]
async fn a_geotiff_map_is_georeferenced_by_its_tags() {
    let app = TestApp::start().await;
    let map = ramp(40, 30, (100.0, -20.0), 0.5);
    let tif = causalnav_core::terrain::encode_geotiff(&map).unwrap();
    let (status, v1) = put(&app, "survey", "image/tiff", "", tif.clone()).await;
    assert_eq!(status, StatusCode::CREATED, "{v1}");
    assert_eq!(v1["extent"], serde_json::json!([100.0, 119.5, -20.0, -5.5]));
    let (_, loaded) = app
        .service()
        .load_map(&MapRef::parse("survey").unwrap())
        .await
        .unwrap();
    assert_eq!(loaded.geometry(), map.geometry());
    assert_eq!(loaded.heights(), map.heights());
    // The georeference is the file's: a query is refused by name, and a broken file is an
    // invalid map; neither stores anything.
    let (status, body) = put(&app, "survey2", "image/tiff", "resolution=1", tif.clone()).await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{body}");
    assert_eq!(body["error"]["field"], "query", "{body}");
    let (status, body) = put(
        &app,
        "survey2",
        "image/tiff",
        "",
        tif[..tif.len() / 2].to_vec(),
    )
    .await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{body}");
    assert_eq!(body["error"]["code"], "invalid_map", "{body}");
    let (status, _) = app.get("/v1/maps/survey2").await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    app.finish().await;
}
