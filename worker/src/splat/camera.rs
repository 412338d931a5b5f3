//! The rasterizer's camera: f32 pinhole intrinsics and a world-to-camera transform in OpenCV
//! axes (x right, y down, z forward), converted once per view from a [`CameraRecord`].

use nrgs_schemas::camera::CameraRecord;

use super::SplatError;

/// A validated pinhole camera in single precision (docs/protocol.md §2–3).
///
/// Promises: `fx`, `fy` finite and > 0; `cx`, `cy`, `rotation`, `translation` finite;
/// `width`, `height` > 0.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    width: u32,
    height: u32,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    rotation: [[f32; 3]; 3],
    translation: [f32; 3],
}

impl Camera {
    /// A camera from its parts: `intrinsics` = `[fx, fy, cx, cy]`, `rotation` the row-major
    /// world-to-camera R, `translation` its t (μc = R μ + t). Refuses a zero size,
    /// non-positive or non-finite focal lengths and non-finite values.
    pub fn new(
        width: u32,
        height: u32,
        intrinsics: [f32; 4],
        rotation: [[f32; 3]; 3],
        translation: [f32; 3],
    ) -> Result<Self, SplatError> {
        let [fx, fy, cx, cy] = intrinsics;
        if width == 0 || height == 0 {
            return Err(SplatError::InvalidCamera(format!(
                "image size must be > 0, got {width}x{height}"
            )));
        }
        if !(fx.is_finite() && fx > 0.0 && fy.is_finite() && fy > 0.0) {
            return Err(SplatError::InvalidCamera(format!(
                "fx and fy must be finite and > 0, got fx = {fx}, fy = {fy}"
            )));
        }
        if !(cx.is_finite() && cy.is_finite()) {
            return Err(SplatError::InvalidCamera(format!(
                "cx and cy must be finite, got cx = {cx}, cy = {cy}"
            )));
        }
        let all_finite = rotation
            .iter()
            .flatten()
            .chain(&translation)
            .all(|v| v.is_finite());
        if !all_finite {
            return Err(SplatError::InvalidCamera(
                "world_to_camera must be finite".to_string(),
            ));
        }
        Ok(Self {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
            rotation,
            translation,
        })
    }

    /// Converts a camera record (f64, 4×4 row-major `[R | t]`) to f32 and validates it.
    pub fn from_record(record: &CameraRecord) -> Result<Self, SplatError> {
        let m = &record.world_to_camera;
        let rotation = [0, 1, 2].map(|r| [0, 1, 2].map(|c| m[r][c] as f32));
        let translation = [m[0][3] as f32, m[1][3] as f32, m[2][3] as f32];
        let intrinsics = [record.fx, record.fy, record.cx, record.cy].map(|v| v as f32);
        Self::new(
            record.width,
            record.height,
            intrinsics,
            rotation,
            translation,
        )
        .map_err(|error| match error {
            SplatError::InvalidCamera(text) => {
                SplatError::InvalidCamera(format!("camera {:?}: {text}", record.name))
            }
            other => other,
        })
    }

    /// Image width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Image height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// `[fx, fy, cx, cy]` in pixels.
    pub fn intrinsics(&self) -> [f32; 4] {
        [self.fx, self.fy, self.cx, self.cy]
    }

    /// Row-major world-to-camera rotation R.
    pub fn rotation(&self) -> &[[f32; 3]; 3] {
        &self.rotation
    }

    /// World-to-camera translation t.
    pub fn translation(&self) -> [f32; 3] {
        self.translation
    }

    /// Number of pixels, `width · height`.
    pub fn num_pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// μc = R μ + t (docs/protocol.md §3 step 1).
    #[inline]
    pub fn world_to_camera(&self, point: [f32; 3]) -> [f32; 3] {
        let r = &self.rotation;
        let t = self.translation;
        let row = |i: usize| r[i][0] * point[0] + r[i][1] * point[1] + r[i][2] * point[2] + t[i];
        [row(0), row(1), row(2)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nrgs_schemas::camera::Split;

    fn record() -> CameraRecord {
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
    fn record_converts_and_transforms_points() {
        let camera = Camera::from_record(&record()).unwrap();
        assert_eq!((camera.width(), camera.height()), (648, 420));
        assert_eq!(camera.intrinsics(), [500.0, 480.0, 324.0, 210.0]);
        // R (1, 1, 1) + t = (−1 + 1, 1 + 2, 1 + 3) = (0, 3, 4).
        assert_eq!(camera.world_to_camera([1.0, 1.0, 1.0]), [0.0, 3.0, 4.0]);
    }

    #[test]
    fn invalid_records_are_refused() {
        for (fx, fy) in [
            (0.0, 480.0),
            (500.0, -1.0),
            (f64::NAN, 480.0),
            (500.0, f64::INFINITY),
        ] {
            let bad = CameraRecord { fx, fy, ..record() };
            let text = Camera::from_record(&bad).unwrap_err().to_string();
            assert!(text.contains("fx and fy"), "{text}");
            assert!(text.contains("frame_00001"), "{text}");
        }
        let empty = CameraRecord {
            width: 0,
            ..record()
        };
        assert!(
            Camera::from_record(&empty)
                .unwrap_err()
                .to_string()
                .contains("size")
        );
        let mut nan = record();
        nan.world_to_camera[1][3] = f64::NAN;
        assert!(Camera::from_record(&nan).is_err());
    }
}
