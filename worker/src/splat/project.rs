//! Projection of 3D Gaussians to screen-space ellipses (docs/protocol.md §3 steps 1–5, the
//! arithmetic of gsplat v1.4 `fully_fused_projection_fwd` without antialiasing).

use nrgs_schemas::stage::RasterParams;
use rayon::prelude::*;

use super::{Camera, SplatError};
use crate::gaussians::Gaussians;

/// The screen-space Gaussians of one view, structure of arrays indexed like the input.
///
/// A culled Gaussian has `radii[i] == 0` and zeros everywhere else (gsplat's convention).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Projection {
    /// Pixel-space mean μ2 = (fx x/z + cx, fy y/z + cy), from the unclamped mean (step 3).
    pub means2d: Vec<[f32; 2]>,
    /// Inverse of the low-passed 2D covariance, (A, B, C) = (c, −b, a)/det (step 4).
    pub conics: Vec<[f32; 3]>,
    /// Camera-space depth μc.z, the front-to-back sort key.
    pub depths: Vec<f32>,
    /// Pixel radius ceil(3 sqrt(λmax)) (step 5); 0 = culled.
    pub radii: Vec<u32>,
    /// Opacities, copied from the input (gsplat v1.4 without antialiasing does not rescale).
    pub opacities: Vec<f32>,
}

/// One projected Gaussian (what [`project_one`] returns for a visible one).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProjectedGaussian {
    pub mean2d: [f32; 2],
    pub conic: [f32; 3],
    pub depth: f32,
    pub radius: u32,
}

impl Projection {
    /// Number of Gaussians, visible or not.
    pub fn len(&self) -> usize {
        self.radii.len()
    }

    /// Whether there are no Gaussians at all.
    pub fn is_empty(&self) -> bool {
        self.radii.is_empty()
    }

    /// Whether Gaussian `index` survived every cull of steps 1–5.
    pub fn is_visible(&self, index: usize) -> bool {
        self.radii[index] > 0
    }

    /// Number of visible Gaussians.
    pub fn num_visible(&self) -> usize {
        self.radii.iter().filter(|&&r| r > 0).count()
    }

    /// The lift's feature-read pixel `(row, col) = (floor(μ2.y), floor(μ2.x))` clamped to the
    /// image (docs/protocol.md §4); `None` for a culled Gaussian.
    pub fn feature_pixel(&self, index: usize, camera: &Camera) -> Option<(u32, u32)> {
        if !self.is_visible(index) {
            return None;
        }
        let [x, y] = self.means2d[index];
        let clamp = |v: f32, size: u32| v.floor().clamp(0.0, (size - 1) as f32) as u32;
        Some((clamp(y, camera.height()), clamp(x, camera.width())))
    }

    /// The pixel where the lift's significance weight is taken, `(row, col) =
    /// (floor(μ2.y − 0.5), floor(μ2.x − 0.5))`: the pixel whose centre c has 0 ≤ μ2 − c < 1
    /// (docs/protocol.md §4). `None` when culled or when that pixel lies outside the image.
    pub fn significance_pixel(&self, index: usize, camera: &Camera) -> Option<(u32, u32)> {
        if !self.is_visible(index) {
            return None;
        }
        let [x, y] = self.means2d[index];
        let (col, row) = ((x - 0.5).floor(), (y - 0.5).floor());
        let inside =
            col >= 0.0 && row >= 0.0 && col < camera.width() as f32 && row < camera.height() as f32;
        inside.then_some((row as u32, col as u32))
    }
}

/// Projects every Gaussian for one view, in parallel over Gaussians (docs/protocol.md §3 steps
/// 1–5).
pub fn project(
    gaussians: &Gaussians,
    camera: &Camera,
    params: &RasterParams,
) -> Result<Projection, SplatError> {
    let n = gaussians.len();
    for (what, got) in [
        ("scales", gaussians.scales.len()),
        ("rotations", gaussians.rotations.len()),
        ("opacities", gaussians.opacities.len()),
    ] {
        if got != n {
            return Err(SplatError::LengthMismatch {
                what,
                expected: n,
                got,
            });
        }
    }
    let mut projection = Projection {
        means2d: vec![[0.0; 2]; n],
        conics: vec![[0.0; 3]; n],
        depths: vec![0.0; n],
        radii: vec![0; n],
        opacities: gaussians.opacities.clone(),
    };
    projection
        .means2d
        .par_iter_mut()
        .zip(projection.conics.par_iter_mut())
        .zip(projection.depths.par_iter_mut())
        .zip(projection.radii.par_iter_mut())
        .enumerate()
        .for_each(|(i, (((mean2d, conic), depth), radius))| {
            let position = gaussians.positions[i];
            let (scale, rotation) = (gaussians.scales[i], gaussians.rotations[i]);
            if let Some(p) = project_one(position, scale, rotation, camera, params) {
                (*mean2d, *conic, *depth, *radius) = (p.mean2d, p.conic, p.depth, p.radius);
            }
        });
    Ok(projection)
}

/// Projects one Gaussian (position, activated scale, (w, x, y, z) quaternion); `None` when it
/// is culled: outside [near, far] or not finite (step 1), det ≤ 0 (step 4), radius ≤ 0 or a
/// disc that misses the image (step 5).
#[inline]
pub fn project_one(
    position: [f32; 3],
    scale: [f32; 3],
    rotation: [f32; 4],
    camera: &Camera,
    params: &RasterParams,
) -> Option<ProjectedGaussian> {
    // Step 1: camera-space mean, near/far cull (NaN depths are culled too).
    let mean_c = camera.world_to_camera(position);
    let z = mean_c[2];
    if z.is_nan() || z < params.near_plane || z > params.far_plane {
        return None;
    }
    // Step 1: Σc = Rc Σ Rcᵀ with Σ = R S Sᵀ Rᵀ (docs/protocol.md §1).
    let covariance = covariance_3d(scale, rotation);
    let rc = camera.rotation();
    let covariance_c = mat3_mul(&mat3_mul(rc, &covariance), &transpose3(rc));
    // Steps 2–3: the clamped Jacobian and the unclamped mean.
    let (mut cov2d, mean2d) = perspective(mean_c, &covariance_c, camera);
    // Step 4: low-pass filter (after the 2D covariance, as gsplat's add_blur), det, conic.
    cov2d[0] += params.eps_2d;
    cov2d[2] += params.eps_2d;
    let [a, b, c] = cov2d;
    let det = a * c - b * b;
    if det.is_nan() || det <= 0.0 {
        return None;
    }
    let inverse_det = 1.0 / det; // gsplat multiplies by 1/det
    let conic = [c * inverse_det, -b * inverse_det, a * inverse_det];
    // Step 5: three sigmas of the major axis.
    let m = 0.5 * (a + c);
    let lambda_max = m + (m * m - det).max(0.01).sqrt();
    let radius = (3.0 * lambda_max.sqrt()).ceil();
    if radius.is_nan() || radius <= 0.0 {
        return None;
    }
    let (width, height) = (camera.width() as f32, camera.height() as f32);
    if mean2d[0] + radius <= 0.0
        || mean2d[0] - radius >= width
        || mean2d[1] + radius <= 0.0
        || mean2d[1] - radius >= height
    {
        return None;
    }
    Some(ProjectedGaussian {
        mean2d,
        conic,
        depth: z,
        radius: radius.min(u32::MAX as f32) as u32,
    })
}

/// Σ = R S Sᵀ Rᵀ from an activated scale and a (w, x, y, z) quaternion, normalized again as
/// gsplat's `quat_to_rotmat` does (docs/protocol.md §1).
#[inline]
pub fn covariance_3d(scale: [f32; 3], quaternion: [f32; 4]) -> [[f32; 3]; 3] {
    let [w, x, y, z] = quaternion;
    let inverse_norm = 1.0 / (w * w + x * x + y * y + z * z).sqrt();
    let [w, x, y, z] = [
        w * inverse_norm,
        x * inverse_norm,
        y * inverse_norm,
        z * inverse_norm,
    ];
    let (x2, y2, z2) = (x * x, y * y, z * z);
    let (xy, xz, yz) = (x * y, x * z, y * z);
    let (wx, wy, wz) = (w * x, w * y, w * z);
    let r = [
        [1.0 - 2.0 * (y2 + z2), 2.0 * (xy - wz), 2.0 * (xz + wy)],
        [2.0 * (xy + wz), 1.0 - 2.0 * (x2 + z2), 2.0 * (yz - wx)],
        [2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (x2 + y2)],
    ];
    let scaled = |row: [f32; 3]| [row[0] * scale[0], row[1] * scale[1], row[2] * scale[2]];
    let m = [scaled(r[0]), scaled(r[1]), scaled(r[2])];
    mat3_mul(&m, &transpose3(&m))
}

/// Steps 2–3: Σ2 = J Σc Jᵀ (upper triangle `[a, b, c]`) with the Jacobian evaluated at the
/// clamped mean, and μ2 from the unclamped mean (gsplat's `persp_proj`).
#[inline]
pub(crate) fn perspective(
    mean_c: [f32; 3],
    covariance_c: &[[f32; 3]; 3],
    camera: &Camera,
) -> ([f32; 3], [f32; 2]) {
    let [fx, fy, cx, cy] = camera.intrinsics();
    let (width, height) = (camera.width() as f32, camera.height() as f32);
    let [x, y, z] = mean_c;
    // Step 2.
    let tan_fov_x = 0.5 * width / fx;
    let tan_fov_y = 0.5 * height / fy;
    let lim_x_pos = (width - cx) / fx + 0.3 * tan_fov_x;
    let lim_x_neg = cx / fx + 0.3 * tan_fov_x;
    let lim_y_pos = (height - cy) / fy + 0.3 * tan_fov_y;
    let lim_y_neg = cy / fy + 0.3 * tan_fov_y;
    let rz = 1.0 / z;
    let rz2 = rz * rz;
    let tx = z * lim_x_pos.min((-lim_x_neg).max(x * rz));
    let ty = z * lim_y_pos.min((-lim_y_neg).max(y * rz));
    // Step 3: J = [[fx/z, 0, −fx tx/z²], [0, fy/z, −fy ty/z²]].
    let j = [
        [fx * rz, 0.0, -fx * tx * rz2],
        [0.0, fy * rz, -fy * ty * rz2],
    ];
    let times_sigma = |row: &[f32; 3], k: usize| {
        row[0] * covariance_c[0][k] + row[1] * covariance_c[1][k] + row[2] * covariance_c[2][k]
    };
    let js = [
        [
            times_sigma(&j[0], 0),
            times_sigma(&j[0], 1),
            times_sigma(&j[0], 2),
        ],
        [
            times_sigma(&j[1], 0),
            times_sigma(&j[1], 1),
            times_sigma(&j[1], 2),
        ],
    ];
    let dot = |p: &[f32; 3], q: &[f32; 3]| p[0] * q[0] + p[1] * q[1] + p[2] * q[2];
    let cov2d = [dot(&js[0], &j[0]), dot(&js[0], &j[1]), dot(&js[1], &j[1])];
    let mean2d = [fx * x * rz + cx, fy * y * rz + cy];
    (cov2d, mean2d)
}

// The 3 × 3 helpers spell their cells out: `[_; 3].map` is not inlined across this crate's
// codegen units, and the projection of a view calls them for every Gaussian (garden view 0:
// 12 ms of 1-thread projection with the maps).
#[inline(always)]
fn mat3_mul(p: &[[f32; 3]; 3], q: &[[f32; 3]; 3]) -> [[f32; 3]; 3] {
    let cell = |i: usize, k: usize| p[i][0] * q[0][k] + p[i][1] * q[1][k] + p[i][2] * q[2][k];
    [
        [cell(0, 0), cell(0, 1), cell(0, 2)],
        [cell(1, 0), cell(1, 1), cell(1, 2)],
        [cell(2, 0), cell(2, 1), cell(2, 2)],
    ]
}

#[inline(always)]
fn transpose3(p: &[[f32; 3]; 3]) -> [[f32; 3]; 3] {
    [
        [p[0][0], p[1][0], p[2][0]],
        [p[0][1], p[1][1], p[2][1]],
        [p[0][2], p[1][2], p[2][2]],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    const IDENTITY: [[f32; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

    /// 64×64, fx = fy = 128, principal point (32.5, 32.5), world = camera frame.
    fn camera() -> Camera {
        Camera::new(64, 64, [128.0, 128.0, 32.5, 32.5], IDENTITY, [0.0; 3]).unwrap()
    }

    #[test]
    fn isotropic_head_on_matches_hand_computation() {
        // s = 2⁻⁵ at z = 2: Σ = 2⁻¹⁰ I; J = diag(128/2, 128/2) = 64 (x = y = 0, so no third
        // column); Σ2 = 64² · 2⁻¹⁰ I = 4 I; + 0.3 → a = c = 4.3, b = 0; det = 4.3² = 18.49;
        // conic = 1/4.3 = 0.232558…; m = 4.3, m² − det = 0 → max(0.01, 0) = 0.01, √ = 0.1;
        // λ = 4.4; 3 √4.4 = 3 · 2.097618 = 6.292853 → r = 7; μ2 = (0 + 32.5, 0 + 32.5).
        let s = 0.03125;
        let p = project_one(
            [0.0, 0.0, 2.0],
            [s; 3],
            [1.0, 0.0, 0.0, 0.0],
            &camera(),
            &RasterParams::default(),
        )
        .unwrap();
        assert_eq!(p.radius, 7);
        assert_eq!(p.mean2d, [32.5, 32.5]);
        assert_eq!(p.depth, 2.0);
        assert!((p.conic[0] - 1.0 / 4.3).abs() < 1e-7 && (p.conic[2] - 1.0 / 4.3).abs() < 1e-7);
        assert_eq!(p.conic[1], 0.0);
    }

    #[test]
    fn rotation_and_anisotropy_follow_r_s_st_rt() {
        // 90° about z: q = (cos 45°, 0, 0, sin 45°) maps x to y, so scale (2, 1, 1) becomes
        // Σ = diag(1, 4, 1).
        let h = std::f32::consts::FRAC_1_SQRT_2;
        let sigma = covariance_3d([2.0, 1.0, 1.0], [h, 0.0, 0.0, h]);
        let expected = [[1.0, 0.0, 0.0], [0.0, 4.0, 0.0], [0.0, 0.0, 1.0]];
        for (row, want) in sigma.iter().zip(expected) {
            for (v, w) in row.iter().zip(want) {
                assert!((v - w).abs() < 1e-6, "{sigma:?}");
            }
        }
    }

    #[test]
    fn jacobian_uses_the_clamped_mean_and_the_mean_does_not() {
        // W = 64, fx = 128, cx = 32.5: tan_x = 0.25, lim_x+ = 31.5/128 + 0.075 = 0.321094.
        // Mean (1, 0, 2): x/z = 0.5 → tx = 2 · 0.321094 = 0.642188; J₀₂ = −128 · 0.642188/4
        // = −20.55; with Σc = I: a = 64² + 20.55² = 4096 + 422.30 = 4518.30 (unclamped it
        // would be 4096 + 32² = 5120); c = 64² = 4096; b = 0. μ2.x = 128 · 0.5 + 32.5 = 96.5.
        let (cov2d, mean2d) = perspective([1.0, 0.0, 2.0], &IDENTITY, &camera());
        let tx = 2.0 * (31.5 / 128.0 + 0.075);
        let j02: f32 = -128.0 * tx / 4.0;
        assert!((cov2d[0] - (4096.0 + j02 * j02)).abs() < 1e-2, "{cov2d:?}");
        assert!((cov2d[0] - 4518.30).abs() < 1e-2);
        assert_eq!((cov2d[1], cov2d[2]), (0.0, 4096.0));
        assert_eq!(mean2d, [96.5, 32.5]);
    }

    #[test]
    fn near_far_and_off_image_gaussians_are_culled() {
        let params = RasterParams::default();
        let unit = [1.0, 0.0, 0.0, 0.0];
        let small = [0.01; 3];
        let at = |p: [f32; 3]| project_one(p, small, unit, &camera(), &params);
        assert!(
            at([0.0, 0.0, 0.005]).is_none(),
            "in front of the near plane (0.01)"
        );
        assert!(at([0.0, 0.0, -1.0]).is_none(), "behind the camera");
        assert!(
            at([0.0, 0.0, 2e10]).is_none(),
            "beyond the far plane (1e10)"
        );
        assert!(at([0.0, 0.0, f32::NAN]).is_none(), "not finite");
        assert!(at([0.0, 0.0, 0.02]).is_some(), "just past the near plane");
        // μ2.x = 128 · 1/1 + 32.5 = 160.5 with r = 5 (a ≈ 1.81 + 0.3): the disc misses x < 64.
        assert!(at([1.0, 0.0, 1.0]).is_none(), "disc outside the image");
    }

    #[test]
    fn projection_of_a_cloud_marks_culled_ones() {
        let gaussians = Gaussians {
            positions: vec![[0.0, 0.0, 2.0], [0.0, 0.0, -2.0], [0.1, -0.05, 3.0]],
            scales: vec![[0.03125; 3]; 3],
            rotations: vec![[1.0, 0.0, 0.0, 0.0]; 3],
            opacities: vec![0.5, 0.6, 0.7],
            rgb: vec![[0.0; 3]; 3],
        };
        let projection = project(&gaussians, &camera(), &RasterParams::default()).unwrap();
        assert_eq!(projection.radii[0], 7);
        assert_eq!(projection.radii[1], 0);
        assert_eq!(
            (projection.means2d[1], projection.depths[1]),
            ([0.0; 2], 0.0)
        );
        assert_eq!(projection.num_visible(), 2);
        assert_eq!(projection.opacities, vec![0.5, 0.6, 0.7]);
        // μ2 = (128 · 0.1/3 + 32.5, −128 · 0.05/3 + 32.5) = (36.7667, 30.3667).
        assert_eq!(projection.feature_pixel(2, &camera()), Some((30, 36)));
        assert_eq!(projection.significance_pixel(2, &camera()), Some((29, 36)));
        assert_eq!(projection.feature_pixel(1, &camera()), None);

        let mut short = gaussians.clone();
        short.opacities.pop();
        assert!(project(&short, &camera(), &RasterParams::default()).is_err());
    }
}
