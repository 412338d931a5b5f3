//! Tests of the ingest stage on a `memory://` store.

use super::ingest::*;
use super::{StageContext, StageError};
use crate::formats::colmap::{
    CameraModel, ColmapCamera, ColmapImage, write_cameras_bin, write_images_bin,
};
use crate::formats::{cameras_json::write_cameras_json, ply::write_gaussian_ply};
use crate::gaussians::GaussianCloud;
use bytes::Bytes;
use nrgs_schemas::artifact::dataset_file_key;
use nrgs_schemas::stage::IngestParams;
use nrgs_schemas::{CameraRecord, CamerasFile, DatasetName, SceneName, Split};
use nrgs_store::Store;

fn names() -> (DatasetName, SceneName) {
    (
        DatasetName::new("toy").unwrap(),
        SceneName::new("scene_a").unwrap(),
    )
}

/// Five Gaussians of SH degree 1 with distinct values everywhere.
pub(crate) fn toy_cloud() -> GaussianCloud {
    let n = 5;
    GaussianCloud {
        positions: (0..n)
            .map(|i| [i as f32, -(i as f32), 0.5 * i as f32])
            .collect(),
        f_dc: (0..n).map(|i| [0.1 * i as f32, 0.2, -0.3]).collect(),
        sh_degree: 1,
        f_rest: (0..n * 9).map(|i| i as f32 / 100.0).collect(),
        opacity_raw: (0..n).map(|i| i as f32 - 2.0).collect(),
        scale_raw: (0..n).map(|i| [-4.0 - i as f32, -5.0, -6.0]).collect(),
        rotation_raw: (0..n).map(|i| [1.0 + i as f32, 0.5, 0.0, 0.0]).collect(),
    }
}

pub(crate) fn camera(name: &str, split: Split, z: f64) -> CameraRecord {
    CameraRecord {
        name: name.into(),
        width: 64,
        height: 48,
        fx: 60.0,
        fy: 60.0,
        cx: 32.0,
        cy: 24.0,
        world_to_camera: [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, z],
            [0.0, 0.0, 0.0, 1.0],
        ],
        split,
    }
}

async fn put(store: &Store, relative: &str, bytes: Vec<u8>) {
    let (dataset, scene) = names();
    store
        .put(
            &dataset_file_key(&dataset, &scene, relative),
            Bytes::from(bytes),
        )
        .await
        .unwrap();
}

#[tokio::test]
async fn ingest_round_trips_the_cloud_and_cameras() {
    let store = Store::open("memory://").unwrap();
    let cloud = toy_cloud();
    put(&store, "point_cloud.ply", write_gaussian_ply(&cloud)).await;
    let cameras = vec![
        camera("frame_00001", Split::Train, 4.0),
        camera("frame_00002", Split::Test, 5.0),
    ];
    put(
        &store,
        "cameras.json",
        write_cameras_json(&CamerasFile {
            cameras: cameras.clone(),
        }),
    )
    .await;
    let (dataset, scene) = names();
    // Two Gaussians per shard: three shards of 2, 2, 1.
    let params = IngestParams {
        rows_per_shard: 2,
        ..Default::default()
    };
    let ctx = StageContext::new(store.clone());
    let manifest = run_ingest(&ctx, &dataset, &scene, &params).await.unwrap();
    assert_eq!(manifest.shards.len(), 3);
    assert_eq!(manifest.summary["num_gaussians"], 5);
    assert_eq!(manifest.summary["num_test_views"], 1);
    let (back, back_cameras) = load_gaussians(&store, &manifest).await.unwrap();
    assert_eq!(back, cloud);
    assert_eq!(back_cameras, cameras);
    // A second run is a cache hit on the same manifest.
    let again = run_ingest(&ctx, &dataset, &scene, &params).await.unwrap();
    assert_eq!(again.attempt_id, manifest.attempt_id);
}

#[tokio::test]
async fn colmap_cameras_take_their_split_from_test_txt() {
    let store = Store::open("memory://").unwrap();
    put(&store, "point_cloud.ply", write_gaussian_ply(&toy_cloud())).await;
    let camera = ColmapCamera {
        id: 1,
        model: CameraModel::Pinhole,
        width: 64,
        height: 48,
        params: vec![60.0, 61.0, 30.0, 20.0],
    };
    let image = |id: u32, name: &str| ColmapImage {
        id,
        qvec: [1.0, 0.0, 0.0, 0.0],
        tvec: [0.0, 0.0, 4.0],
        camera_id: 1,
        name: name.into(),
        points2d: vec![],
    };
    put(&store, "sparse/0/cameras.bin", write_cameras_bin(&[camera])).await;
    put(
        &store,
        "sparse/0/images.bin",
        write_images_bin(&[image(2, "frame_00002.jpg"), image(1, "frame_00001.jpg")]),
    )
    .await;
    put(
        &store,
        "test.txt",
        b"# test views\nframe_00002.jpg\n".to_vec(),
    )
    .await;
    let (dataset, scene) = names();
    let ctx = StageContext::new(store.clone());
    let manifest = run_ingest(&ctx, &dataset, &scene, &IngestParams::default())
        .await
        .unwrap();
    let (_, cameras) = load_gaussians(&store, &manifest).await.unwrap();
    let summary: Vec<(&str, Split, f64)> = cameras
        .iter()
        .map(|c| (c.name.as_str(), c.split, c.cx))
        .collect();
    // Sorted by name; the principal point moves to the image centre (the reference's rule).
    assert_eq!(
        summary,
        [
            ("frame_00001", Split::Train, 32.0),
            ("frame_00002", Split::Test, 32.0)
        ]
    );
    // Found by trying it: a name in test.txt that no image has was ignored, so a typo moved
    // a labelled view into the lift. It is refused, naming the file and the name.
    put(
        &store,
        "test.txt",
        b"frame_00002.jpg
frame_0003.jpg
"
        .to_vec(),
    )
    .await;
    let params = IngestParams {
        rows_per_shard: 1_000,
        ..Default::default()
    };
    let error = run_ingest(&ctx, &dataset, &scene, &params)
        .await
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("test.txt")
            && error.contains("1 of its 2 names match no image")
            && error.contains("\"frame_0003\"")
            && error.contains("\"frame_00001\""),
        "{error}"
    );
}

#[tokio::test]
async fn bad_scenes_fail_with_the_file_named_and_nothing_committed() {
    let (dataset, scene) = names();
    let store = Store::open("memory://").unwrap();
    let ctx = StageContext::new(store.clone());
    let error = run_ingest(&ctx, &dataset, &scene, &IngestParams::default())
        .await
        .unwrap_err();
    assert!(matches!(error, StageError::BadInput(_)) && !error.is_retryable());
    assert!(
        error
            .to_string()
            .contains("datasets/toy/scene_a/point_cloud.ply"),
        "{error}"
    );

    let mut cloud = toy_cloud();
    cloud.positions[3][1] = f32::NAN;
    put(&store, "point_cloud.ply", write_gaussian_ply(&cloud)).await;
    put(
        &store,
        "cameras.json",
        write_cameras_json(&CamerasFile {
            cameras: vec![camera("f", Split::Train, 4.0)],
        }),
    )
    .await;
    let error = run_ingest(&ctx, &dataset, &scene, &IngestParams::default())
        .await
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("point_cloud.ply") && error.contains("gaussian 3 has a non-finite"),
        "{error}"
    );

    put(&store, "point_cloud.ply", write_gaussian_ply(&toy_cloud())).await;
    store
        .delete(&dataset_file_key(&dataset, &scene, "cameras.json"))
        .await
        .unwrap();
    let error = run_ingest(&ctx, &dataset, &scene, &IngestParams::default())
        .await
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("expected nrgs_cameras.json, sparse/0/cameras.bin (or .txt) or a graphdeco"),
        "{error}"
    );
    assert!(
        store.list("artifacts").await.unwrap().is_empty(),
        "nothing was written"
    );
}

#[tokio::test]
async fn the_real_donut_scene_ingests() {
    let Some(bytes) = crate::formats::test_support::data_file("donut_3dgs.ply") else {
        return;
    };
    let store = Store::open("memory://").unwrap();
    put(&store, "point_cloud.ply", bytes).await;
    put(
        &store,
        "cameras.json",
        write_cameras_json(&CamerasFile {
            cameras: vec![camera("f", Split::Train, 0.5)],
        }),
    )
    .await;
    let (dataset, scene) = names();
    let manifest = run_ingest(
        &StageContext::new(store.clone()),
        &dataset,
        &scene,
        &IngestParams::default(),
    )
    .await
    .unwrap();
    assert_eq!(manifest.summary["num_gaussians"], 45_624);
    assert_eq!(manifest.summary["sh_degree"], 0);
    let (cloud, _) = load_gaussians(&store, &manifest).await.unwrap();
    let activated = cloud.activate();
    assert!(
        activated
            .opacities
            .iter()
            .all(|o| o.is_finite() && (0.0..=1.0).contains(o))
    );
    assert!(
        activated
            .scales
            .iter()
            .flatten()
            .all(|s| s.is_finite() && *s > 0.0)
    );
}

#[test]
fn test_lists_accept_names_with_or_without_extensions() {
    let names =
        parse_test_list("frame_00001.jpg\n  images/frame_00002.png \n# comment\nframe_00003\n\n");
    let mut names: Vec<_> = names.into_iter().collect();
    names.sort();
    assert_eq!(names, ["frame_00001", "frame_00002", "frame_00003"]);
}

/// A job planned over one version of the scene's files is refused on another: the worker
/// digests the files again and names the change, rather than committing an artifact under a
/// key that claims the old files. The job planned over the new files runs.
#[tokio::test]
async fn a_job_whose_files_changed_after_planning_is_refused() {
    use nrgs_schemas::plan::{self, SceneParams};
    let store = Store::open("memory://").unwrap();
    put(&store, "point_cloud.ply", write_gaussian_ply(&toy_cloud())).await;
    let cameras = vec![
        camera("frame_00001", Split::Train, 4.0),
        camera("frame_00002", Split::Test, 5.0),
    ];
    let cameras_json = write_cameras_json(&CamerasFile { cameras });
    put(&store, "cameras.json", cameras_json.clone()).await;
    let (dataset, scene) = names();
    let defaults = (
        IngestParams::default(),
        nrgs_schemas::stage::LiftParams::default(),
        nrgs_schemas::stage::EvaluateParams::default(),
    );
    let params = SceneParams {
        ingest: &defaults.0,
        lift: &defaults.1,
        evaluate: &defaults.2,
    };
    let ingest_spec = |files: &nrgs_schemas::plan::SceneFiles| {
        plan::scene_jobs(&dataset, &scene, params, &[], files)
            .into_iter()
            .next()
            .unwrap()
            .spec
    };
    let files = nrgs_store::dataset_files::scene_files(&store, &dataset, &scene)
        .await
        .unwrap();
    let planned = ingest_spec(&files);
    assert_eq!(planned.files, files.ingest);
    // The cameras are written again (same bytes, a new version of the object).
    put(&store, "cameras.json", cameras_json).await;
    let ctx = StageContext::new(store.clone());
    let error = crate::stages::dispatch::run_job(&ctx, &planned)
        .await
        .unwrap_err();
    assert!(!error.is_retryable());
    assert!(
        error
            .to_string()
            .contains("changed after the run was planned"),
        "{error}"
    );
    assert!(store.list("artifacts").await.unwrap().is_empty());
    let files = nrgs_store::dataset_files::scene_files(&store, &dataset, &scene)
        .await
        .unwrap();
    let replanned = ingest_spec(&files);
    assert_ne!(replanned.output, planned.output);
    let output = crate::stages::dispatch::run_job(&ctx, &replanned)
        .await
        .unwrap();
    assert_eq!(output.manifest.location, replanned.output);
    // The artifact lists the files it was made from; their digest is the planned one.
    let read = nrgs_store::artifact::read_dataset_files(&store, &output.manifest)
        .await
        .unwrap();
    let paths: Vec<&str> = read.iter().map(|file| file.path.as_str()).collect();
    assert_eq!(paths, ["cameras.json", "point_cloud.ply"]);
    let cameras = store
        .head(&dataset_file_key(&dataset, &scene, "cameras.json"))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(read[0].size_bytes, cameras.size);
    assert_eq!(
        Some(nrgs_schemas::artifact::dataset_files_digest(&read)),
        replanned.files
    );
}

/// A 3DGS output folder's `cameras.json` (graphdeco's form) is read as itself, with the splits
/// of `test.txt`; our form under its new name `nrgs_cameras.json` wins over it; a file of
/// neither form, or a graphdeco list under our name, is refused naming the file.
#[tokio::test]
async fn graphdeco_cameras_json_is_read_as_itself() {
    use crate::formats::graphdeco_cameras::write_graphdeco_cameras;
    let store = Store::open("memory://").unwrap();
    put(&store, "point_cloud.ply", write_gaussian_ply(&toy_cloud())).await;
    let cameras = vec![
        camera("frame_00001", Split::Train, 4.0),
        camera("frame_00002", Split::Test, 5.0),
    ];
    put(&store, "cameras.json", write_graphdeco_cameras(&cameras)).await;
    put(&store, "test.txt", b"frame_00002.jpg\n".to_vec()).await;
    let (dataset, scene) = names();
    let params = IngestParams::default();
    let read = load_scene_cameras(&store, &dataset, &scene, &params)
        .await
        .unwrap();
    assert_eq!(
        read, cameras,
        "splits from test.txt, principal point at the centre"
    );

    // A typo in test.txt is refused as with COLMAP.
    put(&store, "test.txt", b"frame_00009\n".to_vec()).await;
    let error = load_scene_cameras(&store, &dataset, &scene, &params)
        .await
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("test.txt") && error.contains("frame_00009"),
        "{error}"
    );

    // Our form under its own name is used as given, before the graphdeco file.
    let mut ours = cameras.clone();
    ours[0].split = Split::Test;
    put(
        &store,
        "nrgs_cameras.json",
        write_cameras_json(&CamerasFile {
            cameras: ours.clone(),
        }),
    )
    .await;
    let read = load_scene_cameras(&store, &dataset, &scene, &params)
        .await
        .unwrap();
    assert_eq!(read, ours);

    put(
        &store,
        "nrgs_cameras.json",
        write_graphdeco_cameras(&cameras),
    )
    .await;
    let error = load_scene_cameras(&store, &dataset, &scene, &params)
        .await
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("datasets/toy/scene_a/nrgs_cameras.json") && error.contains("graphdeco"),
        "{error}"
    );
    store
        .delete(&dataset_file_key(&dataset, &scene, "nrgs_cameras.json"))
        .await
        .unwrap();
    put(&store, "cameras.json", br#"{"frames": []}"#.to_vec()).await;
    let error = load_scene_cameras(&store, &dataset, &scene, &params)
        .await
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("datasets/toy/scene_a/cameras.json") && error.contains("got neither"),
        "{error}"
    );
}

/// With a COLMAP model and a graphdeco `cameras.json` both present, COLMAP is the source of
/// truth (a differing cameras.json only warns).
#[tokio::test]
async fn colmap_wins_over_a_graphdeco_cameras_json() {
    use crate::formats::graphdeco_cameras::write_graphdeco_cameras;
    let store = Store::open("memory://").unwrap();
    put(&store, "point_cloud.ply", write_gaussian_ply(&toy_cloud())).await;
    let colmap_camera = ColmapCamera {
        id: 1,
        model: CameraModel::Pinhole,
        width: 64,
        height: 48,
        params: vec![60.0, 60.0, 32.0, 24.0],
    };
    let image = ColmapImage {
        id: 1,
        qvec: [1.0, 0.0, 0.0, 0.0],
        tvec: [0.0, 0.0, 4.0],
        camera_id: 1,
        name: "frame_00001.jpg".into(),
        points2d: Vec::new(),
    };
    put(
        &store,
        "sparse/0/cameras.bin",
        write_cameras_bin(&[colmap_camera]),
    )
    .await;
    put(&store, "sparse/0/images.bin", write_images_bin(&[image])).await;
    let mut moved = camera("frame_00001", Split::Train, 4.5);
    moved.fx = 70.0;
    put(&store, "cameras.json", write_graphdeco_cameras(&[moved])).await;
    let (dataset, scene) = names();
    let read = load_scene_cameras(&store, &dataset, &scene, &IngestParams::default())
        .await
        .unwrap();
    assert_eq!(read, vec![camera("frame_00001", Split::Train, 4.0)]);
}
