//! Shard write and read speed and size: a lifted-features shard set of 512-d unit features
//! near 64 cluster centres (like CLIP features of a scene's masks), written through
//! [`ShardSetWriter`] into a temporary folder store, read back and verified. One writer is one
//! core's work (the encoder and zstd run on the writing task).

use super::{Figure, Mode};
use anyhow::Result;
use arrow_array::{ArrayRef, BooleanArray, Float32Array, RecordBatch, UInt8Array, UInt32Array};
use nrgs_schemas::arrow::lifted_schema;
use nrgs_schemas::stage::FeaturePrecision;
use nrgs_store::Store;
use nrgs_store::columns::{feature_array, read_fixed_list_f32};
use nrgs_store::shards::{DEFAULT_ROWS_PER_SHARD, ShardSetWriter, for_each_batch};
use rand::{Rng, SeedableRng};
use std::sync::Arc;
use std::time::Instant;

pub const DIM: usize = 512;
const BATCH_ROWS: usize = 8192;

/// What one precision gave.
#[derive(Debug, Clone, Copy)]
pub struct ShardFigures {
    pub num_shards: usize,
    /// Stored bytes ÷ raw f32 feature bytes.
    pub ratio: f64,
    /// MB/s of f32 feature bytes (generation excluded).
    pub write_mb_s: f64,
    pub read_mb_s: f64,
}

/// One batch of unit-norm features near `centres`.
pub fn batch(
    rng: &mut rand_chacha::ChaCha8Rng,
    centres: &[Vec<f32>],
    start: u32,
    rows: usize,
    precision: FeaturePrecision,
) -> RecordBatch {
    let mut values = Vec::with_capacity(rows * DIM);
    for _ in 0..rows {
        let centre = &centres[rng.random_range(0..centres.len())];
        let row: Vec<f32> = centre
            .iter()
            .map(|c| c + 0.05 * (rng.random::<f32>() - 0.5))
            .collect();
        let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt();
        values.extend(row.iter().map(|v| v / norm));
    }
    let columns: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from_iter_values(start..start + rows as u32)),
        Arc::new(UInt8Array::from(vec![1u8; rows])),
        Arc::new(feature_array(&values, DIM, precision)),
        Arc::new(Float32Array::from_iter_values(
            (0..rows).map(|_| rng.random::<f32>()),
        )),
        Arc::new(Float32Array::from_iter_values(
            (0..rows).map(|_| rng.random::<f32>() * 5.0),
        )),
        Arc::new(UInt32Array::from_iter_values(
            (0..rows).map(|_| rng.random_range(0..150)),
        )),
        Arc::new(BooleanArray::from(vec![false; rows])),
    ];
    RecordBatch::try_new(Arc::new(lifted_schema(DIM as u32, precision)), columns)
        .expect("columns match the lifted schema")
}

/// Writes `num_rows` rows in `precision` under `prefix`, reads them back, and times both.
pub async fn measure(
    store: &Store,
    prefix: &str,
    num_rows: usize,
    precision: FeaturePrecision,
) -> Result<ShardFigures> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let centres: Vec<Vec<f32>> = (0..64)
        .map(|_| (0..DIM).map(|_| rng.random::<f32>() - 0.5).collect())
        .collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let schema = Arc::new(lifted_schema(DIM as u32, precision));
    let mut writer = ShardSetWriter::new(
        store,
        prefix,
        "level_1",
        schema.clone(),
        DEFAULT_ROWS_PER_SHARD,
    );
    let mut generate_seconds = 0.0;
    let started = Instant::now();
    for start in (0..num_rows).step_by(BATCH_ROWS) {
        let rows = BATCH_ROWS.min(num_rows - start);
        let generated = Instant::now();
        let batch = batch(&mut rng, &centres, start as u32, rows, precision);
        generate_seconds += generated.elapsed().as_secs_f64();
        writer.write(&batch).await?;
    }
    let entries = writer.finish().await?;
    let write_seconds = started.elapsed().as_secs_f64() - generate_seconds;
    let stored: u64 = entries.iter().map(|e| e.size_bytes).sum();
    let started = Instant::now();
    let read_rows = for_each_batch(store, &entries, Some(&schema), |_, batch| {
        read_fixed_list_f32(batch.column(2), Some(DIM))
            .map(|_| ())
            .map_err(|problem| nrgs_store::StoreError::Corrupt {
                key: prefix.to_string(),
                problem,
            })
    })
    .await?;
    let read_seconds = started.elapsed().as_secs_f64();
    anyhow::ensure!(
        read_rows as usize == num_rows,
        "read {read_rows} rows of {num_rows}"
    );
    let raw = (num_rows * DIM * 4) as f64;
    Ok(ShardFigures {
        num_shards: entries.len(),
        ratio: stored as f64 / raw,
        write_mb_s: raw / 1e6 / write_seconds,
        read_mb_s: raw / 1e6 / read_seconds,
    })
}

/// The shard rows of the goals table (f16, the lift's default), with f32 printed beside.
pub async fn run(mode: Mode) -> Result<Vec<Figure>> {
    let num_rows = match mode {
        Mode::Short => 200_000,
        Mode::Full => 1_000_000,
    };
    let folder = tempfile::tempdir()?;
    let store = Store::open(&folder.path().display().to_string())?;
    println!(
        "shards: {num_rows} rows x {DIM} dims, shards of {DEFAULT_ROWS_PER_SHARD} rows, one writer"
    );
    let mut figures = Vec::new();
    for precision in [FeaturePrecision::F16, FeaturePrecision::F32] {
        let f = measure(&store, &format!("bench/{precision:?}"), num_rows, precision).await?;
        println!(
            "  {precision:?} + zstd: {} shards, {:.3} of raw f32; write {:.0} MB/s, read + verify + decode {:.0} MB/s (of f32 feature bytes)",
            f.num_shards, f.ratio, f.write_mb_s, f.read_mb_s
        );
        if precision == FeaturePrecision::F16 {
            figures.push(Figure::new(
                format!("f16 + zstd shard write, one writer, {num_rows} rows"),
                format!("{:.0} MB/s of f32 features", f.write_mb_s),
                "≥ 300 MB/s per core",
                Some(f.write_mb_s >= 300.0),
            ));
            figures.push(Figure::new(
                "f16 + zstd shard size",
                format!("{:.3} of raw f32", f.ratio),
                "≤ 0.45",
                Some(f.ratio <= 0.45),
            ));
        }
    }
    Ok(figures)
}
