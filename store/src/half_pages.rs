//! The f16 feature columns of a shard (`FixedSizeList<Float16, dim>`), encoded page by page
//! here instead of by arrow-rs's column writer. That writer hands each 2-byte value of a
//! `FIXED_LEN_BYTE_ARRAY` column to its encoder as a `Bytes` handle of its own, a reference
//! count taken and dropped per value: in `perf` of the shard bench, that and its levels were
//! most of an f16 shard's write, which ran at half the speed of the f32 one with twice the
//! bytes (docs/benchmarks.md §shards).
//!
//! The pages are what the Arrow writer writes for this column under
//! [`shard_writer_properties`](crate::shards::shard_writer_properties): Parquet data pages v1,
//! whole rows per page; the repetition levels (0 at a row's first value, 1 after) and the
//! definition levels, each RLE-encoded behind its 4-byte length; the values in
//! `BYTE_STREAM_SPLIT` (the low bytes of all values, then the high bytes); the page compressed
//! with zstd at [`ZSTD_LEVEL`]; no statistics, no page index. The column chunk is spliced into
//! the row group with `append_column`, so the file's footer, schema and other columns are the
//! Arrow writer's. Readers see no difference: the store tests read both writers' shards to
//! the same values with arrow-rs, and the pyarrow interop test reads ours.

use crate::shards::ZSTD_LEVEL;
use arrow_array::{Array, FixedSizeListArray, Float16Array};
use arrow_schema::{DataType, Field};
use bytes::Bytes;
use half::f16;
use parquet::basic::{Compression, Encoding, EncodingMask, Type as PhysicalType, ZstdLevel};
use parquet::column::page::{CompressedPage, Page, PageWriter};
use parquet::column::writer::ColumnCloseResult;
use parquet::errors::{ParquetError, Result};
use parquet::file::metadata::ColumnChunkMetaData;
use parquet::file::writer::{SerializedPageWriter, SerializedRowGroupWriter, TrackedWrite};
use parquet::schema::types::ColumnDescPtr;
use std::io::Write;

/// Values per data page, rounded down to whole rows (at least one): 512 Ki values are 1 MiB of
/// f16, the Arrow writer's default page size.
const PAGE_VALUES: usize = 1 << 19;

/// Whether a field is one this module encodes: a non-null fixed-size list of non-null f16.
pub(crate) fn is_half_list(field: &Field) -> bool {
    match field.data_type() {
        DataType::FixedSizeList(item, size) => {
            !field.is_nullable()
                && *size > 0
                && !item.is_nullable()
                && item.data_type() == &DataType::Float16
        }
        _ => false,
    }
}

/// One row group's chunk of one f16 list column, its pages written as rows arrive.
pub(crate) struct HalfColumnChunk {
    descr: ColumnDescPtr,
    dim: usize,
    rows_per_page: usize,
    /// Values of rows not yet in a page (fewer than a page's).
    pending: Vec<f16>,
    /// The RLE runs of one row's repetition levels.
    row_repetition: Vec<u8>,
    /// An uncompressed page, reused.
    page: Vec<u8>,
    compressor: zstd::bulk::Compressor<'static>,
    /// The chunk's serialized pages (headers and compressed bodies).
    sink: TrackedWrite<Vec<u8>>,
    num_values: u64,
    num_rows: u64,
    uncompressed_bytes: u64,
    compressed_bytes: u64,
}

/// Appends the RLE run of `count` copies of `value` (the RLE/bit-packing hybrid's RLE form:
/// the ULEB128 of `count << 1`, then the value in `byte_width` little-endian bytes).
fn rle_run(out: &mut Vec<u8>, count: usize, value: u32, byte_width: usize) {
    let mut header = (count as u64) << 1;
    loop {
        let byte = (header & 0x7f) as u8;
        header >>= 7;
        if header == 0 {
            out.push(byte);
            break;
        }
        out.push(byte | 0x80);
    }
    out.extend_from_slice(&value.to_le_bytes()[..byte_width]);
}

/// Bytes of a level of at most `max`: the bit width of `max`, rounded up to bytes.
fn level_bytes(max: i16) -> usize {
    let bits = 16 - (max as u16).leading_zeros() as usize;
    bits.div_ceil(8)
}

impl HalfColumnChunk {
    /// A chunk of the leaf column `descr` (a list of `dim` f16 values per row).
    pub(crate) fn new(descr: ColumnDescPtr, dim: usize) -> Result<HalfColumnChunk> {
        if descr.physical_type() != PhysicalType::FIXED_LEN_BYTE_ARRAY
            || descr.type_length() != 2
            || descr.max_rep_level() != 1
            || descr.max_def_level() < 1
        {
            return Err(ParquetError::General(format!(
                "column {} is not a list of FIXED_LEN_BYTE_ARRAY(2) with one repetition level",
                descr.path()
            )));
        }
        let mut row_repetition = Vec::new();
        rle_run(&mut row_repetition, 1, 0, 1);
        if dim > 1 {
            rle_run(&mut row_repetition, dim - 1, 1, 1);
        }
        let compressor = zstd::bulk::Compressor::new(ZSTD_LEVEL)
            .map_err(|error| ParquetError::External(Box::new(error)))?;
        Ok(HalfColumnChunk {
            descr,
            dim,
            rows_per_page: (PAGE_VALUES / dim).max(1),
            pending: Vec::new(),
            row_repetition,
            page: Vec::new(),
            compressor,
            sink: TrackedWrite::new(Vec::new()),
            num_values: 0,
            num_rows: 0,
            uncompressed_bytes: 0,
            compressed_bytes: 0,
        })
    }

    /// Adds the rows of a column of this chunk's type (no null rows).
    pub(crate) fn push(&mut self, column: &dyn Array) -> Result<()> {
        let list = column
            .as_any()
            .downcast_ref::<FixedSizeListArray>()
            .filter(|list| list.value_length() as usize == self.dim)
            .ok_or_else(|| {
                ParquetError::General(format!(
                    "column {}: expected a fixed-size list of {} f16, got {}",
                    self.descr.path(),
                    self.dim,
                    column.data_type()
                ))
            })?;
        if list.null_count() > 0 {
            return Err(ParquetError::General(format!(
                "column {}: null rows in a non-null column",
                self.descr.path()
            )));
        }
        let items = list
            .values()
            .as_any()
            .downcast_ref::<Float16Array>()
            .filter(|items| items.null_count() == 0)
            .ok_or_else(|| {
                ParquetError::General(format!(
                    "column {}: expected non-null f16 items",
                    self.descr.path()
                ))
            })?;
        // The child array may be longer than this (sliced) list: take exactly its rows.
        let start = list.offset() * self.dim;
        let mut values = &items.values()[start..start + list.len() * self.dim];
        let page_values = self.rows_per_page * self.dim;
        if !self.pending.is_empty() {
            let take = (page_values - self.pending.len()).min(values.len());
            self.pending.extend_from_slice(&values[..take]);
            values = &values[take..];
            if self.pending.len() < page_values {
                return Ok(());
            }
            let pending = std::mem::take(&mut self.pending);
            self.write_page(&pending)?;
            self.pending = pending;
            self.pending.clear();
        }
        while values.len() >= page_values {
            self.write_page(&values[..page_values])?;
            values = &values[page_values..];
        }
        self.pending.extend_from_slice(values);
        Ok(())
    }

    /// Encodes, compresses and writes one page of whole rows.
    fn write_page(&mut self, values: &[f16]) -> Result<()> {
        let rows = values.len() / self.dim;
        let page = &mut self.page;
        page.clear();
        // Repetition levels, then definition levels, each behind its length in 4 bytes.
        let start = page.len();
        page.extend_from_slice(&[0; 4]);
        for _ in 0..rows {
            page.extend_from_slice(&self.row_repetition);
        }
        let length = (page.len() - start - 4) as u32;
        page[start..start + 4].copy_from_slice(&length.to_le_bytes());
        let max_def = self.descr.max_def_level();
        let start = page.len();
        page.extend_from_slice(&[0; 4]);
        rle_run(page, values.len(), max_def as u32, level_bytes(max_def));
        let length = (page.len() - start - 4) as u32;
        page[start..start + 4].copy_from_slice(&length.to_le_bytes());
        // Byte-stream split: every value's low byte, then every value's high byte.
        page.extend(values.iter().map(|v| v.to_bits() as u8));
        page.extend(values.iter().map(|v| (v.to_bits() >> 8) as u8));
        let compressed = self
            .compressor
            .compress(page)
            .map_err(|error| ParquetError::External(Box::new(error)))?;
        let uncompressed_size = page.len();
        let page = Page::DataPage {
            buf: Bytes::from(compressed),
            num_values: values.len() as u32,
            encoding: Encoding::BYTE_STREAM_SPLIT,
            def_level_encoding: Encoding::RLE,
            rep_level_encoding: Encoding::RLE,
            statistics: None,
        };
        let spec = SerializedPageWriter::new(&mut self.sink)
            .write_page(CompressedPage::new(page, uncompressed_size))?;
        self.uncompressed_bytes += spec.uncompressed_size as u64;
        self.compressed_bytes += spec.compressed_size as u64;
        self.num_values += values.len() as u64;
        self.num_rows += rows as u64;
        Ok(())
    }

    /// Writes the last page and splices the chunk into `row_group` as its next column.
    pub(crate) fn append_to<W: Write + Send>(
        mut self,
        row_group: &mut SerializedRowGroupWriter<'_, W>,
    ) -> Result<()> {
        if !self.pending.is_empty() {
            let pending = std::mem::take(&mut self.pending);
            self.write_page(&pending)?;
        }
        self.sink.flush()?;
        let bytes = Bytes::from(self.sink.into_inner()?);
        let metadata = ColumnChunkMetaData::builder(self.descr)
            .set_compression(Compression::ZSTD(ZstdLevel::try_new(ZSTD_LEVEL)?))
            .set_encodings_mask(EncodingMask::new_from_encodings(
                [Encoding::RLE, Encoding::BYTE_STREAM_SPLIT].iter(),
            ))
            .set_total_compressed_size(self.compressed_bytes as i64)
            .set_total_uncompressed_size(self.uncompressed_bytes as i64)
            .set_num_values(self.num_values as i64)
            .set_data_page_offset(0)
            .build()?;
        let close = ColumnCloseResult {
            bytes_written: bytes.len() as u64,
            rows_written: self.num_rows,
            metadata,
            bloom_filter: None,
            column_index: None,
            offset_index: None,
        };
        row_group.append_column(&bytes, close)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rle_runs_are_uleb128_counts_then_the_value() {
        let mut out = Vec::new();
        rle_run(&mut out, 1, 0, 1);
        rle_run(&mut out, 511, 1, 1);
        rle_run(&mut out, 70_000, 3, 1);
        // 1 << 1 = 2; 511 << 1 = 1022 = 0b111_1111110 → 0xfe 0x07; 140000 → 0xe0 0xc5 0x08.
        assert_eq!(out, [2, 0, 0xfe, 0x07, 1, 0xe0, 0xc5, 0x08, 3]);
        assert_eq!(level_bytes(1), 1);
        assert_eq!(level_bytes(255), 1);
        assert_eq!(level_bytes(256), 2);
    }
}
