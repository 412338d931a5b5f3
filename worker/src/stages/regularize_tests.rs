//! Tests of the regularize stage on a `memory://` store: a constructed gaussians artifact
//! (through ingest) and lifted artifacts written directly with chosen targets.

use super::ingest::run_ingest;
use super::lift::level_set;
use super::regularize::*;
use super::{StageContext, StageError};
use crate::formats::cameras_json::write_cameras_json;
use crate::formats::ply::write_gaussian_ply;
use crate::gaussians::GaussianCloud;
use arrow_array::{ArrayRef, BooleanArray, Float32Array, RecordBatch, UInt8Array, UInt32Array};
use bytes::Bytes;
use nrgs_schemas::arrow::lifted_schema;
use nrgs_schemas::artifact::{ArtifactKind, ArtifactLocation, Manifest, dataset_file_key, keys};
use nrgs_schemas::stage::{FeaturePrecision, IngestParams, LiftParams, RegularizeParams, Variant};
use nrgs_schemas::{CameraRecord, CamerasFile, DatasetName, SceneName, Split, Stage};
use nrgs_store::Store;
use nrgs_store::artifact::{ArtifactWriter, CommitDetails};
use nrgs_store::columns::feature_array;
use std::sync::Arc;

const DIM: usize = 16;
const N: usize = 240;

/// Gaussians on a 2D grid; the target feature of a Gaussian is one of four unit vectors by
/// the quadrant of its position (a different assignment per level): a clean, learnable field.
fn cloud() -> GaussianCloud {
    GaussianCloud {
        positions: (0..N)
            .map(|i| [(i % 16) as f32 / 15.0, (i / 16) as f32 / 14.0, 0.0])
            .collect(),
        f_dc: vec![[0.0; 3]; N],
        sh_degree: 0,
        f_rest: vec![],
        opacity_raw: vec![1.0; N],
        scale_raw: vec![[-4.0; 3]; N],
        rotation_raw: vec![[1.0, 0.0, 0.0, 0.0]; N],
    }
}

fn target(gaussian: usize, level: u8) -> Vec<f32> {
    let p = cloud().positions[gaussian];
    let quadrant = usize::from(p[0] > 0.5) + 2 * usize::from(p[1] > 0.5);
    let hot = (quadrant + 4 * usize::from(level - 1)) % DIM;
    (0..DIM).map(|d| if d == hot { 1.0 } else { 0.0 }).collect()
}

async fn scene(store: &Store) -> Manifest {
    let (dataset, scene) = (
        DatasetName::new("toy").unwrap(),
        SceneName::new("r").unwrap(),
    );
    let camera = CameraRecord {
        name: "frame_00001".into(),
        width: 32,
        height: 32,
        fx: 30.0,
        fy: 30.0,
        cx: 16.0,
        cy: 16.0,
        world_to_camera: [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 3.0],
            [0.0, 0.0, 0.0, 1.0],
        ],
        split: Split::Train,
    };
    for (relative, bytes) in [
        ("point_cloud.ply", write_gaussian_ply(&cloud())),
        (
            "cameras.json",
            write_cameras_json(&CamerasFile {
                cameras: vec![camera],
            }),
        ),
    ] {
        store
            .put(
                &dataset_file_key(&dataset, &scene, relative),
                Bytes::from(bytes),
            )
            .await
            .unwrap();
    }
    run_ingest(
        &StageContext::new(store.clone()),
        &dataset,
        &scene,
        &IngestParams::default(),
    )
    .await
    .unwrap()
}

/// Writes a lifted artifact whose level `l` rows are `rows(gaussian, level) -> (feature, v, S0)`.
async fn write_lifted(
    store: &Store,
    gaussians: &Manifest,
    rows: impl Fn(usize, u8) -> (Vec<f32>, f32, f32),
) -> Manifest {
    let params = LiftParams {
        feature_dim: DIM as u32,
        precision: FeaturePrecision::F32,
        ..Default::default()
    };
    let location = ArtifactLocation {
        kind: ArtifactKind::Lifted,
        cache_key: keys::lift(&gaussians.location.cache_key, &params, None),
        ..gaussians.location.clone()
    };
    let mut writer = ArtifactWriter::begin(store, location);
    let schema = Arc::new(lifted_schema(DIM as u32, FeaturePrecision::F32));
    for level in [1u8, 2, 3] {
        let values: Vec<(Vec<f32>, f32, f32)> = (0..N).map(|g| rows(g, level)).collect();
        let features: Vec<f32> = values.iter().flat_map(|v| v.0.clone()).collect();
        let columns: Vec<ArrayRef> = vec![
            Arc::new(UInt32Array::from_iter_values(0..N as u32)),
            Arc::new(UInt8Array::from(vec![level; N])),
            Arc::new(feature_array(&features, DIM, FeaturePrecision::F32)),
            Arc::new(Float32Array::from(
                values.iter().map(|v| v.1).collect::<Vec<_>>(),
            )),
            Arc::new(Float32Array::from(
                values.iter().map(|v| v.2).collect::<Vec<_>>(),
            )),
            Arc::new(UInt32Array::from(vec![1u32; N])),
            Arc::new(BooleanArray::from(vec![false; N])),
        ];
        let mut shards = writer.shard_set(&level_set(level), schema.clone(), 1 << 20);
        shards
            .write(&RecordBatch::try_new(schema.clone(), columns).unwrap())
            .await
            .unwrap();
        writer.add_shards(shards.finish().await.unwrap());
    }
    let outcome = writer
        .commit(CommitDetails {
            stage: Stage::Lift,
            params: serde_json::to_value(&params).unwrap(),
            inputs: vec![gaussians.location.cache_key.clone()],
            dataset_files: vec![],
            producing_job: None,
            summary: serde_json::json!({}),
        })
        .await
        .unwrap();
    outcome.manifest().clone()
}

fn params() -> RegularizeParams {
    RegularizeParams {
        hidden_width: 64,
        num_blocks: 2,
        pe_frequencies: 3,
        epochs: 60,
        batch_size: 96,
        learning_rate: 3e-3,
        precision: FeaturePrecision::F32,
        ..Default::default()
    }
}

fn mean_cosine(predicted: &[f32], wanted: impl Fn(usize) -> Vec<f32>) -> f64 {
    let mut total = 0.0;
    for g in 0..N {
        let p = &predicted[g * DIM..(g + 1) * DIM];
        let t = wanted(g);
        let dot: f32 = p.iter().zip(&t).map(|(a, b)| a * b).sum();
        let norms = p.iter().map(|v| v * v).sum::<f32>().sqrt()
            * t.iter().map(|v| v * v).sum::<f32>().sqrt();
        total += f64::from(dot / norms.max(1e-8));
    }
    total / N as f64
}

/// The shared MLP fits a clean piecewise-constant field (four regions per level, told apart
/// by position and by the level condition). The bound 0.9 leaves room for the few Gaussians
/// on region borders that the smooth MLP blurs; an untrained model scores about 0.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_shared_mlp_fits_clean_lifted_features() {
    let store = Store::open("memory://").unwrap();
    let gaussians = scene(&store).await;
    let lifted = write_lifted(&store, &gaussians, |g, level| (target(g, level), 0.0, 1.0)).await;
    let ctx = StageContext::new(store.clone());
    let manifest = run_regularize(&ctx, &gaussians, &lifted, &params())
        .await
        .unwrap();
    for level in [1u8, 2, 3] {
        let predicted = read_lifted_like(&store, &manifest, level).await;
        let cosine = mean_cosine(&predicted, |g| target(g, level));
        assert!(cosine > 0.9, "level {level}: mean cosine {cosine}");
    }
    let log = &manifest.summary["training_log"]["shared"];
    let first = log[0]["loss"].as_f64().unwrap();
    let last = log[59]["loss"].as_f64().unwrap();
    assert!(last < first / 5.0, "the loss falls: {first} -> {last}");
    assert!(manifest.file(WEIGHTS_FILE).is_some());
}

/// Reads the `feature` column of a regularized level (its first three columns are the
/// lifted layout's).
async fn read_lifted_like(store: &Store, manifest: &Manifest, level: u8) -> Vec<f32> {
    let mut out = Vec::new();
    nrgs_store::shards::for_each_batch(
        store,
        manifest.shards_of(&level_set(level)),
        None,
        |_, batch| {
            out.extend(
                nrgs_store::columns::read_fixed_list_f32(batch.column(2), Some(DIM)).unwrap(),
            );
            Ok(())
        },
    )
    .await
    .unwrap();
    out
}

#[tokio::test]
async fn the_same_seed_gives_the_same_bytes_and_another_seed_does_not() {
    let quick = RegularizeParams {
        epochs: 2,
        ..params()
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let mut checksums = Vec::new();
    for (seed, store_copy) in [
        (0u64, Store::open("memory://").unwrap()),
        (0, Store::open("memory://").unwrap()),
        (1, Store::open("memory://").unwrap()),
    ] {
        // Each run in its own store, so the second is not a cache hit.
        let g = scene(&store_copy).await;
        let l = write_lifted(&store_copy, &g, |g, level| {
            (target(g, level), (g % 7) as f32, 1.0)
        })
        .await;
        let ctx = StageContext::new(store_copy.clone());
        let p = RegularizeParams {
            seed,
            ..quick.clone()
        };
        let manifest = pool
            .install(|| futures::executor::block_on(run_regularize(&ctx, &g, &l, &p)))
            .unwrap();
        checksums.push(
            manifest
                .shards
                .iter()
                .map(|s| s.sha256.clone())
                .collect::<Vec<_>>(),
        );
    }
    assert_eq!(
        checksums[0], checksums[1],
        "same seed and threads: identical shards"
    );
    assert_ne!(checksums[0], checksums[2], "another seed: different shards");
}

#[tokio::test]
async fn the_independent_variant_trains_one_model_per_level() {
    let store = Store::open("memory://").unwrap();
    let gaussians = scene(&store).await;
    let lifted = write_lifted(&store, &gaussians, |g, level| (target(g, level), 0.0, 1.0)).await;
    let p = RegularizeParams {
        variant: Variant::Independent,
        epochs: 2,
        ..params()
    };
    let manifest = run_regularize(&StageContext::new(store.clone()), &gaussians, &lifted, &p)
        .await
        .unwrap();
    let log = manifest.summary["training_log"].as_object().unwrap();
    assert_eq!(
        log.keys().collect::<Vec<_>>(),
        ["level_1", "level_2", "level_3"]
    );
    assert_eq!(manifest.summary["num_training_samples"], 3 * N);
}

#[tokio::test]
async fn bad_inputs_are_refused_clearly() {
    let store = Store::open("memory://").unwrap();
    let gaussians = scene(&store).await;
    let ctx = StageContext::new(store.clone());
    let expect = |error: StageError, needle: &str| {
        assert!(!error.is_retryable());
        let text = error.to_string();
        assert!(text.contains(needle), "expected {needle:?} in {text}");
    };
    let nan = write_lifted(&store, &gaussians, |g, level| {
        let mut f = target(g, level);
        if g == 17 && level == 2 {
            f[3] = f32::NAN;
        }
        (f, 0.0, 1.0)
    })
    .await;
    expect(
        run_regularize(&ctx, &gaussians, &nan, &params())
            .await
            .unwrap_err(),
        "Gaussian 17 has a non-finite target",
    );

    let store = Store::open("memory://").unwrap();
    let gaussians = scene(&store).await;
    let empty = write_lifted(&store, &gaussians, |g, level| {
        (target(g, level), 0.0, if level == 3 { 0.0 } else { 1.0 })
    })
    .await;
    expect(
        run_regularize(&ctx_of(&store), &gaussians, &empty, &params())
            .await
            .unwrap_err(),
        "no Gaussian has a lifted feature",
    );

    let negative = RegularizeParams {
        gamma: -1.0,
        ..params()
    };
    expect(
        run_regularize(&ctx_of(&store), &gaussians, &empty, &negative)
            .await
            .unwrap_err(),
        "gamma must be",
    );

    // A lifted artifact of another scene: its input is not this gaussians artifact.
    let mut other = empty.clone();
    other.inputs = vec![nrgs_schemas::CacheKey::try_from("e".repeat(64)).unwrap()];
    expect(
        run_regularize(&ctx_of(&store), &gaussians, &other, &params())
            .await
            .unwrap_err(),
        "was not lifted from",
    );
}

fn ctx_of(store: &Store) -> StageContext {
    StageContext::new(store.clone())
}
