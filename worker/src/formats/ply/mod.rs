//! 3DGS PLY files as written by graphdeco-inria 3DGS and gsplat (docs/protocol.md §1).
//!
//! The header is parsed by `ply-rs-bw`. The body is read here, driven by that header: the
//! crate's `PropertyAccess` path builds one element value per vertex through name-keyed
//! setters and reports a short body as a bare I/O error, whereas a 1M-vertex scene needs a
//! tight loop over fixed offsets and the error must say how many vertices were expected.

use super::FormatError;
use crate::gaussians::{GaussianCloud, num_rest_coefficients};
use nrgs_schemas::limits::quote;
use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{DefaultElement, ElementDef, Encoding, Header, PropertyType, ScalarType};

mod body;
use body::{CloudBuilder, read_ascii, read_binary};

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
        .map_err(|error| FormatError::new(file, header_problem(bytes, &error.to_string())))?;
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

/// What was wrong with a header, in our words: the parser's own text carries its internal
/// state (a debug dump of the grammar) and the raw bytes of the line, NULs included.
fn header_problem(bytes: &[u8], parser_text: &str) -> String {
    const EXPECTED: &str = "expected 'format <ascii|binary_little_endian|binary_big_endian> \
        1.0', 'element <name> <count>', 'property <type> <name>', 'property list <type> \
        <type> <name>', 'comment …', 'obj_info …' or 'end_header'";
    let line_number = parser_text
        .strip_prefix("Line ")
        .and_then(|rest| rest.split(':').next())
        .and_then(|n| n.trim().parse::<usize>().ok());
    let header_end = bytes
        .windows(b"end_header".len())
        .position(|w| w == b"end_header")
        .map_or(bytes.len().min(64 * 1024), |p| p + b"end_header".len());
    let header = String::from_utf8_lossy(&bytes[..header_end]);
    match line_number.and_then(|n| header.lines().nth(n.saturating_sub(1)).map(|l| (n, l))) {
        Some((n, line)) => format!(
            "invalid ply header at line {n}: cannot read {}; {EXPECTED}",
            quote(line)
        ),
        None if header_end == bytes.len() && !header.contains("end_header") => {
            format!("invalid ply header: no 'end_header' line; {EXPECTED}")
        }
        None => {
            let first = parser_text.lines().next().unwrap_or_default();
            let first = first.split("Error:").next().unwrap_or(first).trim();
            format!("invalid ply header: {}; {EXPECTED}", quote(first))
        }
    }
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

#[cfg(test)]
mod tests;
