//! Cameras as every stage sees them, and the `cameras.json` file format (docs/protocol.md §2).

use serde::{Deserialize, Serialize};

/// Which split a view belongs to. Only `Train` views are lifted or regularized on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    Train,
    Test,
}

/// One pinhole camera in OpenCV axes (x right, y down, z forward).
///
/// `world_to_camera` is the 4×4 row-major matrix `[R | t; 0 0 0 1]`. The principal point is
/// used as given; readers of formats whose reference pipeline ignores it (COLMAP) put it at
/// the image centre before building this record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraRecord {
    /// Image stem, e.g. `frame_00001`; matches the LangSplat feature and label file names.
    pub name: String,
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub world_to_camera: [[f64; 4]; 4],
    pub split: Split,
}

impl CameraRecord {
    /// Camera centre in world coordinates, `−Rᵀ t`.
    pub fn centre(&self) -> [f64; 3] {
        let m = &self.world_to_camera;
        let t = [m[0][3], m[1][3], m[2][3]];
        let mut c = [0.0; 3];
        for (j, cj) in c.iter_mut().enumerate() {
            *cj = -(m[0][j] * t[0] + m[1][j] * t[1] + m[2][j] * t[2]);
        }
        c
    }

    /// Horizontal field of view in radians.
    pub fn fov_x(&self) -> f64 {
        2.0 * (0.5 * f64::from(self.width) / self.fx).atan()
    }

    /// Vertical field of view in radians.
    pub fn fov_y(&self) -> f64 {
        2.0 * (0.5 * f64::from(self.height) / self.fy).atan()
    }

    /// The same camera at another image size, keeping the field of view
    /// (`fx' = W' / (2 tan(FoVx / 2))`) and the principal point's relative position.
    pub fn rescaled(&self, width: u32, height: u32) -> CameraRecord {
        let sx = f64::from(width) / f64::from(self.width);
        let sy = f64::from(height) / f64::from(self.height);
        CameraRecord {
            width,
            height,
            fx: f64::from(width) / (2.0 * (self.fov_x() / 2.0).tan()),
            fy: f64::from(height) / (2.0 * (self.fov_y() / 2.0).tan()),
            cx: self.cx * sx,
            cy: self.cy * sy,
            ..self.clone()
        }
    }
}

/// Our simple `cameras.json`: `{"cameras": [CameraRecord, …]}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CamerasFile {
    pub cameras: Vec<CameraRecord>,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> CameraRecord {
        CameraRecord {
            name: "frame_00001".into(),
            width: 648,
            height: 420,
            fx: 500.0,
            fy: 480.0,
            cx: 324.0,
            cy: 210.0,
            world_to_camera: [
                [0.0, -1.0, 0.0, 1.0],
                [1.0, 0.0, 0.0, 2.0],
                [0.0, 0.0, 1.0, 3.0],
                [0.0, 0.0, 0.0, 1.0],
            ],
            split: Split::Train,
        }
    }

    #[test]
    fn centre_is_minus_r_transpose_t() {
        // Rᵀ t = (0·1 + 1·2 + 0·3, −1·1 + 0 + 0, 3) = (2, −1, 3).
        assert_eq!(camera().centre(), [-2.0, 1.0, -3.0]);
    }

    #[test]
    fn rescale_keeps_field_of_view() {
        let c = camera();
        let half = c.rescaled(324, 210);
        assert!((half.fx - 250.0).abs() < 1e-9);
        assert!((half.fy - 240.0).abs() < 1e-9);
        assert!((half.fov_x() - c.fov_x()).abs() < 1e-12);
    }

    #[test]
    fn json_round_trip_and_unknown_fields_refused() {
        let file = CamerasFile {
            cameras: vec![camera()],
        };
        let text = serde_json::to_string(&file).unwrap();
        let back: CamerasFile = serde_json::from_str(&text).unwrap();
        assert_eq!(back, file);
        let bad = text.replace("\"split\"", "\"colour\":1,\"split\"");
        assert!(serde_json::from_str::<CamerasFile>(&bad).is_err());
    }
}
