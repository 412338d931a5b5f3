//! The MLP's input per Gaussian (docs/protocol.md §5): position normalized to the scene's bounding
//! box, activated opacity, unit rotation quaternion, log scale and RGB (14 values), plus a
//! Fourier encoding of the position and, for the shared variant, the granularity one-hot.

use crate::gaussians::Gaussians;

/// Number of raw attributes per Gaussian.
pub const NUM_ATTRIBUTES: usize = 14;

/// How the inputs are built; its fields are part of the regularize params.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Encoding {
    /// Fourier frequencies L: sin and cos of 2^k π p for k < L and each coordinate.
    pub pe_frequencies: usize,
    /// Whether the granularity g ∈ {1, 2, 3} is appended as a one-hot (the shared variant).
    pub with_level: bool,
}

impl Encoding {
    /// Values per Gaussian without the level one-hot.
    pub fn base_dim(&self) -> usize {
        NUM_ATTRIBUTES + 6 * self.pe_frequencies
    }

    /// Values per sample fed to the MLP.
    pub fn input_dim(&self) -> usize {
        self.base_dim() + if self.with_level { 3 } else { 0 }
    }

    /// The per-Gaussian part of the input (N × `base_dim`), row-major.
    pub fn encode(&self, gaussians: &Gaussians) -> Vec<f32> {
        let (low, high) =
            crate::gaussians::bounding_box(&gaussians.positions).unwrap_or(([0.0; 3], [1.0; 3]));
        let extent: Vec<f32> = (0..3).map(|d| (high[d] - low[d]).max(1e-6)).collect();
        let dim = self.base_dim();
        let mut out = Vec::with_capacity(gaussians.len() * dim);
        for i in 0..gaussians.len() {
            // Position in [−1, 1] over the bounding box.
            let p: [f32; 3] = std::array::from_fn(|d| {
                2.0 * (gaussians.positions[i][d] - low[d]) / extent[d] - 1.0
            });
            out.extend_from_slice(&p);
            out.push(gaussians.opacities[i]);
            out.extend_from_slice(&gaussians.rotations[i]);
            out.extend(gaussians.scales[i].iter().map(|s| s.max(1e-12).ln()));
            out.extend_from_slice(&gaussians.rgb[i]);
            for k in 0..self.pe_frequencies {
                let frequency = std::f32::consts::PI * (1u32 << k) as f32;
                for &coordinate in &p {
                    let angle = frequency * coordinate;
                    out.push(angle.sin());
                    out.push(angle.cos());
                }
            }
        }
        out
    }

    /// Appends the sample's input row (the Gaussian's encoding, then the one-hot of `level`
    /// ∈ {1, 2, 3} when the level is encoded) to `out`.
    pub fn push_sample(&self, encoded: &[f32], gaussian: usize, level: u8, out: &mut Vec<f32>) {
        let dim = self.base_dim();
        out.extend_from_slice(&encoded[gaussian * dim..(gaussian + 1) * dim]);
        if self.with_level {
            out.extend((1..=3u8).map(|g| if g == level { 1.0 } else { 0.0 }));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inputs_follow_the_protocol() {
        let gaussians = Gaussians {
            positions: vec![[0.0, 0.0, 0.0], [2.0, 4.0, 1.0]],
            scales: vec![[1.0, std::f32::consts::E, 1.0]; 2],
            rotations: vec![[1.0, 0.0, 0.0, 0.0]; 2],
            opacities: vec![0.25, 0.75],
            rgb: vec![[0.1, 0.2, 0.3]; 2],
        };
        let encoding = Encoding {
            pe_frequencies: 1,
            with_level: true,
        };
        assert_eq!(encoding.input_dim(), 14 + 6 + 3);
        let encoded = encoding.encode(&gaussians);
        let second = &encoded[encoding.base_dim()..];
        assert_eq!(
            &second[..3],
            &[1.0, 1.0, 1.0],
            "the bounding box maps to [-1, 1]"
        );
        assert_eq!(second[3], 0.75);
        assert_eq!(&second[4..8], &[1.0, 0.0, 0.0, 0.0]);
        assert!((second[9] - 1.0).abs() < 1e-6, "log scale");
        // sin(π · 1) ≈ 0, cos(π · 1) = −1 for the first coordinate.
        assert!(second[14].abs() < 1e-6 && (second[15] + 1.0).abs() < 1e-6);
        let mut row = Vec::new();
        encoding.push_sample(&encoded, 1, 2, &mut row);
        assert_eq!(&row[row.len() - 3..], &[0.0, 1.0, 0.0]);
    }
}
