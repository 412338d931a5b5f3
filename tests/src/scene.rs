//! A small synthetic scene in the layout of docs/store.md §Dataset files, written with the
//! project's own writers (PLY, cameras.json, LangSplat `_f`/`_s` npy files) into any store.

use anyhow::Result;
use bytes::Bytes;
use nrgs_schemas::artifact::dataset_file_key;
use nrgs_schemas::{CameraRecord, CamerasFile, DatasetName, SceneName, Split};
use nrgs_store::Store;
use nrgs_worker::formats::cameras_json::write_cameras_json;
use nrgs_worker::formats::npy::write_npy_f32;
use nrgs_worker::formats::ply::write_gaussian_ply;
use nrgs_worker::gaussians::GaussianCloud;

/// Dimension of the scene's language features.
pub const FEATURE_DIM: usize = 4;

/// How big a scene is: its lift costs about `num_gaussians × num_views × width × height`.
#[derive(Debug, Clone, Copy)]
pub struct SceneSize {
    pub num_gaussians: usize,
    pub num_train_views: usize,
    pub width: u32,
    pub height: u32,
}

impl SceneSize {
    /// A scene that lifts in a blink.
    pub const SMALL: SceneSize = SceneSize {
        num_gaussians: 200,
        num_train_views: 4,
        width: 64,
        height: 48,
    };
}

const FOCAL: f64 = 60.0;

fn camera(name: String, size: SceneSize, shift_x: f64, split: Split) -> CameraRecord {
    CameraRecord {
        name,
        width: size.width,
        height: size.height,
        fx: FOCAL,
        fy: FOCAL,
        cx: f64::from(size.width) / 2.0,
        cy: f64::from(size.height) / 2.0,
        world_to_camera: [
            [1.0, 0.0, 0.0, shift_x],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 4.0],
            [0.0, 0.0, 0.0, 1.0],
        ],
        split,
    }
}

/// Gaussians spread over the view in the plane z = 0 (deterministic).
fn cloud(size: SceneSize) -> GaussianCloud {
    let n = size.num_gaussians;
    let (w, h) = (f64::from(size.width), f64::from(size.height));
    let positions = (0..n)
        .map(|i| {
            let u = ((i * 7919) % 1000) as f64 / 1000.0 * w;
            let v = ((i * 104_729) % 997) as f64 / 997.0 * h;
            [
                ((u - w / 2.0) * 4.0 / FOCAL) as f32,
                ((v - h / 2.0) * 4.0 / FOCAL) as f32,
                (i % 5) as f32 * 0.01,
            ]
        })
        .collect();
    GaussianCloud {
        positions,
        f_dc: vec![[0.1; 3]; n],
        sh_degree: 0,
        f_rest: vec![],
        opacity_raw: vec![1.0; n],
        scale_raw: vec![[-3.0; 3]; n],
        rotation_raw: vec![[1.0, 0.0, 0.0, 0.0]; n],
    }
}

/// The LangSplat segment map `[4, H, W]`: level 1 splits left/right (rows 0, 1), level 2 is
/// row 2 on the left half, level 3 is row 3 everywhere.
fn segments(size: SceneSize) -> Vec<f32> {
    let (w, h) = (size.width as usize, size.height as usize);
    let mut map = vec![-1.0f32; 4 * h * w];
    for row in 0..h {
        for col in 0..w {
            let at = |channel: usize| channel * h * w + row * w + col;
            map[at(1)] = if col < w / 2 { 0.0 } else { 1.0 };
            if col < w / 2 {
                map[at(2)] = 2.0;
            }
            map[at(3)] = 3.0;
        }
    }
    map
}

/// Writes the scene `dataset/scene` into the store.
pub async fn write_scene(
    store: &Store,
    dataset: &DatasetName,
    scene: &SceneName,
    size: SceneSize,
) -> Result<()> {
    let put = |relative: String, bytes: Vec<u8>| {
        let key = dataset_file_key(dataset, scene, &relative);
        async move { store.put(&key, Bytes::from(bytes)).await }
    };
    put("point_cloud.ply".into(), write_gaussian_ply(&cloud(size))).await?;
    let mut cameras: Vec<CameraRecord> = (0..size.num_train_views)
        .map(|i| camera(format!("frame_{i:05}"), size, i as f64 * 0.01, Split::Train))
        .collect();
    cameras.push(camera("frame_test".into(), size, 0.005, Split::Test));
    put(
        "nrgs_cameras.json".into(),
        write_cameras_json(&CamerasFile {
            cameras: cameras.clone(),
        }),
    )
    .await?;
    let rows: Vec<f32> = (0..4)
        .flat_map(|row| (0..FEATURE_DIM).map(move |d| if d == row { 1.0 } else { 0.0 }))
        .collect();
    let features = write_npy_f32(&[4, FEATURE_DIM], &rows)?;
    let segment_map = write_npy_f32(
        &[4, size.height as usize, size.width as usize],
        &segments(size),
    )?;
    for camera in cameras.iter().filter(|c| c.split == Split::Train) {
        put(
            format!("language_features/{}_f.npy", camera.name),
            features.clone(),
        )
        .await?;
        put(
            format!("language_features/{}_s.npy", camera.name),
            segment_map.clone(),
        )
        .await?;
    }
    Ok(())
}
