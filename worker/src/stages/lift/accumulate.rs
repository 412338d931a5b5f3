//! The lift's accumulation (paper Eq. 4-5, docs/protocol.md §4), exact and sparse.
//!
//! Each view gives every Gaussian at most one (mask row, weight) pair per level: the weight
//! w = α·T taken at its centre pixel and the LangSplat row read at pixel floor(μ2). Instead of
//! dense S1 and S2 accumulators (2 × 3 × N × 512 floats, 3.7 GB at N = 300k), the lift keeps
//! these pairs (12 bytes each) and the views' feature tables (n × 512 floats per view, a few
//! hundred rows), then computes S0, S1 and S2 per Gaussian at the end, in f64, in view order:
//! the same sums, so the same f and Var, bitwise independent of the thread count.

use crate::formats::langsplat::LanguageFeatures;
use crate::splat::{Camera, Projection, Significance};
use rayon::prelude::*;

/// The ε of f = S1 / (S0 + ε) and Var = S2 / (S0 + ε) − f² (docs/protocol.md §4).
pub const LIFT_EPSILON: f64 = 1e-15;

/// Number of levels: g ∈ {1, 2, 3}.
pub const NUM_LEVELS: usize = 3;

/// One view's contribution to one Gaussian at one level.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Contribution {
    gaussian: u32,
    /// Row in the concatenated feature table of all views.
    row: u32,
    weight: f32,
}

/// The finalized lift of a range of Gaussians at one level.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LiftedRows {
    /// f = S1 / (S0 + ε), `dim` values per Gaussian (zeros where S0 = 0).
    pub features: Vec<f32>,
    /// v = ‖Var‖₂ with Var_d = S2_d / (S0 + ε) − f_d², clamped at 0.
    pub variance_norms: Vec<f32>,
    /// S0 = Σ w.
    pub weight_sums: Vec<f32>,
    /// Views that gave a weight at this level.
    pub num_views: Vec<u32>,
}

/// Accumulates the lift of one scene view by view.
pub struct LiftAccumulator {
    num_gaussians: usize,
    dim: usize,
    /// All views' `_f.npy` rows, concatenated.
    feature_table: Vec<f32>,
    contributions: [Vec<Contribution>; NUM_LEVELS],
    num_views: usize,
}

impl LiftAccumulator {
    pub fn new(num_gaussians: usize, dim: usize) -> LiftAccumulator {
        LiftAccumulator {
            num_gaussians,
            dim,
            feature_table: Vec::new(),
            contributions: Default::default(),
            num_views: 0,
        }
    }

    /// Bytes held now: the feature table and the contributions.
    pub fn memory_bytes(&self) -> usize {
        self.feature_table.len() * 4
            + self
                .contributions
                .iter()
                .map(|c| c.len() * 12)
                .sum::<usize>()
    }

    /// Number of (Gaussian, view) pairs recorded per level.
    pub fn num_contributions(&self) -> [usize; NUM_LEVELS] {
        [0, 1, 2].map(|level| self.contributions[level].len())
    }

    pub fn num_views(&self) -> usize {
        self.num_views
    }

    /// Adds one training view: for each Gaussian whose significance weight was taken, reads
    /// the mask row at its feature pixel at each level; −1 (no mask) contributes nothing.
    /// The caller has checked that the feature maps have the camera's size and dimension.
    pub fn add_view(
        &mut self,
        projection: &Projection,
        camera: &Camera,
        significance: &Significance,
        features: &LanguageFeatures,
    ) {
        assert_eq!(
            features.dim, self.dim,
            "feature dimension checked by the caller"
        );
        assert_eq!(significance.weights.len(), self.num_gaussians);
        let row_offset =
            u32::try_from(self.feature_table.len() / self.dim).expect("feature table rows fit u32");
        self.feature_table.extend_from_slice(&features.features);
        let width = features.width;
        for (gaussian, (&weight, &taken)) in significance
            .weights
            .iter()
            .zip(&significance.taken)
            .enumerate()
        {
            if !taken || weight <= 0.0 {
                continue;
            }
            let Some((row, col)) = projection.feature_pixel(gaussian, camera) else {
                continue;
            };
            let pixel = row as usize * width + col as usize;
            for (level, contributions) in self.contributions.iter_mut().enumerate() {
                let mask_row = features.segments[level][pixel];
                if mask_row >= 0 {
                    contributions.push(Contribution {
                        gaussian: gaussian as u32,
                        row: row_offset + mask_row as u32,
                        weight,
                    });
                }
            }
        }
        self.num_views += 1;
    }

    /// Groups the contributions by Gaussian (stable: view order is kept) and returns a
    /// [`LiftResult`] that finalizes any range of Gaussians.
    pub fn finish(self) -> LiftResult {
        let n = self.num_gaussians;
        let levels = self.contributions.map(|contributions| {
            let mut starts = vec![0u32; n + 1];
            for c in &contributions {
                starts[c.gaussian as usize + 1] += 1;
            }
            for i in 0..n {
                starts[i + 1] += starts[i];
            }
            let mut cursor = starts.clone();
            let mut sorted = vec![(0u32, 0f32); contributions.len()];
            for c in &contributions {
                let slot = &mut cursor[c.gaussian as usize];
                sorted[*slot as usize] = (c.row, c.weight);
                *slot += 1;
            }
            GroupedLevel {
                starts,
                pairs: sorted,
            }
        });
        let mut seen = vec![false; n];
        for level in &levels {
            for (gaussian, flag) in seen.iter_mut().enumerate() {
                *flag |= level.starts[gaussian + 1] > level.starts[gaussian];
            }
        }
        LiftResult {
            dim: self.dim,
            feature_table: self.feature_table,
            levels,
            seen,
        }
    }
}

struct GroupedLevel {
    /// Contributions of Gaussian i are `pairs[starts[i]..starts[i + 1]]`.
    starts: Vec<u32>,
    /// (feature table row, weight), in view order per Gaussian.
    pairs: Vec<(u32, f32)>,
}

/// The grouped contributions, ready to finalize.
pub struct LiftResult {
    dim: usize,
    feature_table: Vec<f32>,
    levels: [GroupedLevel; NUM_LEVELS],
    seen: Vec<bool>,
}

impl LiftResult {
    /// Whether Gaussian i is pruned: seen by no valid pixel at any level.
    pub fn is_pruned(&self, gaussian: usize) -> bool {
        !self.seen[gaussian]
    }

    pub fn num_pruned(&self) -> usize {
        self.seen.iter().filter(|&&seen| !seen).count()
    }

    /// Number of Gaussians with S0 > 0 at a level (index 0..3).
    pub fn num_seen_at(&self, level: usize) -> usize {
        let starts = &self.levels[level].starts;
        starts.windows(2).filter(|w| w[1] > w[0]).count()
    }

    /// f, v, S0 and the view count of Gaussians `range` at `level` (index 0..3), in parallel
    /// over Gaussians.
    pub fn finalize(&self, level: usize, range: std::ops::Range<usize>) -> LiftedRows {
        let dim = self.dim;
        let grouped = &self.levels[level];
        let count = range.len();
        let mut rows = LiftedRows {
            features: vec![0.0; count * dim],
            variance_norms: vec![0.0; count],
            weight_sums: vec![0.0; count],
            num_views: vec![0; count],
        };
        rows.features
            .par_chunks_mut(dim)
            .zip(rows.variance_norms.par_iter_mut())
            .zip(
                rows.weight_sums
                    .par_iter_mut()
                    .zip(rows.num_views.par_iter_mut()),
            )
            .enumerate()
            .for_each_init(
                || (vec![0f64; dim], vec![0f64; dim]),
                |(s1, s2), (offset, ((feature, variance_norm), (weight_sum, num_views)))| {
                    let gaussian = range.start + offset;
                    let pairs = &grouped.pairs
                        [grouped.starts[gaussian] as usize..grouped.starts[gaussian + 1] as usize];
                    if pairs.is_empty() {
                        return;
                    }
                    s1.fill(0.0);
                    s2.fill(0.0);
                    let mut s0 = 0f64;
                    for &(row, weight) in pairs {
                        let w = f64::from(weight);
                        let values =
                            &self.feature_table[row as usize * dim..(row as usize + 1) * dim];
                        s0 += w;
                        for ((a, b), &v) in s1.iter_mut().zip(s2.iter_mut()).zip(values) {
                            let v = f64::from(v);
                            *a += w * v;
                            *b += w * v * v;
                        }
                    }
                    let denominator = s0 + LIFT_EPSILON;
                    let mut variance_sq = 0f64;
                    for ((out, &a), &b) in feature.iter_mut().zip(s1.iter()).zip(s2.iter()) {
                        let mean = a / denominator;
                        let variance = (b / denominator - mean * mean).max(0.0);
                        variance_sq += variance * variance;
                        *out = mean as f32;
                    }
                    *variance_norm = variance_sq.sqrt() as f32;
                    *weight_sum = s0 as f32;
                    *num_views = pairs.len() as u32;
                },
            );
        rows
    }
}
