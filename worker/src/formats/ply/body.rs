//! The PLY body, read by hand from the parsed header (see the parent module for why).

use super::{REQUIRED, scalar_size};
use crate::gaussians::GaussianCloud;
use ply_rs_bw::ply::{ElementDef, Header, PropertyType, ScalarType};

/// Accumulates vertices, one row of columns at a time.
pub(super) struct CloudBuilder {
    pub(super) cloud: GaussianCloud,
    row: Vec<f32>,
}

impl CloudBuilder {
    pub(super) fn new(sh_degree: u32, num_rest: usize) -> Self {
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

pub(super) fn read_binary(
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

pub(super) fn read_ascii(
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
    // An element without properties has no tokens, however large its count.
    let before_vertex = header.elements.values().take_while(|e| e.name != "vertex");
    for element in before_vertex.filter(|e| !e.properties.is_empty()) {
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
