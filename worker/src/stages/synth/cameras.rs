//! Cameras: training views on an upper-hemisphere orbit (or a sphere, in labelled mode) looking
//! at the scene's centre, test views at other positions, all PINHOLE with the principal point
//! at the image centre (so the reference's image-centre rule is exact), 60° horizontal field of
//! view, and their COLMAP files.

use super::geometry::{cross, dot, quaternion, unit};
use super::random::{normal, purpose, stream};
use super::scene::CameraLayout;
use crate::formats::colmap::{
    CameraModel, ColmapCamera, ColmapImage, write_cameras_bin, write_images_bin,
};
use nrgs_schemas::synth::SynthSizes;
use nrgs_schemas::{CameraRecord, Split};
use rand::Rng;
use std::f64::consts::{PI, TAU};

/// Horizontal field of view of every view.
pub const FIELD_OF_VIEW_X_DEGREES: f64 = 60.0;

/// The world-to-camera rows [right; down; forward] and t = −R eye of a camera at `eye` looking
/// at `target` with `up` pointing up in the image (OpenCV axes).
pub fn look_at(eye: [f64; 3], target: [f64; 3], up: [f64; 3]) -> [[f64; 4]; 4] {
    let forward = unit([0, 1, 2].map(|k| target[k] - eye[k]));
    let mut right = cross(forward, up);
    if dot(right, right) < 1e-8 {
        // Looking along the up axis: any right vector orthogonal to it will do.
        let helper = if forward[0].abs() < 0.9 {
            [1.0, 0.0, 0.0]
        } else {
            [0.0, 1.0, 0.0]
        };
        right = cross(forward, cross(helper, forward));
    }
    let right = unit(right);
    let down = cross(forward, right);
    let mut matrix = [[0.0, 0.0, 0.0, 1.0]; 4];
    for (row, axis) in matrix.iter_mut().zip([right, down, forward]) {
        *row = [axis[0], axis[1], axis[2], -dot(axis, eye)];
    }
    matrix
}

/// Camera centres with their split, before naming.
fn positions(
    layout: &CameraLayout,
    sizes: &SynthSizes,
    rng: &mut impl Rng,
) -> Vec<(f64, [f64; 3], [f64; 3], Split)> {
    let (train, test) = (
        sizes.num_train_views as usize,
        sizes.num_test_views as usize,
    );
    let golden = (5f64.sqrt() - 1.0) / 2.0;
    let mut views = Vec::with_capacity(train + test);
    match *layout {
        CameraLayout::Orbit { target, distance } => {
            let place =
                |azimuth: f64, elevation: f64, distance: f64, rng: &mut dyn FnMut() -> f64| {
                    let (se, ce) = elevation.sin_cos();
                    let (sa, ca) = azimuth.sin_cos();
                    let eye = [
                        target[0] + distance * ce * ca,
                        target[1] + distance * ce * sa,
                        target[2] + distance * se,
                    ];
                    let aim = [
                        target[0] + 0.03 * rng(),
                        target[1] + 0.03 * rng(),
                        target[2],
                    ];
                    (eye, aim)
                };
            let offset = rng.random_range(0.0..TAU);
            for i in 0..train {
                let step = TAU / train as f64;
                let azimuth = offset + step * (i as f64 + rng.random_range(-0.3..0.3));
                let elevation = (20.0 + 45.0 * ((i as f64 * golden) % 1.0)).to_radians();
                let d = rng.random_range(distance[0]..distance[1]);
                let (eye, aim) = place(azimuth, elevation, d, &mut || normal(rng));
                views.push((azimuth.rem_euclid(TAU), eye, aim, Split::Train));
            }
            for j in 0..test {
                let azimuth =
                    offset + TAU * (j as f64 + 0.5) / test as f64 + 0.5 * TAU / train as f64;
                let elevation = (27.0 + 30.0 * ((j as f64 * golden + 0.31) % 1.0)).to_radians();
                let d = 0.5 * (distance[0] + distance[1]);
                let (eye, aim) = place(azimuth, elevation, d, &mut || normal(rng));
                views.push((azimuth.rem_euclid(TAU), eye, aim, Split::Test));
            }
        }
        CameraLayout::Sphere {
            target,
            distance,
            up,
        } => {
            let up = unit(up);
            let helper = if up[0].abs() < 0.9 {
                [1.0, 0.0, 0.0]
            } else {
                [0.0, 1.0, 0.0]
            };
            let e1 = unit(cross(up, helper));
            let e2 = cross(up, e1);
            let turn = rng.random_range(0.0..TAU);
            let lattice = |count: usize, shift: f64, split: Split, views: &mut Vec<_>| {
                for i in 0..count {
                    // A Fibonacci lattice, kept 18° away from the poles.
                    let z = (1.0 - 2.0 * (i as f64 + shift) / count as f64) * 0.95;
                    let azimuth = turn + PI * (3.0 - 5f64.sqrt()) * (i as f64 + shift);
                    let r = (1.0 - z * z).sqrt();
                    let (s, c) = azimuth.sin_cos();
                    let d = [0, 1, 2].map(|k| r * c * e1[k] + r * s * e2[k] + z * up[k]);
                    let eye = [0, 1, 2].map(|k| target[k] + distance * d[k]);
                    views.push((azimuth.rem_euclid(TAU), eye, target, split));
                }
            };
            lattice(train, 0.5, Split::Train, &mut views);
            lattice(test, 0.25 + 0.5 * golden, Split::Test, &mut views);
        }
    }
    views
}

/// The cameras of a scene, named `frame_00001`, … in order of azimuth (test views interleave
/// with training views, as in a captured sequence).
pub fn scene_cameras(
    layout: &CameraLayout,
    sizes: &SynthSizes,
    seed: u64,
    scene_index: u64,
) -> Vec<CameraRecord> {
    let mut rng = stream(seed, &[scene_index, purpose::CAMERAS]);
    let mut views = positions(layout, sizes, &mut rng);
    views.sort_by(|a, b| a.0.total_cmp(&b.0));
    let up = match *layout {
        CameraLayout::Orbit { .. } => [0.0, 0.0, 1.0],
        CameraLayout::Sphere { up, .. } => up,
    };
    views
        .into_iter()
        .enumerate()
        .map(|(index, (_, eye, target, split))| {
            frame_camera(
                index,
                sizes.width,
                sizes.height,
                look_at(eye, target, up),
                split,
            )
        })
        .collect()
}

/// View `index` (0-based) as `frame_<index + 1:05>`: PINHOLE with the
/// [`FIELD_OF_VIEW_X_DEGREES`] horizontal field of view and the principal point at the image
/// centre.
pub fn frame_camera(
    index: usize,
    width: u32,
    height: u32,
    world_to_camera: [[f64; 4]; 4],
    split: Split,
) -> CameraRecord {
    let focal = f64::from(width) / (2.0 * (FIELD_OF_VIEW_X_DEGREES.to_radians() / 2.0).tan());
    CameraRecord {
        name: format!("frame_{:05}", index + 1),
        width,
        height,
        fx: focal,
        fy: focal,
        cx: f64::from(width) / 2.0,
        cy: f64::from(height) / 2.0,
        world_to_camera,
        split,
    }
}

/// `sparse/0/cameras.bin` and `images.bin` of the cameras (one shared PINHOLE camera), and
/// `test.txt` (test image stems, one per line).
pub fn colmap_files(cameras: &[CameraRecord]) -> (Vec<u8>, Vec<u8>, String) {
    let first = &cameras[0];
    let camera = ColmapCamera {
        id: 1,
        model: CameraModel::Pinhole,
        width: u64::from(first.width),
        height: u64::from(first.height),
        params: vec![first.fx, first.fy, first.cx, first.cy],
    };
    let images: Vec<ColmapImage> = cameras
        .iter()
        .enumerate()
        .map(|(index, record)| {
            let m = &record.world_to_camera;
            let frame = [0, 1, 2].map(|c| [m[0][c], m[1][c], m[2][c]]);
            ColmapImage {
                id: index as u32 + 1,
                qvec: quaternion(&frame),
                tvec: [m[0][3], m[1][3], m[2][3]],
                camera_id: 1,
                name: format!("{}.png", record.name),
                points2d: Vec::new(),
            }
        })
        .collect();
    let test: String = cameras
        .iter()
        .filter(|c| c.split == Split::Test)
        .map(|c| format!("{}\n", c.name))
        .collect();
    (
        write_cameras_bin(&[camera]),
        write_images_bin(&images),
        test,
    )
}
