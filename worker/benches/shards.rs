//! Storage benchmark: Parquet shard write and read MB/s, and bytes per Gaussian for f16+zstd
//! against raw f32, for 512-d unit features (lifted-features layout). Not a test: run with
//! `cargo bench -p nrgs-worker --bench shards` (`NRGS_BENCH_ROWS` sets the row count,
//! default 1,000,000; `NRGS_BENCH_STORE` a store URL, default a temporary folder).

use arrow_array::{ArrayRef, BooleanArray, Float32Array, RecordBatch, UInt8Array, UInt32Array};
use nrgs_schemas::arrow::lifted_schema;
use nrgs_schemas::stage::FeaturePrecision;
use nrgs_store::Store;
use nrgs_store::columns::{feature_array, read_fixed_list_f32};
use nrgs_store::shards::{DEFAULT_ROWS_PER_SHARD, ShardSetWriter, for_each_batch};
use rand::{Rng, SeedableRng};
use std::sync::Arc;
use std::time::Instant;

const DIM: usize = 512;
const BATCH_ROWS: usize = 8192;

/// Unit-norm features near a few cluster centres, like CLIP features of a scene's masks.
fn batch(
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
    RecordBatch::try_new(Arc::new(lifted_schema(DIM as u32, precision)), columns).unwrap()
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let num_rows: usize = std::env::var("NRGS_BENCH_ROWS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1_000_000);
    let folder = tempfile::tempdir().unwrap();
    let url =
        std::env::var("NRGS_BENCH_STORE").unwrap_or_else(|_| folder.path().display().to_string());
    let store = Store::open(&url).unwrap();
    println!(
        "storage benchmark: {} | store {url} | {num_rows} rows x {DIM} dims, shards of {DEFAULT_ROWS_PER_SHARD} rows",
        nrgs_worker::machine::describe()
    );
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let centres: Vec<Vec<f32>> = (0..64)
        .map(|_| (0..DIM).map(|_| rng.random::<f32>() - 0.5).collect())
        .collect();
    let raw_f32_bytes = (num_rows * DIM * 4) as f64;
    for precision in [FeaturePrecision::F16, FeaturePrecision::F32] {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let prefix = format!("bench/{precision:?}");
        let schema = Arc::new(lifted_schema(DIM as u32, precision));
        let mut writer = ShardSetWriter::new(
            &store,
            &prefix,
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
            writer.write(&batch).await.unwrap();
        }
        let entries = writer.finish().await.unwrap();
        let write_seconds = started.elapsed().as_secs_f64() - generate_seconds;
        let stored: u64 = entries.iter().map(|e| e.size_bytes).sum();
        let started = Instant::now();
        let mut checksum = 0f64;
        let read_rows = for_each_batch(&store, &entries, Some(&schema), |_, batch| {
            let values = read_fixed_list_f32(batch.column(2), Some(DIM)).unwrap();
            checksum += f64::from(values[0]);
            Ok(())
        })
        .await
        .unwrap();
        let read_seconds = started.elapsed().as_secs_f64();
        assert_eq!(read_rows as usize, num_rows);
        let logical_mb = raw_f32_bytes / 1e6;
        println!(
            "{precision:?}+zstd: {} shards, {:.0} bytes/gaussian stored (raw f32 {} bytes/gaussian, ratio {:.3}); \
             write {:.1} s = {:.0} MB/s of f32 features ({:.0} MB/s stored); read+verify+decode to f32 {:.1} s = {:.0} MB/s (checksum {checksum:.3})",
            entries.len(),
            stored as f64 / num_rows as f64,
            DIM * 4,
            stored as f64 / raw_f32_bytes,
            write_seconds,
            logical_mb / write_seconds,
            stored as f64 / 1e6 / write_seconds,
            read_seconds,
            logical_mb / read_seconds,
        );
        store.delete_prefix(&prefix).await.unwrap();
    }
}
