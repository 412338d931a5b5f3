//! LangSplat 2D language features of one training image (docs/protocol.md §4): `<stem>_f.npy`,
//! float (n, dim) feature rows, and `<stem>_s.npy`, float (4, H, W) row indices per pixel
//! (−1 = no mask; channels 1, 2, 3 are the granularity levels g = 1, 2, 3; channel 0 unused).

use super::FormatError;
use super::npy::{NdArray, NdData, read_npy};

/// The file names of an image's features and segment maps: `<stem>_f.npy`, `<stem>_s.npy`.
pub fn feature_file_names(stem: &str) -> (String, String) {
    (format!("{stem}_f.npy"), format!("{stem}_s.npy"))
}

/// The validated features of one image.
#[derive(Debug, Clone, PartialEq)]
pub struct LanguageFeatures {
    /// `num_rows × dim` values, row-major; every value finite.
    pub features: Vec<f32>,
    /// Feature dimension (512 for CLIP ViT-B/16).
    pub dim: usize,
    /// Number of feature rows n.
    pub num_rows: usize,
    /// Segment map height in pixels.
    pub height: usize,
    /// Segment map width in pixels.
    pub width: usize,
    /// Per level g = 1, 2, 3 (index g − 1), `height × width` row indices, each in −1..n.
    pub segments: [Vec<i32>; 3],
    /// The `_s.npy` file, named in size errors.
    pub segments_file: String,
}

impl LanguageFeatures {
    /// The feature row `row`, if it exists.
    pub fn feature(&self, row: usize) -> Option<&[f32]> {
        self.features
            .get(row.checked_mul(self.dim)?..row.checked_add(1)?.checked_mul(self.dim)?)
    }

    /// The row index at pixel (`y`, `x`) of level `level` ∈ {1, 2, 3}; −1 means no mask.
    pub fn segment(&self, level: usize, y: usize, x: usize) -> Option<i32> {
        if y >= self.height || x >= self.width {
            return None;
        }
        self.segments
            .get(level.checked_sub(1)?)?
            .get(y * self.width + x)
            .copied()
    }

    /// Checks that the segment maps have the camera's size.
    pub fn expect_size(&self, width: u32, height: u32) -> Result<(), FormatError> {
        if (self.width, self.height) == (width as usize, height as usize) {
            return Ok(());
        }
        Err(FormatError::new(
            &self.segments_file,
            format!(
                "expected segment maps of the camera's size {width}×{height} (w×h), got {}×{}",
                self.width, self.height
            ),
        ))
    }
}

/// Reads and validates one image's features: `_f` must be (n, `expected_dim`) of finite
/// floats; `_s` must be (4, H, W) of integral values in −1..n (floats holding integers, as
/// LangSplat writes them, or integers).
pub fn read_language_features(
    features_bytes: &[u8],
    features_file: &str,
    segments_bytes: &[u8],
    segments_file: &str,
    expected_dim: usize,
) -> Result<LanguageFeatures, FormatError> {
    let features_array = read_npy(features_bytes, features_file)?;
    let (num_rows, dim) = match features_array.shape.as_slice() {
        [n, d] => (*n, *d),
        _ => {
            return Err(FormatError::new(
                features_file,
                format!(
                    "expected features of shape (n, {expected_dim}), got {:?}",
                    features_array.shape
                ),
            ));
        }
    };
    if dim != expected_dim {
        return Err(FormatError::new(
            features_file,
            format!("expected feature dim {expected_dim}, got {dim}"),
        ));
    }
    let features = float_values(&features_array).ok_or_else(|| {
        FormatError::new(
            features_file,
            format!(
                "expected float features, got {}",
                features_array.dtype_name()
            ),
        )
    })?;
    if let Some(bad) = features.iter().position(|v| !v.is_finite()) {
        return Err(FormatError::new(
            features_file,
            format!(
                "expected finite features, row {} has {}",
                bad / dim.max(1),
                features.get(bad).copied().unwrap_or(f32::NAN)
            ),
        ));
    }

    let segments_array = read_npy(segments_bytes, segments_file)?;
    let (height, width) = match segments_array.shape.as_slice() {
        [4, h, w] => (*h, *w),
        other => {
            return Err(FormatError::new(
                segments_file,
                format!(
                    "expected segment indices of shape (4, h, w) (channel 0 unused, 1..3 the levels), got {other:?}"
                ),
            ));
        }
    };
    let values = segments_array.to_f64_vec();
    let plane = height * width;
    let mut segments: [Vec<i32>; 3] = Default::default();
    for (level, out) in segments.iter_mut().enumerate() {
        let level = level + 1;
        let channel = values
            .get(level * plane..(level + 1) * plane)
            .unwrap_or_default();
        out.reserve_exact(plane);
        for (pixel, &value) in channel.iter().enumerate() {
            let at = || {
                format!(
                    "level {level} pixel (y {}, x {})",
                    pixel / width.max(1),
                    pixel % width.max(1)
                )
            };
            if value.fract() != 0.0 || !value.is_finite() {
                return Err(FormatError::new(
                    segments_file,
                    format!("{}: expected an integer row index, got {value}", at()),
                ));
            }
            if value < -1.0 || value >= num_rows as f64 {
                return Err(FormatError::new(
                    segments_file,
                    format!(
                        "{}: expected a row index in -1..{num_rows} (n = {num_rows} feature rows), got {value}",
                        at()
                    ),
                ));
            }
            out.push(value as i32);
        }
    }
    Ok(LanguageFeatures {
        features,
        dim,
        num_rows,
        height,
        width,
        segments,
        segments_file: segments_file.into(),
    })
}

fn float_values(array: &NdArray) -> Option<Vec<f32>> {
    match array.data {
        NdData::F16(_) | NdData::F32(_) | NdData::F64(_) => Some(array.to_f32_vec()),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::formats::npy::write_npy_f32;
    use crate::formats::test_support::fuzz;

    const N: usize = 3;
    const DIM: usize = 4;
    const H: usize = 2;
    const W: usize = 3;

    fn features() -> Vec<f32> {
        (0..N * DIM)
            .map(|i| if i % (DIM + 1) == 0 { 1.0 } else { 0.0 })
            .collect()
    }

    fn segments() -> Vec<f32> {
        let mut s = vec![-1.0; 4 * H * W];
        s[H * W..2 * H * W].copy_from_slice(&[0.0, 0.0, 1.0, -1.0, 2.0, 2.0]);
        s[2 * H * W..3 * H * W].copy_from_slice(&[1.0; H * W]);
        s
    }

    fn read(
        features: &[f32],
        feature_shape: &[usize],
        segments: &[f32],
        segment_shape: &[usize],
    ) -> Result<LanguageFeatures, FormatError> {
        let f = write_npy_f32(feature_shape, features).unwrap();
        let s = write_npy_f32(segment_shape, segments).unwrap();
        read_language_features(&f, "frame_00001_f.npy", &s, "frame_00001_s.npy", DIM)
    }

    #[test]
    fn valid_features_read_with_levels_and_rows() {
        let lf = read(&features(), &[N, DIM], &segments(), &[4, H, W]).unwrap();
        assert_eq!((lf.num_rows, lf.dim, lf.height, lf.width), (N, DIM, H, W));
        assert_eq!(lf.segments[0], vec![0, 0, 1, -1, 2, 2]);
        assert_eq!(lf.segments[1], vec![1; H * W]);
        assert_eq!(lf.segments[2], vec![-1; H * W]);
        assert_eq!(
            (
                lf.segment(1, 1, 0),
                lf.segment(2, 0, 0),
                lf.segment(4, 0, 0),
                lf.segment(1, 2, 0)
            ),
            (Some(-1), Some(1), None, None)
        );
        assert_eq!(lf.feature(2), Some(&[0.0, 0.0, 1.0, 0.0][..]));
        assert_eq!(lf.feature(3), None);
        assert!(lf.expect_size(W as u32, H as u32).is_ok());
        assert_eq!(
            feature_file_names("frame_00001"),
            ("frame_00001_f.npy".into(), "frame_00001_s.npy".into())
        );
    }

    #[test]
    fn an_index_past_the_end_names_file_level_value_and_n() {
        let mut s = segments();
        s[2 * H * W + 4] = 3.0;
        let error = read(&features(), &[N, DIM], &s, &[4, H, W]).unwrap_err();
        assert_eq!(error.file, "frame_00001_s.npy");
        assert_eq!(
            error.problem,
            "level 2 pixel (y 1, x 1): expected a row index in -1..3 (n = 3 feature rows), got 3"
        );
        s[2 * H * W + 4] = -2.0;
        assert!(
            read(&features(), &[N, DIM], &s, &[4, H, W])
                .unwrap_err()
                .problem
                .ends_with("got -2")
        );
        s[2 * H * W + 4] = 0.5;
        let error = read(&features(), &[N, DIM], &s, &[4, H, W]).unwrap_err();
        assert!(
            error
                .problem
                .contains("expected an integer row index, got 0.5"),
            "{error}"
        );
    }

    #[test]
    fn nan_features_name_file_and_row() {
        let mut f = features();
        f[2 * DIM + 1] = f32::NAN;
        let error = read(&f, &[N, DIM], &segments(), &[4, H, W]).unwrap_err();
        assert_eq!(
            error.to_string(),
            "frame_00001_f.npy: expected finite features, row 2 has NaN"
        );
    }

    #[test]
    fn wrong_shapes_and_sizes_are_refused() {
        let error = read(&features(), &[N, DIM], &segments()[..3 * H * W], &[3, H, W]).unwrap_err();
        assert!(
            error
                .problem
                .starts_with("expected segment indices of shape (4, h, w)")
                && error.problem.ends_with("got [3, 2, 3]"),
            "{error}"
        );
        let error = read(&features()[..N * 2], &[N, 2], &segments(), &[4, H, W]).unwrap_err();
        assert_eq!(error.problem, "expected feature dim 4, got 2");
        let error = read(&features(), &[N * DIM], &segments(), &[4, H, W]).unwrap_err();
        assert!(
            error
                .problem
                .starts_with("expected features of shape (n, 4)"),
            "{error}"
        );
        let lf = read(&features(), &[N, DIM], &segments(), &[4, H, W]).unwrap();
        let error = lf.expect_size(648, 420).unwrap_err();
        assert_eq!(
            error.to_string(),
            "frame_00001_s.npy: expected segment maps of the camera's size 648×420 (w×h), got 3×2"
        );
    }

    #[test]
    fn fuzzed_feature_files_never_panic() {
        let f = write_npy_f32(&[N, DIM], &features()).unwrap();
        let s = write_npy_f32(&[4, H, W], &segments()).unwrap();
        fuzz(&s, 200, 7, |b| read_language_features(&f, "f", b, "s", DIM));
        fuzz(&f, 200, 8, |b| read_language_features(b, "f", &s, "s", DIM));
    }
}
