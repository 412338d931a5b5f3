//! Lift tests: the accumulation against hand computations, then the stage end to end on a
//! `memory://` store with the real rasterizer, and its bad inputs.

use super::accumulate::{LIFT_EPSILON, LiftAccumulator};
use super::*;
use crate::formats::cameras_json::write_cameras_json;
use crate::formats::npy::write_npy_f32;
use crate::formats::ply::write_gaussian_ply;
use crate::gaussians::GaussianCloud;
use crate::splat::{Projection, Significance};
use crate::stages::ingest::run_ingest;
use nrgs_schemas::stage::{FeaturePrecision, IngestParams, RasterParams};
use nrgs_schemas::{CamerasFile, Split};

const DIM: usize = 4;

fn unit(hot: usize) -> Vec<f32> {
    (0..DIM).map(|d| if d == hot { 1.0 } else { 0.0 }).collect()
}

/// Language features of a w×h view: `rows` feature rows, and per level a function giving the
/// row index (or −1) at each pixel.
fn features(
    width: usize,
    height: usize,
    rows: &[Vec<f32>],
    segment: impl Fn(usize, usize, usize) -> i32,
) -> LanguageFeatures {
    LanguageFeatures {
        features: rows.concat(),
        dim: DIM,
        num_rows: rows.len(),
        height,
        width,
        segments: [0, 1, 2].map(|level| {
            (0..height * width)
                .map(|pixel| segment(level, pixel / width, pixel % width))
                .collect()
        }),
        segments_file: "test_s.npy".into(),
    }
}

/// A projection of three Gaussians with given screen positions, all visible.
fn projection(means: &[[f32; 2]]) -> Projection {
    Projection {
        means2d: means.to_vec(),
        conics: vec![[1.0, 0.0, 1.0]; means.len()],
        depths: vec![1.0; means.len()],
        radii: vec![3; means.len()],
        opacities: vec![0.5; means.len()],
    }
}

fn camera() -> Camera {
    Camera::new(
        8,
        6,
        [10.0, 10.0, 4.0, 3.0],
        [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        [0.0; 3],
    )
    .unwrap()
}

#[test]
fn weighted_mean_and_variance_follow_eq_4_and_5() {
    // Gaussian 0 sits at pixel (row 1, col 2) in both views; it sees feature e0 with weight
    // 0.2 in view 1 and e1 with weight 0.6 in view 2 at level 1, and the same row (e2) at
    // level 2. Gaussian 1 is taken in view 1 only, on a pixel without mask at every level.
    // Gaussian 2 is never taken.
    let projection = projection(&[[2.7, 1.2], [5.5, 4.5], [1.0, 1.0]]);
    let camera = camera();
    let mut accumulator = LiftAccumulator::new(3, DIM);
    let view = |first: usize| {
        features(8, 6, &[unit(first), unit(2)], |level, row, col| {
            match (level, row, col) {
                (0, 1, 2) => 0,
                (1, 1, 2) => 1,
                _ => -1,
            }
        })
    };
    let significance = |w0: f32| Significance {
        weights: vec![w0, 0.9, 0.0],
        taken: vec![true, true, false],
    };
    accumulator.add_view(&projection, &camera, &significance(0.2), &view(0));
    accumulator.add_view(&projection, &camera, &significance(0.6), &view(1));
    assert_eq!(accumulator.num_contributions(), [2, 2, 0]);
    let result = accumulator.finish();

    let level1 = result.finalize(0, 0..3);
    // S0 = 0.8; f = (0.2 e0 + 0.6 e1) / 0.8 = (0.25, 0.75, 0, 0).
    let s0 = 0.2f64 + 0.6;
    let f = [0.2 / (s0 + LIFT_EPSILON), 0.6 / (s0 + LIFT_EPSILON)];
    // Var_d = S2_d / S0 − f_d²: d = 0: 0.25 − 0.0625 = 0.1875; d = 1: 0.75 − 0.5625 = 0.1875.
    let variance = [f[0] - f[0] * f[0], f[1] - f[1] * f[1]];
    let v = (variance[0] * variance[0] + variance[1] * variance[1]).sqrt();
    assert!((v - 0.265_165_04).abs() < 1e-7);
    assert!((level1.features[0] - 0.25).abs() < 1e-6 && (level1.features[1] - 0.75).abs() < 1e-6);
    assert_eq!(&level1.features[2..4], &[0.0, 0.0]);
    assert!((f64::from(level1.variance_norms[0]) - v).abs() < 1e-6);
    assert!((level1.weight_sums[0] - 0.8).abs() < 1e-6);
    assert_eq!(level1.num_views[0], 2);
    // Gaussian 1's pixel has no mask: weight 0 at every level; Gaussian 2 was never taken.
    assert_eq!(
        (
            level1.weight_sums[1],
            level1.num_views[1],
            level1.weight_sums[2]
        ),
        (0.0, 0, 0.0)
    );

    // Level 2: the same feature in both views: mean e2, no variance.
    let level2 = result.finalize(1, 0..1);
    assert!((level2.features[2] - 1.0).abs() < 1e-6);
    assert!(level2.variance_norms[0].abs() < 1e-6);
    assert!(!result.is_pruned(0));
    assert!(result.is_pruned(1) && result.is_pruned(2));
    assert_eq!(result.num_pruned(), 2);
}

#[test]
fn the_feature_is_read_at_floor_of_the_mean_not_at_the_weight_pixel() {
    // μ2 = (2.3, 1.2): the weight pixel is floor(μ2 − 0.5) = (row 0, col 1), the feature pixel
    // floor(μ2) = (row 1, col 2). Only the feature pixel has a mask.
    let projection = projection(&[[2.3, 1.2]]);
    let mut accumulator = LiftAccumulator::new(1, DIM);
    let view = features(
        8,
        6,
        &[unit(3)],
        |_, row, col| if (row, col) == (1, 2) { 0 } else { -1 },
    );
    let significance = Significance {
        weights: vec![0.5],
        taken: vec![true],
    };
    accumulator.add_view(&projection, &camera(), &significance, &view);
    let rows = accumulator.finish().finalize(2, 0..1);
    assert!((rows.features[3] - 1.0).abs() < 1e-6);
    assert_eq!(rows.num_views[0], 1);
}

#[test]
fn finalize_is_independent_of_the_thread_count() {
    let n = 500;
    let means: Vec<[f32; 2]> = (0..n)
        .map(|i| [(i % 8) as f32 + 0.5, (i % 6) as f32 + 0.5])
        .collect();
    let projection = projection(&means);
    let mut accumulator = LiftAccumulator::new(n, DIM);
    for view in 0..5 {
        let rows: Vec<Vec<f32>> = (0..4)
            .map(|r| {
                (0..DIM)
                    .map(|d| ((r * 7 + d * 3 + view) % 5) as f32 / 5.0)
                    .collect()
            })
            .collect();
        let features = features(8, 6, &rows, |level, row, col| {
            ((row + col + level + view) % 5) as i32 - 1
        });
        let significance = Significance {
            weights: (0..n)
                .map(|i| ((i * 13 + view * 7) % 17) as f32 / 17.0)
                .collect(),
            taken: (0..n).map(|i| (i + view) % 3 != 0).collect(),
        };
        accumulator.add_view(&projection, &camera(), &significance, &features);
    }
    let result = accumulator.finish();
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| result.finalize(1, 0..n))
    };
    assert_eq!(run(1), run(2));
}

// ----- the stage end to end -----

const WIDTH: u32 = 64;
const HEIGHT: u32 = 48;
const FOCAL: f64 = 60.0;

fn record(name: &str, split: Split, shift_x: f64) -> CameraRecord {
    CameraRecord {
        name: name.into(),
        width: WIDTH,
        height: HEIGHT,
        fx: FOCAL,
        fy: FOCAL,
        cx: 32.0,
        cy: 24.0,
        world_to_camera: [
            [1.0, 0.0, 0.0, shift_x],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 4.0],
            [0.0, 0.0, 0.0, 1.0],
        ],
        split,
    }
}

/// Three small Gaussians projecting (in view 1) near pixels (10.75, 10.75), (40.75, 30.75) and
/// (52.75, 20.75); the third lies in a region without masks.
fn scene_cloud() -> GaussianCloud {
    let world = |u: f64, v: f64| {
        [
            ((u - 32.0) * 4.0 / FOCAL) as f32,
            ((v - 24.0) * 4.0 / FOCAL) as f32,
            0.0,
        ]
    };
    GaussianCloud {
        positions: vec![
            world(10.75, 10.75),
            world(40.75, 30.75),
            world(52.75, 20.75),
        ],
        f_dc: vec![[0.0; 3]; 3],
        sh_degree: 0,
        f_rest: vec![],
        opacity_raw: vec![1.0, 2.0, 0.5],
        scale_raw: vec![[-5.0; 3]; 3],
        rotation_raw: vec![[1.0, 0.0, 0.0, 0.0]; 3],
    }
}

/// Segment maps: level 1 splits the image at column 32 (rows 0 and 1), level 2 gives the
/// left half row 2, level 3 everything row 3, each except the no-mask block around the third
/// Gaussian (columns ≥ 48, rows 16..26).
fn segment_map() -> Vec<f32> {
    let (w, h) = (WIDTH as usize, HEIGHT as usize);
    let mut map = vec![-1.0f32; 4 * h * w];
    for row in 0..h {
        for col in 0..w {
            if col >= 48 && (16..26).contains(&row) {
                continue;
            }
            let at = |channel: usize| channel * h * w + row * w + col;
            map[at(1)] = if col < 32 { 0.0 } else { 1.0 };
            if col < 32 {
                map[at(2)] = 2.0;
            }
            map[at(3)] = 3.0;
        }
    }
    map
}

async fn put_scene(store: &Store, cameras: &[CameraRecord], feature_rows: &[Vec<Vec<f32>>]) {
    let (dataset, scene) = (
        DatasetName::new("toy").unwrap(),
        SceneName::new("s").unwrap(),
    );
    let put = |relative: String, bytes: Vec<u8>| {
        let key = dataset_file_key(&dataset, &scene, &relative);
        async move { store.put(&key, Bytes::from(bytes)).await.unwrap() }
    };
    put("point_cloud.ply".into(), write_gaussian_ply(&scene_cloud())).await;
    put(
        "cameras.json".into(),
        write_cameras_json(&CamerasFile {
            cameras: cameras.to_vec(),
        }),
    )
    .await;
    for (camera, rows) in cameras
        .iter()
        .filter(|c| c.split == Split::Train)
        .zip(feature_rows)
    {
        put(
            format!("language_features/{}_f.npy", camera.name),
            write_npy_f32(&[rows.len(), DIM], &rows.concat()).unwrap(),
        )
        .await;
        put(
            format!("language_features/{}_s.npy", camera.name),
            write_npy_f32(&[4, HEIGHT as usize, WIDTH as usize], &segment_map()).unwrap(),
        )
        .await;
    }
}

fn lift_params() -> LiftParams {
    LiftParams {
        feature_dim: DIM as u32,
        precision: FeaturePrecision::F32,
        rows_per_shard: 2,
        ..Default::default()
    }
}

async fn ingest(store: &Store) -> Result<Manifest, StageError> {
    let ctx = StageContext::new(store.clone());
    run_ingest(
        &ctx,
        &DatasetName::new("toy").unwrap(),
        &SceneName::new("s").unwrap(),
        &IngestParams::default(),
    )
    .await
}

#[tokio::test]
async fn the_stage_lifts_train_views_only_and_matches_the_formula() {
    let store = Store::open("memory://").unwrap();
    let cameras = [
        record("frame_00001", Split::Train, 0.0),
        record("frame_00002", Split::Train, 0.1),
        record("frame_00003", Split::Test, 0.05),
    ];
    // View 1's level-1 rows are e0 (left) and e1 (right); view 2's are e1 and e0: the two
    // left/right Gaussians see two different features and get a variance.
    let view_rows = [
        vec![unit(0), unit(1), unit(2), unit(3)],
        vec![unit(1), unit(0), unit(2), unit(3)],
    ];
    put_scene(&store, &cameras, &view_rows).await;
    let gaussians = ingest(&store).await.unwrap();
    let ctx = StageContext::new(store.clone());
    let manifest = run_lift(&ctx, &gaussians, &lift_params()).await.unwrap();
    assert_eq!(
        manifest.summary["num_train_views"], 2,
        "the test view is not lifted"
    );
    assert_eq!(manifest.summary["num_pruned"], 1);

    // The expected values from the rasterizer's own weights, by the formula.
    let activated = scene_cloud().activate();
    let weights: Vec<Vec<f32>> = cameras[..2]
        .iter()
        .map(|c| {
            let camera = Camera::from_record(c).unwrap();
            let out = crate::splat::render(
                &activated,
                &camera,
                &RasterParams::default(),
                None,
                &[],
                true,
            )
            .unwrap();
            out.significance.unwrap().weights
        })
        .collect();
    for w in &weights {
        assert!(
            w[0] > 0.1 && w[1] > 0.1,
            "both Gaussians are taken in both views: {w:?}"
        );
    }
    let level1 = read_lifted_level(&store, &manifest, 1).await.unwrap();
    // Gaussian 0 (left half): e0 with w[0][0] in view 1, e1 with w[1][0] in view 2.
    let (a, b) = (f64::from(weights[0][0]), f64::from(weights[1][0]));
    let s0 = a + b;
    let mean = [a / (s0 + LIFT_EPSILON), b / (s0 + LIFT_EPSILON)];
    let variance = [mean[0] - mean[0] * mean[0], mean[1] - mean[1] * mean[1]];
    let v = (variance[0].powi(2) + variance[1].powi(2)).sqrt();
    assert!((f64::from(level1.features[0]) - mean[0]).abs() < 1e-5);
    assert!((f64::from(level1.features[1]) - mean[1]).abs() < 1e-5);
    assert!((f64::from(level1.variance_norms[0]) - v).abs() < 1e-5);
    assert!((f64::from(level1.weight_sums[0]) - s0).abs() < 1e-5);
    assert_eq!(level1.num_views[0], 2);
    // Gaussian 1 (right half): e1 then e0.
    assert!(
        (f64::from(level1.features[DIM])
            - f64::from(weights[1][1]) / f64::from(weights[0][1] + weights[1][1]))
        .abs()
            < 1e-5
    );
    // Gaussian 2: in the no-mask block: pruned, zero everywhere, at every level.
    assert_eq!(level1.pruned, [false, false, true]);
    for level in [1u8, 2, 3] {
        let rows = read_lifted_level(&store, &manifest, level).await.unwrap();
        assert_eq!(rows.weight_sums[2], 0.0);
        assert_eq!(&rows.features[2 * DIM..], &[0.0; DIM]);
    }
    // Level 2: only the left half has a mask (row 2, the same feature in both views).
    let level2 = read_lifted_level(&store, &manifest, 2).await.unwrap();
    assert!((level2.features[2] - 1.0).abs() < 1e-5 && level2.variance_norms[0].abs() < 1e-5);
    assert_eq!(level2.weight_sums[1], 0.0);

    // A second run is a cache hit.
    let again = run_lift(&ctx, &gaussians, &lift_params()).await.unwrap();
    assert_eq!(again.attempt_id, manifest.attempt_id);
}

async fn lift_error(mutate: impl FnOnce(&mut Vec<Vec<Vec<f32>>>)) -> (String, Store) {
    let store = Store::open("memory://").unwrap();
    let cameras = [
        record("frame_00001", Split::Train, 0.0),
        record("frame_00002", Split::Train, 0.1),
    ];
    let mut rows = vec![vec![unit(0), unit(1), unit(2), unit(3)]; 2];
    mutate(&mut rows);
    put_scene(&store, &cameras, &rows).await;
    let gaussians = ingest(&store).await.unwrap();
    let error = run_lift(
        &StageContext::new(store.clone()),
        &gaussians,
        &lift_params(),
    )
    .await
    .unwrap_err();
    assert!(!error.is_retryable(), "bad input is permanent: {error}");
    (error.to_string(), store)
}

async fn assert_nothing_lifted(store: &Store) {
    let lifted: Vec<_> = store
        .list("artifacts/toy/s/lifted")
        .await
        .unwrap()
        .into_iter()
        .map(|m| m.location.to_string())
        .collect();
    assert!(
        lifted.is_empty(),
        "nothing is committed or left behind: {lifted:?}"
    );
}

#[tokio::test]
async fn nan_features_and_rows_past_the_end_name_the_file() {
    let (error, store) = lift_error(|rows| rows[1][0][2] = f32::NAN).await;
    assert!(error.contains("frame_00002_f.npy"), "{error}");
    assert_nothing_lifted(&store).await;
    // Only three rows: the segment maps' index 3 is past the end.
    let (error, store) = lift_error(|rows| rows[0].truncate(3)).await;
    assert!(
        error.contains("frame_00001_s.npy") && error.contains('3'),
        "{error}"
    );
    assert_nothing_lifted(&store).await;
}

#[tokio::test]
async fn wrong_sizes_and_missing_views_name_the_file() {
    let store = Store::open("memory://").unwrap();
    let cameras = [record("frame_00001", Split::Train, 0.0)];
    put_scene(
        &store,
        &cameras,
        &[vec![unit(0), unit(1), unit(2), unit(3)]],
    )
    .await;
    let key = "datasets/toy/s/language_features/frame_00001_s.npy";
    store
        .put(
            key,
            Bytes::from(write_npy_f32(&[4, 24, 32], &vec![0.0; 4 * 24 * 32]).unwrap()),
        )
        .await
        .unwrap();
    let gaussians = ingest(&store).await.unwrap();
    let ctx = StageContext::new(store.clone());
    let error = run_lift(&ctx, &gaussians, &lift_params())
        .await
        .unwrap_err()
        .to_string();
    assert!(error.contains(key) && error.contains("64×48"), "{error}");
    store.delete(key).await.unwrap();
    let error = run_lift(&ctx, &gaussians, &lift_params())
        .await
        .unwrap_err()
        .to_string();
    assert!(error.contains(key) && error.contains("missing"), "{error}");
    assert_nothing_lifted(&store).await;
}

#[tokio::test]
async fn a_camera_with_zero_focal_length_is_refused_naming_the_file() {
    let store = Store::open("memory://").unwrap();
    let mut camera = record("frame_00001", Split::Train, 0.0);
    camera.fx = 0.0;
    put_scene(
        &store,
        &[camera],
        &[vec![unit(0), unit(1), unit(2), unit(3)]],
    )
    .await;
    let error = ingest(&store).await.unwrap_err().to_string();
    assert!(
        error.contains("cameras.json") && error.contains("fx"),
        "{error}"
    );
}
