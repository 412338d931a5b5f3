//! Building and reading the Arrow columns of the shards: fixed-size lists of f32 or f16.

use arrow_array::types::Float32Type;
use arrow_array::{Array, FixedSizeListArray, Float16Array, Float32Array, PrimitiveArray};
use arrow_schema::{DataType, Field};
use half::f16;
use half::slice::HalfFloatSliceExt;
use nrgs_schemas::stage::FeaturePrecision;
use std::sync::Arc;

/// A `FixedSizeList<Float32, size>` column from row-major values (`values.len()` must be a
/// multiple of `size`).
pub fn fixed_list_f32(values: &[f32], size: usize) -> FixedSizeListArray {
    assert!(
        size > 0 && values.len().is_multiple_of(size),
        "values are whole rows of {size}"
    );
    let field = Arc::new(Field::new("item", DataType::Float32, false));
    let items = Float32Array::from(values.to_vec());
    FixedSizeListArray::new(field, size as i32, Arc::new(items), None)
}

/// A feature column of `dim` values per row in the requested precision (f16 rounds to nearest).
pub fn feature_array(
    values: &[f32],
    dim: usize,
    precision: FeaturePrecision,
) -> FixedSizeListArray {
    match precision {
        FeaturePrecision::F32 => fixed_list_f32(values, dim),
        FeaturePrecision::F16 => {
            assert!(
                dim > 0 && values.len().is_multiple_of(dim),
                "values are whole rows of {dim}"
            );
            let field = Arc::new(Field::new("item", DataType::Float16, false));
            // One slice conversion (F16C instructions where the CPU has them), no null mask.
            let mut halves = vec![f16::ZERO; values.len()];
            halves.convert_from_f32_slice(values);
            let items = Float16Array::from(halves);
            FixedSizeListArray::new(field, dim as i32, Arc::new(items), None)
        }
    }
}

/// Reads a `FixedSizeList<Float16 | Float32, size>` column into row-major f32 values.
/// Errors say what type was found; `expected_size` (when given) is checked.
pub fn read_fixed_list_f32(
    column: &dyn Array,
    expected_size: Option<usize>,
) -> Result<Vec<f32>, String> {
    let mut out = Vec::new();
    extend_fixed_list_f32(column, expected_size, None, &mut out)?;
    Ok(out)
}

/// Appends rows of a `FixedSizeList<Float16 | Float32, size>` column to `out` as f32: every
/// row, or the rows at `rows` (indices into the column, in the order given), converted straight
/// into `out` with no intermediate copy. Returns the list size; errors as
/// [`read_fixed_list_f32`]'s, and a row index past the column.
pub fn extend_fixed_list_f32(
    column: &dyn Array,
    expected_size: Option<usize>,
    rows: Option<&[usize]>,
    out: &mut Vec<f32>,
) -> Result<usize, String> {
    let list = column
        .as_any()
        .downcast_ref::<FixedSizeListArray>()
        .ok_or_else(|| {
            format!(
                "expected a fixed-size list column, got {}",
                column.data_type()
            )
        })?;
    let size = list.value_length() as usize;
    if let Some(expected) = expected_size
        && expected != size
    {
        return Err(format!("expected lists of {expected} values, got {size}"));
    }
    if list.null_count() > 0 {
        return Err("expected no null rows".to_string());
    }
    if let Some(&row) = rows.and_then(|rows| rows.iter().find(|&&row| row >= list.len())) {
        return Err(format!(
            "row {row} is past the column's {} rows",
            list.len()
        ));
    }
    // The child array may be longer than this (sliced) list: take exactly our rows.
    let offset = list.offset() * size;
    let needed = list.len() * size;
    let values = list.values();
    let start = out.len();
    let count = rows.map_or(list.len(), <[usize]>::len);
    if let Some(items) = values
        .as_any()
        .downcast_ref::<PrimitiveArray<Float32Type>>()
    {
        let items = &items.values()[offset..offset + needed];
        match rows {
            None => out.extend_from_slice(items),
            Some(rows) => {
                out.reserve(count * size);
                for &row in rows {
                    out.extend_from_slice(&items[row * size..(row + 1) * size]);
                }
            }
        }
    } else if let Some(items) = values.as_any().downcast_ref::<Float16Array>() {
        let items = &items.values()[offset..offset + needed];
        out.resize(start + count * size, 0.0);
        let dest = &mut out[start..];
        match rows {
            None => items.convert_to_f32_slice(dest),
            Some(rows) => {
                for (&row, dest) in rows.iter().zip(dest.chunks_exact_mut(size.max(1))) {
                    items[row * size..(row + 1) * size].convert_to_f32_slice(dest);
                }
            }
        }
    } else {
        return Err(format!(
            "expected float16 or float32 list items, got {}",
            values.data_type()
        ));
    }
    Ok(size)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f16_and_f32_round_trip() {
        let values: Vec<f32> = (0..12).map(|i| i as f32 * 0.25 - 1.0).collect();
        for precision in [FeaturePrecision::F16, FeaturePrecision::F32] {
            let array = feature_array(&values, 4, precision);
            assert_eq!(array.len(), 3);
            assert_eq!(
                read_fixed_list_f32(&array, Some(4)).unwrap(),
                values,
                "exact in f16 too"
            );
            assert!(
                read_fixed_list_f32(&array, Some(5))
                    .unwrap_err()
                    .contains("expected lists of 5")
            );
        }
    }

    #[test]
    fn the_slice_conversion_rounds_each_value_as_f16_from_f32_does() {
        // Ties, the subnormal range, overflow to infinity, signed zeros, and 4,000 spread values
        // (the slice path may use F16C instructions; the scalar path is the reference).
        let mut values = vec![
            0.0,
            -0.0,
            1.0 + 1.0 / 2048.0, // exactly between two f16 values: rounds to even
            1.0 + 3.0 / 2048.0,
            5.96e-8,
            3.0e-8,
            -6.1e-5,
            65504.0,
            65520.0, // rounds up to infinity
            f32::INFINITY,
            f32::NEG_INFINITY,
        ];
        values.extend((0..4000).map(|i| ((i as f32) * 0.7311).sin() * 10f32.powi(i % 9 - 6)));
        values.truncate(values.len() / 3 * 3);
        let array = feature_array(&values, 3, FeaturePrecision::F16);
        let items = array
            .values()
            .as_any()
            .downcast_ref::<Float16Array>()
            .unwrap();
        assert_eq!(items.null_count(), 0);
        for (got, &v) in items.values().iter().zip(&values) {
            assert_eq!(got.to_bits(), f16::from_f32(v).to_bits(), "{v}");
        }
        let back = read_fixed_list_f32(&array, Some(3)).unwrap();
        for (back, got) in back.iter().zip(items.values()) {
            assert_eq!(back.to_bits(), got.to_f32().to_bits());
        }
    }

    #[test]
    fn sliced_columns_read_their_own_rows() {
        let values: Vec<f32> = (0..12).map(|i| i as f32).collect();
        let array = fixed_list_f32(&values, 3);
        let slice = array.slice(1, 2);
        assert_eq!(
            read_fixed_list_f32(&slice, None).unwrap(),
            values[3..9].to_vec()
        );
    }

    #[test]
    fn chosen_rows_are_appended_in_the_order_given() {
        let values: Vec<f32> = (0..12).map(|i| i as f32 * 0.5).collect();
        for precision in [FeaturePrecision::F16, FeaturePrecision::F32] {
            let array = feature_array(&values, 3, precision);
            let slice = array.slice(1, 3); // rows 1, 2, 3 of the four
            let mut out = vec![-1.0];
            assert_eq!(
                extend_fixed_list_f32(&slice, Some(3), Some(&[2, 0]), &mut out),
                Ok(3)
            );
            assert_eq!(out, [-1.0, 4.5, 5.0, 5.5, 1.5, 2.0, 2.5], "{precision:?}");
            assert!(
                extend_fixed_list_f32(&slice, None, Some(&[3]), &mut out)
                    .unwrap_err()
                    .contains("row 3 is past the column's 3 rows")
            );
        }
    }

    #[test]
    fn wrong_type_is_named() {
        let plain = Float32Array::from(vec![1.0]);
        assert!(
            read_fixed_list_f32(&plain, None)
                .unwrap_err()
                .contains("fixed-size list")
        );
    }
}
