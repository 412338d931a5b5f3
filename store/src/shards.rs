//! Fixed-row-range zstd Parquet shards, written and read streaming.
//!
//! A shard set (e.g. `level_1`) is cut into shards of `rows_per_shard` rows; each shard is one
//! Parquet file whose bytes are hashed while they are uploaded, so its SHA-256 and size go into
//! the manifest without a second pass. Readers fetch one shard, check its size and checksum
//! against the manifest, then decode it batch by batch: at most one shard's bytes and one
//! batch are in memory at a time.

use super::{Store, StoreError};
use arrow_array::RecordBatch;
use arrow_schema::{DataType, Schema, SchemaRef};
use bytes::Bytes;
use futures::future::BoxFuture;
use nrgs_schemas::artifact::ShardEntry;
use object_store::buffered::BufWriter;
use object_store::path::Path;
use parquet::arrow::arrow_reader::{ParquetRecordBatchReader, ParquetRecordBatchReaderBuilder};
use parquet::arrow::async_writer::{AsyncArrowWriter, AsyncFileWriter};
use parquet::basic::{Compression, Encoding, ZstdLevel};
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;
use sha2::{Digest, Sha256};
use tokio::io::AsyncWriteExt;

/// Default rows per shard: 262,144 Gaussians (256 MiB of f16 512-d features before zstd).
pub const DEFAULT_ROWS_PER_SHARD: u64 = 262_144;

/// Rows per Parquet row group: the writer buffers one row group (32 MiB of f16 features).
pub const ROW_GROUP_ROWS: usize = 32_768;

/// Rows per decoded batch when reading.
pub const READ_BATCH_ROWS: usize = 8_192;

/// Rows per `write` call into the Parquet encoder. The Arrow writer turns each call's values
/// into one temporary buffer per leaf (for f16 one `Bytes` handle per value); slices this size
/// keep those buffers in the cache instead of allocating fresh pages for every 8k-row batch.
pub const ENCODE_SLICE_ROWS: usize = 256;

/// The zstd level of every shard and export. Level 1 against 3 on f16 features with
/// byte-stream split (`cargo bench --bench shards`, 300k rows): 1.3–1.5× the write speed,
/// 0.411 against 0.397 of raw f32.
pub const ZSTD_LEVEL: i32 = 1;

/// Parquet settings of every shard: zstd at [`ZSTD_LEVEL`], no dictionary (features do not
/// repeat), column-chunk statistics only.
pub fn writer_properties() -> WriterProperties {
    base_properties().build()
}

fn base_properties() -> parquet::file::properties::WriterPropertiesBuilder {
    WriterProperties::builder()
        .set_compression(Compression::ZSTD(
            ZstdLevel::try_new(ZSTD_LEVEL).expect("a valid zstd level"),
        ))
        .set_dictionary_enabled(false)
        .set_statistics_enabled(EnabledStatistics::Chunk)
        .set_max_row_group_row_count(Some(ROW_GROUP_ROWS))
}

/// [`writer_properties`] for a shard set of this schema, plus, for every list-of-floats column
/// (the 512-d features, positions, scales), `BYTE_STREAM_SPLIT` encoding and no statistics.
///
/// Byte-stream split stores the first bytes of all values, then the second bytes, and so on:
/// the sign/exponent bytes of unit-norm features are nearly constant and compress well apart
/// from the noisy low mantissa bytes (f16 features at zstd 3: 0.452 → 0.397 of raw f32; f32
/// features 0.925 → 0.807). Min/max statistics of feature components serve no reader and cost
/// a comparison per value. Readers need `BYTE_STREAM_SPLIT` for `FIXED_LEN_BYTE_ARRAY`
/// (Float16): Parquet format 2.11, pyarrow ≥ 17, arrow-rs ≥ 53.
pub fn shard_writer_properties(schema: &Schema) -> WriterProperties {
    let mut builder = base_properties();
    for field in schema.fields() {
        let item = match field.data_type() {
            DataType::FixedSizeList(item, _) | DataType::List(item) => item,
            _ => continue,
        };
        if !matches!(
            item.data_type(),
            DataType::Float16 | DataType::Float32 | DataType::Float64
        ) {
            continue;
        }
        let path = ColumnPath::new(vec![
            field.name().clone(),
            "list".to_string(),
            item.name().clone(),
        ]);
        builder = builder
            .set_column_encoding(path.clone(), Encoding::BYTE_STREAM_SPLIT)
            .set_column_statistics_enabled(path, EnabledStatistics::None);
    }
    builder.build()
}

/// Uploads bytes through a buffered multipart writer while hashing them.
struct HashingWriter {
    inner: BufWriter,
    hasher: Sha256,
    size_bytes: u64,
}

impl AsyncFileWriter for HashingWriter {
    fn write(&mut self, bytes: Bytes) -> BoxFuture<'_, parquet::errors::Result<()>> {
        self.hasher.update(&bytes);
        self.size_bytes += bytes.len() as u64;
        Box::pin(async move {
            self.inner
                .put(bytes)
                .await
                .map_err(|error| parquet::errors::ParquetError::External(Box::new(error)))
        })
    }

    fn complete(&mut self) -> BoxFuture<'_, parquet::errors::Result<()>> {
        Box::pin(async move {
            self.inner
                .shutdown()
                .await
                .map_err(|error| parquet::errors::ParquetError::External(Box::new(error)))
        })
    }
}

struct OpenShard {
    writer: AsyncArrowWriter<HashingWriter>,
    key: String,
    row_start: u64,
    num_rows: u64,
}

/// Writes one shard set as consecutive shards of `rows_per_shard` rows under a prefix.
pub struct ShardSetWriter {
    store: Store,
    prefix: String,
    set: String,
    schema: SchemaRef,
    rows_per_shard: u64,
    open: Option<OpenShard>,
    next_row: u64,
    entries: Vec<ShardEntry>,
}

impl ShardSetWriter {
    /// Shards are named `<prefix>/<set>-<index:05>.parquet`.
    pub fn new(
        store: &Store,
        prefix: &str,
        set: &str,
        schema: SchemaRef,
        rows_per_shard: u64,
    ) -> ShardSetWriter {
        assert!(rows_per_shard > 0, "rows_per_shard must be positive");
        ShardSetWriter {
            store: store.clone(),
            prefix: prefix.to_string(),
            set: set.to_string(),
            schema,
            rows_per_shard,
            open: None,
            next_row: 0,
            entries: Vec::new(),
        }
    }

    /// Rows written so far.
    pub fn num_rows(&self) -> u64 {
        self.next_row
    }

    /// Appends rows, cutting shards at the fixed row boundaries.
    pub async fn write(&mut self, batch: &RecordBatch) -> Result<(), StoreError> {
        if batch.schema().fields() != self.schema.fields() {
            return Err(StoreError::Corrupt {
                key: format!("{}/{}", self.prefix, self.set),
                problem: format!(
                    "batch schema does not match the shard set's: expected {:?}, got {:?}",
                    self.schema.fields(),
                    batch.schema().fields()
                ),
            });
        }
        let mut offset = 0usize;
        while offset < batch.num_rows() {
            let open = match &mut self.open {
                Some(open) => open,
                None => self.open.insert(self.start_shard()?),
            };
            let room = (self.rows_per_shard - open.num_rows) as usize;
            let take = room.min(batch.num_rows() - offset);
            let mut done = 0;
            while done < take {
                let rows = ENCODE_SLICE_ROWS.min(take - done);
                open.writer
                    .write(&batch.slice(offset + done, rows))
                    .await
                    .map_err(|source| StoreError::Parquet {
                        key: open.key.clone(),
                        source,
                    })?;
                done += rows;
            }
            open.num_rows += take as u64;
            self.next_row += take as u64;
            offset += take;
            if open.num_rows == self.rows_per_shard {
                self.close_shard().await?;
            }
        }
        Ok(())
    }

    fn start_shard(&self) -> Result<OpenShard, StoreError> {
        let key = format!(
            "{}/{}-{:05}.parquet",
            self.prefix,
            self.set,
            self.entries.len()
        );
        let path = Path::parse(&key).map_err(|error| StoreError::Corrupt {
            key: key.clone(),
            problem: format!("not a valid store key: {error}"),
        })?;
        let sink = HashingWriter {
            inner: BufWriter::new(self.store.object_store().clone(), path),
            hasher: Sha256::new(),
            size_bytes: 0,
        };
        let writer = AsyncArrowWriter::try_new(
            sink,
            self.schema.clone(),
            Some(shard_writer_properties(&self.schema)),
        )
        .map_err(|source| StoreError::Parquet {
            key: key.clone(),
            source,
        })?;
        Ok(OpenShard {
            writer,
            key,
            row_start: self.next_row,
            num_rows: 0,
        })
    }

    async fn close_shard(&mut self) -> Result<(), StoreError> {
        let Some(mut open) = self.open.take() else {
            return Ok(());
        };
        open.writer
            .finish()
            .await
            .map_err(|source| StoreError::Parquet {
                key: open.key.clone(),
                source,
            })?;
        let sink = open.writer.into_inner();
        self.entries.push(ShardEntry {
            set: self.set.clone(),
            key: open.key,
            row_start: open.row_start,
            num_rows: open.num_rows,
            size_bytes: sink.size_bytes,
            sha256: hex::encode(sink.hasher.finalize()),
        });
        Ok(())
    }

    /// Closes the last shard and returns the entries for the manifest. An empty set writes
    /// one empty shard so that readers still find its schema.
    pub async fn finish(mut self) -> Result<Vec<ShardEntry>, StoreError> {
        if self.open.is_none() && self.entries.is_empty() {
            self.open = Some(self.start_shard()?);
        }
        self.close_shard().await?;
        Ok(self.entries)
    }
}

/// Fetches one shard, checks its size and SHA-256 against the manifest entry, and opens a
/// batch reader over it. When `expected_schema` is given, the shard's fields must equal it.
pub async fn read_shard(
    store: &Store,
    entry: &ShardEntry,
    expected_schema: Option<&Schema>,
) -> Result<ParquetRecordBatchReader, StoreError> {
    let bytes = store.get(&entry.key).await?;
    let corrupt = |problem: String| StoreError::Corrupt {
        key: entry.key.clone(),
        problem,
    };
    if bytes.len() as u64 != entry.size_bytes {
        return Err(corrupt(format!(
            "size mismatch: the manifest says {} bytes, the shard has {}",
            entry.size_bytes,
            bytes.len()
        )));
    }
    let checksum = super::sha256_hex(&bytes);
    if checksum != entry.sha256 {
        return Err(corrupt(format!(
            "checksum mismatch: the manifest says sha256 {}, the shard has {checksum}",
            entry.sha256
        )));
    }
    let builder = open_parquet(bytes).map_err(corrupt)?;
    let num_rows = builder.metadata().file_metadata().num_rows();
    if u64::try_from(num_rows).ok() != Some(entry.num_rows) {
        return Err(corrupt(format!(
            "row count mismatch: the manifest says {}, the shard has {num_rows}",
            entry.num_rows
        )));
    }
    if let Some(expected) = expected_schema
        && builder.schema().fields() != expected.fields()
    {
        return Err(corrupt(format!(
            "unexpected schema: expected {:?}, got {:?}",
            expected.fields(),
            builder.schema().fields()
        )));
    }
    builder
        .with_batch_size(READ_BATCH_ROWS)
        .build()
        .map_err(|source| StoreError::Parquet {
            key: entry.key.clone(),
            source,
        })
}

/// Opens Parquet bytes for reading, after checking what the `parquet` crate asserts instead of
/// returning an error: every column chunk's start and length non-negative and inside the
/// file. Found by fuzzing (fuzz/fuzz_targets/text_embeddings.rs): a footer with a negative
/// chunk offset panicked the reader ("column start and length should not be negative"), which
/// would have taken the worker down. The message says what is wrong, without the key.
pub fn open_parquet(bytes: Bytes) -> Result<ParquetRecordBatchReaderBuilder<Bytes>, String> {
    let file_len = bytes.len() as i64;
    let builder = ParquetRecordBatchReaderBuilder::try_new(bytes)
        .map_err(|e| format!("not a readable parquet file: {e}"))?;
    for (index, row_group) in builder.metadata().row_groups().iter().enumerate() {
        for column in row_group.columns() {
            let start = column
                .dictionary_page_offset()
                .unwrap_or_else(|| column.data_page_offset());
            let length = column.compressed_size();
            let inside = start >= 0
                && length >= 0
                && start.checked_add(length).is_some_and(|end| end <= file_len);
            if !inside {
                return Err(format!(
                    "not a readable parquet file: row group {index}, column {}: bytes {start} \
                     to {start} + {length} are not inside the {file_len}-byte file",
                    column.column_path()
                ));
            }
        }
    }
    Ok(builder)
}

/// Reads every batch of the given shards in order, calling `visit` with the row index of the
/// batch's first row. One shard's bytes are in memory at a time.
pub async fn for_each_batch<'a, F>(
    store: &Store,
    shards: impl IntoIterator<Item = &'a ShardEntry>,
    expected_schema: Option<&Schema>,
    mut visit: F,
) -> Result<u64, StoreError>
where
    F: FnMut(u64, &RecordBatch) -> Result<(), StoreError>,
{
    let mut next_row = 0u64;
    for entry in shards {
        if entry.row_start != next_row {
            return Err(StoreError::Corrupt {
                key: entry.key.clone(),
                problem: format!(
                    "expected the shard to start at row {next_row}, it starts at {}",
                    entry.row_start
                ),
            });
        }
        let reader = read_shard(store, entry, expected_schema).await?;
        for batch in reader {
            let batch = batch.map_err(|source| StoreError::Arrow {
                key: entry.key.clone(),
                source,
            })?;
            visit(next_row, &batch)?;
            next_row += batch.num_rows() as u64;
        }
    }
    Ok(next_row)
}
