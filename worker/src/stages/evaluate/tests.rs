//! The evaluate stage end to end on a constructed scene in a `memory://` store: a plane of
//! Gaussians with two objects ("apple" on the left, "banana" on the right) on a table, five
//! training views with 512-d LangSplat features, two annotated test views (and one without a
//! label); then its bad inputs. The CLI's test reuses the fixture.

use super::*;
use crate::stages::ingest::run_ingest;
use crate::stages::lift::run_lift;
use arrow_array::{RecordBatch, UInt8Array, UInt32Array};
use nrgs_schemas::Split;
use nrgs_schemas::arrow::regularized_schema;
use nrgs_schemas::artifact::{ArtifactKind, ArtifactLocation, CacheKey, dataset_file_key};
use nrgs_schemas::stage::{FeaturePrecision, IngestParams, LiftParams, Protocol};
use nrgs_store::Store;
use nrgs_store::columns::feature_array;

use super::test_support::*;

/// Ingest and lift of the stored scene.
async fn prepare(store: &Store) -> (StageContext, Manifest, Manifest) {
    let ctx = StageContext::new(store.clone());
    let (dataset, scene) = names();
    let gaussians = run_ingest(&ctx, &dataset, &scene, &IngestParams::default())
        .await
        .unwrap();
    let params = LiftParams {
        feature_dim: DIM as u32,
        precision: FeaturePrecision::F32,
        ..Default::default()
    };
    let lifted = run_lift(&ctx, &gaussians, &params).await.unwrap();
    (ctx, gaussians, lifted)
}

#[tokio::test]
async fn clean_features_segment_and_localize_the_objects() {
    let store = Store::open("memory://").unwrap();
    put_scene(&store).await;
    let (ctx, gaussians, lifted) = prepare(&store).await;
    let params = EvaluateParams::default();
    let dump = tempfile::tempdir().unwrap();
    let options = EvaluateOptions {
        dump_dir: Some(dump.path().to_path_buf()),
        ..Default::default()
    };
    let manifest = run_evaluate_with(
        &ctx,
        &gaussians,
        &lifted,
        &lifted,
        BASELINE_TRIAL,
        &params,
        &options,
    )
    .await
    .unwrap();
    let evaluation = scene_evaluation(&manifest).unwrap();
    eprintln!(
        "constructed scene, clean features: mIoU {:.4}, localization {:.4} over {} pairs; rows {:?}",
        evaluation.figures.miou,
        evaluation.figures.localization_accuracy,
        evaluation.figures.num_pairs,
        evaluation.rows
    );
    assert_eq!(evaluation.figures.num_pairs, 4);
    assert_eq!(
        (evaluation.num_frames, evaluation.num_unlabelled_test_views),
        (2, 1)
    );
    assert_eq!(
        evaluation.num_gaussians_rendered,
        61 * 41,
        "the 3 pruned gaussians are left out"
    );
    assert!(evaluation.pixel_norm);
    assert!(evaluation.figures.miou > 0.8, "{}", evaluation.figures.miou);
    assert_eq!(evaluation.figures.localization_accuracy, 1.0);
    assert!(
        evaluation
            .rows
            .iter()
            .all(|r| r.max_relevancy > 0.9 && (1..=3).contains(&r.seg_level))
    );
    // The artifact: one metrics row per pair, a heatmap per pair, the dumps.
    assert_eq!(manifest.num_rows_of(METRICS_SET), 4);
    for name in ["relevancy/frame_00100_0.png", "relevancy/frame_00101_1.png"] {
        assert!(manifest.file(name).is_some(), "{name}");
    }
    for name in [
        "relevancy_frame_00100_0_1.npy",
        "relevancy_frame_00101_1_3.npy",
        "gt_frame_00100_1.npy",
        "results.json",
    ] {
        assert!(dump.path().join(name).exists(), "{name}");
    }
    let raw = crate::formats::npy::read_npy(
        &std::fs::read(dump.path().join("relevancy_frame_00100_0_3.npy")).unwrap(),
        "r",
    )
    .unwrap();
    assert_eq!(raw.shape, [HEIGHT as usize, WIDTH as usize]);
    let results: Vec<serde_json::Value> =
        serde_json::from_slice(&std::fs::read(dump.path().join("results.json")).unwrap()).unwrap();
    assert_eq!(results.len(), 4);
    assert_eq!(results[1]["query"], "banana");
    assert_eq!(results[1]["query_index"], 1);
    // A second run without dumps is a cache hit.
    let again = run_evaluate(&ctx, &gaussians, &lifted, &lifted, BASELINE_TRIAL, &params)
        .await
        .unwrap();
    assert_eq!(again.attempt_id, manifest.attempt_id);

    // Without pixel_norm and with the pruned gaussians: recorded, and still good here.
    let other = EvaluateParams {
        pixel_norm: false,
        include_pruned: true,
        ..Default::default()
    };
    let manifest = run_evaluate(&ctx, &gaussians, &lifted, &lifted, BASELINE_TRIAL, &other)
        .await
        .unwrap();
    let evaluation = scene_evaluation(&manifest).unwrap();
    assert!(!evaluation.pixel_norm);
    assert_eq!(evaluation.num_gaussians_rendered, 61 * 41 + 3);
    assert!(evaluation.figures.miou > 0.8, "{}", evaluation.figures.miou);
}

/// The test scene's features span few dimensions: rendering their coordinates in the span
/// gives the outcomes of rendering all channels.
#[tokio::test]
async fn span_coordinates_give_the_figures_of_the_full_render() {
    let store = Store::open("memory://").unwrap();
    put_scene(&store).await;
    let (ctx, gaussians, lifted) = prepare(&store).await;
    let params = EvaluateParams::default();
    let evaluate = async |full_render: bool| {
        let options = EvaluateOptions {
            full_render,
            ..Default::default()
        };
        let (evaluation, _) = evaluate_scene(
            &ctx,
            &gaussians,
            &lifted,
            &lifted,
            BASELINE_TRIAL,
            &params,
            &options,
        )
        .await
        .unwrap();
        evaluation
    };
    let (span, full) = (evaluate(false).await, evaluate(true).await);
    assert!(
        span.subspace_ranks
            .iter()
            .all(|rank| rank.is_some_and(|r| r < DIM / 4)),
        "{:?}",
        span.subspace_ranks
    );
    assert_eq!(full.subspace_ranks, [None; 3]);
    assert_eq!(span.rows.len(), full.rows.len());
    for (a, b) in span.rows.iter().zip(&full.rows) {
        assert_eq!(
            (a.seg_level, a.loc_level, a.hit),
            (b.seg_level, b.loc_level, b.hit)
        );
        assert!((a.iou - b.iou).abs() < 1e-9, "{} vs {}", a.iou, b.iou);
        assert!((a.max_relevancy - b.max_relevancy).abs() < 1e-5);
    }
}

/// Writes a regularized artifact holding the lifted features of every level (f16) under
/// its own key.
async fn regularized_copy(store: &Store, lifted: &Manifest) -> Manifest {
    let location = ArtifactLocation {
        kind: ArtifactKind::Regularized,
        cache_key: CacheKey::try_from("ab".repeat(32)).unwrap(),
        ..lifted.location.clone()
    };
    let mut writer = ArtifactWriter::begin(store, location);
    let n = lifted.num_rows_of("level_1") as usize;
    let schema = Arc::new(regularized_schema(DIM as u32, FeaturePrecision::F16));
    for level in LEVELS {
        let (features, dim) = read_feature_level(store, lifted, level, n).await.unwrap();
        let mut shards =
            writer.shard_set(&crate::stages::lift::level_set(level), schema.clone(), 1000);
        let batch = RecordBatch::try_new(
            schema.clone(),
            vec![
                Arc::new(UInt32Array::from_iter_values(0..n as u32)),
                Arc::new(UInt8Array::from(vec![level; n])),
                Arc::new(feature_array(&features, dim, FeaturePrecision::F16)),
            ],
        )
        .unwrap();
        shards.write(&batch).await.unwrap();
        writer.add_shards(shards.finish().await.unwrap());
    }
    let details = CommitDetails {
        stage: Stage::Regularize,
        params: serde_json::json!({}),
        inputs: vec![],
        dataset_files: vec![],
        producing_job: None,
        summary: serde_json::json!({}),
    };
    writer.commit(details).await.unwrap().manifest().clone()
}

#[tokio::test]
async fn regularized_features_are_read_by_the_same_reader() {
    let store = Store::open("memory://").unwrap();
    put_scene(&store).await;
    let (ctx, gaussians, lifted) = prepare(&store).await;
    let regularized = regularized_copy(&store, &lifted).await;
    let params = EvaluateParams::default();
    let baseline = run_evaluate(&ctx, &gaussians, &lifted, &lifted, BASELINE_TRIAL, &params)
        .await
        .unwrap();
    let trial = run_evaluate(&ctx, &gaussians, &lifted, &regularized, "copy", &params)
        .await
        .unwrap();
    assert_ne!(baseline.location, trial.location);
    let (a, b) = (
        scene_evaluation(&baseline).unwrap(),
        scene_evaluation(&trial).unwrap(),
    );
    assert_eq!(b.trial, "copy");
    // f16 rounding of unit-ish features moves the relevancy a little, not the outcome.
    for (x, y) in a.rows.iter().zip(&b.rows) {
        assert_eq!(
            (x.seg_level, x.loc_level, x.hit),
            (y.seg_level, y.loc_level, y.hit)
        );
        assert!((x.iou - y.iou).abs() < 0.02, "{} vs {}", x.iou, y.iou);
    }
    // The gaussians artifact is no feature source.
    let error = read_feature_level(&store, &gaussians, 1, 10)
        .await
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("expected a lifted or regularized artifact"),
        "{error}"
    );
}

/// Runs the evaluation after replacing the first test view's label file.
async fn evaluate_with_label(label: Vec<u8>) -> Result<SceneEvaluation, String> {
    let store = Store::open("memory://").unwrap();
    put_scene(&store).await;
    let (dataset, scene) = names();
    let key = dataset_file_key(&dataset, &scene, "label/frame_00100.json");
    store.put(&key, Bytes::from(label)).await.unwrap();
    let (ctx, gaussians, lifted) = prepare(&store).await;
    let result = run_evaluate(
        &ctx,
        &gaussians,
        &lifted,
        &lifted,
        BASELINE_TRIAL,
        &EvaluateParams::default(),
    )
    .await;
    match result {
        Ok(manifest) => Ok(scene_evaluation(&manifest).unwrap()),
        Err(error) => {
            assert!(!error.is_retryable(), "bad input is permanent: {error}");
            assert!(
                store
                    .list("artifacts/toy/s/metrics")
                    .await
                    .unwrap()
                    .is_empty(),
                "nothing committed"
            );
            Err(error.to_string())
        }
    }
}

#[tokio::test]
async fn label_sizes_rescale_when_the_aspect_agrees_and_fail_otherwise() {
    let name = test_name(0);
    let half = label_json(&name, TEST_SHIFTS[0], &OBJECTS, (WIDTH / 2, HEIGHT / 2));
    let evaluation = evaluate_with_label(half).await.unwrap();
    assert_eq!(evaluation.num_rescaled_frames, 1);
    assert!(evaluation.figures.miou > 0.6, "{}", evaluation.figures.miou);
    let wide = label_json(&name, TEST_SHIFTS[0], &OBJECTS, (WIDTH, HEIGHT / 2));
    let error = evaluate_with_label(wide).await.unwrap_err();
    assert!(
        error.contains("label/frame_00100.json") && error.contains("label size 96×36"),
        "{error}"
    );
}

#[tokio::test]
async fn a_query_without_embedding_and_an_empty_mask_are_refused() {
    let name = test_name(0);
    let unknown = label_json(
        &name,
        TEST_SHIFTS[0],
        &[("cherry", -1.0, -0.5)],
        (WIDTH, HEIGHT),
    );
    let error = evaluate_with_label(unknown).await.unwrap_err();
    assert!(
        error.contains("label/frame_00100.json")
            && error.contains("no embedding for query \"cherry\""),
        "{error}"
    );
    // A polygon entirely left of the image fills no pixel.
    let outside = label_json(
        &name,
        TEST_SHIFTS[0],
        &[("apple", -9.0, -8.0)],
        (WIDTH, HEIGHT),
    );
    let error = evaluate_with_label(outside).await.unwrap_err();
    assert!(
        error.contains("label/frame_00100.json") && error.contains("gt mask of \"apple\" is empty"),
        "{error}"
    );
    // A label for another image.
    let other = label_json("frame_00007", TEST_SHIFTS[0], &OBJECTS, (WIDTH, HEIGHT));
    let error = evaluate_with_label(other).await.unwrap_err();
    assert!(error.contains("expected \"frame_00100\""), "{error}");
}

/// A scene ingested without test views (a LangSplat-prepared LERF-OVS scene has no test.txt)
/// is told how to name them; test views without labels are counted in the message.
#[tokio::test]
async fn a_scene_without_labelled_test_views_says_what_is_missing() {
    let store = Store::open("memory://").unwrap();
    let (dataset, scene) = names();
    let all_train = [record("frame_00001", Split::Train, 0.0)];
    let error = load_frames(&store, &dataset, &scene, &all_train, Protocol::Nrgs)
        .await
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("toy/s") && error.contains("no test view") && error.contains("test.txt"),
        "{error}"
    );
    let unlabelled = [
        record("frame_00001", Split::Train, 0.0),
        record("frame_00002", Split::Test, 0.0),
        record("frame_00003", Split::Test, 0.0),
    ];
    let error = load_frames(&store, &dataset, &scene, &unlabelled, Protocol::Nrgs)
        .await
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("none of its 2 test views has a label file under")
            && error.contains("label/"),
        "{error}"
    );
}

/// Found by trying it: with a test view's camera removed, its label was skipped and the scene
/// scored on 3 of 4 frames with no word (mIoU 0.485 → 0.493). A label must belong to a test
/// view: one of a training view, or of no view, is refused naming the file.
#[tokio::test]
async fn a_label_without_its_test_view_is_refused_not_dropped() {
    let store = Store::open("memory://").unwrap();
    let (dataset, scene) = names();
    let label = |name: &str| label_json(name, TEST_SHIFTS[0], &OBJECTS, (WIDTH, HEIGHT));
    for name in ["frame_00002", "frame_00009"] {
        let key = dataset_file_key(&dataset, &scene, &format!("label/{name}.json"));
        store.put(&key, Bytes::from(label(name))).await.unwrap();
    }
    // A picture beside the labels (LERF-OVS ships the .jpg) is not a label.
    let jpg = dataset_file_key(&dataset, &scene, "label/frame_00002.jpg");
    store
        .put(&jpg, Bytes::from_static(b"\xff\xd8"))
        .await
        .unwrap();
    let cameras = [
        record("frame_00001", Split::Train, 0.0),
        record("frame_00002", Split::Test, 0.0),
    ];
    let error = load_frames(&store, &dataset, &scene, &cameras, Protocol::Nrgs)
        .await
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("label/frame_00009.json")
            && error.contains("no camera of the scene is named \"frame_00009\""),
        "{error}"
    );
    let cameras = [
        record("frame_00009", Split::Train, 0.0),
        record("frame_00002", Split::Test, 0.0),
    ];
    let error = load_frames(&store, &dataset, &scene, &cameras, Protocol::Nrgs)
        .await
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("label/frame_00009.json") && error.contains("training view"),
        "{error}"
    );
    let cameras = [
        record("frame_00009", Split::Test, 0.0),
        record("frame_00002", Split::Test, 0.0),
    ];
    let (frames, unlabelled) = load_frames(&store, &dataset, &scene, &cameras, Protocol::Nrgs)
        .await
        .unwrap();
    assert_eq!((frames.len(), unlabelled), (2, 0));
}

/// Protocol langsplat scores every labelled view, lifted or not (LangSplat's and OccamLGS's
/// scripts); a label of no view at all is still refused, and so is a scene with no label.
#[tokio::test]
async fn protocol_langsplat_scores_labelled_training_views() {
    let store = Store::open("memory://").unwrap();
    let (dataset, scene) = names();
    let label = |name: &str| label_json(name, TEST_SHIFTS[0], &OBJECTS, (WIDTH, HEIGHT));
    let cameras = [
        record("frame_00001", Split::Train, 0.0),
        record("frame_00009", Split::Train, 0.0),
        record("frame_00002", Split::Test, 0.0),
    ];
    let error = load_frames(&store, &dataset, &scene, &cameras, Protocol::Langsplat)
        .await
        .unwrap_err()
        .to_string();
    assert!(error.contains("no view has a label file"), "{error}");
    for name in ["frame_00009", "frame_00002"] {
        let key = dataset_file_key(&dataset, &scene, &format!("label/{name}.json"));
        store.put(&key, Bytes::from(label(name))).await.unwrap();
    }
    let (frames, unlabelled) = load_frames(&store, &dataset, &scene, &cameras, Protocol::Langsplat)
        .await
        .unwrap();
    let names: Vec<&str> = frames.iter().map(|f| f.camera.name.as_str()).collect();
    assert_eq!((names, unlabelled), (vec!["frame_00009", "frame_00002"], 0));
    let error = load_frames(&store, &dataset, &scene, &cameras, Protocol::Nrgs)
        .await
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("training view") && error.contains("protocol langsplat"),
        "{error}"
    );
    let key = dataset_file_key(&dataset, &scene, "label/frame_00404.json");
    store
        .put(&key, Bytes::from(label("frame_00404")))
        .await
        .unwrap();
    let error = load_frames(&store, &dataset, &scene, &cameras, Protocol::Langsplat)
        .await
        .unwrap_err()
        .to_string();
    assert!(error.contains("no camera of the scene is named"), "{error}");
}

/// Reading chosen Gaussians of a level gives exactly those rows of the whole level, from f32
/// (lifted) and f16 (regularized) shards alike, across shard and batch boundaries (shards of
/// 1,000 rows in the regularized copy).
#[tokio::test]
async fn chosen_rows_of_a_level_are_those_rows_of_the_whole_level() {
    let store = Store::open("memory://").unwrap();
    put_scene(&store).await;
    let (_ctx, _gaussians, lifted) = prepare(&store).await;
    let regularized = regularized_copy(&store, &lifted).await;
    let n = lifted.num_rows_of("level_1") as usize;
    let keep: Vec<usize> = (0..n).filter(|i| i % 3 != 1 && i % 7 != 0).collect();
    assert!(n > 1_000 && keep.len() < n);
    for manifest in [&lifted, &regularized] {
        for level in LEVELS {
            let (all, dim) = read_feature_level(&store, manifest, level, n)
                .await
                .unwrap();
            let (chosen, chosen_dim) =
                super::read_feature_rows(&store, manifest, level, n, Some(&keep))
                    .await
                    .unwrap();
            assert_eq!(chosen_dim, dim);
            let expected: Vec<f32> = keep
                .iter()
                .flat_map(|&i| all[i * dim..(i + 1) * dim].iter().copied())
                .collect();
            assert_eq!(chosen, expected, "level {level}");
        }
    }
}
