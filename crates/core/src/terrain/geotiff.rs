//! GeoTIFF elevation rasters (docs/design.md §2.1), read with the `tiff` crate: one band of any
//! integer or float sample type, north up, with its georeference in the GeoTIFF tags.
//!
//! A TIFF's directory may sit anywhere in the file, so the body is decoded once it is whole.
//! The cell size comes from `ModelPixelScaleTag` and the position from the first
//! `ModelTiepointTag`. `RasterTypeGeoKey` (1025) says whether a value is the cell's area
//! (`PixelIsArea`, the default, so the node is the cell's centre) or a point at the tie point
//! (`PixelIsPoint`). Rotated rasters (`ModelTransformationTag`) and GDAL no-data cells are
//! refused by name: a causalnav map is axis-aligned and complete.
use super::{ElevationMap, MapError, MapGeometry};
use std::io::Cursor;
use tiff::decoder::{Decoder, DecodingResult, Limits};
use tiff::tags::Tag;
use tiff::ColorType;

/// GeoKey of the raster type: 1 = PixelIsArea, 2 = PixelIsPoint.
const RASTER_TYPE_GEO_KEY: u16 = 1025;
const PIXEL_IS_POINT: u16 = 2;

fn format(detail: impl std::fmt::Display) -> MapError {
    MapError::Format(format!("GeoTIFF: {detail}"))
}

/// Tags whose first value `tiff` 0.10 reads without checking that there is one.
const SAMPLE_TAGS: [(u16, &str); 2] = [(258, "BitsPerSample"), (339, "SampleFormat")];

/// TIFF field types BYTE, SHORT, LONG and LONG8.
const UNSIGNED_TYPES: [u64; 4] = [1, 3, 4, 16];

/// Refuse a first directory holding a sample tag with no values. `tiff` 0.10.3 indexes the
/// first `SampleFormat` value unchecked and panics on an empty one (the map_raster fuzz target
/// found it); a request must get a 400, so the directory is walked here first. A header this
/// walk cannot follow is left for the decoder to name.
fn refuse_empty_sample_tags(bytes: &[u8]) -> Result<(), MapError> {
    let little = match bytes.get(..2) {
        Some(b"II") => true,
        Some(b"MM") => false,
        _ => return Ok(()),
    };
    let int = |at: usize, len: usize| -> Option<u64> {
        let b = bytes.get(at..at.checked_add(len)?)?;
        let fold = |acc: u64, &x: &u8| (acc << 8) | u64::from(x);
        Some(if little {
            b.iter().rev().fold(0, fold)
        } else {
            b.iter().fold(0, fold)
        })
    };
    // Classic TIFF: 4-byte offsets and 12-byte entries; BigTIFF: 8-byte and 20-byte.
    let (ifd, count_len, entry_len, entry_count_len) = match int(2, 2) {
        Some(42) => (int(4, 4), 4, 12, 2),
        Some(43) => (int(8, 8), 8, 20, 8),
        _ => return Ok(()),
    };
    let Some(ifd) = ifd.and_then(|o| usize::try_from(o).ok()) else {
        return Ok(());
    };
    let Some(entries) = int(ifd, entry_count_len) else {
        return Ok(());
    };
    for i in 0..entries.min(4096) as usize {
        let at = ifd + entry_count_len + i * entry_len;
        let (Some(tag), Some(kind), Some(count)) =
            (int(at, 2), int(at + 2, 2), int(at + 4, count_len))
        else {
            return Ok(());
        };
        if let Some((_, name)) = SAMPLE_TAGS.iter().find(|(t, _)| u64::from(*t) == tag) {
            if count == 0 {
                return Err(format(format_args!(
                    "{name} ({tag}) has no values; it needs one per band"
                )));
            }
            // Values of another type (ASCII, say) read as an empty list, which panics the same.
            if !UNSIGNED_TYPES.contains(&kind) {
                return Err(format(format_args!(
                    "{name} ({tag}) is of TIFF type {kind}; it must be an unsigned integer \
                     (BYTE, SHORT, LONG or LONG8)"
                )));
            }
        }
    }
    Ok(())
}

/// Decode a whole GeoTIFF body into a map of at most `max_nodes` nodes, refusing a larger one
/// before its heights are read.
pub(super) fn decode(bytes: &[u8], max_nodes: u64) -> Result<ElevationMap, MapError> {
    refuse_empty_sample_tags(bytes)?;
    let mut limits = Limits::default();
    // The decoded samples may be 8 bytes each; the directory's own values stay small.
    limits.decoding_buffer_size =
        usize::try_from(max_nodes.saturating_mul(8)).unwrap_or(usize::MAX);
    let mut d = Decoder::new(Cursor::new(bytes))
        .map_err(|e| format(format_args!("not a readable TIFF: {e}")))?
        .with_limits(limits);
    let (cols, rows) = d.dimensions().map_err(format)?;
    let nodes = u64::from(cols) * u64::from(rows);
    if nodes > max_nodes {
        return Err(MapError::TooLarge {
            nodes,
            max: max_nodes,
        });
    }
    match d.colortype().map_err(format)? {
        ColorType::Gray(_) => {}
        other => {
            return Err(format(format_args!(
                "the raster is {other:?}; an elevation map has one band"
            )))
        }
    }
    if d.find_tag(Tag::ModelTransformationTag)
        .map_err(format)?
        .is_some()
    {
        return Err(format(
            "ModelTransformationTag (a rotated or sheared raster) is not supported; \
             warp it north up first",
        ));
    }
    let scale = d
        .find_tag(Tag::ModelPixelScaleTag)
        .map_err(format)?
        .ok_or_else(|| format("no ModelPixelScaleTag (33550): the raster has no cell size"))?
        .into_f64_vec()
        .map_err(format)?;
    let tie = d
        .find_tag(Tag::ModelTiepointTag)
        .map_err(format)?
        .ok_or_else(|| format("no ModelTiepointTag (33922): the raster has no position"))?
        .into_f64_vec()
        .map_err(format)?;
    if scale.len() < 2 || tie.len() < 6 {
        return Err(format(format_args!(
            "ModelPixelScaleTag has {} values and ModelTiepointTag {}; expected 3 and 6",
            scale.len(),
            tie.len()
        )));
    }
    let (sx, sy) = (scale[0], scale[1]);
    if !(sx > 0.0 && sy > 0.0 && sx.is_finite() && sy.is_finite()) || (sx - sy).abs() > 1e-9 * sx {
        return Err(MapError::Geometry(format!(
            "GeoTIFF cells are {sx} × {sy}; a map's cells are square and of positive size"
        )));
    }
    let point = match d.find_tag(Tag::GeoKeyDirectoryTag).map_err(format)? {
        Some(v) => {
            let keys = v.into_u16_vec().map_err(format)?;
            // Header (4 values), then (key, location, count, value) per key.
            keys.get(4..)
                .unwrap_or(&[])
                .chunks_exact(4)
                .any(|k| k[0] == RASTER_TYPE_GEO_KEY && k[1] == 0 && k[3] == PIXEL_IS_POINT)
        }
        None => false,
    };
    let nodata = match d.find_tag(Tag::GdalNodata).map_err(format)? {
        Some(v) => {
            let text = v.into_string().map_err(format)?;
            let text = text.trim_matches(|c: char| c == '\0' || c.is_whitespace());
            Some(
                text.parse::<f64>()
                    .map_err(|_| format(format_args!("GDAL_NODATA `{text}` is not a number")))?,
            )
        }
        None => None,
    };
    let values: Vec<f64> = match d.read_image().map_err(format)? {
        DecodingResult::U8(v) => v.into_iter().map(f64::from).collect(),
        DecodingResult::U16(v) => v.into_iter().map(f64::from).collect(),
        DecodingResult::U32(v) => v.into_iter().map(f64::from).collect(),
        DecodingResult::U64(v) => v.into_iter().map(|x| x as f64).collect(),
        DecodingResult::I8(v) => v.into_iter().map(f64::from).collect(),
        DecodingResult::I16(v) => v.into_iter().map(f64::from).collect(),
        DecodingResult::I32(v) => v.into_iter().map(f64::from).collect(),
        DecodingResult::I64(v) => v.into_iter().map(|x| x as f64).collect(),
        DecodingResult::F16(v) => v.into_iter().map(|x| f64::from(x.to_f32())).collect(),
        DecodingResult::F32(v) => v.into_iter().map(f64::from).collect(),
        DecodingResult::F64(v) => v,
    };
    let (w, h) = (cols as usize, rows as usize);
    if values.len() != w * h {
        return Err(MapError::WrongSize {
            expected: nodes,
            got: values.len() as u64,
            cols,
            rows,
        });
    }
    // TIFF row 0 is the north edge; a map's row 0 is its lowest y.
    let mut heights = Vec::with_capacity(w * h);
    for j in 0..h {
        let r = h - 1 - j;
        for (i, &v) in values[r * w..(r + 1) * w].iter().enumerate() {
            if nodata == Some(v) {
                return Err(format(format_args!(
                    "the cell at column {i}, row {j} holds the no-data value {v}; \
                     fill the raster's gaps before uploading"
                )));
            }
            heights.push(v as f32);
        }
    }
    // The tie point maps raster (i, j) to model (x, y); a node is the cell's centre unless the
    // raster says its values are points.
    let centre = if point { 0.0 } else { 0.5 };
    let (ti, tj, tx, ty) = (tie[0], tie[1], tie[3], tie[4]);
    let geometry = MapGeometry {
        origin_x: tx + (centre - ti) * sx,
        origin_y: ty - ((h - 1) as f64 + centre - tj) * sy,
        resolution: sx,
        cols,
        rows,
    };
    ElevationMap::new(geometry, heights)
}

/// `map` as a single-band f32 GeoTIFF, north up, `PixelIsArea` (docs/design.md §2.1): what a
/// mapping stack exports, for tests, seeds and examples.
pub fn encode_geotiff(map: &ElevationMap) -> Result<Vec<u8>, MapError> {
    let g = map.geometry();
    let (w, h) = (g.cols as usize, g.rows as usize);
    let mut north_up = Vec::with_capacity(w * h);
    for r in 0..h {
        north_up.extend_from_slice(&map.heights()[(h - 1 - r) * w..(h - r) * w]);
    }
    let top = g.origin_y + (h - 1) as f64 * g.resolution;
    let half = 0.5 * g.resolution;
    let mut out = Cursor::new(Vec::new());
    let mut enc = tiff::encoder::TiffEncoder::new(&mut out).map_err(format)?;
    let mut image = enc
        .new_image::<tiff::encoder::colortype::Gray32Float>(g.cols, g.rows)
        .map_err(format)?;
    let e = image.encoder();
    e.write_tag(
        Tag::ModelPixelScaleTag,
        &[g.resolution, g.resolution, 0.0][..],
    )
    .map_err(format)?;
    e.write_tag(
        Tag::ModelTiepointTag,
        &[0.0, 0.0, 0.0, g.origin_x - half, top + half, 0.0][..],
    )
    .map_err(format)?;
    // Version 1.1.0, one key: RasterTypeGeoKey = PixelIsArea.
    e.write_tag(
        Tag::GeoKeyDirectoryTag,
        &[1u16, 1, 0, 1, RASTER_TYPE_GEO_KEY, 0, 1, 1][..],
    )
    .map_err(format)?;
    image.write_data(&north_up).map_err(format)?;
    Ok(out.into_inner())
}
