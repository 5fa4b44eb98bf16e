//! Streaming decoders of elevation rasters (docs/design.md §2.1): causalnav's raw layout and
//! NumPy `.npy`, and GeoTIFF (buffered whole: its directory may be anywhere in the file). Bytes arrive in pieces of any size. Heights are checked as they arrive, so a
//! NaN is reported at its node, and a body that runs past its size stops at the first extra
//! byte. Errors come in the order of the bytes, so however a body is split it fails the same
//! way (the `map_raster` fuzz target checks this). The only allocation is the map itself.
use super::{ElevationMap, MapError, MapGeometry};

/// `push` buffers a GeoTIFF whole, so the streamed header path never sees one.
fn geotiff_has_no_header() -> MapError {
    MapError::Format("GeoTIFF bodies are decoded whole, not by a streamed header".into())
}

/// The first 8 bytes of the raw layout.
pub const RAW_MAGIC: [u8; 8] = *b"CNELEV01";

/// Raw header: magic, `cols` and `rows` as u32, then `origin_x`, `origin_y` and `resolution`
/// as f64, all little-endian.
const RAW_HEADER: usize = 8 + 4 + 4 + 8 + 8 + 8;

/// Longest `.npy` header accepted (the format pads it to 64 bytes; NumPy writes ~128).
const NPY_MAX_HEADER: usize = 64 * 1024;

/// How the body of a map upload is laid out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RasterFormat {
    /// causalnav's raw layout: a 40-byte header with the geometry, then `cols · rows`
    /// little-endian f32 heights, row by row from `origin_y` upwards.
    Raw,
    /// NumPy `.npy` (format versions 1–3) of a C-order 2-D `<f4` or `<f8` array of shape
    /// `(rows, cols)`, row 0 at `origin_y`; `.npy` carries no georeference, so it is given
    /// here.
    Npy {
        /// x of element `[0, 0]`.
        origin_x: f64,
        /// y of element `[0, 0]`.
        origin_y: f64,
        /// Node spacing.
        resolution: f64,
    },
    /// GeoTIFF: one band, north up, georeferenced by its ModelPixelScale and ModelTiepoint
    /// tags (`terrain/geotiff.rs`). Decoded once the body is whole.
    GeoTiff,
}

/// Element type of the heights in the body.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Element {
    F32,
    F64,
}

impl Element {
    fn size(self) -> usize {
        match self {
            Self::F32 => 4,
            Self::F64 => 8,
        }
    }
}

/// A push decoder of one raster body (docs/design.md §2.1).
#[derive(Debug)]
pub struct RasterDecoder {
    format: RasterFormat,
    max_nodes: u64,
    /// Header bytes until the header is complete.
    pending: Vec<u8>,
    /// Set once the header has been read.
    body: Option<Body>,
}

#[derive(Debug)]
struct Body {
    geometry: MapGeometry,
    element: Element,
    heights: Vec<f32>,
    /// The bytes of an element split across two pushes.
    partial: Vec<u8>,
}

impl RasterDecoder {
    /// A decoder for `format` that refuses maps of more than `max_nodes` nodes before it
    /// allocates them.
    pub fn new(format: RasterFormat, max_nodes: u64) -> Self {
        Self {
            format,
            max_nodes: max_nodes.min(super::MAX_MAP_NODES),
            pending: Vec::new(),
            body: None,
        }
    }

    /// The map's geometry, once the header has arrived.
    pub fn geometry(&self) -> Option<&MapGeometry> {
        self.body.as_ref().map(|b| &b.geometry)
    }

    /// Feed the next bytes of the body.
    pub fn push(&mut self, mut bytes: &[u8]) -> Result<(), MapError> {
        if self.format == RasterFormat::GeoTiff {
            // A map's nodes are never fewer than its file's bytes / 8 plus a directory, so a
            // body far past that is refused while it arrives.
            let cap = self.max_nodes.saturating_mul(8).saturating_add(1 << 20);
            if (self.pending.len() + bytes.len()) as u64 > cap {
                return Err(MapError::TooLarge {
                    nodes: (self.pending.len() + bytes.len()) as u64 / 8,
                    max: self.max_nodes,
                });
            }
            self.pending.extend_from_slice(bytes);
            return Ok(());
        }
        while self.body.is_none() {
            let target = self.header_target()?;
            let take = target.saturating_sub(self.pending.len()).min(bytes.len());
            self.pending.extend_from_slice(&bytes[..take]);
            bytes = &bytes[take..];
            // What has arrived of the preamble is checked after every piece, byte for byte as
            // it would be whole, so that a split body fails exactly as the whole one does.
            self.header_target()?;
            if self.pending.len() < target {
                return Ok(());
            }
            if let Some(body) = self.try_header()? {
                self.pending = Vec::new();
                self.body = Some(body);
            }
        }
        match self.body.as_mut() {
            Some(body) => body.push(bytes),
            None => Ok(()),
        }
    }

    /// The map, once every byte has been pushed.
    pub fn finish(self) -> Result<ElevationMap, MapError> {
        if self.format == RasterFormat::GeoTiff {
            return super::geotiff::decode(&self.pending, self.max_nodes);
        }
        let Some(body) = self.body else {
            return Err(MapError::Format(format!(
                "the body ended inside the header, after {} bytes",
                self.pending.len()
            )));
        };
        let expected = body.geometry.nodes() as u64;
        let got = body.heights.len() as u64;
        // A few bytes after the last height, less than one element, still run past it.
        if got == expected && !body.partial.is_empty() {
            return Err(body.too_long());
        }
        if got != expected {
            return Err(MapError::WrongSize {
                expected,
                got,
                cols: body.geometry.cols,
                rows: body.geometry.rows,
            });
        }
        // Every height was checked as it arrived, and the geometry with the header.
        Ok(ElevationMap {
            geometry: body.geometry,
            heights: body.heights,
        })
    }

    /// How long the header is, as far as the bytes so far tell (a `.npy` preamble's length
    /// field says where its header ends), once the magic and version that have arrived are
    /// checked.
    fn header_target(&self) -> Result<usize, MapError> {
        match self.format {
            RasterFormat::Raw => {
                let n = self.pending.len().min(RAW_MAGIC.len());
                if self.pending[..n] != RAW_MAGIC[..n] {
                    return Err(bad_raw_magic());
                }
                Ok(RAW_HEADER)
            }
            // Magic and version first, then the length field (2 bytes in version 1, 4 after),
            // then the header it announces: never a byte past what is known to be header.
            RasterFormat::Npy { .. } => match npy_header_total(&self.pending)? {
                Some(total) => Ok(total),
                None => Ok(match self.pending.get(6) {
                    None => 8,
                    Some(1) => 10,
                    Some(_) => 12,
                }),
            },
            RasterFormat::GeoTiff => Err(geotiff_has_no_header()),
        }
    }

    fn try_header(&self) -> Result<Option<Body>, MapError> {
        let h = &self.pending;
        let (geometry, element) = match self.format {
            RasterFormat::Raw => {
                // The magic was checked with every piece (`header_target`).
                if h.len() < RAW_HEADER {
                    return Ok(None);
                }
                let u32_at = |o: usize| u32::from_le_bytes([h[o], h[o + 1], h[o + 2], h[o + 3]]);
                let f64_at = |o: usize| {
                    let mut b = [0u8; 8];
                    b.copy_from_slice(&h[o..o + 8]);
                    f64::from_le_bytes(b)
                };
                let geometry = MapGeometry {
                    cols: u32_at(8),
                    rows: u32_at(12),
                    origin_x: f64_at(16),
                    origin_y: f64_at(24),
                    resolution: f64_at(32),
                };
                (geometry, Element::F32)
            }
            RasterFormat::Npy {
                origin_x,
                origin_y,
                resolution,
            } => {
                let Some(total) = npy_header_total(h)? else {
                    return Ok(None);
                };
                if h.len() < total {
                    return Ok(None);
                }
                let start = if h[6] == 1 { 10 } else { 12 };
                let text = std::str::from_utf8(&h[start..total]).map_err(|_| {
                    MapError::Format("the .npy header is not ASCII or UTF-8 text".into())
                })?;
                let (rows, cols, element) = parse_npy_dict(text)?;
                (
                    MapGeometry {
                        origin_x,
                        origin_y,
                        resolution,
                        cols,
                        rows,
                    },
                    element,
                )
            }
            RasterFormat::GeoTiff => return Err(geotiff_has_no_header()),
        };
        geometry.validate()?;
        let nodes = geometry.nodes() as u64;
        if nodes > self.max_nodes {
            return Err(MapError::TooLarge {
                nodes,
                max: self.max_nodes,
            });
        }
        Ok(Some(Body {
            geometry,
            element,
            heights: Vec::with_capacity(nodes as usize),
            partial: Vec::new(),
        }))
    }
}

fn bad_raw_magic() -> MapError {
    MapError::Format(format!(
        "the raw layout starts with the 8 bytes {:?}",
        String::from_utf8_lossy(&RAW_MAGIC)
    ))
}

impl Body {
    fn push(&mut self, mut bytes: &[u8]) -> Result<(), MapError> {
        let size = self.element.size();
        if !self.partial.is_empty() {
            let take = (size - self.partial.len()).min(bytes.len());
            self.partial.extend_from_slice(&bytes[..take]);
            bytes = &bytes[take..];
            if self.partial.len() < size {
                return Ok(());
            }
            let whole = std::mem::take(&mut self.partial);
            self.take_elements(&whole)?;
        }
        let whole = bytes.len() / size * size;
        self.take_elements(&bytes[..whole])?;
        self.partial.extend_from_slice(&bytes[whole..]);
        Ok(())
    }

    /// Errors come in the order of the bytes, so that however the body is split the same
    /// error is reported: a bad height before the end of the heights, then a body that runs on.
    fn take_elements(&mut self, bytes: &[u8]) -> Result<(), MapError> {
        let size = self.element.size();
        let start = self.heights.len();
        let room = self.geometry.nodes() - start;
        let n = bytes.len() / size;
        let fits = &bytes[..n.min(room) * size];
        match self.element {
            Element::F32 => self.heights.extend(
                fits.chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            ),
            Element::F64 => self.heights.extend(fits.chunks_exact(8).map(|b| {
                let mut a = [0u8; 8];
                a.copy_from_slice(b);
                f64::from_le_bytes(a) as f32
            })),
        }
        if let Some(k) = self.heights[start..]
            .iter()
            .position(|h| !(h.abs() <= super::MAX_HEIGHT))
        {
            let n = start + k;
            return Err(MapError::BadHeight {
                col: (n % self.geometry.cols as usize) as u32,
                row: (n / self.geometry.cols as usize) as u32,
                value: self.heights[n],
            });
        }
        if n > room {
            return Err(self.too_long());
        }
        Ok(())
    }

    fn too_long(&self) -> MapError {
        MapError::TooLong {
            expected: self.geometry.nodes() as u64,
            cols: self.geometry.cols,
            rows: self.geometry.rows,
        }
    }
}

/// The `.npy` preamble's total length (magic, version, length field and header), once enough
/// of it has arrived to know.
fn npy_header_total(h: &[u8]) -> Result<Option<usize>, MapError> {
    const MAGIC: &[u8] = b"\x93NUMPY";
    let n = h.len().min(6);
    if h[..n] != MAGIC[..n] {
        return Err(MapError::Format(
            "not a .npy file: it must start with \\x93NUMPY".into(),
        ));
    }
    if h.len() < 8 {
        return Ok(None);
    }
    let total = match h[6] {
        1 if h.len() >= 10 => 10 + usize::from(u16::from_le_bytes([h[8], h[9]])),
        2 | 3 if h.len() >= 12 => 12 + u32::from_le_bytes([h[8], h[9], h[10], h[11]]) as usize,
        1..=3 => return Ok(None),
        v => {
            return Err(MapError::Format(format!(
                ".npy format version {v}.{} is not supported (1 to 3 are)",
                h[7]
            )))
        }
    };
    if total > NPY_MAX_HEADER {
        return Err(MapError::Format(format!(
            "the .npy header is {total} bytes, more than the {NPY_MAX_HEADER} accepted"
        )));
    }
    Ok(Some(total))
}

/// `(rows, cols, element)` from a `.npy` header dictionary such as
/// `{'descr': '<f4', 'fortran_order': False, 'shape': (512, 256), }`.
fn parse_npy_dict(text: &str) -> Result<(u32, u32, Element), MapError> {
    let value_of = |key: &str| -> Result<&str, MapError> {
        let k = format!("'{key}'");
        let at = text
            .find(&k)
            .ok_or_else(|| MapError::Format(format!("the .npy header has no `{key}`")))?;
        let rest = text[at + k.len()..].trim_start();
        rest.strip_prefix(':')
            .map(str::trim_start)
            .ok_or_else(|| MapError::Format(format!("the .npy header's `{key}` has no value")))
    };
    let descr = value_of("descr")?;
    let element = if descr.starts_with("'<f4'") {
        Element::F32
    } else if descr.starts_with("'<f8'") {
        Element::F64
    } else {
        let shown: String = descr.chars().take(8).collect();
        return Err(MapError::Format(format!(
            "the .npy array's dtype is {shown}…; little-endian float32 ('<f4') or float64 ('<f8') is accepted"
        )));
    };
    if value_of("fortran_order")?.starts_with("True") {
        return Err(MapError::Format(
            "the .npy array is in Fortran order; save it C-ordered (np.ascontiguousarray)".into(),
        ));
    }
    let shape = value_of("shape")?;
    let inner = shape
        .strip_prefix('(')
        .and_then(|s| s.split_once(')'))
        .map(|(s, _)| s)
        .ok_or_else(|| MapError::Format("the .npy header's `shape` is not a tuple".into()))?;
    let dims: Vec<&str> = inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .collect();
    if dims.len() != 2 {
        return Err(MapError::Format(format!(
            "the .npy array has {} dimensions; a map is a 2-D array of shape (rows, cols)",
            dims.len()
        )));
    }
    let dim = |s: &str| -> Result<u32, MapError> {
        s.parse::<u32>()
            .map_err(|_| MapError::Format(format!("the .npy shape entry `{s}` is not a count")))
    };
    Ok((dim(dims[0])?, dim(dims[1])?, element))
}

/// The raw layout of `map` (docs/design.md §2.1), as `GET` returns it.
pub fn encode_raw(map: &ElevationMap) -> Vec<u8> {
    let g = map.geometry();
    let mut out = Vec::with_capacity(RAW_HEADER + 4 * map.heights().len());
    out.extend_from_slice(&RAW_MAGIC);
    out.extend_from_slice(&g.cols.to_le_bytes());
    out.extend_from_slice(&g.rows.to_le_bytes());
    out.extend_from_slice(&g.origin_x.to_le_bytes());
    out.extend_from_slice(&g.origin_y.to_le_bytes());
    out.extend_from_slice(&g.resolution.to_le_bytes());
    for h in map.heights() {
        out.extend_from_slice(&h.to_le_bytes());
    }
    out
}
