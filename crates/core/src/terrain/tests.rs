use super::*;
use nalgebra::{Matrix3, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

fn geometry(cols: u32, rows: u32, res: f64) -> MapGeometry {
    MapGeometry {
        origin_x: -3.0,
        origin_y: 2.0,
        resolution: res,
        cols,
        rows,
    }
}

/// A map of `f(x, y)` sampled at its nodes.
fn sampled(g: MapGeometry, f: impl Fn(f64, f64) -> f64) -> ElevationMap {
    let mut h = Vec::with_capacity(g.nodes());
    for j in 0..g.rows {
        for i in 0..g.cols {
            let x = g.origin_x + f64::from(i) * g.resolution;
            let y = g.origin_y + f64::from(j) * g.resolution;
            h.push(f(x, y) as f32);
        }
    }
    ElevationMap::new(g, h).unwrap()
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn on_a_plane_every_feature_is_its_closed_form_up_to_the_edges() {
    let (a, b) = (0.3, -0.2);
    let g = geometry(40, 30, 0.25);
    let map = sampled(g, |x, y| a * x + b * y + 1.0);
    let [x0, x1, y0, y1] = g.extent();
    let feats = MapFeature::ALL;
    let mut rng = StdRng::seed_from_u64(1);
    let mut out = [0.0; 7];
    // f32 heights of magnitude ~3 carry ~2e-7 of rounding; differences over 0.25 m amplify it.
    let tol = 1e-5;
    for n in 0..2000 {
        // The corners and edges first, then anywhere.
        let (x, y) = match n {
            0 => (x0, y0),
            1 => (x1, y1),
            2 => (x1, y0),
            3 => (x0, y1),
            _ => (rng.random_range(x0..=x1), rng.random_range(y0..=y1)),
        };
        let th = rng.random_range(-3.2..3.2);
        map.features_at(&feats, x, y, th, &mut out).unwrap();
        let (s, c) = f64::sin_cos(th);
        let want = [
            a * x + b * y + 1.0,
            a,
            b,
            a.hypot(b),
            a * c + b * s,
            -a * s + b * c,
            0.0,
        ];
        for (k, (&got, &w)) in out.iter().zip(&want).enumerate() {
            assert!(
                close(got, w, tol),
                "feature {k} at ({x}, {y}, {th}): {got} vs {w}"
            );
        }
    }
}

#[test]
fn gradients_of_a_quadratic_are_exact_inside_and_heights_within_the_bilinear_bound() {
    let res = 0.5;
    let g = geometry(30, 30, res);
    let f = |x: f64, y: f64| 0.05 * x * x + 0.1 * y * y;
    let map = sampled(g, f);
    let [x0, x1, y0, y1] = g.extent();
    let mut rng = StdRng::seed_from_u64(2);
    for _ in 0..2000 {
        // At least one node in from the edge, where the differences are central.
        let x = rng.random_range(x0 + res..=x1 - res);
        let y = rng.random_range(y0 + res..=y1 - res);
        let [gx, gy] = map.gradient(x, y).unwrap();
        assert!(close(gx, 0.1 * x, 1e-4), "gx at ({x}, {y}): {gx}");
        assert!(close(gy, 0.2 * y, 1e-4), "gy at ({x}, {y}): {gy}");
        // Bilinear interpolation of a C² function errs by at most res²/8 · (|h_xx| + |h_yy|).
        let bound = res * res / 8.0 * (0.1 + 0.2) + 1e-5;
        let h = map.elevation(x, y).unwrap();
        assert!(
            (h - f(x, y)).abs() <= bound,
            "h at ({x}, {y}): {h} vs {}",
            f(x, y)
        );
    }
}

/// The RMS residual of the least-squares plane through `points`, by the normal equations.
fn plane_rms(points: &[(f64, f64, f64)]) -> f64 {
    let mut m = Matrix3::zeros();
    let mut r = Vector3::zeros();
    for &(x, y, h) in points {
        let v = Vector3::new(1.0, x, y);
        m += v * v.transpose();
        r += v * h;
    }
    let c = m.lu().solve(&r).unwrap();
    let ss: f64 = points
        .iter()
        .map(|&(x, y, h)| (h - (c[0] + c[1] * x + c[2] * y)).powi(2))
        .sum();
    (ss / points.len() as f64).sqrt()
}

#[test]
fn roughness_at_nodes_is_the_least_squares_plane_residual_including_edges() {
    let g = geometry(12, 9, 1.0);
    let mut rng = StdRng::seed_from_u64(3);
    let heights: Vec<f32> = (0..g.nodes())
        .map(|_| rng.random_range(-1.0f32..1.0))
        .collect();
    let map = ElevationMap::new(g, heights.clone()).unwrap();
    for half in [1usize, 2, 3, 5] {
        for j in 0..g.rows as usize {
            for i in 0..g.cols as usize {
                // The window as §2.1 defines it: whole, shifted inward at the edges.
                let span = |at: usize, n: usize| {
                    let len = (2 * half + 1).min(n);
                    let start = at.saturating_sub(half).min(n - len);
                    start..start + len
                };
                let mut pts = Vec::new();
                for b in span(j, g.rows as usize) {
                    for a in span(i, g.cols as usize) {
                        pts.push((a as f64, b as f64, f64::from(heights[b * 12 + a])));
                    }
                }
                let want = plane_rms(&pts);
                let x = g.origin_x + i as f64;
                let y = g.origin_y + j as f64;
                let got = map.roughness(x, y, half).unwrap();
                assert!(
                    close(got, want, 1e-9),
                    "half {half} node ({i}, {j}): {got} vs {want}"
                );
            }
        }
    }
}

#[test]
fn outside_the_extent_is_refused_with_the_extent_and_inside_edges_are_not() {
    let g = geometry(5, 4, 0.5);
    let map = sampled(g, |x, _| x);
    let [x0, x1, y0, y1] = g.extent();
    assert!(map.elevation(x1, y1).is_ok() && map.elevation(x0, y0).is_ok());
    for (x, y) in [
        (x0 - 1e-9, y0),
        (x1 + 1e-9, y1),
        (x0, y1 + 0.1),
        (f64::NAN, y0),
        (x0, f64::INFINITY),
    ] {
        let e = map.elevation(x, y).unwrap_err();
        assert_eq!((e.x_min, e.x_max, e.y_min, e.y_max), (x0, x1, y0, y1));
        let msg = e.to_string();
        assert!(
            msg.contains("outside the map") && msg.contains("x ∈ [-3, -1]"),
            "{msg}"
        );
    }
    let mut out = [0.0];
    assert!(map
        .features_at(&[MapFeature::Slope], x1 + 1.0, y0, 0.0, &mut out)
        .is_err());
}

#[test]
fn maps_and_features_with_bad_parameters_are_refused_by_name() {
    let bad = |g: MapGeometry, h: Vec<f32>| ElevationMap::new(g, h).unwrap_err().to_string();
    assert!(bad(geometry(1, 5, 1.0), vec![0.0; 5]).contains("at least 2 × 2"));
    assert!(bad(geometry(3, 3, 0.0), vec![0.0; 9]).contains("`resolution`"));
    assert!(
        bad(geometry(3, 3, 1e-300), vec![0.0; 9]).contains("`resolution` must be in [1e-6, 1e6]")
    );
    let far = MapGeometry {
        origin_x: 2e12,
        ..geometry(3, 3, 1.0)
    };
    assert!(bad(far, vec![0.0; 9]).contains("within ±1e12"));
    let mut tall = vec![0.0; 9];
    tall[7] = -2e9;
    assert!(bad(geometry(3, 3, 1.0), tall).contains("column 1, row 2 is not finite or beyond ±1e9"));
    assert!(bad(geometry(3, 3, f64::NAN), vec![0.0; 9]).contains("`resolution`"));
    assert!(bad(geometry(3, 3, 1.0), vec![0.0; 8]).contains("expected 9 heights (3 × 3), got 8"));
    let mut h = vec![0.0; 9];
    h[5] = f32::NAN;
    assert!(bad(geometry(3, 3, 1.0), h).contains("column 2, row 1 is not finite"));
    let huge = MapGeometry {
        cols: 1 << 15,
        rows: 1 << 14,
        ..geometry(2, 2, 1.0)
    };
    assert!(matches!(huge.validate(), Err(MapError::TooLarge { .. })));
    assert!(MapFeature::Roughness { half_window: 0 }.validate().is_err());
    assert!(MapFeature::Roughness { half_window: 17 }
        .validate()
        .is_err());
    assert!(MapFeature::Roughness { half_window: 16 }.validate().is_ok());
    let f: MapFeature = serde_json::from_str(r#"{"kind": "roughness"}"#).unwrap();
    assert_eq!(f, MapFeature::Roughness { half_window: 2 });
    let e = serde_json::from_str::<MapFeature>(r#"{"kind": "slope", "window": 3}"#);
    assert!(e
        .unwrap_err()
        .to_string()
        .contains("unknown field `window`"));
    let e = serde_json::from_str::<MapFeature>(r#"{"kind": "slope", "half_window": 3}"#);
    assert!(e.unwrap_err().to_string().contains("only to `roughness`"));
    let e = serde_json::from_str::<MapFeature>(r#"{"kind": "slope_along"}"#);
    assert!(e
        .unwrap_err()
        .to_string()
        .contains("unknown variant `slope_along`"));
    let back: MapFeature =
        serde_json::from_value(serde_json::to_value(MapFeature::GradeAlong).unwrap()).unwrap();
    assert_eq!(back, MapFeature::GradeAlong);
    assert_eq!(
        serde_json::to_value(MapFeature::Roughness { half_window: 3 }).unwrap(),
        serde_json::json!({"kind": "roughness", "half_window": 3})
    );
}

/// Push `bytes` in pieces whose sizes cycle through `pieces`.
fn decode(format: RasterFormat, bytes: &[u8], pieces: &[usize]) -> Result<ElevationMap, MapError> {
    let mut d = RasterDecoder::new(format, 1 << 20);
    let mut at = 0;
    for &n in pieces.iter().cycle() {
        if at >= bytes.len() {
            break;
        }
        let end = (at + n.max(1)).min(bytes.len());
        d.push(&bytes[at..end])?;
        at = end;
    }
    d.finish()
}

#[test]
fn the_raw_layout_round_trips_however_the_body_is_split() {
    let g = geometry(7, 5, 0.1);
    let map = sampled(g, |x, y| x.sin() + y * y);
    let bytes = encode_raw(&map);
    assert_eq!(bytes.len(), 40 + 4 * 35);
    for pieces in [&[1usize][..], &[3, 5], &[39, 2, 7], &[4096]] {
        assert_eq!(decode(RasterFormat::Raw, &bytes, pieces).unwrap(), map);
    }
}

/// A `.npy` file as NumPy writes it: version 1, the dict padded with spaces to a multiple of
/// 64 and ended by a newline.
fn npy(descr: &str, shape: &str, fortran: bool, body: &[u8]) -> Vec<u8> {
    let dict = format!(
        "{{'descr': '{descr}', 'fortran_order': {}, 'shape': {shape}, }}",
        if fortran { "True" } else { "False" }
    );
    let mut header = dict.into_bytes();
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

#[test]
fn npy_float32_and_float64_decode_to_the_same_map_in_any_pieces() {
    let g = geometry(4, 3, 0.5);
    let map = sampled(g, |x, y| 2.0 * x - y);
    let f4: Vec<u8> = map.heights().iter().flat_map(|h| h.to_le_bytes()).collect();
    let f8: Vec<u8> = map
        .heights()
        .iter()
        .flat_map(|&h| f64::from(h).to_le_bytes())
        .collect();
    let format = RasterFormat::Npy {
        origin_x: g.origin_x,
        origin_y: g.origin_y,
        resolution: g.resolution,
    };
    for (descr, body) in [("<f4", &f4), ("<f8", &f8)] {
        let bytes = npy(descr, "(3, 4)", false, body);
        for pieces in [&[1usize][..], &[7, 3], &[100_000]] {
            assert_eq!(
                decode(format, &bytes, pieces).unwrap(),
                map,
                "{descr} {pieces:?}"
            );
        }
    }
    // Version 2 has a 4-byte length field.
    let mut v2 = b"\x93NUMPY\x02\x00".to_vec();
    let v1 = npy("<f4", "(3, 4)", false, &f4);
    let hlen = u16::from_le_bytes([v1[8], v1[9]]) as usize;
    v2.extend_from_slice(&(hlen as u32).to_le_bytes());
    v2.extend_from_slice(&v1[10..]);
    assert_eq!(decode(format, &v2, &[5]).unwrap(), map);
}

#[test]
fn bad_bodies_are_refused_naming_what_is_wrong() {
    let fmt = RasterFormat::Npy {
        origin_x: 0.0,
        origin_y: 0.0,
        resolution: 1.0,
    };
    let err = |format, bytes: &[u8]| decode(format, bytes, &[3]).unwrap_err().to_string();
    let body: Vec<u8> = [1.0f32, 2.0, f32::NAN, 4.0, 5.0, 6.0]
        .iter()
        .flat_map(|h| h.to_le_bytes())
        .collect();
    assert!(err(fmt, &npy("<f4", "(2, 3)", false, &body)).contains("column 2, row 0"));
    let ok: Vec<u8> = [0.0f32; 7].iter().flat_map(|h| h.to_le_bytes()).collect();
    assert!(err(fmt, &npy("<f4", "(2, 3)", false, &ok)).contains("runs past the 6 heights (3 × 2)"));
    assert!(err(fmt, &npy("<f4", "(2, 3)", false, &ok[..26])).contains("runs past the 6 heights"));
    // A bad height before the end is reported as such, however long the body runs on.
    let mut nan_then_more = body.clone();
    nan_then_more.extend_from_slice(&[0; 12]);
    for pieces in [&[1usize][..], &[3], &[1000]] {
        let e = decode(fmt, &npy("<f4", "(2, 3)", false, &nan_then_more), pieces);
        assert!(
            matches!(e, Err(MapError::BadHeight { col: 2, row: 0, .. })),
            "{e:?}"
        );
    }
    assert!(err(fmt, &npy("<f4", "(2, 3)", false, &ok[..20])).contains("got 5"));
    assert!(err(fmt, &npy("<f4", "(2, 3)", false, &ok[..22])).contains("expected 6"));
    assert!(err(fmt, &npy("<i4", "(2, 3)", false, &ok)).contains("'<f4'"));
    assert!(err(fmt, &npy("<f4", "(2, 3)", true, &ok)).contains("Fortran order"));
    assert!(err(fmt, &npy("<f4", "(2, 3, 1)", false, &ok)).contains("3 dimensions"));
    assert!(err(fmt, &npy("<f4", "(1, 6)", false, &ok)).contains("at least 2 × 2"));
    assert!(err(fmt, b"PK\x03\x04 not a numpy file").contains("\\x93NUMPY"));
    assert!(err(fmt, b"\x93NUMPY\x01\x00\x40").contains("inside the header"));
    assert!(err(RasterFormat::Raw, b"GEOTIFF!........").contains("CNELEV01"));
    // The cap is checked on the header, before the heights are allocated.
    let mut d = RasterDecoder::new(fmt, 1000);
    let e = d.push(&npy("<f4", "(100, 100)", false, &[])).unwrap_err();
    assert_eq!(
        e,
        MapError::TooLarge {
            nodes: 10_000,
            max: 1000
        }
    );
}

/// The decoder's answer, the same for every way of splitting the body (map or error message).
fn split_invariant(format: RasterFormat, bytes: &[u8]) -> Result<ElevationMap, String> {
    let whole = decode(format, bytes, &[usize::MAX / 2]).map_err(|e| e.to_string());
    for pieces in [&[1usize][..], &[2], &[3], &[5, 1], &[7], &[64]] {
        let split = decode(format, bytes, pieces).map_err(|e| e.to_string());
        assert_eq!(split, whole, "pieces {pieces:?} of {bytes:?}");
    }
    whole
}

/// The inputs behind the first `map_raster` fuzz findings: each failed differently whole and
/// split, or refused its own corner.
#[test]
fn fuzz_findings_fail_the_same_whole_and_split_and_corners_are_inside() {
    let npy_fmt = RasterFormat::Npy {
        origin_x: -1.0,
        origin_y: 2.0,
        resolution: 0.5,
    };
    // A body that runs past its heights: the same error whatever the split ("got" used to be
    // the count in whichever piece overran).
    let g = geometry(6, 5, 0.5);
    let mut long = encode_raw(&sampled(g, |x, y| x + y));
    long.extend_from_slice(&[0; 13]);
    let e = split_invariant(RasterFormat::Raw, &long).unwrap_err();
    assert!(e.contains("runs past the 30 heights"), "{e}");
    // A wrong magic in a short body (was: "ended inside the header" whole, the magic split).
    let e = split_invariant(npy_fmt, b"\x93NUMPX\x01\x00\x40").unwrap_err();
    assert!(e.contains("\\x93NUMPY"), "{e}");
    let e = split_invariant(RasterFormat::Raw, b"CNELEV").unwrap_err();
    assert!(e.contains("ended inside the header"), "{e}");
    // A version-1 header shorter than the 12 bytes once read ahead for the length field.
    let e = split_invariant(npy_fmt, b"\x93NUMPY\x01\x00\x01\x00x").unwrap_err();
    assert!(e.contains("no `descr`"), "{e}");
    // A NaN before the end reads as the NaN, not as the overrun after it.
    let mut nan = long.clone();
    nan[40 + 4 * 7..40 + 4 * 8].copy_from_slice(&f32::NAN.to_le_bytes());
    let e = split_invariant(RasterFormat::Raw, &nan).unwrap_err();
    assert!(e.contains("column 1, row 1"), "{e}");
    // Every corner of the extent is inside the map, however (x − origin) / res rounds (the
    // finding: origin_y 2.0000000000000013, 5 rows of 0.5).
    let mut rng = StdRng::seed_from_u64(6);
    for n in 0..5000 {
        let g = MapGeometry {
            origin_x: if n == 0 {
                -1.0
            } else {
                rng.random_range(-1e4..1e4)
            },
            origin_y: if n == 0 {
                2.0000000000000013
            } else {
                rng.random_range(-1e4..1e4)
            },
            resolution: if n == 0 {
                0.5
            } else {
                rng.random_range(1e-3..10.0)
            },
            cols: rng.random_range(2..40),
            rows: if n == 0 { 5 } else { rng.random_range(2..40) },
        };
        let map = ElevationMap::new(g, vec![1.0; g.nodes()]).unwrap();
        let [x0, x1, y0, y1] = g.extent();
        for (x, y) in [(x0, y0), (x1, y0), (x0, y1), (x1, y1)] {
            assert_eq!(map.elevation(x, y), Ok(1.0), "{g:?} at ({x}, {y})");
        }
    }
}

/// A pose schema (x, y, heading) whose features are friction (logged), then the grade along the
/// heading and the elevation (both from the map).
fn derived_schema() -> crate::estimate::Schema {
    use crate::estimate::{ActionSpec, DimKind, FeatureDim, Pose, Schema, StateDim};
    let dim = |name: &str, kind| StateDim {
        name: name.into(),
        kind,
    };
    Schema {
        state: vec![
            dim("x", DimKind::Linear),
            dim("y", DimKind::Linear),
            dim("heading", DimKind::Angle),
        ],
        features: vec![
            FeatureDim::logged("friction"),
            FeatureDim {
                name: "pitch".into(),
                map: Some(MapFeature::GradeAlong),
            },
            FeatureDim {
                name: "z".into(),
                map: Some(MapFeature::Elevation),
            },
        ],
        action_params: vec!["v".into()],
        actions: vec![ActionSpec {
            name: "go".into(),
            params: vec![1.0],
        }],
        pose: Some(Pose {
            x: "x".into(),
            y: "y".into(),
            heading: "heading".into(),
        }),
        map: Some("hill".into()),
    }
}

#[test]
fn derived_features_fill_the_logged_vector_and_check_a_full_one() {
    let (a, b) = (0.3f64, -0.2f64);
    let map = sampled(geometry(40, 30, 0.25), |x, y| a * x + b * y + 1.0);
    let schema = derived_schema();
    schema.validate().unwrap();
    assert_eq!(schema.logged_feature_dim(), 1);
    let d = DerivedFeatures::of(&schema).unwrap();
    assert_eq!((d.full_dim(), d.logged_dim()), (3, 1));
    let (x, y, th) = (1.0, 4.0, 0.6f64);
    let pitch = a * th.cos() + b * th.sin();
    let z = a * x + b * y + 1.0;
    let filled = d.complete(&map, &[x, y, th], &[0.8]).unwrap();
    assert_eq!(filled.len(), 3);
    assert_eq!(filled[0], 0.8);
    assert!(
        close(filled[1], pitch, 1e-5) && close(filled[2], z, 1e-5),
        "{filled:?}"
    );
    // A full vector within the tolerance is kept as given; beyond it, refused by name.
    let given = [0.8, pitch + 0.004, z - 0.005];
    assert_eq!(
        d.complete(&map, &[x, y, th], &given).unwrap(),
        given.to_vec()
    );
    let far = [0.8, pitch, z + 0.05];
    match d.complete(&map, &[x, y, th], &far) {
        Err(DerivedError::Disagrees { feature, .. }) => assert_eq!(feature, "z"),
        other => panic!("expected a disagreement, got {other:?}"),
    }
    assert!(matches!(
        d.complete(&map, &[x, y, th], &[0.8, 0.1]),
        Err(DerivedError::Length {
            got: 2,
            full: 3,
            logged: 1
        })
    ));
    // Off the map there is nothing to fill or check.
    assert!(matches!(
        d.complete(&map, &[100.0, y, th], &[0.8]),
        Err(DerivedError::OutOfMap(_))
    ));
}

#[test]
fn schemas_with_map_features_need_a_map_and_a_pose() {
    use crate::estimate::SchemaError;
    let mut s = derived_schema();
    s.map = None;
    assert!(
        matches!(s.validate(), Err(SchemaError::MapFeature { ref reason }) if reason.contains("`pitch`") && reason.contains("`map`"))
    );
    let mut s = derived_schema();
    s.pose = None;
    assert!(
        matches!(s.validate(), Err(SchemaError::MapFeature { ref reason }) if reason.contains("`pose`"))
    );
    let mut s = derived_schema();
    s.features[1].map = Some(MapFeature::Roughness { half_window: 40 });
    assert!(
        matches!(s.validate(), Err(SchemaError::MapFeature { ref reason }) if reason.contains("half_window"))
    );
    let mut s = derived_schema();
    s.features.truncate(1);
    assert!(
        matches!(s.validate(), Err(SchemaError::MapFeature { ref reason }) if reason.contains("no feature is derived"))
    );
    // The wire form: `map` on a feature is a MapFeature and refuses unknown fields.
    let f: crate::estimate::FeatureDim = serde_json::from_value(
        serde_json::json!({"name": "r", "map": {"kind": "roughness", "half_window": 3}}),
    )
    .unwrap();
    assert_eq!(f.map, Some(MapFeature::Roughness { half_window: 3 }));
    assert!(serde_json::from_value::<crate::estimate::FeatureDim>(
        serde_json::json!({"name": "r", "map": {"kind": "slope", "scale": 2}})
    )
    .is_err());
}

/// A single-band GeoTIFF of `values` (north row first) with the given tags, each optional.
fn geotiff_with(
    (w, h): (u32, u32),
    values: &[f32],
    scale: Option<&[f64]>,
    tie: Option<&[f64]>,
    geokeys: Option<&[u16]>,
    nodata: Option<&str>,
    transform: bool,
) -> Vec<u8> {
    use tiff::tags::Tag;
    let mut out = std::io::Cursor::new(Vec::new());
    let mut enc = tiff::encoder::TiffEncoder::new(&mut out).unwrap();
    let mut image = enc
        .new_image::<tiff::encoder::colortype::Gray32Float>(w, h)
        .unwrap();
    let e = image.encoder();
    if let Some(s) = scale {
        e.write_tag(Tag::ModelPixelScaleTag, s).unwrap();
    }
    if let Some(t) = tie {
        e.write_tag(Tag::ModelTiepointTag, t).unwrap();
    }
    if let Some(k) = geokeys {
        e.write_tag(Tag::GeoKeyDirectoryTag, k).unwrap();
    }
    if let Some(n) = nodata {
        e.write_tag(Tag::GdalNodata, n).unwrap();
    }
    if transform {
        let m = [
            1.0, 0.1, 0.0, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        ];
        e.write_tag(Tag::ModelTransformationTag, &m[..]).unwrap();
    }
    image.write_data(values).unwrap();
    out.into_inner()
}

#[test]
fn a_geotiff_decodes_to_the_map_it_was_written_from_in_any_pieces() {
    let g = geometry(23, 17, 0.5);
    let map = sampled(g, |x, y| 0.3 * x - 0.2 * y + 1.0);
    let bytes = encode_geotiff(&map).unwrap();
    for pieces in [&[usize::MAX][..], &[1, 7, 4096][..]] {
        let back = decode(RasterFormat::GeoTiff, &bytes, pieces).unwrap();
        assert_eq!(back.geometry(), map.geometry());
        assert_eq!(back.heights(), map.heights());
    }
    // Too many nodes for the cap: refused by its count before the heights are read.
    let mut d = RasterDecoder::new(RasterFormat::GeoTiff, 100);
    d.push(&bytes).unwrap();
    assert_eq!(
        d.finish().unwrap_err(),
        MapError::TooLarge {
            nodes: 23 * 17,
            max: 100
        }
    );
}

/// The map_raster fuzz target's finding: a directory whose SampleFormat tag has no values made
/// the `tiff` crate index an empty list. It is a named format error, for either byte order.
#[test]
fn a_geotiff_sample_tag_without_values_is_refused_not_a_panic() {
    let format_error = |bytes: &[u8]| match decode(RasterFormat::GeoTiff, bytes, &[usize::MAX]) {
        Err(MapError::Format(m)) => m,
        other => panic!("a format error, not {other:?}"),
    };
    let found = include_bytes!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/geotiff-empty-sample-format.tif"
    ));
    let m = format_error(found);
    assert!(m.contains("SampleFormat (339) has no values"), "{m}");
    // The same fault written on purpose, big-endian, in BitsPerSample: header, one entry.
    let mut big = b"MM\0\x2a\0\0\0\x08\0\x01".to_vec();
    big.extend_from_slice(&[0x01, 0x02, 0, 3, 0, 0, 0, 0, 0, 0, 0, 0]);
    big.extend_from_slice(&[0; 4]);
    let m = format_error(&big);
    assert!(m.contains("BitsPerSample (258) has no values"), "{m}");
    // The campaign's second find: SampleFormat written as 107 ASCII bytes. Its BitsPerSample,
    // of the unknown type 19, comes first in the directory and is refused first.
    let ascii = include_bytes!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/geotiff-ascii-sample-format.tif"
    ));
    let m = format_error(ascii);
    assert!(m.contains("BitsPerSample (258) is of TIFF type 19"), "{m}");
    // A well-formed file still decodes: the walk refuses only what it names.
    let map = sampled(geometry(4, 3, 1.0), |x, y| x + y);
    assert!(decode(
        RasterFormat::GeoTiff,
        &encode_geotiff(&map).unwrap(),
        &[usize::MAX]
    )
    .is_ok());
}

#[test]
fn geotiff_tags_fix_the_geometry_and_their_faults_are_named() {
    // 3 × 2 cells of 2 m, the tie point at the north-west corner (10, 20).
    let values = [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0];
    let scale = [2.0, 2.0, 0.0];
    let tie = [0.0, 0.0, 0.0, 10.0, 20.0, 0.0];
    let area = geotiff_with((3, 2), &values, Some(&scale), Some(&tie), None, None, false);
    let m = decode(RasterFormat::GeoTiff, &area, &[usize::MAX]).unwrap();
    // PixelIsArea (the default): nodes at cell centres; row 0 is the southern row.
    let g = m.geometry();
    assert_eq!((g.origin_x, g.origin_y, g.resolution), (11.0, 17.0, 2.0));
    assert_eq!(m.heights(), &[4.0, 5.0, 6.0, 1.0, 2.0, 3.0]);
    assert_eq!(m.elevation(11.0, 19.0).unwrap(), 1.0);
    // PixelIsPoint: the tie point is the node itself.
    let keys = [1u16, 1, 0, 1, 1025, 0, 1, 2];
    let point = geotiff_with(
        (3, 2),
        &values,
        Some(&scale),
        Some(&tie),
        Some(&keys),
        None,
        false,
    );
    let g = *decode(RasterFormat::GeoTiff, &point, &[usize::MAX])
        .unwrap()
        .geometry();
    assert_eq!((g.origin_x, g.origin_y), (10.0, 18.0));
    let err = |bytes: Vec<u8>| {
        decode(RasterFormat::GeoTiff, &bytes, &[usize::MAX])
            .unwrap_err()
            .to_string()
    };
    let no_scale = geotiff_with((3, 2), &values, None, Some(&tie), None, None, false);
    assert!(err(no_scale).contains("ModelPixelScaleTag"));
    let no_tie = geotiff_with((3, 2), &values, Some(&scale), None, None, None, false);
    assert!(err(no_tie).contains("ModelTiepointTag"));
    let oblong = geotiff_with(
        (3, 2),
        &values,
        Some(&[2.0, 1.0, 0.0]),
        Some(&tie),
        None,
        None,
        false,
    );
    assert!(err(oblong).contains("square"));
    let rotated = geotiff_with((3, 2), &values, Some(&scale), Some(&tie), None, None, true);
    assert!(err(rotated).contains("ModelTransformationTag"));
    let gaps = [1.0f32, -9999.0, 3.0, 4.0, 5.0, 6.0];
    let with_gap = geotiff_with(
        (3, 2),
        &gaps,
        Some(&scale),
        Some(&tie),
        None,
        Some("-9999"),
        false,
    );
    let text = err(with_gap);
    assert!(
        text.contains("no-data") && text.contains("column 1, row 1"),
        "{text}"
    );
    let nan = [1.0f32, f32::NAN, 3.0, 4.0, 5.0, 6.0];
    let with_nan = geotiff_with((3, 2), &nan, Some(&scale), Some(&tie), None, None, false);
    assert!(matches!(
        decode(RasterFormat::GeoTiff, &with_nan, &[usize::MAX]).unwrap_err(),
        MapError::BadHeight { col: 1, row: 1, .. }
    ));
    assert!(err(b"II*\0 not really".to_vec()).contains("not a readable TIFF"));
}
