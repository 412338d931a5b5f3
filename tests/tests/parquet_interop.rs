//! Shards written by the worker are read by pyarrow, an independent Parquet reader.
//! Runs wherever `python3 -c "import pyarrow"` works; `.ci/run` installs pyarrow, and under
//! `CI=true` a missing pyarrow is a failure, not a skip.

use arrow_array::{ArrayRef, RecordBatch, UInt32Array};
use nrgs_schemas::arrow::lifted_schema;
use nrgs_schemas::stage::FeaturePrecision;
use nrgs_store::Store;
use nrgs_store::columns::feature_array;
use nrgs_store::shards::ShardSetWriter;
use std::process::Command;
use std::sync::Arc;

#[tokio::test]
async fn pyarrow_reads_lifted_shards_with_f16_features() {
    if !nrgs_tests::python_has("pyarrow") {
        return;
    }
    let folder = tempfile::tempdir().unwrap();
    let store = Store::open(folder.path().to_str().unwrap()).unwrap();
    let dim = 512usize;
    let num_rows = 1000u32;
    let features: Vec<f32> = (0..num_rows as usize * dim)
        .map(|i| ((i % 97) as f32 - 48.0) / 64.0)
        .collect();
    let n = num_rows as usize;
    let columns: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from_iter_values(0..num_rows)),
        Arc::new(arrow_array::UInt8Array::from(vec![2u8; n])),
        Arc::new(feature_array(&features, dim, FeaturePrecision::F16)),
        Arc::new(arrow_array::Float32Array::from(vec![0.5f32; n])),
        Arc::new(arrow_array::Float32Array::from(vec![1.0f32; n])),
        Arc::new(UInt32Array::from(vec![3u32; n])),
        Arc::new(arrow_array::BooleanArray::from(vec![false; n])),
    ];
    let schema = Arc::new(lifted_schema(dim as u32, FeaturePrecision::F16));
    let batch = RecordBatch::try_new(schema.clone(), columns).unwrap();
    let mut writer = ShardSetWriter::new(&store, "check", "level_2", schema, 600);
    writer.write(&batch).await.unwrap();
    let entries = writer.finish().await.unwrap();
    assert_eq!(entries.len(), 2);

    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/python/read_shard.py");
    let path = folder.path().join(&entries[1].key);
    let output = Command::new("python3")
        .arg(script)
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "pyarrow failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(report["num_rows"], 400);
    assert_eq!(report["fields"]["id"], "uint32");
    assert_eq!(report["fields"]["level"], "uint8");
    assert_eq!(
        report["fields"]["feature"],
        "fixed_size_list<item: halffloat not null>[512]"
    );
    assert_eq!(report["fields"]["pruned"], "bool");
    assert_eq!(report["compression"], "ZSTD");
    let ids: Vec<u64> = report["ids"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert_eq!(ids, (600..1000).collect::<Vec<u64>>());
    // Values k/64 for |k| ≤ 48 are exact in f16, so pyarrow must see exactly what we wrote.
    let first: Vec<f32> = report["first_feature"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() as f32)
        .collect();
    assert_eq!(first, features[600 * dim..601 * dim].to_vec());
    let last: Vec<f32> = report["last_feature"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() as f32)
        .collect();
    assert_eq!(last, features[999 * dim..1000 * dim].to_vec());
}
