//! 3DGS PLY files as written by graphdeco-inria 3DGS and gsplat (PROTOCOL.md §1).
//!
//! The header is parsed by `ply-rs-bw`. The body is read here, driven by that header: the
//! crate's `PropertyAccess` path builds one element value per vertex through name-keyed
//! setters and reports a short body as a bare I/O error, whereas a 1M-vertex scene needs a
//! tight loop over fixed offsets and the error must say how many vertices were expected.

use super::FormatError;
use crate::gaussians::{GaussianCloud, num_rest_coefficients};
use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{DefaultElement, ElementDef, Encoding, Header, PropertyType, ScalarType};

/// The highest SH degree a file may declare through its `f_rest_*` count.
pub const MAX_SH_DEGREE: u32 = 8;

/// Columns of one vertex as the reader collects them: x y z, f_dc 0..2, opacity,
/// scale 0..2, rot 0..3, then the f_rest coefficients.
const REQUIRED: [&str; 14] = [
    "x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
    "rot_0", "rot_1", "rot_2", "rot_3",
];

/// How a PLY body is encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyFormat {
    /// Whitespace-separated numbers.
    Ascii,
    /// Binary, little endian (what 3DGS writes).
    BinaryLittleEndian,
    /// Binary, big endian.
    BinaryBigEndian,
}

impl std::fmt::Display for PlyFormat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            PlyFormat::Ascii => "ascii",
            PlyFormat::BinaryLittleEndian => "binary_little_endian",
            PlyFormat::BinaryBigEndian => "binary_big_endian",
        })
    }
}

/// One property of the vertex element as declared in the header.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlyProperty {
    /// The property name, e.g. `f_dc_0`.
    pub name: String,
    /// The declared type as PLY spells it, e.g. `float` or `list uchar int`.
    pub type_name: String,
}

/// A header-only summary of a PLY file (what `inspect` prints).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlyInfo {
    /// The body encoding.
    pub format: PlyFormat,
    /// Number of vertices (Gaussians) the header declares.
    pub num_vertices: usize,
    /// Every element in file order with its declared count.
    pub elements: Vec<(String, usize)>,
    /// Properties of the vertex element in file order.
    pub vertex_properties: Vec<PlyProperty>,
    /// SH degree inferred from the `f_rest_*` count; `None` when that count has no degree.
    pub sh_degree: Option<u32>,
    /// True for PlayCanvas/SuperSplat compressed PLY (a `chunk` element, packed vertices).
    pub is_playcanvas_compressed: bool,
    /// Byte offset of the body (just after `end_header`).
    pub body_offset: usize,
}

/// Reads the header of a PLY file into a [`PlyInfo`], without reading the body.
pub fn read_ply_info(bytes: &[u8], file: &str) -> Result<PlyInfo, FormatError> {
    let (header, body_offset) = parse_header(bytes, file)?;
    let vertex = vertex_element(&header, file)?;
    let rest_count = rest_indices(vertex, file).map(|indices| indices.len()).ok();
    Ok(PlyInfo {
        format: format_of(header.encoding),
        num_vertices: vertex.count,
        elements: header
            .elements
            .values()
            .map(|e| (e.name.clone(), e.count))
            .collect(),
        vertex_properties: vertex
            .properties
            .values()
            .map(|p| PlyProperty {
                name: p.name.clone(),
                type_name: type_name(&p.data_type),
            })
            .collect(),
        sh_degree: rest_count.and_then(sh_degree_of),
        is_playcanvas_compressed: is_playcanvas(&header),
        body_offset,
    })
}

/// Reads a 3DGS scene from PLY bytes (binary either endianness, or ASCII).
///
/// Required float properties: `x y z f_dc_0..2 opacity scale_0..2 rot_0..3`; `f_rest_0..K-1`
/// is optional and fixes the SH degree (K = 3((d+1)² − 1)). Every other property, of any
/// type, is skipped; elements after `vertex` (faces, …) are ignored; elements before it are
/// skipped by size.
pub fn read_gaussian_ply(bytes: &[u8], file: &str) -> Result<GaussianCloud, FormatError> {
    let (header, body_offset) = parse_header(bytes, file)?;
    if is_playcanvas(&header) {
        return Err(FormatError::new(
            file,
            "this is a playcanvas compressed ply (a chunk element and packed uint vertex properties), \
             which is not supported: decompress it first, e.g. with playcanvas splat-transform",
        ));
    }
    let vertex = vertex_element(&header, file)?;
    let columns = vertex_columns(vertex, file)?;
    let num_rest = columns
        .iter()
        .flatten()
        .filter(|&&c| c >= REQUIRED.len())
        .count();
    let sh_degree =
        sh_degree_of(num_rest).ok_or_else(|| FormatError::new(file, "internal: bad sh count"))?;
    let body = bytes.get(body_offset..).unwrap_or_default();
    let mut cloud = CloudBuilder::new(sh_degree, num_rest);
    let slots: Vec<PropertyType> = vertex
        .properties
        .values()
        .map(|p| p.data_type.clone())
        .collect();
    match header.encoding {
        Encoding::Ascii => read_ascii(body, &header, vertex, &slots, &columns, &mut cloud),
        Encoding::BinaryLittleEndian => {
            read_binary(body, &header, vertex, &slots, &columns, false, &mut cloud)
        }
        Encoding::BinaryBigEndian => {
            read_binary(body, &header, vertex, &slots, &columns, true, &mut cloud)
        }
    }
    .map_err(|problem| FormatError::new(file, problem))?;
    Ok(cloud.cloud)
}

/// Writes a scene as binary little-endian PLY in the graphdeco layout
/// (`x y z nx ny nz f_dc_0..2 f_rest_* opacity scale_0..2 rot_0..3`, normals zero).
pub fn write_gaussian_ply(cloud: &GaussianCloud) -> Vec<u8> {
    let num_rest = cloud.num_rest_coefficients();
    let mut header = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {}\n",
        cloud.len()
    );
    let mut names: Vec<String> = [
        "x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2",
    ]
    .map(String::from)
    .to_vec();
    names.extend((0..num_rest).map(|i| format!("f_rest_{i}")));
    names.extend(REQUIRED[6..].iter().map(|s| s.to_string()));
    for name in &names {
        header.push_str(&format!("property float {name}\n"));
    }
    header.push_str("end_header\n");
    let mut out = header.into_bytes();
    out.reserve(cloud.len() * names.len() * 4);
    let vertices = cloud
        .positions
        .iter()
        .zip(&cloud.f_dc)
        .zip(&cloud.opacity_raw)
        .zip(&cloud.scale_raw)
        .zip(&cloud.rotation_raw);
    for (i, ((((position, f_dc), opacity), scale), rotation)) in vertices.enumerate() {
        let rest = cloud
            .f_rest
            .get(i * num_rest..(i + 1) * num_rest)
            .unwrap_or_default();
        let values = position
            .iter()
            .chain(&[0.0; 3])
            .chain(f_dc)
            .chain(rest)
            .chain(std::iter::once(opacity))
            .chain(scale)
            .chain(rotation);
        for value in values {
            out.extend_from_slice(&value.to_le_bytes());
        }
    }
    out
}

fn parse_header(bytes: &[u8], file: &str) -> Result<(Header, usize), FormatError> {
    if !bytes.starts_with(b"ply") {
        let start = String::from_utf8_lossy(bytes.get(..8).unwrap_or(bytes)).into_owned();
        return Err(FormatError::new(
            file,
            format!("expected a ply file starting with 'ply', got {start:?}"),
        ));
    }
    let mut reader = Reader::new(std::io::Cursor::new(bytes));
    let header = Parser::<DefaultElement>::new()
        .read_header(&mut reader)
        .map_err(|error| {
            let text = error.to_string().replace(['\n', '\t'], " ");
            FormatError::new(
                file,
                format!("invalid ply header: {}", lowercase_first(&text)),
            )
        })?;
    let body_offset = usize::try_from(reader.get_ref().position()).unwrap_or(bytes.len());
    // The header map keeps one entry per name, so a repeated name would silently shift the
    // body layout: count the declarations in the header text instead.
    let text = String::from_utf8_lossy(bytes.get(..body_offset).unwrap_or(bytes));
    let declared = |keyword: &str| {
        text.lines()
            .filter(|l| l.split_whitespace().next() == Some(keyword))
            .count()
    };
    let num_properties: usize = header.elements.values().map(|e| e.properties.len()).sum();
    if declared("element") != header.elements.len() || declared("property") != num_properties {
        return Err(FormatError::new(
            file,
            "expected unique element and property names in the ply header, got repeats",
        ));
    }
    Ok((header, body_offset))
}

fn lowercase_first(text: &str) -> String {
    let mut chars = text.chars();
    chars
        .next()
        .map(|c| c.to_lowercase().chain(chars).collect())
        .unwrap_or_default()
}

fn format_of(encoding: Encoding) -> PlyFormat {
    match encoding {
        Encoding::Ascii => PlyFormat::Ascii,
        Encoding::BinaryLittleEndian => PlyFormat::BinaryLittleEndian,
        Encoding::BinaryBigEndian => PlyFormat::BinaryBigEndian,
    }
}

fn is_playcanvas(header: &Header) -> bool {
    header.elements.contains_key("chunk")
        || header
            .elements
            .get("vertex")
            .is_some_and(|v| v.properties.contains_key("packed_position"))
}

fn vertex_element<'h>(header: &'h Header, file: &str) -> Result<&'h ElementDef, FormatError> {
    header.elements.get("vertex").ok_or_else(|| {
        let names: Vec<&str> = header.elements.keys().map(String::as_str).collect();
        FormatError::new(
            file,
            format!(
                "expected an element 'vertex', got elements [{}]",
                names.join(", ")
            ),
        )
    })
}

fn scalar_name(scalar: &ScalarType) -> &'static str {
    match scalar {
        ScalarType::Char => "char",
        ScalarType::UChar => "uchar",
        ScalarType::Short => "short",
        ScalarType::UShort => "ushort",
        ScalarType::Int => "int",
        ScalarType::UInt => "uint",
        ScalarType::Float => "float",
        ScalarType::Double => "double",
    }
}

fn scalar_size(scalar: &ScalarType) -> usize {
    match scalar {
        ScalarType::Char | ScalarType::UChar => 1,
        ScalarType::Short | ScalarType::UShort => 2,
        ScalarType::Int | ScalarType::UInt | ScalarType::Float => 4,
        ScalarType::Double => 8,
    }
}

fn type_name(data_type: &PropertyType) -> String {
    match data_type {
        PropertyType::Scalar(s) => scalar_name(s).to_string(),
        PropertyType::List(count, item) => {
            format!("list {} {}", scalar_name(count), scalar_name(item))
        }
    }
}

/// The SH degree d with 3((d+1)² − 1) = `num_rest`, if any.
fn sh_degree_of(num_rest: usize) -> Option<u32> {
    (0..=MAX_SH_DEGREE).find(|&d| num_rest_coefficients(d) == num_rest)
}

/// The indices n of the `f_rest_n` properties, checked to be exactly 0..K with K of SH form.
fn rest_indices(vertex: &ElementDef, file: &str) -> Result<Vec<usize>, FormatError> {
    let mut indices: Vec<usize> = Vec::new();
    for name in vertex.properties.keys() {
        if let Some(suffix) = name.strip_prefix("f_rest_") {
            let index = suffix.parse::<usize>().map_err(|_| {
                FormatError::new(
                    file,
                    format!("expected f_rest_<number>, got property '{name}'"),
                )
            })?;
            indices.push(index);
        }
    }
    let mut sorted = indices.clone();
    sorted.sort_unstable();
    if let Some(gap) = sorted.iter().enumerate().find(|(i, n)| *i != **n) {
        return Err(FormatError::new(
            file,
            format!(
                "expected f_rest_0..f_rest_{}, f_rest_{} is missing",
                sorted.len() - 1,
                gap.0
            ),
        ));
    }
    if sh_degree_of(indices.len()).is_none() {
        return Err(FormatError::new(
            file,
            format!(
                "expected 3((d+1)²-1) f_rest properties (0, 9, 24, 45, … for sh degree d ≤ {MAX_SH_DEGREE}), got {}",
                indices.len()
            ),
        ));
    }
    Ok(indices)
}

/// For each vertex property, the column it fills (see [`REQUIRED`]), or `None` if skipped.
fn vertex_columns(vertex: &ElementDef, file: &str) -> Result<Vec<Option<usize>>, FormatError> {
    rest_indices(vertex, file)?;
    for name in REQUIRED {
        if !vertex.properties.contains_key(name) {
            return Err(FormatError::new(
                file,
                format!("expected vertex property '{name}', it is missing"),
            ));
        }
    }
    let mut columns = Vec::with_capacity(vertex.properties.len());
    for property in vertex.properties.values() {
        let name = property.name.as_str();
        let column = match REQUIRED.iter().position(|&r| r == name) {
            Some(column) => Some(column),
            None => name
                .strip_prefix("f_rest_")
                .and_then(|n| n.parse::<usize>().ok())
                .map(|n| REQUIRED.len() + n),
        };
        if column.is_some() && property.data_type != PropertyType::Scalar(ScalarType::Float) {
            return Err(FormatError::new(
                file,
                format!(
                    "property '{name}': expected float, got {}",
                    type_name(&property.data_type)
                ),
            ));
        }
        columns.push(column);
    }
    Ok(columns)
}

/// Accumulates vertices, one row of columns at a time.
struct CloudBuilder {
    cloud: GaussianCloud,
    row: Vec<f32>,
}

impl CloudBuilder {
    fn new(sh_degree: u32, num_rest: usize) -> Self {
        Self {
            cloud: GaussianCloud {
                sh_degree,
                ..GaussianCloud::default()
            },
            row: vec![0.0; REQUIRED.len() + num_rest],
        }
    }

    fn reserve(&mut self, n: usize) {
        let c = &mut self.cloud;
        c.positions.reserve(n);
        c.f_dc.reserve(n);
        c.opacity_raw.reserve(n);
        c.scale_raw.reserve(n);
        c.rotation_raw.reserve(n);
        c.f_rest.reserve(n * (self.row.len() - REQUIRED.len()));
    }

    fn push_row(&mut self) {
        let r = &self.row;
        let c = &mut self.cloud;
        if let ([x, y, z, d0, d1, d2, o, s0, s1, s2, q0, q1, q2, q3], rest) =
            r.split_at(REQUIRED.len())
        {
            c.positions.push([*x, *y, *z]);
            c.f_dc.push([*d0, *d1, *d2]);
            c.opacity_raw.push(*o);
            c.scale_raw.push([*s0, *s1, *s2]);
            c.rotation_raw.push([*q0, *q1, *q2, *q3]);
            c.f_rest.extend_from_slice(rest);
        }
    }
}

fn read_array<const N: usize>(bytes: &[u8], at: usize) -> Option<[u8; N]> {
    bytes.get(at..at.checked_add(N)?)?.try_into().ok()
}

fn read_f32(bytes: &[u8], at: usize, big_endian: bool) -> Option<f32> {
    let raw = read_array::<4>(bytes, at)?;
    Some(if big_endian {
        f32::from_be_bytes(raw)
    } else {
        f32::from_le_bytes(raw)
    })
}

/// Reads an integer list count of type `scalar` at `at`.
fn read_count(bytes: &[u8], at: usize, scalar: &ScalarType, big_endian: bool) -> Option<i64> {
    macro_rules! int {
        ($t:ty, $n:literal) => {{
            let raw = read_array::<$n>(bytes, at)?;
            i64::from(if big_endian {
                <$t>::from_be_bytes(raw)
            } else {
                <$t>::from_le_bytes(raw)
            })
        }};
    }
    Some(match scalar {
        ScalarType::Char => int!(i8, 1),
        ScalarType::UChar => int!(u8, 1),
        ScalarType::Short => int!(i16, 2),
        ScalarType::UShort => int!(u16, 2),
        ScalarType::Int => int!(i32, 4),
        ScalarType::UInt => int!(u32, 4),
        ScalarType::Float | ScalarType::Double => return None,
    })
}

/// Byte length of one record, when every property is a scalar.
fn fixed_stride(slots: &[PropertyType]) -> Option<usize> {
    slots
        .iter()
        .map(|s| match s {
            PropertyType::Scalar(s) => Some(scalar_size(s)),
            PropertyType::List(..) => None,
        })
        .sum()
}

/// Walks one record with list properties from `at`, calling `on_scalar(index, offset)` for
/// each scalar; returns the offset just after it.
fn walk_record(
    body: &[u8],
    mut at: usize,
    slots: &[PropertyType],
    big_endian: bool,
    mut on_scalar: impl FnMut(usize, usize),
) -> Result<usize, String> {
    for (index, slot) in slots.iter().enumerate() {
        match slot {
            PropertyType::Scalar(s) => {
                on_scalar(index, at);
                at += scalar_size(s);
            }
            PropertyType::List(count_type, item) => {
                let count = read_count(body, at, count_type, big_endian)
                    .ok_or("the body ends inside a list count")?;
                let count = usize::try_from(count)
                    .map_err(|_| format!("expected a list count ≥ 0, got {count}"))?;
                at = count
                    .checked_mul(scalar_size(item))
                    .and_then(|n| n.checked_add(at + scalar_size(count_type)))
                    .ok_or("list length overflows")?;
            }
        }
        if at > body.len() {
            return Err("the body ends inside a record".into());
        }
    }
    Ok(at)
}

fn skip_binary_element(
    body: &[u8],
    at: usize,
    element: &ElementDef,
    big_endian: bool,
) -> Result<usize, String> {
    let slots: Vec<PropertyType> = element
        .properties
        .values()
        .map(|p| p.data_type.clone())
        .collect();
    let too_short = || {
        format!(
            "expected {} '{}' elements before the vertices, the body is too short",
            element.count, element.name
        )
    };
    if let Some(stride) = fixed_stride(&slots) {
        let end = element
            .count
            .checked_mul(stride)
            .and_then(|n| n.checked_add(at))
            .ok_or_else(too_short)?;
        return if end <= body.len() {
            Ok(end)
        } else {
            Err(too_short())
        };
    }
    let mut at = at;
    for _ in 0..element.count {
        at = walk_record(body, at, &slots, big_endian, |_, _| {})
            .map_err(|e| format!("{}: {e}", too_short()))?;
    }
    Ok(at)
}

fn read_binary(
    body: &[u8],
    header: &Header,
    vertex: &ElementDef,
    slots: &[PropertyType],
    columns: &[Option<usize>],
    big_endian: bool,
    cloud: &mut CloudBuilder,
) -> Result<(), String> {
    let mut at = 0;
    for element in header.elements.values().take_while(|e| e.name != "vertex") {
        at = skip_binary_element(body, at, element, big_endian)?;
    }
    let body = body.get(at..).unwrap_or_default();
    let num_vertices = vertex.count;
    if let Some(stride) = fixed_stride(slots) {
        let needed = num_vertices.checked_mul(stride);
        if needed.is_none_or(|n| n > body.len()) {
            return Err(format!(
                "expected {num_vertices} vertices of {stride} bytes ({} bytes) after the header, got {} bytes",
                needed.map_or_else(|| "too many".into(), |n| n.to_string()),
                body.len()
            ));
        }
        // (offset in the record, column) of every property that is read.
        let mut reads = Vec::new();
        let mut offset = 0;
        for (slot, column) in slots.iter().zip(columns) {
            if let Some(column) = column {
                reads.push((offset, *column));
            }
            offset += fixed_stride(std::slice::from_ref(slot)).unwrap_or(0);
        }
        cloud.reserve(num_vertices);
        for record in body.chunks_exact(stride.max(1)).take(num_vertices) {
            for &(offset, column) in &reads {
                if let (Some(value), Some(slot)) = (
                    read_f32(record, offset, big_endian),
                    cloud.row.get_mut(column),
                ) {
                    *slot = value;
                }
            }
            cloud.push_row();
        }
        return Ok(());
    }
    // Lists in the vertex element: each record has its own length.
    let min_record: usize = slots
        .iter()
        .map(|s| match s {
            PropertyType::Scalar(s) | PropertyType::List(s, _) => scalar_size(s),
        })
        .sum();
    if num_vertices
        .checked_mul(min_record)
        .is_none_or(|n| n > body.len())
    {
        return Err(format!(
            "expected {num_vertices} vertices of at least {min_record} bytes, got {} bytes",
            body.len()
        ));
    }
    cloud.reserve(num_vertices);
    let mut at = 0;
    for index in 0..num_vertices {
        let row = &mut cloud.row;
        at = walk_record(body, at, slots, big_endian, |property, offset| {
            if let Some(Some(column)) = columns.get(property)
                && let (Some(value), Some(slot)) =
                    (read_f32(body, offset, big_endian), row.get_mut(*column))
            {
                *slot = value;
            }
        })
        .map_err(|e| {
            format!(
                "expected {num_vertices} vertices, {e} at vertex {index} ({} bytes)",
                body.len()
            )
        })?;
        cloud.push_row();
    }
    Ok(())
}

fn read_ascii(
    body: &[u8],
    header: &Header,
    vertex: &ElementDef,
    slots: &[PropertyType],
    columns: &[Option<usize>],
    cloud: &mut CloudBuilder,
) -> Result<(), String> {
    let mut tokens = body
        .split(u8::is_ascii_whitespace)
        .filter(|t| !t.is_empty());
    let mut next = |what: &dyn Fn() -> String| -> Result<&str, String> {
        let token = tokens
            .next()
            .ok_or_else(|| format!("{}: the ascii body ends early", what()))?;
        std::str::from_utf8(token)
            .map_err(|_| format!("{}: expected a number, got non-utf-8 bytes", what()))
    };
    let num_vertices = vertex.count;
    for element in header.elements.values().take_while(|e| e.name != "vertex") {
        let what = || {
            format!(
                "expected {} '{}' elements before the vertices",
                element.count, element.name
            )
        };
        for _ in 0..element.count {
            for property in element.properties.values() {
                skip_ascii_value(&mut next, &property.data_type, &what)?;
            }
        }
    }
    cloud.reserve(num_vertices.min(body.len() / (2 * slots.len()).max(1)));
    for index in 0..num_vertices {
        for ((slot, column), property) in slots.iter().zip(columns).zip(vertex.properties.values())
        {
            let what = || {
                format!(
                    "expected {num_vertices} vertices, vertex {index} property '{}'",
                    property.name
                )
            };
            match column {
                Some(column) => {
                    let token = next(&what)?;
                    let value = token
                        .parse::<f32>()
                        .map_err(|_| format!("{}: expected a float, got '{token}'", what()))?;
                    if let Some(slot) = cloud.row.get_mut(*column) {
                        *slot = value;
                    }
                }
                None => skip_ascii_value(&mut next, slot, &what)?,
            }
        }
        cloud.push_row();
    }
    Ok(())
}

fn skip_ascii_value<'a>(
    next: &mut impl FnMut(&dyn Fn() -> String) -> Result<&'a str, String>,
    slot: &PropertyType,
    what: &dyn Fn() -> String,
) -> Result<(), String> {
    let token = next(what)?;
    if let PropertyType::List(..) = slot {
        let count = token
            .parse::<usize>()
            .map_err(|_| format!("{}: expected a list count, got '{token}'", what()))?;
        for _ in 0..count {
            next(what)?;
        }
    }
    Ok(())
}

#[cfg(test)]
#[path = "ply_tests.rs"]
mod tests;
