//! NumPy `.npy` arrays and `.npz` archives of them, through `npyz`.
//!
//! Before `npyz` sees a header, its declared length is checked against the file and its
//! shape against overflow (npyz would otherwise allocate the declared header length and
//! multiply the dimensions unchecked). The data is then decoded here from the byte slice,
//! which is both fast and bounded by the bytes present.

use super::FormatError;
use npyz::{DType, Endianness, NpyHeader, Order, TypeChar, TypeStr, WriterBuilder};
use std::collections::BTreeMap;
use std::io::Read;

/// The dtypes this reader supports, as listed in its errors.
pub const SUPPORTED_DTYPES: &str =
    "bool, int8, int16, int32, int64, uint8, uint16, uint32, uint64, float16, float32, float64";

/// The elements of an array, in C order, one variant per supported dtype.
#[derive(Debug, Clone, PartialEq)]
pub enum NdData {
    /// `bool` (`|b1`).
    Bool(Vec<bool>),
    /// `int8`.
    I8(Vec<i8>),
    /// `int16`.
    I16(Vec<i16>),
    /// `int32`.
    I32(Vec<i32>),
    /// `int64`.
    I64(Vec<i64>),
    /// `uint8`.
    U8(Vec<u8>),
    /// `uint16`.
    U16(Vec<u16>),
    /// `uint32`.
    U32(Vec<u32>),
    /// `uint64`.
    U64(Vec<u64>),
    /// `float16`.
    F16(Vec<half::f16>),
    /// `float32`.
    F32(Vec<f32>),
    /// `float64`.
    F64(Vec<f64>),
}

/// An n-dimensional array read from a `.npy` file: its shape and its C-order elements.
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    /// Dimensions, outermost first; empty for a 0-d (scalar) array.
    pub shape: Vec<usize>,
    /// The elements; their count is the product of `shape`.
    pub data: NdData,
}

macro_rules! each_variant {
    ($data:expr, $v:ident => $body:expr) => {
        match $data {
            NdData::Bool($v) => $body,
            NdData::I8($v) => $body,
            NdData::I16($v) => $body,
            NdData::I32($v) => $body,
            NdData::I64($v) => $body,
            NdData::U8($v) => $body,
            NdData::U16($v) => $body,
            NdData::U32($v) => $body,
            NdData::U64($v) => $body,
            NdData::F16($v) => $body,
            NdData::F32($v) => $body,
            NdData::F64($v) => $body,
        }
    };
}

impl NdArray {
    /// Number of elements.
    pub fn len(&self) -> usize {
        each_variant!(&self.data, v => v.len())
    }

    /// True when the array holds no element.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The NumPy name of the dtype, e.g. `float32`.
    pub fn dtype_name(&self) -> &'static str {
        match self.data {
            NdData::Bool(_) => "bool",
            NdData::I8(_) => "int8",
            NdData::I16(_) => "int16",
            NdData::I32(_) => "int32",
            NdData::I64(_) => "int64",
            NdData::U8(_) => "uint8",
            NdData::U16(_) => "uint16",
            NdData::U32(_) => "uint32",
            NdData::U64(_) => "uint64",
            NdData::F16(_) => "float16",
            NdData::F32(_) => "float32",
            NdData::F64(_) => "float64",
        }
    }

    /// Every element converted to f64 (exact except for 64-bit integers above 2⁵³).
    pub fn to_f64_vec(&self) -> Vec<f64> {
        match &self.data {
            NdData::Bool(v) => v.iter().map(|&b| f64::from(u8::from(b))).collect(),
            NdData::F16(v) => v.iter().map(|x| x.to_f64()).collect(),
            NdData::I64(v) => v.iter().map(|&x| x as f64).collect(),
            NdData::U64(v) => v.iter().map(|&x| x as f64).collect(),
            NdData::I8(v) => v.iter().map(|&x| f64::from(x)).collect(),
            NdData::I16(v) => v.iter().map(|&x| f64::from(x)).collect(),
            NdData::I32(v) => v.iter().map(|&x| f64::from(x)).collect(),
            NdData::U8(v) => v.iter().map(|&x| f64::from(x)).collect(),
            NdData::U16(v) => v.iter().map(|&x| f64::from(x)).collect(),
            NdData::U32(v) => v.iter().map(|&x| f64::from(x)).collect(),
            NdData::F32(v) => v.iter().map(|&x| f64::from(x)).collect(),
            NdData::F64(v) => v.clone(),
        }
    }

    /// Every element converted to f32 (rounded where f32 cannot hold it exactly).
    pub fn to_f32_vec(&self) -> Vec<f32> {
        match &self.data {
            NdData::F32(v) => v.clone(),
            NdData::F16(v) => v.iter().map(|x| x.to_f32()).collect(),
            _ => self.to_f64_vec().into_iter().map(|x| x as f32).collect(),
        }
    }

    /// Every element as i64, or `None` for a float array or a uint64 value above i64::MAX.
    pub fn to_i64_vec(&self) -> Option<Vec<i64>> {
        Some(match &self.data {
            NdData::Bool(v) => v.iter().map(|&b| i64::from(b)).collect(),
            NdData::I8(v) => v.iter().map(|&x| i64::from(x)).collect(),
            NdData::I16(v) => v.iter().map(|&x| i64::from(x)).collect(),
            NdData::I32(v) => v.iter().map(|&x| i64::from(x)).collect(),
            NdData::I64(v) => v.clone(),
            NdData::U8(v) => v.iter().map(|&x| i64::from(x)).collect(),
            NdData::U16(v) => v.iter().map(|&x| i64::from(x)).collect(),
            NdData::U32(v) => v.iter().map(|&x| i64::from(x)).collect(),
            NdData::U64(v) => v
                .iter()
                .map(|&x| i64::try_from(x).ok())
                .collect::<Option<_>>()?,
            NdData::F16(_) | NdData::F32(_) | NdData::F64(_) => return None,
        })
    }

    /// The elements of a float32 array, without copying.
    pub fn as_f32(&self) -> Option<&[f32]> {
        match &self.data {
            NdData::F32(v) => Some(v),
            _ => None,
        }
    }

    /// The elements of a uint8 array, without copying.
    pub fn as_u8(&self) -> Option<&[u8]> {
        match &self.data {
            NdData::U8(v) => Some(v),
            _ => None,
        }
    }

    /// The value of a one-element integer array (e.g. a 0-d `width`).
    pub fn scalar_i64(&self) -> Option<i64> {
        match self.to_i64_vec()?.as_slice() {
            [value] => Some(*value),
            _ => None,
        }
    }

    /// Checks the shape; `None` in `expected` accepts any size in that dimension. The error
    /// names `file`, the expected and the actual shape.
    pub fn expect_shape(&self, file: &str, expected: &[Option<usize>]) -> Result<(), FormatError> {
        let matches = self.shape.len() == expected.len()
            && self
                .shape
                .iter()
                .zip(expected)
                .all(|(&s, e)| e.is_none_or(|e| e == s));
        if matches {
            return Ok(());
        }
        let wanted: Vec<String> = expected
            .iter()
            .map(|e| e.map_or("any".into(), |e| e.to_string()))
            .collect();
        Err(FormatError::new(
            file,
            format!(
                "expected shape ({}), got {}",
                wanted.join(", "),
                shape_text(&self.shape)
            ),
        ))
    }
}

fn shape_text(shape: &[usize]) -> String {
    let parts: Vec<String> = shape.iter().map(|s| s.to_string()).collect();
    format!("({})", parts.join(", "))
}

/// Reads one `.npy` file (C order, a dtype of [`SUPPORTED_DTYPES`], either byte order).
pub fn read_npy(bytes: &[u8], file: &str) -> Result<NdArray, FormatError> {
    let error = |problem: String| FormatError::new(file, problem);
    let header_text = pre_check_header(bytes).map_err(error)?;
    let mut reader = bytes;
    let header = match NpyHeader::from_reader(&mut reader) {
        Ok(header) => header,
        Err(npyz_error) => {
            let problem = match quoted_value_after(&header_text, "descr") {
                Some(descr) if descr.parse::<TypeStr>().is_err() => unsupported(&descr),
                _ => format!("invalid npy header: {npyz_error}"),
            };
            return Err(error(problem));
        }
    };
    if header.order() == Order::Fortran {
        return Err(error(
            "expected a c-order array, got fortran order (save it with np.ascontiguousarray)"
                .into(),
        ));
    }
    let type_str = match header.dtype() {
        DType::Plain(type_str) => type_str,
        other => {
            return Err(error(format!(
                "unsupported structured dtype {}; supported: {SUPPORTED_DTYPES}",
                other.descr()
            )));
        }
    };
    let shape: Vec<usize> = header
        .shape()
        .iter()
        .map(|&d| usize::try_from(d).unwrap_or(usize::MAX))
        .collect();
    let count = shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
    let data = decode(reader, &type_str, count, &shape).map_err(error)?;
    Ok(NdArray { shape, data })
}

/// Reads every array of an `.npz` archive, keyed by name (without `.npy`). Errors about one
/// array name it as `file:array`.
pub fn read_npz(bytes: &[u8], file: &str) -> Result<BTreeMap<String, NdArray>, FormatError> {
    let mut archive = npyz::npz::NpzArchive::new(std::io::Cursor::new(bytes))
        .map_err(|e| FormatError::new(file, format!("expected an npz (zip) archive: {e}")))?;
    let names: Vec<String> = archive.array_names().map(str::to_owned).collect();
    let mut arrays = BTreeMap::new();
    for name in names {
        let array_file = format!("{file}:{name}");
        let mut entry = archive
            .zip_archive()
            .by_name(&npyz::npz::file_name_from_array_name(&name))
            .map_err(|e| {
                FormatError::new(&array_file, format!("cannot open the archive entry: {e}"))
            })?;
        // Grows with what actually decompresses, not with the size the entry declares.
        let mut entry_bytes = Vec::new();
        let limit = entry.size();
        entry
            .by_ref()
            .take(limit)
            .read_to_end(&mut entry_bytes)
            .map_err(|e| {
                FormatError::new(&array_file, format!("cannot read the archive entry: {e}"))
            })?;
        arrays.insert(name, read_npy(&entry_bytes, &array_file)?);
    }
    Ok(arrays)
}

/// Writes a float32 array as `.npy` bytes (little endian, C order).
pub fn write_npy_f32(shape: &[usize], data: &[f32]) -> Result<Vec<u8>, FormatError> {
    write_npy(shape, data)
}

/// Writes a uint8 array as `.npy` bytes (C order).
pub fn write_npy_u8(shape: &[usize], data: &[u8]) -> Result<Vec<u8>, FormatError> {
    write_npy(shape, data)
}

fn write_npy<T: npyz::AutoSerialize + Copy>(
    shape: &[usize],
    data: &[T],
) -> Result<Vec<u8>, FormatError> {
    let error = |problem: String| FormatError::new("<npy writer>", problem);
    let count = shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
    if count != Some(data.len()) {
        return Err(error(format!(
            "shape {} needs {count:?} values, got {}",
            shape_text(shape),
            data.len()
        )));
    }
    let shape: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
    let mut out = Vec::with_capacity(128 + std::mem::size_of_val(data));
    let mut writer = npyz::WriteOptions::new()
        .default_dtype()
        .shape(&shape)
        .writer(&mut out)
        .begin_nd()
        .map_err(|e| error(e.to_string()))?;
    writer
        .extend(data.iter().copied())
        .map_err(|e| error(e.to_string()))?;
    writer.finish().map_err(|e| error(e.to_string()))?;
    Ok(out)
}

/// The deepest nesting of brackets an npy header may have. numpy writes a dict holding a shape
/// tuple (2 levels) for every dtype read here, a few more for structured ones. The header's
/// parser (npyz's, through `py_literal`) takes time exponential in the depth: a fuzzed header
/// of 22 unclosed `[` took 15 s, 26 would take minutes.
pub const MAX_HEADER_DEPTH: usize = 8;

/// Checks the preamble and returns the header text. Refuses a header longer than the file,
/// one nested deeper than [`MAX_HEADER_DEPTH`] and a shape whose non-zero dimensions multiply
/// past 2⁴⁸ elements.
fn pre_check_header(bytes: &[u8]) -> Result<String, String> {
    let Some(rest) = bytes.strip_prefix(b"\x93NUMPY") else {
        return Err("expected an npy file starting with \\x93NUMPY, got other bytes".into());
    };
    let (length, text_start): (usize, usize) = match rest {
        [1, _, a, b, ..] => (usize::from(u16::from_le_bytes([*a, *b])), 10),
        [2 | 3, _, a, b, c, d, ..] => (u32::from_le_bytes([*a, *b, *c, *d]) as usize, 12),
        [major, ..] => {
            return Err(format!(
                "expected npy format version 1, 2 or 3, got {major}"
            ));
        }
        [] => return Err("expected an npy version after the magic, the file ends".into()),
    };
    let text = bytes
        .get(text_start..text_start.saturating_add(length))
        .ok_or_else(|| {
            format!(
                "expected a header of {length} bytes, got {} bytes after the preamble",
                bytes.len() - text_start.min(bytes.len())
            )
        })?;
    let text = String::from_utf8_lossy(text).into_owned();
    let (mut depth, mut deepest) = (0usize, 0usize);
    for c in text.chars() {
        match c {
            '(' | '[' | '{' => {
                depth += 1;
                deepest = deepest.max(depth);
            }
            ')' | ']' | '}' => depth = depth.saturating_sub(1),
            _ => {}
        }
    }
    if deepest > MAX_HEADER_DEPTH {
        return Err(format!(
            "expected an npy header nested at most {MAX_HEADER_DEPTH} brackets deep (numpy \
             writes a dict with a shape tuple), got {deepest} (MAX_HEADER_DEPTH)"
        ));
    }
    let key = ["'shape'", "\"shape\""]
        .iter()
        .find_map(|k| text.find(k).map(|at| at + k.len()));
    let Some(after_key) = key.and_then(|at| text.get(at..)) else {
        return Err("expected a 'shape' entry in the npy header, got none".into());
    };
    let open = after_key
        .find(['(', '['])
        .ok_or("expected a shape tuple in the npy header")?;
    let inner = after_key.get(open + 1..).unwrap_or_default();
    let close = inner
        .find([')', ']'])
        .ok_or("expected a closed shape tuple in the npy header")?;
    let mut elements: u64 = 1;
    for part in inner
        .get(..close)
        .unwrap_or_default()
        .split(',')
        .map(str::trim)
        .filter(|p| !p.is_empty())
    {
        let dim = part.trim_end_matches('L').parse::<u64>().map_err(|_| {
            format!("expected non-negative integer dimensions in the shape, got '{part}'")
        })?;
        elements = elements
            .checked_mul(dim.max(1))
            .filter(|&n| n <= 1 << 48)
            .ok_or("expected a shape of at most 2^48 elements")?;
    }
    Ok(text)
}

/// The string value of `'key': '...'` in a header dict, if written that way.
fn quoted_value_after(text: &str, key: &str) -> Option<String> {
    let at = text.find(&format!("'{key}'"))? + key.len() + 2;
    let rest = text.get(at..)?.trim_start().strip_prefix(':')?.trim_start();
    let quote = rest.chars().next().filter(|c| *c == '\'' || *c == '"')?;
    let body = rest.get(1..)?;
    Some(body.get(..body.find(quote)?)?.to_string())
}

fn unsupported(descr: &str) -> String {
    let named = match descr.parse::<TypeStr>() {
        Ok(t) => match t.type_char() {
            TypeChar::Complex => format!("complex{}", t.size_field() * 8),
            TypeChar::Float => format!("float{}", t.size_field() * 8),
            TypeChar::Int => format!("int{}", t.size_field() * 8),
            TypeChar::Uint => format!("uint{}", t.size_field() * 8),
            TypeChar::Bool => "bool".into(),
            TypeChar::ByteStr => "bytes".into(),
            TypeChar::UnicodeStr => "str".into(),
            TypeChar::TimeDelta => "timedelta64".into(),
            TypeChar::DateTime => "datetime64".into(),
            TypeChar::RawData => "void".into(),
            _ => "unknown".into(),
        },
        Err(_)
            if descr
                .trim_start_matches(['|', '<', '>', '='])
                .starts_with('O') =>
        {
            "object".into()
        }
        Err(_) => "unknown".into(),
    };
    format!("unsupported dtype {named} ('{descr}'); supported: {SUPPORTED_DTYPES}")
}

fn decode(
    data: &[u8],
    type_str: &TypeStr,
    count: Option<usize>,
    shape: &[usize],
) -> Result<NdData, String> {
    let size = type_str.num_bytes().unwrap_or(0);
    let big = type_str.endianness() == Endianness::Big;
    let descr = type_str.to_string();
    macro_rules! numbers {
        ($variant:ident, $t:ty, $n:literal) => {
            NdData::$variant(
                data.chunks_exact($n)
                    .map(|c| {
                        let raw: [u8; $n] = c.try_into().unwrap_or([0; $n]);
                        if big {
                            <$t>::from_be_bytes(raw)
                        } else {
                            <$t>::from_le_bytes(raw)
                        }
                    })
                    .collect(),
            )
        };
    }
    let kind = (type_str.type_char(), size);
    let supported = matches!(
        kind,
        (TypeChar::Bool, 1)
            | (TypeChar::Int | TypeChar::Uint, 1 | 2 | 4 | 8)
            | (TypeChar::Float, 2 | 4 | 8)
    );
    if !supported {
        return Err(unsupported(&descr));
    }
    let needed = count.and_then(|n| n.checked_mul(size));
    if needed != Some(data.len()) {
        return Err(format!(
            "expected {} bytes of {descr} data for shape {}, got {} bytes",
            needed.map_or_else(|| "too many".into(), |n| n.to_string()),
            shape_text(shape),
            data.len()
        ));
    }
    Ok(match kind {
        (TypeChar::Bool, _) => NdData::Bool(data.iter().map(|&b| b != 0).collect()),
        (TypeChar::Int, 1) => NdData::I8(data.iter().map(|&b| b as i8).collect()),
        (TypeChar::Int, 2) => numbers!(I16, i16, 2),
        (TypeChar::Int, 4) => numbers!(I32, i32, 4),
        (TypeChar::Int, _) => numbers!(I64, i64, 8),
        (TypeChar::Uint, 1) => NdData::U8(data.to_vec()),
        (TypeChar::Uint, 2) => numbers!(U16, u16, 2),
        (TypeChar::Uint, 4) => numbers!(U32, u32, 4),
        (TypeChar::Uint, _) => numbers!(U64, u64, 8),
        (_, 2) => numbers!(F16, half::f16, 2),
        (_, 4) => numbers!(F32, f32, 4),
        _ => numbers!(F64, f64, 8),
    })
}

#[cfg(test)]
#[path = "npy_tests.rs"]
mod tests;
