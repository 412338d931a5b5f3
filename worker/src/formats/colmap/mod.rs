//! COLMAP sparse models: `cameras.bin`/`images.bin` (little endian) and their `.txt` forms
//! (docs/protocol.md §2), and their conversion to [`CameraRecord`]s.

use super::FormatError;
use nrgs_schemas::stage::PrincipalPoint;
use nrgs_schemas::{CameraRecord, Split};
use std::collections::{HashMap, HashSet};

mod text;
pub use text::{read_cameras_txt, read_images_txt};

/// COLMAP camera models with their ids and parameter counts (COLMAP `models.h`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CameraModel {
    /// id 0: f, cx, cy.
    SimplePinhole,
    /// id 1: fx, fy, cx, cy.
    Pinhole,
    /// id 2: f, cx, cy, k.
    SimpleRadial,
    /// id 3: f, cx, cy, k1, k2.
    Radial,
    /// id 4: fx, fy, cx, cy, k1, k2, p1, p2.
    Opencv,
    /// id 5 (not supported for conversion).
    OpencvFisheye,
    /// id 6 (not supported for conversion).
    FullOpencv,
    /// id 7 (not supported for conversion).
    Fov,
    /// id 8 (not supported for conversion).
    SimpleRadialFisheye,
    /// id 9 (not supported for conversion).
    RadialFisheye,
    /// id 10 (not supported for conversion).
    ThinPrismFisheye,
}

const MODELS: [(CameraModel, &str, usize); 11] = [
    (CameraModel::SimplePinhole, "SIMPLE_PINHOLE", 3),
    (CameraModel::Pinhole, "PINHOLE", 4),
    (CameraModel::SimpleRadial, "SIMPLE_RADIAL", 4),
    (CameraModel::Radial, "RADIAL", 5),
    (CameraModel::Opencv, "OPENCV", 8),
    (CameraModel::OpencvFisheye, "OPENCV_FISHEYE", 8),
    (CameraModel::FullOpencv, "FULL_OPENCV", 12),
    (CameraModel::Fov, "FOV", 5),
    (CameraModel::SimpleRadialFisheye, "SIMPLE_RADIAL_FISHEYE", 4),
    (CameraModel::RadialFisheye, "RADIAL_FISHEYE", 5),
    (CameraModel::ThinPrismFisheye, "THIN_PRISM_FISHEYE", 12),
];

impl CameraModel {
    /// The model with this COLMAP id.
    pub fn from_id(id: i32) -> Option<Self> {
        MODELS.get(usize::try_from(id).ok()?).map(|m| m.0)
    }

    /// The model with this COLMAP name, e.g. `PINHOLE`.
    pub fn from_name(name: &str) -> Option<Self> {
        MODELS.iter().find(|m| m.1 == name).map(|m| m.0)
    }

    /// The COLMAP id.
    pub fn id(self) -> i32 {
        MODELS.iter().position(|m| m.0 == self).unwrap_or(0) as i32
    }

    /// The COLMAP name.
    pub fn name(self) -> &'static str {
        MODELS.iter().find(|m| m.0 == self).map_or("?", |m| m.1)
    }

    /// How many parameters the model stores.
    pub fn num_params(self) -> usize {
        MODELS.iter().find(|m| m.0 == self).map_or(0, |m| m.2)
    }
}

/// One COLMAP camera (intrinsics shared by images).
#[derive(Debug, Clone, PartialEq)]
pub struct ColmapCamera {
    /// Camera id, referenced by images.
    pub id: u32,
    /// Camera model; fixes the meaning and count of `params`.
    pub model: CameraModel,
    /// Image width in pixels.
    pub width: u64,
    /// Image height in pixels.
    pub height: u64,
    /// Model parameters, `model.num_params()` of them.
    pub params: Vec<f64>,
}

/// One 2D keypoint of an image; `point3d_id` is −1 when untriangulated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColmapPoint2D {
    /// Pixel coordinates.
    pub xy: [f64; 2],
    /// Id of the 3D point, −1 for none.
    pub point3d_id: i64,
}

/// One registered image: world-to-camera rotation (qw qx qy qz) and translation.
#[derive(Debug, Clone, PartialEq)]
pub struct ColmapImage {
    /// Image id.
    pub id: u32,
    /// World-to-camera rotation as a quaternion (w, x, y, z).
    pub qvec: [f64; 4],
    /// World-to-camera translation.
    pub tvec: [f64; 3],
    /// Id of the camera (intrinsics) the image was taken with.
    pub camera_id: u32,
    /// Image file name, e.g. `frame_00001.jpg`.
    pub name: String,
    /// Keypoints (kept so that files round-trip).
    pub points2d: Vec<ColmapPoint2D>,
}

/// The cameras of a model with the file they came from (named in later errors).
#[derive(Debug, Clone, PartialEq)]
pub struct ColmapCameras {
    /// Path or store key of `cameras.bin`/`cameras.txt`.
    pub file: String,
    /// The cameras in file order.
    pub cameras: Vec<ColmapCamera>,
}

/// The images of a model with the file they came from (named in later errors).
#[derive(Debug, Clone, PartialEq)]
pub struct ColmapImages {
    /// Path or store key of `images.bin`/`images.txt`.
    pub file: String,
    /// The images in file order.
    pub images: Vec<ColmapImage>,
}

/// A little-endian cursor whose every read is bounds-checked.
struct Cursor<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Cursor<'_> {
    fn take<const N: usize>(&mut self, what: &str) -> Result<[u8; N], String> {
        let raw = self
            .bytes
            .get(self.at..self.at + N)
            .and_then(|b| <[u8; N]>::try_from(b).ok())
            .ok_or_else(|| {
                format!(
                    "expected {what} at byte {}, the file ends at {}",
                    self.at,
                    self.bytes.len()
                )
            })?;
        self.at += N;
        Ok(raw)
    }
    fn u32(&mut self, what: &str) -> Result<u32, String> {
        self.take(what).map(u32::from_le_bytes)
    }
    fn u64(&mut self, what: &str) -> Result<u64, String> {
        self.take(what).map(u64::from_le_bytes)
    }
    fn f64(&mut self, what: &str) -> Result<f64, String> {
        self.take(what).map(f64::from_le_bytes)
    }
    fn remaining(&self) -> usize {
        self.bytes.len().saturating_sub(self.at)
    }
    /// A count of records of at least `min_bytes` each, checked against the bytes left.
    fn count(&mut self, what: &str, min_bytes: usize) -> Result<usize, String> {
        let count = self.u64(what)?;
        match usize::try_from(count)
            .ok()
            .and_then(|n| n.checked_mul(min_bytes))
        {
            Some(bytes) if bytes <= self.remaining() => Ok(count as usize),
            _ => Err(format!(
                "{what} is {count}, but only {} bytes follow",
                self.remaining()
            )),
        }
    }
}

/// Reads `cameras.bin`.
pub fn read_cameras_bin(bytes: &[u8], file: &str) -> Result<ColmapCameras, FormatError> {
    let mut c = Cursor { bytes, at: 0 };
    let parse = |c: &mut Cursor| -> Result<Vec<ColmapCamera>, String> {
        let count = c.count("the camera count", 24)?;
        let mut cameras = Vec::with_capacity(count);
        for index in 0..count {
            let id = c.u32("a camera id")?;
            let model_id = c.u32("a camera model id")? as i32;
            let model = CameraModel::from_id(model_id)
                .ok_or_else(|| format!("camera {id} (record {index}): expected a camera model id 0..=10, got {model_id}"))?;
            let (width, height) = (c.u64("a width")?, c.u64("a height")?);
            let params = (0..model.num_params())
                .map(|_| c.f64("a camera parameter"))
                .collect::<Result<_, _>>()?;
            cameras.push(ColmapCamera {
                id,
                model,
                width,
                height,
                params,
            });
        }
        Ok(cameras)
    };
    let cameras = parse(&mut c).map_err(|problem| FormatError::new(file, problem))?;
    Ok(ColmapCameras {
        file: file.into(),
        cameras,
    })
}

/// Reads `images.bin`.
pub fn read_images_bin(bytes: &[u8], file: &str) -> Result<ColmapImages, FormatError> {
    let mut c = Cursor { bytes, at: 0 };
    let parse = |c: &mut Cursor| -> Result<Vec<ColmapImage>, String> {
        let count = c.count("the image count", 73)?;
        let mut images = Vec::with_capacity(count);
        for _ in 0..count {
            let id = c.u32("an image id")?;
            let mut qvec = [0.0; 4];
            for q in &mut qvec {
                *q = c.f64("a quaternion")?;
            }
            let mut tvec = [0.0; 3];
            for t in &mut tvec {
                *t = c.f64("a translation")?;
            }
            let camera_id = c.u32("a camera id")?;
            let rest = c.bytes.get(c.at..).unwrap_or_default();
            let end = rest.iter().position(|&b| b == 0).ok_or_else(|| {
                format!("image {id}: expected a nul-terminated name, the file ends")
            })?;
            let name = String::from_utf8(rest[..end].to_vec())
                .map_err(|_| format!("image {id}: expected a utf-8 name"))?;
            c.at += end + 1;
            let num_points = c.count(&format!("image {id}: the point count"), 24)?;
            let mut points2d = Vec::with_capacity(num_points);
            for _ in 0..num_points {
                let xy = [c.f64("a point")?, c.f64("a point")?];
                points2d.push(ColmapPoint2D {
                    xy,
                    point3d_id: c.u64("a point id")? as i64,
                });
            }
            images.push(ColmapImage {
                id,
                qvec,
                tvec,
                camera_id,
                name,
                points2d,
            });
        }
        Ok(images)
    };
    let images = parse(&mut c).map_err(|problem| FormatError::new(file, problem))?;
    Ok(ColmapImages {
        file: file.into(),
        images,
    })
}

/// The two file formats of a COLMAP model (`cameras`/`images` `.bin` or `.txt`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelFormat {
    Binary,
    Text,
}

impl ModelFormat {
    /// In the order readers look for them: binary first.
    pub const ALL: [ModelFormat; 2] = [ModelFormat::Binary, ModelFormat::Text];

    /// The files' extension, `bin` or `txt`.
    pub fn extension(self) -> &'static str {
        match self {
            Self::Binary => "bin",
            Self::Text => "txt",
        }
    }
}

/// Reads a model's `cameras` and `images` files in `format`.
pub fn read_model(
    format: ModelFormat,
    (cameras, cameras_file): (&[u8], &str),
    (images, images_file): (&[u8], &str),
) -> Result<(ColmapCameras, ColmapImages), FormatError> {
    Ok(match format {
        ModelFormat::Binary => (
            read_cameras_bin(cameras, cameras_file)?,
            read_images_bin(images, images_file)?,
        ),
        ModelFormat::Text => (
            read_cameras_txt(cameras, cameras_file)?,
            read_images_txt(images, images_file)?,
        ),
    })
}

/// Reads the model in a local folder (`sparse/0`): `cameras.bin` + `images.bin`, else the
/// `.txt` pair. `None` when the folder has neither cameras file; a cameras file without its
/// images file is an error naming both.
pub fn read_model_folder(
    dir: &std::path::Path,
) -> Result<Option<(ColmapCameras, ColmapImages, ModelFormat)>, FormatError> {
    for format in ModelFormat::ALL {
        let cameras = dir.join(format!("cameras.{}", format.extension()));
        if !cameras.is_file() {
            continue;
        }
        let images = dir.join(format!("images.{}", format.extension()));
        let (cameras_file, images_file) =
            (cameras.display().to_string(), images.display().to_string());
        if !images.is_file() {
            return Err(FormatError::new(
                images_file,
                format!("missing; {cameras_file} needs it"),
            ));
        }
        let (cameras, images) = read_model(
            format,
            (&super::read_file(&cameras)?, &cameras_file),
            (&super::read_file(&images)?, &images_file),
        )?;
        return Ok(Some((cameras, images, format)));
    }
    Ok(None)
}

/// Writes `cameras.bin`.
pub fn write_cameras_bin(cameras: &[ColmapCamera]) -> Vec<u8> {
    let mut out = (cameras.len() as u64).to_le_bytes().to_vec();
    for camera in cameras {
        out.extend(camera.id.to_le_bytes());
        out.extend(camera.model.id().to_le_bytes());
        out.extend(camera.width.to_le_bytes());
        out.extend(camera.height.to_le_bytes());
        camera
            .params
            .iter()
            .for_each(|p| out.extend(p.to_le_bytes()));
    }
    out
}

/// Writes `images.bin`.
pub fn write_images_bin(images: &[ColmapImage]) -> Vec<u8> {
    let mut out = (images.len() as u64).to_le_bytes().to_vec();
    for image in images {
        out.extend(image.id.to_le_bytes());
        image
            .qvec
            .iter()
            .chain(&image.tvec)
            .for_each(|v| out.extend(v.to_le_bytes()));
        out.extend(image.camera_id.to_le_bytes());
        out.extend(image.name.as_bytes());
        out.push(0);
        out.extend((image.points2d.len() as u64).to_le_bytes());
        for point in &image.points2d {
            point.xy.iter().for_each(|v| out.extend(v.to_le_bytes()));
            out.extend(point.point3d_id.to_le_bytes());
        }
    }
    out
}

/// The rotation of a (w, x, y, z) quaternion, normalized first (as COLMAP does on read).
pub fn quaternion_to_rotation(q: [f64; 4]) -> Option<[[f64; 3]; 3]> {
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(norm.is_finite() && norm > 0.0) {
        return None;
    }
    let [w, x, y, z] = q.map(|v| v / norm);
    Some([
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ])
}

/// fx, fy, cx, cy of a supported model (distortion ignored).
fn intrinsics(camera: &ColmapCamera) -> Result<[f64; 4], String> {
    let p = &camera.params;
    let values = match (camera.model, p.as_slice()) {
        (
            CameraModel::SimplePinhole | CameraModel::SimpleRadial | CameraModel::Radial,
            [f, cx, cy, ..],
        ) => [*f, *f, *cx, *cy],
        (CameraModel::Pinhole | CameraModel::Opencv, [fx, fy, cx, cy, ..]) => [*fx, *fy, *cx, *cy],
        (model, _) if model.num_params() == p.len() => {
            return Err(format!(
                "camera {}: unsupported camera model {}; supported: SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV (distortion ignored)",
                camera.id,
                model.name()
            ));
        }
        (model, _) => {
            return Err(format!(
                "camera {}: expected {} parameters for {}, got {}",
                camera.id,
                model.num_params(),
                model.name(),
                p.len()
            ));
        }
    };
    if !values.iter().all(|v| v.is_finite()) || values[0] <= 0.0 || values[1] <= 0.0 {
        return Err(format!(
            "camera {}: expected finite positive focal lengths, got fx {} fy {}",
            camera.id, values[0], values[1]
        ));
    }
    Ok(values)
}

/// Builds the camera records of a COLMAP model, sorted by name: W2C = [R(q) | t],
/// name = the image file stem, split = test when the stem is in `test_names`, principal
/// point per `principal_point` (the image centre W/2, H/2 by default).
pub fn colmap_cameras(
    cameras: &ColmapCameras,
    images: &ColmapImages,
    principal_point: PrincipalPoint,
    test_names: &HashSet<String>,
) -> Result<Vec<CameraRecord>, FormatError> {
    let by_id: HashMap<u32, &ColmapCamera> = cameras.cameras.iter().map(|c| (c.id, c)).collect();
    let mut records = Vec::with_capacity(images.images.len());
    let mut seen = HashSet::new();
    for image in &images.images {
        let image_error = |problem: String| {
            FormatError::new(
                &images.file,
                format!("image {} ({}): {problem}", image.id, image.name),
            )
        };
        let camera = by_id.get(&image.camera_id).ok_or_else(|| {
            image_error(format!(
                "expected a camera with id {} in {}, there is none",
                image.camera_id, cameras.file
            ))
        })?;
        let [fx, fy, stored_cx, stored_cy] =
            intrinsics(camera).map_err(|p| FormatError::new(&cameras.file, p))?;
        let size = |v: u64, what: &str| {
            u32::try_from(v).ok().filter(|&v| v > 0).ok_or_else(|| {
                FormatError::new(
                    &cameras.file,
                    format!(
                        "camera {}: expected a positive {what} below 2^32, got {v}",
                        camera.id
                    ),
                )
            })
        };
        let (width, height) = (size(camera.width, "width")?, size(camera.height, "height")?);
        let (cx, cy) = match principal_point {
            PrincipalPoint::ImageCentre => (f64::from(width) / 2.0, f64::from(height) / 2.0),
            PrincipalPoint::AsStored => (stored_cx, stored_cy),
        };
        let rotation = quaternion_to_rotation(image.qvec).ok_or_else(|| {
            image_error(format!(
                "expected a non-zero finite quaternion, got {:?}",
                image.qvec
            ))
        })?;
        if !image.tvec.iter().all(|t| t.is_finite()) {
            return Err(image_error(format!(
                "expected a finite translation, got {:?}",
                image.tvec
            )));
        }
        let base = image.name.rsplit(['/', '\\']).next().unwrap_or_default();
        let name = std::path::Path::new(base)
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or(base)
            .to_string();
        if !seen.insert(name.clone()) {
            return Err(image_error(format!(
                "expected unique image stems, '{name}' appears twice"
            )));
        }
        let mut world_to_camera = [[0.0, 0.0, 0.0, 1.0]; 4];
        for (row, (r, t)) in world_to_camera
            .iter_mut()
            .zip(rotation.iter().zip(image.tvec))
        {
            *row = [r[0], r[1], r[2], t];
        }
        let split = if test_names.contains(&name) {
            Split::Test
        } else {
            Split::Train
        };
        records.push(CameraRecord {
            name,
            width,
            height,
            fx,
            fy,
            cx,
            cy,
            world_to_camera,
            split,
        });
    }
    records.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(records)
}

#[cfg(test)]
mod tests;
