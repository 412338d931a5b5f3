//! The `cameras.json` that every graphdeco 3DGS output folder holds (`output/<scene>/cameras.json`,
//! written by its `camera_to_JSON`): a JSON list of
//! `{id, img_name, width, height, position, rotation, fy, fx}` where `position` is the camera
//! centre and `rotation` the camera-to-world rotation (rows of a 3×3), in COLMAP's axes (x right,
//! y down, z forward, the same as ours). The principal point is not stored: graphdeco's
//! rasterizer puts it at the image centre, and so does this reader.
//!
//! Our own form (`{"cameras": [CameraRecord, …]}`, [`super::cameras_json`]) is told apart by its
//! shape, see [`CamerasJsonForm::of`].

use super::FormatError;
use nrgs_schemas::{CameraRecord, Split};
use serde::{Deserialize, Serialize};
use std::collections::HashSet;

/// The two JSON camera forms the worker reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CamerasJsonForm {
    /// Ours: an object with a `cameras` list of camera records.
    Nrgs,
    /// graphdeco 3DGS: a list of `{id, img_name, …, position, rotation, fy, fx}`.
    Graphdeco,
}

impl CamerasJsonForm {
    /// The form of a JSON camera file by its shape, or an error naming both expected shapes.
    pub fn of(bytes: &[u8], file: &str) -> Result<Self, FormatError> {
        let value: serde_json::Value = serde_json::from_slice(bytes).map_err(|error| {
            FormatError::new(
                file,
                format!(
                    "invalid json at line {}, column {}; expected a camera file",
                    error.line(),
                    error.column()
                ),
            )
        })?;
        match &value {
            serde_json::Value::Object(map) if map.contains_key("cameras") => Ok(Self::Nrgs),
            serde_json::Value::Array(items)
                if items.first().is_some_and(|first| {
                    first.get("img_name").is_some()
                        && first.get("rotation").is_some()
                        && first.get("position").is_some()
                }) =>
            {
                Ok(Self::Graphdeco)
            }
            _ => Err(FormatError::new(
                file,
                "expected a camera file of one of two forms: ours, {\"cameras\": [{\"name\", \
                 \"width\", \"height\", \"fx\", \"fy\", \"cx\", \"cy\", \"world_to_camera\", \
                 \"split\"}, …]}, or graphdeco 3DGS's, [{\"id\", \"img_name\", \"width\", \
                 \"height\", \"position\", \"rotation\", \"fy\", \"fx\"}, …]; got neither",
            )),
        }
    }

    /// A short name for messages and `inspect`.
    pub fn describe(self) -> &'static str {
        match self {
            Self::Nrgs => "nrgs camera records",
            Self::Graphdeco => "graphdeco 3DGS cameras.json",
        }
    }
}

/// One entry of a graphdeco `cameras.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraphdecoCamera {
    pub id: i64,
    /// Image name without its extension (graphdeco keeps the part before the first `.`).
    pub img_name: String,
    pub width: u32,
    pub height: u32,
    /// Camera centre in world coordinates.
    pub position: [f64; 3],
    /// Camera-to-world rotation, row-major.
    pub rotation: [[f64; 3]; 3],
    pub fy: f64,
    pub fx: f64,
}

/// Reads a graphdeco `cameras.json` into camera records (file order; graphdeco lists test
/// cameras first). Views named in `test_names` get [`Split::Test`]. Refused: JSON or shape
/// errors (with line and column), no camera, a repeated name, and anything
/// [`super::cameras_json::validate`] refuses (a rotation that is not one, a zero size, …).
pub fn read_graphdeco_cameras(
    bytes: &[u8],
    file: &str,
    test_names: &HashSet<String>,
) -> Result<Vec<CameraRecord>, FormatError> {
    let entries: Vec<GraphdecoCamera> = serde_json::from_slice(bytes).map_err(|error| {
        let message = error.to_string();
        let message = message.split(" at line ").next().unwrap_or(&message);
        FormatError::new(
            file,
            format!(
                "invalid graphdeco cameras.json at line {}, column {}: {message}",
                error.line(),
                error.column()
            ),
        )
    })?;
    if entries.is_empty() {
        return Err(FormatError::new(
            file,
            "expected at least one camera, got none",
        ));
    }
    let mut names = HashSet::new();
    let mut records = Vec::with_capacity(entries.len());
    for entry in &entries {
        let record = to_record(entry, test_names);
        super::cameras_json::validate(&record).map_err(|problem| {
            FormatError::new(
                file,
                format!("camera id {} ('{}'): {problem}", entry.id, entry.img_name),
            )
        })?;
        if !names.insert(record.name.clone()) {
            return Err(FormatError::new(
                file,
                format!(
                    "expected unique img_name values, '{}' appears twice",
                    record.name
                ),
            ));
        }
        records.push(record);
    }
    Ok(records)
}

/// `world_to_camera = [Rᵀ | −Rᵀ c]` from the camera-to-world rotation R and the centre c.
fn to_record(entry: &GraphdecoCamera, test_names: &HashSet<String>) -> CameraRecord {
    let r = &entry.rotation;
    let c = &entry.position;
    let mut world_to_camera = [[0.0, 0.0, 0.0, 1.0]; 4];
    for (i, row) in world_to_camera.iter_mut().take(3).enumerate() {
        // Row i of Rᵀ is column i of R.
        let rt = [r[0][i], r[1][i], r[2][i]];
        *row = [
            rt[0],
            rt[1],
            rt[2],
            -(rt[0] * c[0] + rt[1] * c[1] + rt[2] * c[2]),
        ];
    }
    let name = entry.img_name.clone();
    let split = if test_names.contains(&name) {
        Split::Test
    } else {
        Split::Train
    };
    CameraRecord {
        name,
        width: entry.width,
        height: entry.height,
        fx: entry.fx,
        fy: entry.fy,
        cx: f64::from(entry.width) / 2.0,
        cy: f64::from(entry.height) / 2.0,
        world_to_camera,
        split,
    }
}

/// Writes cameras in graphdeco's form, as its `camera_to_JSON` does (ids in the given order;
/// the principal point is dropped, as graphdeco's file has none).
pub fn write_graphdeco_cameras(cameras: &[CameraRecord]) -> Vec<u8> {
    let entries: Vec<GraphdecoCamera> = cameras
        .iter()
        .enumerate()
        .map(|(id, camera)| {
            let m = &camera.world_to_camera;
            let mut rotation = [[0.0; 3]; 3];
            for (i, row) in rotation.iter_mut().enumerate() {
                *row = [m[0][i], m[1][i], m[2][i]];
            }
            GraphdecoCamera {
                id: id as i64,
                img_name: camera.name.clone(),
                width: camera.width,
                height: camera.height,
                position: camera.centre(),
                rotation,
                fy: camera.fy,
                fx: camera.fx,
            }
        })
        .collect();
    serde_json::to_vec(&entries).unwrap_or_default()
}

/// The largest difference between two camera sets over intrinsics (fx, fy, cx, cy, size) and
/// the 3×4 pose, with the camera it occurs at; cameras are matched by name. `None` when some
/// name of `a` is missing from `b` (the names are returned in the error position instead).
pub fn largest_difference(
    a: &[CameraRecord],
    b: &[CameraRecord],
) -> Result<(f64, String), Vec<String>> {
    let missing: Vec<String> = a
        .iter()
        .filter(|camera| !b.iter().any(|other| other.name == camera.name))
        .map(|camera| camera.name.clone())
        .collect();
    if !missing.is_empty() {
        return Err(missing);
    }
    let mut worst = (0.0f64, String::new());
    for camera in a {
        let Some(other) = b.iter().find(|other| other.name == camera.name) else {
            continue;
        };
        let mut difference = [
            camera.fx - other.fx,
            camera.fy - other.fy,
            camera.cx - other.cx,
            camera.cy - other.cy,
            f64::from(camera.width) - f64::from(other.width),
            f64::from(camera.height) - f64::from(other.height),
        ]
        .iter()
        .fold(0.0f64, |m, d| m.max(d.abs()));
        for (row, other_row) in camera
            .world_to_camera
            .iter()
            .zip(&other.world_to_camera)
            .take(3)
        {
            for (x, y) in row.iter().zip(other_row) {
                difference = difference.max((x - y).abs());
            }
        }
        if difference > worst.0 || worst.1.is_empty() {
            worst = (difference, camera.name.clone());
        }
    }
    Ok(worst)
}

/// How far a graphdeco `cameras.json` may be from the COLMAP model beside it (largest
/// difference over intrinsics and pose) before a warning names the worst camera.
pub const CAMERA_FORMS_TOLERANCE: f64 = 1e-4;

/// The warning to give when a graphdeco `cameras.json` (`graphdeco_file`) disagrees with the
/// COLMAP model (`colmap_file`) it sits beside, by more than [`CAMERA_FORMS_TOLERANCE`] or by
/// lacking some of its images; `None` when they agree. COLMAP is the one used.
pub fn disagreement_with_colmap(
    colmap: &[CameraRecord],
    graphdeco: &[CameraRecord],
    colmap_file: &str,
    graphdeco_file: &str,
) -> Option<String> {
    match largest_difference(colmap, graphdeco) {
        Ok((worst, at)) if worst > CAMERA_FORMS_TOLERANCE => Some(format!(
            "{graphdeco_file} differs from {colmap_file} by up to {worst:.3e} (camera {at:?}); \
             using the COLMAP model"
        )),
        Ok(_) => None,
        Err(missing) => Some(format!(
            "{graphdeco_file} lacks {} of the COLMAP model's images (e.g. {:?}); using the \
             COLMAP model",
            missing.len(),
            missing[0]
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::formats::test_support::{data_file, fuzz};

    fn camera(name: &str, angle: f64) -> CameraRecord {
        let (s, c) = angle.sin_cos();
        CameraRecord {
            name: name.into(),
            width: 648,
            height: 420,
            fx: 500.0,
            fy: 501.0,
            cx: 324.0,
            cy: 210.0,
            world_to_camera: [
                [c, 0.0, s, 0.1],
                [0.0, 1.0, 0.0, -0.2],
                [-s, 0.0, c, 3.0],
                [0.0, 0.0, 0.0, 1.0],
            ],
            split: Split::Train,
        }
    }

    #[test]
    fn a_hand_computed_camera_reads_as_its_world_to_camera() {
        // Camera at c = (1, 2, 3); R (camera-to-world) has the camera axes as columns:
        // x = world +z, y = world +y, z (forward) = world −x.
        let text = br#"[{"id": 0, "img_name": "frame_00001", "width": 100, "height": 80,
            "position": [1.0, 2.0, 3.0],
            "rotation": [[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]],
            "fy": 90.0, "fx": 91.0}]"#;
        let cameras = read_graphdeco_cameras(text, "cameras.json", &HashSet::new()).unwrap();
        let camera = &cameras[0];
        // Rᵀ = [[0,0,1],[0,1,0],[-1,0,0]]; t = −Rᵀ c = −(3, 2, −1) = (−3, −2, 1).
        assert_eq!(
            camera.world_to_camera,
            [
                [0.0, 0.0, 1.0, -3.0],
                [0.0, 1.0, 0.0, -2.0],
                [-1.0, 0.0, 0.0, 1.0],
                [0.0, 0.0, 0.0, 1.0]
            ]
        );
        assert_eq!((camera.cx, camera.cy), (50.0, 40.0));
        assert_eq!((camera.fx, camera.fy), (91.0, 90.0));
        assert_eq!(camera.centre(), [1.0, 2.0, 3.0]);
        assert_eq!(camera.split, Split::Train);
        let test: HashSet<String> = ["frame_00001".to_string()].into();
        let cameras = read_graphdeco_cameras(text, "cameras.json", &test).unwrap();
        assert_eq!(cameras[0].split, Split::Test);
    }

    #[test]
    fn writing_and_reading_round_trips_to_1e_12() {
        let cameras = vec![camera("a", 0.3), camera("b", -1.2)];
        let back = read_graphdeco_cameras(&write_graphdeco_cameras(&cameras), "c", &HashSet::new())
            .unwrap();
        let (worst, _) = largest_difference(&cameras, &back).unwrap();
        assert!(worst < 1e-12, "{worst}");
    }

    /// The garden cameras of gsplat's test asset written as a COLMAP model (binary, one PINHOLE
    /// camera per view, the rotation as a quaternion) and as graphdeco's `cameras.json` (centre
    /// and camera-to-world rotation): both read back to the same matrices to 1e-6.
    #[test]
    fn the_garden_cameras_as_colmap_and_as_graphdeco_give_the_same_matrices() {
        use crate::formats::colmap::{
            CameraModel, ColmapCamera, ColmapImage, colmap_cameras, read_cameras_bin,
            read_images_bin, write_cameras_bin, write_images_bin,
        };
        let Some(bytes) = data_file("gsplat_test_garden.npz") else {
            return;
        };
        let (_, cameras) =
            crate::formats::gsplat_npz::read_gsplat_npz(&bytes, "gsplat_test_garden.npz", 0)
                .unwrap();
        let colmap_intrinsics: Vec<ColmapCamera> = cameras
            .iter()
            .enumerate()
            .map(|(i, c)| ColmapCamera {
                id: i as u32 + 1,
                model: CameraModel::Pinhole,
                width: u64::from(c.width),
                height: u64::from(c.height),
                params: vec![c.fx, c.fy, c.cx, c.cy],
            })
            .collect();
        let images: Vec<ColmapImage> = cameras
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let m = &c.world_to_camera;
                let frame = [0, 1, 2].map(|col| [m[0][col], m[1][col], m[2][col]]);
                ColmapImage {
                    id: i as u32 + 1,
                    qvec: crate::stages::synth::geometry::quaternion(&frame),
                    tvec: [m[0][3], m[1][3], m[2][3]],
                    camera_id: i as u32 + 1,
                    name: format!("{}.JPG", c.name),
                    points2d: Vec::new(),
                }
            })
            .collect();
        let from_colmap = colmap_cameras(
            &read_cameras_bin(&write_cameras_bin(&colmap_intrinsics), "cameras.bin").unwrap(),
            &read_images_bin(&write_images_bin(&images), "images.bin").unwrap(),
            nrgs_schemas::stage::PrincipalPoint::ImageCentre,
            &HashSet::new(),
        )
        .unwrap();
        // graphdeco's file is written from the cameras as 3DGS loads them from COLMAP.
        let graphdeco_bytes = write_graphdeco_cameras(&from_colmap);
        assert_eq!(
            CamerasJsonForm::of(&graphdeco_bytes, "c").unwrap(),
            CamerasJsonForm::Graphdeco
        );
        let from_graphdeco =
            read_graphdeco_cameras(&graphdeco_bytes, "cameras.json", &HashSet::new()).unwrap();
        let (worst, at) = largest_difference(&from_colmap, &from_graphdeco).unwrap();
        assert!(worst < 1e-6, "largest difference {worst} at {at}");
        // And both are the npz's own cameras (poses to 1e-6; the principal point at the centre).
        let mut centred = cameras.clone();
        for camera in &mut centred {
            camera.cx = f64::from(camera.width) / 2.0;
            camera.cy = f64::from(camera.height) / 2.0;
        }
        let (worst, at) = largest_difference(&centred, &from_graphdeco).unwrap();
        assert!(worst < 1e-6, "largest difference {worst} at {at}");
    }

    #[test]
    fn forms_are_told_apart_and_neither_is_refused() {
        let ours = crate::formats::cameras_json::write_cameras_json(&nrgs_schemas::CamerasFile {
            cameras: vec![camera("a", 0.0)],
        });
        assert_eq!(
            CamerasJsonForm::of(&ours, "c").unwrap(),
            CamerasJsonForm::Nrgs
        );
        for neither in [&b"[]"[..], b"{\"frames\": []}", b"[{\"name\": 1}]", b"3"] {
            let error = CamerasJsonForm::of(neither, "out/cameras.json").unwrap_err();
            assert_eq!(error.file, "out/cameras.json");
            assert!(error.problem.contains("got neither"), "{error}");
        }
        let error = CamerasJsonForm::of(b"[{", "c").unwrap_err();
        assert!(
            error.problem.starts_with("invalid json at line 1"),
            "{error}"
        );
    }

    #[test]
    fn bad_entries_are_named() {
        let mut bad = camera("b", 0.0);
        bad.fx = 0.0;
        let bytes = write_graphdeco_cameras(&[camera("a", 0.0), bad]);
        let error = read_graphdeco_cameras(&bytes, "c.json", &HashSet::new()).unwrap_err();
        assert!(
            error
                .problem
                .starts_with("camera id 1 ('b'): expected a finite positive"),
            "{error}"
        );
        let bytes = write_graphdeco_cameras(&[camera("a", 0.0), camera("a", 1.0)]);
        let error = read_graphdeco_cameras(&bytes, "c.json", &HashSet::new()).unwrap_err();
        assert!(error.problem.contains("'a' appears twice"), "{error}");
        let text = String::from_utf8(write_graphdeco_cameras(&[camera("a", 0.0)])).unwrap();
        let error = read_graphdeco_cameras(
            text.replace("\"fx\"", "\"focal\"").as_bytes(),
            "c.json",
            &HashSet::new(),
        )
        .unwrap_err();
        assert!(error.problem.contains("missing field `fx`"), "{error}");
    }

    #[test]
    fn fuzzed_graphdeco_cameras_never_panic() {
        let valid = write_graphdeco_cameras(&[camera("a", 0.1), camera("b", 0.2)]);
        fuzz(&valid, 300, 9, |b| {
            CamerasJsonForm::of(b, "c")?;
            read_graphdeco_cameras(b, "c", &HashSet::new())
        });
    }
}
