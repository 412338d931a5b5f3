//! The Gaussians of a 3DGS scene, as stored (pre-activation) and as the rasterizer uses them.

/// SH band-0 constant: RGB = 0.5 + C0 · f_dc (docs/protocol.md §1).
pub const SH_C0: f32 = 0.282_094_8;

/// A 3DGS scene as stored in its PLY: pre-activation values, structure of arrays.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GaussianCloud {
    pub positions: Vec<[f32; 3]>,
    /// Band-0 SH coefficients (R, G, B).
    pub f_dc: Vec<[f32; 3]>,
    /// SH degree of `f_rest` (0 when the file has none).
    pub sh_degree: u32,
    /// Higher SH coefficients, `num_rest_coefficients()` per Gaussian, channel-major as in the
    /// PLY (all R coefficients, then G, then B).
    pub f_rest: Vec<f32>,
    /// Pre-sigmoid opacity.
    pub opacity_raw: Vec<f32>,
    /// Log scales.
    pub scale_raw: Vec<[f32; 3]>,
    /// Unnormalized rotation quaternion (w, x, y, z).
    pub rotation_raw: Vec<[f32; 4]>,
}

/// Number of higher-order SH coefficients per Gaussian for a degree: 3 · ((d + 1)² − 1).
pub fn num_rest_coefficients(sh_degree: u32) -> usize {
    3 * (((sh_degree + 1) * (sh_degree + 1)) as usize - 1)
}

pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Normalizes a (w, x, y, z) quaternion; a zero quaternion becomes the identity.
pub fn normalize_quaternion(q: [f32; 4]) -> [f32; 4] {
    let norm = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if norm > 0.0 && norm.is_finite() {
        [q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm]
    } else {
        [1.0, 0.0, 0.0, 0.0]
    }
}

impl GaussianCloud {
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Whether Gaussian `index`'s position, colour, opacity, scale and rotation are all finite
    /// (its higher SH coefficients are not looked at).
    pub fn attributes_finite(&self, index: usize) -> bool {
        self.positions[index].iter().all(|v| v.is_finite())
            && self.f_dc[index].iter().all(|v| v.is_finite())
            && self.opacity_raw[index].is_finite()
            && self.scale_raw[index].iter().all(|v| v.is_finite())
            && self.rotation_raw[index].iter().all(|v| v.is_finite())
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    pub fn num_rest_coefficients(&self) -> usize {
        num_rest_coefficients(self.sh_degree)
    }

    /// The activated attributes (docs/protocol.md §1): sigmoid opacity, exp scale, normalized
    /// rotation, RGB = max(0, 0.5 + C0 · f_dc).
    pub fn activate(&self) -> Gaussians {
        Gaussians {
            positions: self.positions.clone(),
            scales: self.scale_raw.iter().map(|s| s.map(f32::exp)).collect(),
            rotations: self
                .rotation_raw
                .iter()
                .map(|&q| normalize_quaternion(q))
                .collect(),
            opacities: self.opacity_raw.iter().map(|&o| sigmoid(o)).collect(),
            rgb: self
                .f_dc
                .iter()
                .map(|c| c.map(|v| (0.5 + SH_C0 * v).max(0.0)))
                .collect(),
        }
    }

    /// Axis-aligned bounding box of the positions, `None` when empty.
    pub fn bounding_box(&self) -> Option<([f32; 3], [f32; 3])> {
        bounding_box(&self.positions)
    }
}

/// Axis-aligned bounding box of points, `None` when empty.
pub fn bounding_box(points: &[[f32; 3]]) -> Option<([f32; 3], [f32; 3])> {
    let first = *points.first()?;
    Some(points.iter().fold((first, first), |(lo, hi), p| {
        (
            [lo[0].min(p[0]), lo[1].min(p[1]), lo[2].min(p[2])],
            [hi[0].max(p[0]), hi[1].max(p[1]), hi[2].max(p[2])],
        )
    }))
}

/// Activated Gaussians, what the rasterizer and the MLP read. Structure of arrays.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Gaussians {
    pub positions: Vec<[f32; 3]>,
    /// Scales (already exp-activated).
    pub scales: Vec<[f32; 3]>,
    /// Unit quaternions (w, x, y, z).
    pub rotations: Vec<[f32; 4]>,
    /// Opacities in (0, 1).
    pub opacities: Vec<f32>,
    /// Colours in [0, ∞), usually [0, 1].
    pub rgb: Vec<[f32; 3]>,
}

impl Gaussians {
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn activation_follows_protocol() {
        let cloud = GaussianCloud {
            positions: vec![[1.0, 2.0, 3.0]],
            f_dc: vec![[0.0, 1.0, -10.0]],
            sh_degree: 0,
            f_rest: vec![],
            opacity_raw: vec![0.0],
            scale_raw: vec![[0.0, 1.0, -1.0]],
            rotation_raw: vec![[2.0, 0.0, 0.0, 0.0]],
        };
        let g = cloud.activate();
        assert_eq!(g.opacities, vec![0.5]);
        assert_eq!(g.scales[0], [1.0, 1.0f32.exp(), (-1.0f32).exp()]);
        assert_eq!(g.rotations[0], [1.0, 0.0, 0.0, 0.0]);
        assert!((g.rgb[0][1] - (0.5 + SH_C0)).abs() < 1e-7);
        assert_eq!(g.rgb[0][2], 0.0, "negative colours clamp at 0");
    }

    #[test]
    fn rest_coefficient_counts() {
        assert_eq!(num_rest_coefficients(0), 0);
        assert_eq!(num_rest_coefficients(1), 9);
        assert_eq!(num_rest_coefficients(3), 45);
    }
}
