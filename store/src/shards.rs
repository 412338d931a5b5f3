//! Fixed-row-range zstd Parquet shards, written and read streaming.
//!
//! A shard set (e.g. `level_1`) is cut into shards of `rows_per_shard` rows; each shard is one
//! Parquet file whose bytes are hashed while they are uploaded, so its SHA-256 and size go into
//! the manifest without a second pass. Readers fetch one shard, check its size and checksum
//! against the manifest, then decode it batch by batch: at most one shard's bytes and one
//! batch are in memory at a time.
//!
//! The writer builds each row group from arrow-rs's column writers, except for the f16
//! feature lists, whose pages `half_pages` encodes itself (6–7× the
//! write speed of the Arrow writer's path for them, the same file to every reader); each
//! finished row group is uploaded before the next one is encoded.

use super::{Store, StoreError};
use crate::half_pages::{self, HalfColumnChunk};
use arrow_array::RecordBatch;
use arrow_schema::{DataType, Schema, SchemaRef};
use bytes::Bytes;
use nrgs_schemas::artifact::ShardEntry;
use object_store::buffered::BufWriter;
use object_store::path::Path;
use parquet::arrow::arrow_reader::{ParquetRecordBatchReader, ParquetRecordBatchReaderBuilder};
use parquet::arrow::arrow_writer::{ArrowColumnWriter, ArrowRowGroupWriterFactory, compute_leaves};
use parquet::arrow::{ArrowSchemaConverter, add_encoded_arrow_schema_to_metadata};
use parquet::basic::{Compression, Encoding, ZstdLevel};
use parquet::errors::ParquetError;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::{ColumnPath, SchemaDescriptor};
use sha2::{Digest, Sha256};
use std::sync::Arc;
use tokio::io::AsyncWriteExt;

/// Default rows per shard: 262,144 Gaussians (256 MiB of f16 512-d features before zstd).
pub const DEFAULT_ROWS_PER_SHARD: u64 = 262_144;

/// Rows per Parquet row group: the writer buffers one row group (32 MiB of f16 features).
pub const ROW_GROUP_ROWS: usize = 32_768;

/// Rows per decoded batch when reading.
pub const READ_BATCH_ROWS: usize = 8_192;

/// Rows per `write` call into an Arrow column writer (every column but the f16 lists, which
/// `half_pages` encodes). The Arrow writer turns each call's values into
/// one temporary buffer per leaf; slices this size keep those buffers in the cache instead of
/// allocating fresh pages for every 8k-row batch.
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

impl HashingWriter {
    async fn put(&mut self, bytes: Vec<u8>) -> Result<(), object_store::Error> {
        if bytes.is_empty() {
            return Ok(());
        }
        self.hasher.update(&bytes);
        self.size_bytes += bytes.len() as u64;
        self.inner.put(Bytes::from(bytes)).await
    }
}

/// The row group being encoded: the Arrow writer's column writers for every leaf, and this
/// crate's encoder ([`half_pages`](crate::half_pages)) for the leaves of f16 lists, whose
/// Arrow writers stay unused.
struct RowGroup {
    writers: Vec<ArrowColumnWriter>,
    halves: Vec<Option<HalfColumnChunk>>,
    num_rows: usize,
}

struct OpenShard {
    /// The Parquet file; its buffer holds the bytes not yet uploaded.
    file: SerializedFileWriter<Vec<u8>>,
    columns: ArrowRowGroupWriterFactory,
    row_group: Option<RowGroup>,
    sink: HashingWriter,
    key: String,
    row_start: u64,
    num_rows: u64,
}

impl OpenShard {
    fn start_row_group(&self, plan: &LeafPlan) -> Result<RowGroup, ParquetError> {
        let writers = self
            .columns
            .create_column_writers(self.file.flushed_row_groups().len())?;
        let mut halves = Vec::with_capacity(writers.len());
        for (leaf, half) in plan.half_dims.iter().enumerate() {
            halves.push(match half {
                Some(dim) => Some(HalfColumnChunk::new(
                    self.file.schema_descr().column(leaf),
                    *dim,
                )?),
                None => None,
            });
        }
        Ok(RowGroup {
            writers,
            halves,
            num_rows: 0,
        })
    }

    /// Encodes rows into the open row group (which must have room for them).
    fn encode(&mut self, plan: &LeafPlan, batch: &RecordBatch) -> Result<(), ParquetError> {
        let row_group = match &mut self.row_group {
            Some(row_group) => row_group,
            None => {
                let row_group = self.start_row_group(plan)?;
                self.row_group.insert(row_group)
            }
        };
        for ((field, column), &first_leaf) in plan
            .schema
            .fields()
            .iter()
            .zip(batch.columns())
            .zip(&plan.first_leaf)
        {
            if let Some(half) = &mut row_group.halves[first_leaf] {
                half.push(column.as_ref())?;
                continue;
            }
            let mut done = 0;
            while done < batch.num_rows() {
                let rows = ENCODE_SLICE_ROWS.min(batch.num_rows() - done);
                let slice = column.slice(done, rows);
                for (leaf, column) in compute_leaves(field, &slice)?.iter().enumerate() {
                    row_group.writers[first_leaf + leaf].write(column)?;
                }
                done += rows;
            }
        }
        row_group.num_rows += batch.num_rows();
        Ok(())
    }

    /// Closes the open row group into the file and uploads the file's bytes so far.
    async fn flush_row_group(&mut self) -> Result<(), StoreError> {
        let Some(row_group) = self.row_group.take() else {
            return Ok(());
        };
        let parquet = |source| StoreError::Parquet {
            key: self.key.clone(),
            source,
        };
        let mut writer = self.file.next_row_group().map_err(parquet)?;
        for (column, half) in row_group.writers.into_iter().zip(row_group.halves) {
            match half {
                Some(half) => half.append_to(&mut writer),
                None => column
                    .close()
                    .and_then(|chunk| chunk.append_to_row_group(&mut writer)),
            }
            .map_err(parquet)?;
        }
        writer.close().map_err(parquet)?;
        self.upload().await
    }

    async fn upload(&mut self) -> Result<(), StoreError> {
        let key = self.key.clone();
        self.file.flush().map_err(|error| StoreError::Parquet {
            key: key.clone(),
            source: ParquetError::External(Box::new(error)),
        })?;
        let bytes = std::mem::take(self.file.inner_mut());
        self.sink
            .put(bytes)
            .await
            .map_err(|error| StoreError::from_backend(&key, error))
    }
}

/// Where each field's leaf columns start in the Parquet schema, and which leaves are f16
/// lists (with their length).
struct LeafPlan {
    schema: SchemaRef,
    first_leaf: Vec<usize>,
    half_dims: Vec<Option<usize>>,
}

impl LeafPlan {
    fn new(schema: &SchemaRef, parquet: &SchemaDescriptor) -> LeafPlan {
        let mut first_leaf = Vec::with_capacity(schema.fields().len());
        let mut half_dims = vec![None; parquet.num_columns()];
        let mut leaf = 0;
        for (index, field) in schema.fields().iter().enumerate() {
            first_leaf.push(leaf);
            // A top-level field's leaves are the columns whose paths start at it.
            let leaves = (leaf..parquet.num_columns())
                .take_while(|&l| parquet.get_column_root_idx(l) == index)
                .count();
            if leaves == 1
                && half_pages::is_half_list(field)
                && let DataType::FixedSizeList(_, size) = field.data_type()
            {
                half_dims[leaf] = Some(*size as usize);
            }
            leaf += leaves;
        }
        LeafPlan {
            schema: schema.clone(),
            first_leaf,
            half_dims,
        }
    }
}

/// Writes one shard set as consecutive shards of `rows_per_shard` rows under a prefix.
pub struct ShardSetWriter {
    store: Store,
    prefix: String,
    set: String,
    schema: SchemaRef,
    rows_per_shard: u64,
    open: Option<OpenShard>,
    /// The schema's leaves, worked out at the first write.
    plan: Option<LeafPlan>,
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
            plan: None,
            next_row: 0,
            entries: Vec::new(),
        }
    }

    /// Rows written so far.
    pub fn num_rows(&self) -> u64 {
        self.next_row
    }

    /// Appends rows, cutting shards at the fixed row boundaries and row groups at
    /// [`ROW_GROUP_ROWS`].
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
            let in_group = open.row_group.as_ref().map_or(0, |group| group.num_rows);
            let room =
                ((self.rows_per_shard - open.num_rows) as usize).min(ROW_GROUP_ROWS - in_group);
            let take = room.min(batch.num_rows() - offset);
            let plan = self
                .plan
                .get_or_insert_with(|| LeafPlan::new(&self.schema, open.file.schema_descr()));
            open.encode(plan, &batch.slice(offset, take))
                .map_err(|source| StoreError::Parquet {
                    key: open.key.clone(),
                    source,
                })?;
            open.num_rows += take as u64;
            self.next_row += take as u64;
            offset += take;
            if open.num_rows == self.rows_per_shard {
                self.close_shard().await?;
            } else if in_group + take == ROW_GROUP_ROWS {
                open.flush_row_group().await?;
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
        let parquet = |source| StoreError::Parquet {
            key: key.clone(),
            source,
        };
        // As the Arrow writer opens a file: the Parquet schema from the Arrow one, which the
        // footer also carries (so that readers get fixed-size lists and f16 back).
        let mut properties = shard_writer_properties(&self.schema);
        add_encoded_arrow_schema_to_metadata(&self.schema, &mut properties);
        let parquet_schema = ArrowSchemaConverter::new()
            .convert(&self.schema)
            .map_err(parquet)?;
        let file = SerializedFileWriter::new(
            Vec::new(),
            parquet_schema.root_schema_ptr(),
            Arc::new(properties),
        )
        .map_err(parquet)?;
        let columns =
            ArrowRowGroupWriterFactory::try_new(&file, self.schema.clone()).map_err(parquet)?;
        Ok(OpenShard {
            file,
            columns,
            row_group: None,
            sink: HashingWriter {
                inner: BufWriter::new(self.store.object_store().clone(), path),
                hasher: Sha256::new(),
                size_bytes: 0,
            },
            key,
            row_start: self.next_row,
            num_rows: 0,
        })
    }

    async fn close_shard(&mut self) -> Result<(), StoreError> {
        let Some(mut open) = self.open.take() else {
            return Ok(());
        };
        open.flush_row_group().await?;
        open.file.finish().map_err(|source| StoreError::Parquet {
            key: open.key.clone(),
            source,
        })?;
        open.upload().await?;
        let key = open.key.clone();
        open.sink
            .inner
            .shutdown()
            .await
            .map_err(|error| StoreError::Parquet {
                key,
                source: ParquetError::External(Box::new(error)),
            })?;
        self.entries.push(ShardEntry {
            set: self.set.clone(),
            key: open.key,
            row_start: open.row_start,
            num_rows: open.num_rows,
            size_bytes: open.sink.size_bytes,
            sha256: hex::encode(open.sink.hasher.finalize()),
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
