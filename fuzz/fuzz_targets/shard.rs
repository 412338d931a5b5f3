//! A Parquet shard as a reader meets it: stored with a manifest entry of its true size and
//! SHA-256 (so the bytes reach the decoder), read with the gaussians schema, every batch
//! decoded.
#![no_main]
use futures::executor::block_on;
use nrgs_schemas::artifact::ShardEntry;
use nrgs_store::Store;
use sha2::{Digest, Sha256};

libfuzzer_sys::fuzz_target!(|bytes: &[u8]| {
    let store = Store::open("memory://").unwrap();
    let key = "artifacts/d/s/gaussians/k/attempts/a/gaussians-00000.parquet";
    block_on(store.put(key, bytes::Bytes::copy_from_slice(bytes))).unwrap();
    let entry = ShardEntry {
        set: "gaussians".into(),
        key: key.into(),
        row_start: 0,
        num_rows: 1 << 20,
        size_bytes: bytes.len() as u64,
        sha256: hex::encode(Sha256::digest(bytes)),
    };
    for schema in [Some(nrgs_schemas::arrow::gaussians_schema()), None] {
        if let Ok(reader) = block_on(nrgs_store::shards::read_shard(&store, &entry, schema.as_ref())) {
            for batch in reader.take(64) {
                let Ok(batch) = batch else { break };
                if let Some(column) = batch.column_by_name("position") {
                    let _ = nrgs_store::columns::read_fixed_list_f32(column.as_ref(), Some(3));
                }
            }
        }
    }
});
