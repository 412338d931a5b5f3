//! A small scene the evaluate tests and the evaluate CLI's tests share: two objects seen by
//! five training views and labelled in two test views, with clean one-hot features, written
//! into a store in the layout of docs/store.md §Dataset files.

use super::*;
use crate::formats::cameras_json::write_cameras_json;
use crate::formats::ply::write_gaussian_ply;
use crate::formats::text_embeddings::{TextEmbeddings, write_text_embeddings};
use crate::gaussians::GaussianCloud;
use nrgs_schemas::artifact::dataset_file_key;
use nrgs_schemas::{CameraRecord, CamerasFile, DatasetName, SceneName, Split};
use nrgs_store::Store;

pub(crate) const DIM: usize = 512;
pub(crate) const WIDTH: u32 = 96;
pub(crate) const HEIGHT: u32 = 72;
pub(crate) const FOCAL: f64 = 90.0;
pub(crate) const DEPTH: f64 = 4.0;

pub(crate) fn unit(hot: usize) -> Vec<f32> {
    (0..DIM).map(|d| if d == hot { 1.0 } else { 0.0 }).collect()
}

/// The fixture's dataset and scene.
pub(crate) fn names() -> (DatasetName, SceneName) {
    (
        DatasetName::new("toy").unwrap(),
        SceneName::new("s").unwrap(),
    )
}

pub(crate) fn record(name: &str, split: Split, shift_x: f64) -> CameraRecord {
    CameraRecord {
        name: name.into(),
        width: WIDTH,
        height: HEIGHT,
        fx: FOCAL,
        fy: FOCAL,
        cx: f64::from(WIDTH) / 2.0,
        cy: f64::from(HEIGHT) / 2.0,
        world_to_camera: [
            [1.0, 0.0, 0.0, shift_x],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, DEPTH],
            [0.0, 0.0, 0.0, 1.0],
        ],
        split,
    }
}

/// A 61 × 41 grid on the plane z = 0 (x ∈ [−1.5, 1.5], y ∈ [−1, 1]), plus three Gaussians
/// far outside every view (the lift prunes them).
pub(crate) fn cloud() -> GaussianCloud {
    let mut positions: Vec<[f32; 3]> = (0..61)
        .flat_map(|i| (0..41).map(move |j| [-1.5 + 0.05 * i as f32, -1.0 + 0.05 * j as f32, 0.0]))
        .collect();
    positions.extend([[30.0, 0.0, 0.0], [0.0, 30.0, 0.0], [-30.0, 0.0, 0.0]]);
    let n = positions.len();
    GaussianCloud {
        positions,
        f_dc: vec![[0.0; 3]; n],
        sh_degree: 0,
        f_rest: vec![],
        opacity_raw: vec![3.0; n],
        scale_raw: vec![[0.03f32.ln(); 3]; n],
        rotation_raw: vec![[1.0, 0.0, 0.0, 0.0]; n],
    }
}

/// Region of a world point of the plane: 0 apple (x < −0.3), 1 banana (x ≥ 0.3), 2 table,
/// −1 outside the grid.
pub(crate) fn region(x: f64, y: f64) -> i32 {
    if !(-1.5..=1.5).contains(&x) || !(-1.0..=1.0).contains(&y) {
        -1
    } else if x < -0.3 {
        0
    } else if x >= 0.3 {
        1
    } else {
        2
    }
}

/// The world point on z = 0 seen at pixel (row, col) of a view shifted by `shift_x`.
pub(crate) fn world_at(shift_x: f64, row: usize, col: usize) -> (f64, f64) {
    let u = col as f64 + 0.5 - f64::from(WIDTH) / 2.0;
    let v = row as f64 + 0.5 - f64::from(HEIGHT) / 2.0;
    (u * DEPTH / FOCAL - shift_x, v * DEPTH / FOCAL)
}

pub(crate) fn segment_map(shift_x: f64) -> Vec<f32> {
    let (w, h) = (WIDTH as usize, HEIGHT as usize);
    let mut map = vec![-1.0f32; 4 * h * w];
    for row in 0..h {
        for col in 0..w {
            let (x, y) = world_at(shift_x, row, col);
            for level in 1..4 {
                map[level * h * w + row * w + col] = region(x, y) as f32;
            }
        }
    }
    map
}

/// The pixel (u, v) of a world point in a view shifted by `shift_x`.
pub(crate) fn pixel_of(shift_x: f64, x: f64, y: f64) -> [f64; 2] {
    [
        (x + shift_x) * FOCAL / DEPTH + f64::from(WIDTH) / 2.0,
        y * FOCAL / DEPTH + f64::from(HEIGHT) / 2.0,
    ]
}

/// A LERF label file with one rectangle per (category, x range) over y ∈ [−1, 1].
pub(crate) fn label_json(
    name: &str,
    shift_x: f64,
    objects: &[(&str, f64, f64)],
    size: (u32, u32),
) -> Vec<u8> {
    let scale = f64::from(size.0) / f64::from(WIDTH);
    let objects: Vec<serde_json::Value> = objects
        .iter()
        .map(|&(category, x0, x1)| {
            let [u0, v0] = pixel_of(shift_x, x0, -1.0).map(|c| c * scale);
            let [u1, v1] = pixel_of(shift_x, x1, 1.0).map(|c| c * scale);
            serde_json::json!({
                "category": category,
                "segmentation": [[u0, v0], [u1, v0], [u1, v1], [u0, v1]],
                "bbox": [u0, v0, u1, v1],
            })
        })
        .collect();
    serde_json::to_vec(&serde_json::json!({
        "info": {"name": format!("{name}.jpg"), "width": size.0, "height": size.1},
        "objects": objects,
    }))
    .unwrap()
}

pub(crate) const TRAIN_SHIFTS: [f64; 5] = [-0.2, -0.1, 0.0, 0.1, 0.2];
pub(crate) const TEST_SHIFTS: [f64; 2] = [0.07, -0.15];
pub(crate) const OBJECTS: [(&str, f64, f64); 2] = [("apple", -1.5, -0.3), ("banana", 0.3, 1.5)];

pub(crate) fn test_name(index: usize) -> String {
    format!("frame_{:05}", 100 + index)
}

/// Writes the scene (PLY, cameras, train features, test labels, text embeddings).
pub(crate) async fn put_scene(store: &Store) {
    let (dataset, scene) = names();
    let put = |relative: String, bytes: Vec<u8>| {
        let key = dataset_file_key(&dataset, &scene, &relative);
        async move { store.put(&key, Bytes::from(bytes)).await.unwrap() }
    };
    put("point_cloud.ply".into(), write_gaussian_ply(&cloud())).await;
    let mut cameras: Vec<CameraRecord> = TRAIN_SHIFTS
        .iter()
        .enumerate()
        .map(|(i, &s)| record(&format!("frame_{:05}", i + 1), Split::Train, s))
        .collect();
    cameras.extend(
        TEST_SHIFTS
            .iter()
            .enumerate()
            .map(|(i, &s)| record(&test_name(i), Split::Test, s)),
    );
    cameras.push(record("frame_00200", Split::Test, 0.0)); // no label: skipped
    put(
        "cameras.json".into(),
        write_cameras_json(&CamerasFile {
            cameras: cameras.clone(),
        }),
    )
    .await;
    let rows = [unit(0), unit(1), unit(2)].concat();
    for (camera, &shift) in cameras.iter().zip(&TRAIN_SHIFTS) {
        put(
            format!("language_features/{}_f.npy", camera.name),
            write_npy_f32(&[3, DIM], &rows).unwrap(),
        )
        .await;
        put(
            format!("language_features/{}_s.npy", camera.name),
            write_npy_f32(&[4, HEIGHT as usize, WIDTH as usize], &segment_map(shift)).unwrap(),
        )
        .await;
    }
    for (index, &shift) in TEST_SHIFTS.iter().enumerate() {
        let name = test_name(index);
        put(
            format!("label/{name}.json"),
            label_json(&name, shift, &OBJECTS, (WIDTH, HEIGHT)),
        )
        .await;
    }
    let negative = |hot: usize| {
        let mut v = unit(hot);
        v[2] = 0.3; // a little of the table, as generic CLIP negatives have
        let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        v.iter().map(|x| x / norm).collect::<Vec<f32>>()
    };
    let embeddings = TextEmbeddings {
        dim: DIM,
        queries: vec![("apple".into(), unit(0)), ("banana".into(), unit(1))],
        negatives: ["object", "things", "stuff", "texture"]
            .iter()
            .enumerate()
            .map(|(i, name)| (name.to_string(), negative(4 + i)))
            .collect(),
    };
    store
        .put(
            &nrgs_schemas::artifact::text_embeddings_key(&dataset),
            Bytes::from(write_text_embeddings(&embeddings).unwrap()),
        )
        .await
        .unwrap();
}
