//! Storage benchmark (`nrgs_worker::bench::shards`): writes and reads a lifted-features shard
//! set of 512-d unit features near 64 cluster centres (`NRGS_BENCH_ROWS`, default 1,000,000
//! rows; `NRGS_BENCH_STORE`, default a temporary folder), in shards of 262,144 rows, for f16 and
//! f32 features. Run with `cargo bench -p nrgs-worker --bench shards`.

use nrgs_schemas::stage::FeaturePrecision;
use nrgs_store::Store;
use nrgs_store::shards::DEFAULT_ROWS_PER_SHARD;
use nrgs_worker::bench::shards::{DIM, measure};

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
    for precision in [FeaturePrecision::F16, FeaturePrecision::F32] {
        let f = measure(&store, &format!("bench/{precision:?}"), num_rows, precision)
            .await
            .unwrap();
        println!(
            "{precision:?}+zstd: {} shards, {:.0} bytes/gaussian stored (raw f32 {} bytes/gaussian, ratio {:.3}); \
             write {:.0} MB/s of f32 features; read+verify+decode to f32 {:.0} MB/s",
            f.num_shards,
            f.ratio * (DIM * 4) as f64,
            DIM * 4,
            f.ratio,
            f.write_mb_s,
            f.read_mb_s,
        );
    }
}
