//! One conformance suite for every backend: `memory://`, a local folder, and `s3://` when
//! `NRGS_TEST_S3_URL` names a bucket (with the `AWS_*` variables of its server set).

use super::artifact::{
    ArtifactWriter, CommitDetails, CommitOutcome, collect_garbage, read_artifact_file,
    read_manifest,
};
use super::columns::{feature_array, read_fixed_list_f32};
use super::shards::for_each_batch;
use super::*;
use arrow_array::{ArrayRef, RecordBatch, UInt32Array};
use nrgs_schemas::artifact::{ArtifactKind, ArtifactLocation, CacheKey};
use nrgs_schemas::stage::FeaturePrecision;
use nrgs_schemas::{DatasetName, SceneName, Stage};

/// Every backend this run can reach, each under a fresh prefix.
fn backends() -> Vec<(String, Store, Option<tempfile::TempDir>)> {
    let mut stores = vec![(
        "memory".to_string(),
        Store::open("memory://").unwrap(),
        None,
    )];
    let folder = tempfile::tempdir().unwrap();
    let url = format!("file://{}", folder.path().join("store").display());
    stores.push(("file".to_string(), Store::open(&url).unwrap(), Some(folder)));
    match std::env::var("NRGS_TEST_S3_URL") {
        Ok(base) => {
            let url = format!(
                "{}/{}",
                base.trim_end_matches('/'),
                uuid::Uuid::new_v4().simple()
            );
            stores.push(("s3".to_string(), Store::open(&url).unwrap(), None));
        }
        Err(_) => eprintln!("store suite: NRGS_TEST_S3_URL not set, s3:// not tested here"),
    }
    stores
}

fn location(key_byte: char) -> ArtifactLocation {
    ArtifactLocation {
        dataset: DatasetName::new("synth").unwrap(),
        scene: SceneName::new("scene_000").unwrap(),
        kind: ArtifactKind::Lifted,
        cache_key: CacheKey::try_from(key_byte.to_string().repeat(64)).unwrap(),
    }
}

fn schema(dim: u32, precision: FeaturePrecision) -> arrow_schema::SchemaRef {
    std::sync::Arc::new(arrow_schema::Schema::new(vec![
        arrow_schema::Field::new("id", arrow_schema::DataType::UInt32, false),
        arrow_schema::Field::new(
            "feature",
            nrgs_schemas::arrow::feature_type(dim, precision),
            false,
        ),
    ]))
}

fn batch(ids: std::ops::Range<u32>, dim: usize, precision: FeaturePrecision) -> RecordBatch {
    let values: Vec<f32> = ids
        .clone()
        .flat_map(|id| (0..dim).map(move |d| (id as f32) + d as f32 / 8.0))
        .collect();
    let columns: Vec<ArrayRef> = vec![
        std::sync::Arc::new(UInt32Array::from_iter_values(ids)),
        std::sync::Arc::new(feature_array(&values, dim, precision)),
    ];
    RecordBatch::try_new(schema(dim as u32, precision), columns).unwrap()
}

fn details() -> CommitDetails {
    CommitDetails {
        stage: Stage::Lift,
        params: serde_json::json!({}),
        inputs: vec![],
        dataset_files: vec![],
        producing_job: Some("job-7".into()),
        summary: serde_json::json!({"num_gaussians": 10}),
    }
}

#[tokio::test]
async fn objects_round_trip_and_missing_keys_are_named() {
    for (name, store, _guard) in backends() {
        store
            .put("a/b.txt", Bytes::from_static(b"hello"))
            .await
            .unwrap();
        assert_eq!(
            store.get("a/b.txt").await.unwrap(),
            Bytes::from_static(b"hello"),
            "{name}"
        );
        assert!(
            !store
                .put_if_absent("a/b.txt", Bytes::from_static(b"x"))
                .await
                .unwrap(),
            "{name}"
        );
        assert!(
            store
                .put_if_absent("a/c.txt", Bytes::from_static(b"x"))
                .await
                .unwrap(),
            "{name}"
        );
        let keys: Vec<String> = store
            .list("a")
            .await
            .unwrap()
            .iter()
            .map(|m| m.location.to_string())
            .collect();
        assert_eq!(keys, ["a/b.txt", "a/c.txt"], "{name}");
        let error = store.get("a/missing.txt").await.unwrap_err();
        assert!(
            matches!(error, StoreError::NotFound { .. }),
            "{name}: {error}"
        );
        assert!(
            error.to_string().contains("a/missing.txt"),
            "{name}: {error}"
        );
        assert_eq!(store.delete_prefix("a").await.unwrap(), 2, "{name}");
        assert!(store.head("a/b.txt").await.unwrap().is_none(), "{name}");
    }
}

/// A local file larger than one 5 MiB part streams in as a multipart upload, byte for byte,
/// with progress up to its size; a rename moves it, leaving nothing at the old key; a missing
/// source file is an error naming it, and nothing appears at the key.
#[tokio::test]
async fn files_stream_in_and_objects_move() {
    let folder = tempfile::tempdir().unwrap();
    let file = folder.path().join("big.bin");
    let content: Vec<u8> = (0..12 * 1024 * 1024 + 17)
        .map(|i: u32| (i % 251) as u8)
        .collect();
    std::fs::write(&file, &content).unwrap();
    for (name, store, _guard) in backends() {
        let mut last = 0;
        let sent = store
            .put_file("staging/x/big.bin", &file, |sent| last = sent)
            .await
            .unwrap();
        assert_eq!(
            (sent, last),
            (content.len() as u64, content.len() as u64),
            "{name}"
        );
        store
            .rename("staging/x/big.bin", "datasets/d/s/big.bin")
            .await
            .unwrap();
        assert_eq!(
            store.get("datasets/d/s/big.bin").await.unwrap().as_ref(),
            content.as_slice(),
            "{name}"
        );
        assert!(
            store.head("staging/x/big.bin").await.unwrap().is_none(),
            "{name}"
        );
        let error = store
            .put_file(
                "staging/x/none.bin",
                &folder.path().join("none.bin"),
                |_| {},
            )
            .await
            .unwrap_err()
            .to_string();
        assert!(error.contains("none.bin"), "{name}: {error}");
        assert!(
            store.head("staging/x/none.bin").await.unwrap().is_none(),
            "{name}"
        );
        store.delete_prefix("datasets").await.unwrap();
    }
}

/// The ids and 8-d features of a shard set, read through [`for_each_batch`] (checking the
/// schema of `precision` when given).
async fn read_back(
    store: &Store,
    entries: &[nrgs_schemas::artifact::ShardEntry],
    precision: Option<FeaturePrecision>,
) -> (Vec<u32>, Vec<f32>) {
    let expected_schema = precision.map(|p| schema(8, p));
    let mut ids = Vec::new();
    let mut features = Vec::new();
    let rows = for_each_batch(store, entries, expected_schema.as_deref(), |_, batch| {
        let column = batch
            .column(0)
            .as_any()
            .downcast_ref::<UInt32Array>()
            .unwrap();
        ids.extend(column.values().iter().copied());
        features.extend(read_fixed_list_f32(batch.column(1), Some(8)).unwrap());
        Ok(())
    })
    .await
    .unwrap();
    assert_eq!(rows as usize, ids.len());
    (ids, features)
}

#[tokio::test]
async fn shards_cut_at_fixed_rows_and_read_back_exactly() {
    for (name, store, _guard) in backends() {
        for precision in [FeaturePrecision::F32, FeaturePrecision::F16] {
            let mut writer = ShardSetWriterFixture::new(&store, precision);
            // 10 rows in batches of 3, 4 and 3 with 4 rows per shard: shards 0..4, 4..8, 8..10.
            writer.0.write(&batch(0..3, 8, precision)).await.unwrap();
            writer.0.write(&batch(3..7, 8, precision)).await.unwrap();
            writer.0.write(&batch(7..10, 8, precision)).await.unwrap();
            let entries = writer.0.finish().await.unwrap();
            let ranges: Vec<(u64, u64)> =
                entries.iter().map(|e| (e.row_start, e.num_rows)).collect();
            assert_eq!(ranges, [(0, 4), (4, 4), (8, 2)], "{name}");
            let (ids, features) = read_back(&store, &entries, Some(precision)).await;
            assert_eq!(ids, (0..10).collect::<Vec<u32>>(), "{name}");
            // Multiples of 1/8 below 16 are exact in f16 as in f32.
            let expected: Vec<f32> = (0..10u32)
                .flat_map(|id| (0..8).map(move |d| id as f32 + d as f32 / 8.0))
                .collect();
            assert_eq!(features, expected, "{name} {precision:?}");
        }
    }
}

#[tokio::test]
async fn float_lists_are_byte_stream_split_without_statistics_and_large_batches_are_sliced() {
    use parquet::basic::Encoding;
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let store = Store::open("memory://").unwrap();
    for precision in [FeaturePrecision::F32, FeaturePrecision::F16] {
        // One batch of 3 encoder slices and a bit, into one shard.
        let rows = 3 * super::shards::ENCODE_SLICE_ROWS as u32 + 7;
        let prefix = format!("split/{precision:?}");
        let mut writer = super::shards::ShardSetWriter::new(
            &store,
            &prefix,
            "level_1",
            schema(8, precision),
            10_000,
        );
        writer.write(&batch(0..rows, 8, precision)).await.unwrap();
        let entries = writer.finish().await.unwrap();
        assert_eq!(entries.len(), 1);
        let (ids, features) = read_back(&store, &entries, None).await;
        assert_eq!(ids, (0..rows).collect::<Vec<u32>>(), "{precision:?}");
        let expected: Vec<f32> = (0..rows)
            .flat_map(|id| (0..8).map(move |d| id as f32 + d as f32 / 8.0))
            .map(|v| match precision {
                FeaturePrecision::F32 => v,
                FeaturePrecision::F16 => half::f16::from_f32(v).to_f32(),
            })
            .collect();
        assert_eq!(features, expected, "{precision:?}");

        let bytes = store.get(&entries[0].key).await.unwrap();
        let reader = SerializedFileReader::new(bytes).unwrap();
        let group = reader.metadata().row_group(0);
        let id = group.column(0);
        let feature = group.column(1);
        assert_eq!(feature.column_path().string(), "feature.list.item");
        assert!(
            feature
                .encodings()
                .any(|e| e == Encoding::BYTE_STREAM_SPLIT),
            "{precision:?}: {:?}",
            feature.encodings().collect::<Vec<_>>()
        );
        assert!(feature.statistics().is_none(), "{precision:?}");
        assert!(!id.encodings().any(|e| e == Encoding::BYTE_STREAM_SPLIT));
        let id_stats = id.statistics().expect("ids keep their statistics");
        assert_eq!(
            id_stats.max_bytes_opt(),
            Some(&(rows - 1).to_le_bytes()[..])
        );
    }
}

struct ShardSetWriterFixture(super::shards::ShardSetWriter);

impl ShardSetWriterFixture {
    fn new(store: &Store, precision: FeaturePrecision) -> Self {
        let prefix = format!("shards/{}", uuid::Uuid::new_v4().simple());
        Self(super::shards::ShardSetWriter::new(
            store,
            &prefix,
            "level_1",
            schema(8, precision),
            4,
        ))
    }
}

#[tokio::test]
async fn attempts_are_invisible_until_the_manifest_and_the_first_commit_wins() {
    for (name, store, _guard) in backends() {
        let location = location('a');
        let mut first = ArtifactWriter::begin(&store, location.clone());
        let mut shards = first.shard_set("level_1", schema(8, FeaturePrecision::F16), 4);
        shards
            .write(&batch(0..6, 8, FeaturePrecision::F16))
            .await
            .unwrap();
        first.add_shards(shards.finish().await.unwrap());
        first
            .put_file("cameras.json", Bytes::from_static(b"{}"))
            .await
            .unwrap();
        assert!(
            read_manifest(&store, &location).await.unwrap().is_none(),
            "{name}: not yet committed"
        );

        let second = ArtifactWriter::begin(&store, location.clone());
        let second_attempt = second.attempt_id().to_string();
        let mut second = second;
        second
            .put_file("cameras.json", Bytes::from_static(b"{\"late\":1}"))
            .await
            .unwrap();

        let committed = first.commit(details()).await.unwrap();
        assert!(matches!(committed, CommitOutcome::Committed(_)), "{name}");
        let late = second.commit(details()).await.unwrap();
        let CommitOutcome::AlreadyCommitted(existing) = late else {
            panic!("{name}: the second commit must not win");
        };
        assert_eq!(
            existing.attempt_id,
            committed.manifest().attempt_id,
            "{name}"
        );
        let leftovers = store
            .list(&location.attempt_prefix(&second_attempt))
            .await
            .unwrap();
        assert!(
            leftovers.is_empty(),
            "{name}: the losing attempt is deleted"
        );

        let manifest = read_manifest(&store, &location).await.unwrap().unwrap();
        assert_eq!(manifest.num_rows_of("level_1"), 6, "{name}");
        assert_eq!(manifest.producing_job.as_deref(), Some("job-7"));
        let file = read_artifact_file(&store, &manifest, "cameras.json")
            .await
            .unwrap();
        assert_eq!(file, Bytes::from_static(b"{}"), "{name}");
    }
}

#[tokio::test]
async fn garbage_collection_keeps_the_committed_and_running_attempts() {
    for (name, store, _guard) in backends() {
        let location = location('b');
        let mut abandoned = ArtifactWriter::begin(&store, location.clone());
        abandoned
            .put_file("x", Bytes::from_static(b"1"))
            .await
            .unwrap();
        let mut running = ArtifactWriter::begin(&store, location.clone());
        running
            .put_file("x", Bytes::from_static(b"2"))
            .await
            .unwrap();
        let running_id = running.attempt_id().to_string();
        let mut winner = ArtifactWriter::begin(&store, location.clone());
        winner
            .put_file("x", Bytes::from_static(b"3"))
            .await
            .unwrap();
        winner.commit(details()).await.unwrap();
        assert_eq!(
            collect_garbage(&store, &location, &[&running_id])
                .await
                .unwrap(),
            1,
            "{name}"
        );
        assert_eq!(
            collect_garbage(&store, &location, &[]).await.unwrap(),
            1,
            "{name}"
        );
        let manifest = read_manifest(&store, &location).await.unwrap().unwrap();
        assert_eq!(
            read_artifact_file(&store, &manifest, "x").await.unwrap(),
            Bytes::from_static(b"3")
        );
    }
}

#[tokio::test]
async fn corrupt_shards_and_manifests_are_refused_with_the_key() {
    for (name, store, _guard) in backends() {
        let location = location('c');
        let mut writer = ArtifactWriter::begin(&store, location.clone());
        let mut shards = writer.shard_set("level_1", schema(8, FeaturePrecision::F32), 100);
        shards
            .write(&batch(0..5, 8, FeaturePrecision::F32))
            .await
            .unwrap();
        writer.add_shards(shards.finish().await.unwrap());
        let manifest = writer.commit(details()).await.unwrap().manifest().clone();
        let entry = &manifest.shards[0];

        // Flip one byte of the shard: the checksum catches it.
        let mut bytes = store.get(&entry.key).await.unwrap().to_vec();
        let middle = bytes.len() / 2;
        bytes[middle] ^= 0xff;
        store.put(&entry.key, Bytes::from(bytes)).await.unwrap();
        let error = super::shards::read_shard(&store, entry, None)
            .await
            .unwrap_err();
        let text = error.to_string();
        assert!(
            text.contains("checksum mismatch") && text.contains(&entry.key),
            "{name}: {text}"
        );

        // A manifest that is not JSON, and one that points outside its attempt.
        store
            .put(&location.manifest_key(), Bytes::from_static(b"{not json"))
            .await
            .unwrap();
        let text = read_manifest(&store, &location)
            .await
            .unwrap_err()
            .to_string();
        assert!(
            text.contains("not a valid manifest") && text.contains("manifest.json"),
            "{name}: {text}"
        );
        let mut outside = manifest.clone();
        outside.shards[0].key = "elsewhere/x.parquet".into();
        store
            .put(
                &location.manifest_key(),
                Bytes::from(serde_json::to_vec(&outside).unwrap()),
            )
            .await
            .unwrap();
        let text = read_manifest(&store, &location)
            .await
            .unwrap_err()
            .to_string();
        assert!(
            text.contains("outside the committed attempt"),
            "{name}: {text}"
        );
    }
}

#[test]
fn bad_urls_are_explained() {
    let error = Store::open("ftp://host/x").unwrap_err().to_string();
    assert!(
        error.contains("expected a file://, s3:// or memory://"),
        "{error}"
    );
    let error = Store::open("s3:///nobucket").unwrap_err().to_string();
    assert!(error.contains("store url"), "{error}");
}

/// One attempt of writing an artifact (6 rows in shards of 4, a file) and committing it.
async fn write_artifact(store: &Store, location: &ArtifactLocation) -> Result<(), StoreError> {
    let mut writer = ArtifactWriter::begin(store, location.clone());
    let mut shards = writer.shard_set("level_1", schema(8, FeaturePrecision::F16), 4);
    shards.write(&batch(0..6, 8, FeaturePrecision::F16)).await?;
    writer.add_shards(shards.finish().await?);
    writer
        .put_file("cameras.json", Bytes::from_static(b"{}"))
        .await?;
    writer.commit(details()).await?;
    Ok(())
}

/// Under a store that fails 30 % of its reads and writes and stalls some: the store's own
/// retries carry most calls through; a call that still fails is a retryable error (the job
/// retries it); and whatever happened, a manifest that exists names shards and files that all
/// read back with their checksums: never a half-visible artifact.
#[tokio::test]
async fn injected_faults_are_retried_or_retryable_and_never_half_visible() {
    for (name, store, _guard) in backends() {
        let plan = faults::FaultPlan {
            put: 0.3,
            get: 0.3,
            stall: 0.05,
            stall_for: std::time::Duration::from_millis(20),
            seed: 11,
        };
        let (faulty, counts) = store.with_faults(plan);
        let (mut committed, mut failed) = (0, 0);
        for index in 0..12u8 {
            let location = location(b"0123456789cdef"[usize::from(index)] as char);
            let mut outcome = write_artifact(&faulty, &location).await;
            // The job's retry, as a worker's requeued attempt would do it.
            for _ in 0..5 {
                match &outcome {
                    Err(error) if error.is_retryable() => {
                        outcome = write_artifact(&faulty, &location).await;
                    }
                    _ => break,
                }
            }
            match outcome {
                Ok(()) => committed += 1,
                Err(error) => {
                    assert!(error.is_retryable(), "{name}: {error}");
                    failed += 1;
                }
            }
            // Read back through the fault-free store: all or nothing.
            if let Some(manifest) = read_manifest(&store, &location).await.unwrap() {
                let rows =
                    for_each_batch(&store, manifest.shards_of("level_1"), None, |_, _| Ok(()))
                        .await
                        .unwrap_or_else(|e| panic!("{name}: a committed shard does not read: {e}"));
                assert_eq!(rows, 6, "{name}");
                read_artifact_file(&store, &manifest, "cameras.json")
                    .await
                    .unwrap_or_else(|e| panic!("{name}: a committed file does not read: {e}"));
            }
        }
        let injected = counts
            .failed_puts
            .load(std::sync::atomic::Ordering::Relaxed)
            + counts
                .failed_gets
                .load(std::sync::atomic::Ordering::Relaxed);
        eprintln!(
            "{name}: {committed} committed, {failed} failed after retries; {injected} faults \
             injected, {} stalls",
            counts.stalls.load(std::sync::atomic::Ordering::Relaxed)
        );
        assert!(
            injected >= 10,
            "{name}: the plan injected faults ({injected})"
        );
        assert!(
            committed >= 10,
            "{name}: retries carried most writes ({committed})"
        );
    }
}

/// A non-retryable error is not retried: a bad key fails at once, naming it.
#[tokio::test]
async fn errors_that_retrying_cannot_help_fail_at_once() {
    let store = Store::open("memory://").unwrap();
    let started = std::time::Instant::now();
    let error = store.get("a//b").await.unwrap_err();
    assert!(!error.is_retryable());
    assert!(error.to_string().contains("a//b"), "{error}");
    let error = store.get("missing").await.unwrap_err();
    assert!(matches!(error, StoreError::NotFound { .. }), "{error}");
    assert!(started.elapsed() < std::time::Duration::from_millis(20));
}

/// What workers are told: a folder as its absolute path, an S3 URL without a trailing `/`, an
/// in-memory store as `memory://` (the lease benchmark once wrote to a `memory:` folder).
#[test]
fn shareable_urls_keep_the_scheme_and_make_folders_absolute() {
    assert_eq!(Store::shareable_url("memory://").unwrap(), "memory://");
    assert_eq!(
        Store::shareable_url("s3://bucket/prefix/").unwrap(),
        "s3://bucket/prefix"
    );
    let folder = tempfile::tempdir().unwrap();
    let relative = folder.path().join("a").join("..").join("store");
    let shared = Store::shareable_url(relative.to_str().unwrap()).unwrap();
    assert_eq!(
        std::path::Path::new(&shared),
        std::fs::canonicalize(folder.path()).unwrap().join("store")
    );
    assert!(Store::open(&Store::shareable_url("memory://").unwrap()).is_ok());
}

/// The shard writer encodes f16 lists itself (`half_pages`) and everything else through
/// arrow-rs's column writers; its file must read as the Arrow writer's file of the same rows
/// and properties does: the same Arrow schema (fixed-size lists of f16 back), values, row
/// groups and rows, and per column chunk the same compression, encodings and value count.
/// Rows: several row groups, a last partial one, and pages split inside batches.
#[tokio::test]
async fn our_f16_pages_read_as_the_arrow_writers_do() {
    use parquet::arrow::ArrowWriter;
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let store = Store::open("memory://").unwrap();
    let (dim, rows) = (48usize, 2 * super::shards::ROW_GROUP_ROWS as u32 + 1_234);
    let schema = schema(dim as u32, FeaturePrecision::F16);
    let batches: Vec<RecordBatch> = (0..rows)
        .step_by(5_000)
        .map(|start| batch(start..(start + 5_000).min(rows), dim, FeaturePrecision::F16))
        .collect();
    let mut writer =
        super::shards::ShardSetWriter::new(&store, "ours", "level_1", schema.clone(), 1 << 20);
    for batch in &batches {
        writer.write(batch).await.unwrap();
    }
    let entries = writer.finish().await.unwrap();
    let ours = store.get(&entries[0].key).await.unwrap();
    let mut theirs = Vec::new();
    let mut arrow = ArrowWriter::try_new(
        &mut theirs,
        schema.clone(),
        Some(super::shards::shard_writer_properties(&schema)),
    )
    .unwrap();
    for batch in &batches {
        arrow.write(batch).unwrap();
    }
    arrow.close().unwrap();
    let theirs = bytes::Bytes::from(theirs);

    let read = |file: &bytes::Bytes| {
        let reader = ParquetRecordBatchReaderBuilder::try_new(file.clone())
            .unwrap()
            .build()
            .unwrap();
        let schema = arrow_array::RecordBatchReader::schema(&reader);
        (
            schema,
            reader.map(Result::unwrap).collect::<Vec<RecordBatch>>(),
        )
    };
    let (our_schema, our_batches) = read(&ours);
    let (their_schema, their_batches) = read(&theirs);
    assert_eq!(our_schema, their_schema);
    assert_eq!(our_batches, their_batches);
    let values = |batches: &[RecordBatch]| {
        let mut features = Vec::new();
        for batch in batches {
            features.extend(read_fixed_list_f32(batch.column(1), Some(dim)).unwrap());
        }
        features
    };
    assert_eq!(values(&our_batches), values(&batches));
    assert_eq!(
        our_batches.iter().map(RecordBatch::num_rows).sum::<usize>(),
        rows as usize
    );

    let ours = SerializedFileReader::new(ours).unwrap();
    let theirs = SerializedFileReader::new(theirs).unwrap();
    let (ours, theirs) = (ours.metadata(), theirs.metadata());
    assert_eq!(ours.num_row_groups(), 3);
    assert_eq!(ours.num_row_groups(), theirs.num_row_groups());
    assert_eq!(
        ours.file_metadata().key_value_metadata(),
        theirs.file_metadata().key_value_metadata()
    );
    for (our_group, their_group) in ours.row_groups().iter().zip(theirs.row_groups()) {
        assert_eq!(our_group.num_rows(), their_group.num_rows());
        for (our_chunk, their_chunk) in our_group.columns().iter().zip(their_group.columns()) {
            assert_eq!(our_chunk.column_path(), their_chunk.column_path());
            assert_eq!(our_chunk.compression(), their_chunk.compression());
            assert_eq!(our_chunk.num_values(), their_chunk.num_values());
            assert_eq!(
                our_chunk.encodings().collect::<Vec<_>>(),
                their_chunk.encodings().collect::<Vec<_>>(),
                "{}",
                our_chunk.column_path()
            );
            assert_eq!(
                our_chunk.statistics().is_some(),
                their_chunk.statistics().is_some()
            );
        }
    }
}
