//! Geometry statistics of a 3DGS scene (docs/benchmarks.md §Geometry): opacity, largest scale
//! ÷ local spacing, anisotropy and the off-plane residual, as quantiles, computed from the
//! activated Gaussians of a PLY.
//!
//! - local spacing of a Gaussian: the mean distance to its 6 nearest other Gaussians;
//! - anisotropy: largest ÷ smallest scale;
//! - off-plane residual: the distance of a Gaussian's centre from the least-squares plane of
//!   its 16 nearest other centres, ÷ its local spacing. Gaussians on a smooth surface have
//!   small residuals; those inside objects, straddling boundaries or floating have large ones.

use crate::gaussians::Gaussians;
use rayon::prelude::*;
use serde::Serialize;
use std::collections::HashMap;

/// Neighbours for the local spacing.
pub const SPACING_NEIGHBOURS: usize = 6;
/// Neighbours for the off-plane residual.
pub const PLANE_NEIGHBOURS: usize = 16;

/// Per-Gaussian geometry figures.
#[derive(Debug, Clone, PartialEq)]
pub struct GeometryFigures {
    pub opacity: Vec<f64>,
    pub scale_to_spacing: Vec<f64>,
    pub anisotropy: Vec<f64>,
    pub off_plane: Vec<f64>,
}

/// Quantiles 10 / 50 / 90 and the faint fraction of a scene's Gaussians.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GeometrySummary {
    pub num_gaussians: usize,
    pub opacity: [f64; 3],
    /// Fraction of Gaussians with opacity below 0.1.
    pub faint_fraction: f64,
    pub scale_to_spacing: [f64; 3],
    pub anisotropy: [f64; 3],
    pub off_plane: [f64; 3],
    /// Deciles 0 %, 10 %, …, 100 % of each figure, the form the generator's
    /// `GeometryParams` takes.
    pub opacity_deciles: Vec<f64>,
    pub scale_deciles: Vec<f64>,
    pub anisotropy_deciles: Vec<f64>,
}

/// The `q`-quantile (0..=1) of sorted values, linear between order statistics (numpy's
/// default rule).
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let position = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let below = position.floor() as usize;
    let above = (below + 1).min(sorted.len() - 1);
    let t = position - below as f64;
    sorted[below] + t * (sorted[above] - sorted[below])
}

fn sorted(values: &[f64]) -> Vec<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    v
}

fn q3(values: &[f64]) -> [f64; 3] {
    let s = sorted(values);
    [0.1, 0.5, 0.9].map(|q| quantile(&s, q))
}

fn deciles(values: &[f64]) -> Vec<f64> {
    let s = sorted(values);
    (0..=10)
        .map(|k| quantile(&s, f64::from(k) / 10.0))
        .collect()
}

impl GeometryFigures {
    /// The figures of every Gaussian (needs at least 17 Gaussians for the residuals; fewer
    /// give NaN there).
    pub fn of(gaussians: &Gaussians) -> Self {
        let positions: Vec<[f64; 3]> = gaussians
            .positions
            .iter()
            .map(|p| p.map(f64::from))
            .collect();
        let index = NeighbourGrid::new(&positions, PLANE_NEIGHBOURS);
        let (spacing, off_plane): (Vec<f64>, Vec<f64>) = (0..positions.len())
            .into_par_iter()
            .map(|i| {
                let neighbours = index.nearest(&positions, i, PLANE_NEIGHBOURS);
                let spacing = if neighbours.len() >= SPACING_NEIGHBOURS {
                    mean_distance(&neighbours[..SPACING_NEIGHBOURS])
                } else {
                    f64::NAN
                };
                let residual = if neighbours.len() == PLANE_NEIGHBOURS && spacing > 0.0 {
                    let points: Vec<[f64; 3]> =
                        neighbours.iter().map(|&(_, j)| positions[j]).collect();
                    plane_distance(&points, positions[i]) / spacing
                } else {
                    f64::NAN
                };
                (spacing, residual)
            })
            .unzip();
        let scales = &gaussians.scales;
        let largest = |s: &[f32; 3]| f64::from(s[0].max(s[1]).max(s[2]));
        let smallest = |s: &[f32; 3]| f64::from(s[0].min(s[1]).min(s[2]));
        Self {
            opacity: gaussians.opacities.iter().map(|&o| f64::from(o)).collect(),
            scale_to_spacing: scales
                .iter()
                .zip(&spacing)
                .map(|(s, d)| largest(s) / d)
                .collect(),
            anisotropy: scales.iter().map(|s| largest(s) / smallest(s)).collect(),
            off_plane,
        }
    }

    /// The quantiles of the figures of the Gaussians `keep` selects (all when `None`).
    pub fn summary(&self, keep: Option<&[bool]>) -> GeometrySummary {
        let pick = |values: &[f64]| -> Vec<f64> {
            match keep {
                Some(keep) => values
                    .iter()
                    .zip(keep)
                    .filter(|(_, k)| **k)
                    .map(|(v, _)| *v)
                    .collect(),
                None => values.to_vec(),
            }
        };
        let opacity = pick(&self.opacity);
        let scale = pick(&self.scale_to_spacing);
        let anisotropy = pick(&self.anisotropy);
        let off_plane = pick(&self.off_plane);
        let faint = opacity.iter().filter(|&&o| o < 0.1).count();
        GeometrySummary {
            num_gaussians: opacity.len(),
            opacity: q3(&opacity),
            faint_fraction: faint as f64 / opacity.len().max(1) as f64,
            scale_to_spacing: q3(&scale),
            anisotropy: q3(&anisotropy),
            off_plane: q3(&off_plane),
            opacity_deciles: deciles(&opacity),
            scale_deciles: deciles(&scale),
            anisotropy_deciles: deciles(&anisotropy),
        }
    }
}

/// The mean distance of (squared distance, index) neighbours; 0 for none.
fn mean_distance(neighbours: &[(f64, usize)]) -> f64 {
    neighbours.iter().map(|&(d2, _)| d2.sqrt()).sum::<f64>() / neighbours.len().max(1) as f64
}

/// The local spacing of each point: the mean distance to its [`SPACING_NEIGHBOURS`] nearest
/// others (fewer when the cloud has fewer), the figure the size statistics divide by.
pub fn local_spacing(positions: &[[f64; 3]]) -> Vec<f64> {
    let grid = NeighbourGrid::new(positions, SPACING_NEIGHBOURS);
    (0..positions.len())
        .into_par_iter()
        .map(|i| mean_distance(&grid.nearest(positions, i, SPACING_NEIGHBOURS)))
        .collect()
}

/// Distance of `point` from the least-squares plane through `points` (the plane through
/// their centroid normal to the covariance's smallest eigenvector).
pub fn plane_distance(points: &[[f64; 3]], point: [f64; 3]) -> f64 {
    let n = points.len() as f64;
    let mut centroid = [0.0; 3];
    for p in points {
        for k in 0..3 {
            centroid[k] += p[k] / n;
        }
    }
    let mut covariance = [[0.0; 3]; 3];
    for p in points {
        let d = [0, 1, 2].map(|k| p[k] - centroid[k]);
        for r in 0..3 {
            for c in 0..3 {
                covariance[r][c] += d[r] * d[c] / n;
            }
        }
    }
    let normal = smallest_eigenvector(covariance);
    let d = [0, 1, 2].map(|k| point[k] - centroid[k]);
    (normal[0] * d[0] + normal[1] * d[1] + normal[2] * d[2]).abs()
}

/// The unit eigenvector of the smallest eigenvalue of a symmetric 3×3 matrix (cyclic Jacobi).
pub fn smallest_eigenvector(mut a: [[f64; 3]; 3]) -> [f64; 3] {
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _ in 0..50 {
        let off = a[0][1].abs() + a[0][2].abs() + a[1][2].abs();
        if off < 1e-30 {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][q].abs() < 1e-300 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            // a ← Jᵀ a J, v ← v J.
            for row in &mut a {
                let (akp, akq) = (row[p], row[q]);
                row[p] = c * akp - s * akq;
                row[q] = s * akp + c * akq;
            }
            let (row_p, row_q) = (a[p], a[q]);
            for k in 0..3 {
                a[p][k] = c * row_p[k] - s * row_q[k];
                a[q][k] = s * row_p[k] + c * row_q[k];
            }
            for row in &mut v {
                let (vp, vq) = (row[p], row[q]);
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    let smallest = (0..3)
        .min_by(|&i, &j| a[i][i].total_cmp(&a[j][j]))
        .unwrap_or(0);
    [v[0][smallest], v[1][smallest], v[2][smallest]]
}

/// A uniform grid of points for exact k-nearest-neighbour queries.
pub struct NeighbourGrid {
    cell: f64,
    origin: [f64; 3],
    cells: HashMap<[i64; 3], Vec<usize>>,
}

impl NeighbourGrid {
    /// A grid whose cells hold about `per_cell` points on average over occupied cells.
    pub fn new(points: &[[f64; 3]], per_cell: usize) -> Self {
        let mut low = [f64::INFINITY; 3];
        let mut high = [f64::NEG_INFINITY; 3];
        for p in points.iter().filter(|p| p.iter().all(|v| v.is_finite())) {
            for k in 0..3 {
                low[k] = low[k].min(p[k]);
                high[k] = high[k].max(p[k]);
            }
        }
        let extent = (0..3)
            .map(|k| (high[k] - low[k]).max(0.0))
            .fold(0.0, f64::max);
        // Surfaces fill a 2D subset: size cells for N / per_cell cells over the extent's area.
        let cells_wanted = (points.len() as f64 / per_cell as f64).max(1.0);
        let cell = if extent > 0.0 {
            (extent / cells_wanted.sqrt()).max(extent * 1e-6)
        } else {
            1.0
        };
        let origin = if low[0].is_finite() { low } else { [0.0; 3] };
        let mut grid = Self {
            cell,
            origin,
            cells: HashMap::new(),
        };
        for (i, p) in points.iter().enumerate() {
            if p.iter().all(|v| v.is_finite()) {
                grid.cells.entry(grid.key(*p)).or_default().push(i);
            }
        }
        grid
    }

    fn key(&self, p: [f64; 3]) -> [i64; 3] {
        [0, 1, 2].map(|k| ((p[k] - self.origin[k]) / self.cell).floor() as i64)
    }

    /// The `k` nearest other points of point `i` as (squared distance, index), nearest
    /// first (fewer when the cloud has fewer).
    pub fn nearest(&self, points: &[[f64; 3]], i: usize, k: usize) -> Vec<(f64, usize)> {
        let p = points[i];
        if !p.iter().all(|v| v.is_finite()) {
            return Vec::new();
        }
        let centre = self.key(p);
        let mut found: Vec<(f64, usize)> = Vec::new();
        let total = self.cells.values().map(Vec::len).sum::<usize>();
        let mut ring: i64 = 0;
        loop {
            for dx in -ring..=ring {
                for dy in -ring..=ring {
                    for dz in -ring..=ring {
                        if dx.abs().max(dy.abs()).max(dz.abs()) != ring {
                            continue;
                        }
                        let key = [centre[0] + dx, centre[1] + dy, centre[2] + dz];
                        if let Some(members) = self.cells.get(&key) {
                            for &j in members {
                                if j != i {
                                    let q = points[j];
                                    let d2 = (0..3).map(|a| (p[a] - q[a]).powi(2)).sum();
                                    found.push((d2, j));
                                }
                            }
                        }
                    }
                }
            }
            found.sort_by(|a, b| a.0.total_cmp(&b.0));
            // Every point within `ring` cells of distance is in the rings searched so far.
            let covered = ring as f64 * self.cell;
            let enough = found.len() >= k && found[k - 1].0.sqrt() <= covered;
            if enough || found.len() + 1 >= total {
                found.truncate(k);
                return found;
            }
            ring += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_follow_numpy_linear_rule() {
        let v = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(quantile(&v, 0.5), 2.5);
        assert!((quantile(&v, 0.1) - 1.3).abs() < 1e-12);
        assert_eq!(quantile(&v, 1.0), 4.0);
    }

    #[test]
    fn plane_distance_of_points_on_a_tilted_plane() {
        // Points on z = x + 2y; the probe 1 unit along the normal (1, 2, -1)/√6 off it.
        let points: Vec<[f64; 3]> = (0..16)
            .map(|i| {
                let (x, y) = (f64::from(i % 4), f64::from(i / 4) * 0.7);
                [x, y, x + 2.0 * y]
            })
            .collect();
        let n = [1.0, 2.0, -1.0].map(|v: f64| v / 6f64.sqrt());
        let probe = [1.5 + n[0], 1.0 + n[1], 1.5 + 2.0 + n[2]];
        assert!((plane_distance(&points, probe) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn grid_neighbours_equal_brute_force() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let points: Vec<[f64; 3]> = (0..600)
            .map(|i| {
                // A plane patch and a cluster far away: uneven density.
                if i < 500 {
                    [rng.random(), rng.random(), 0.01 * rng.random::<f64>()]
                } else {
                    [
                        5.0 + 0.1 * rng.random::<f64>(),
                        5.0,
                        5.0 + 0.1 * rng.random::<f64>(),
                    ]
                }
            })
            .collect();
        let grid = NeighbourGrid::new(&points, 16);
        for i in [0, 17, 250, 499, 500, 599] {
            let got = grid.nearest(&points, i, 16);
            let mut brute: Vec<(f64, usize)> = (0..points.len())
                .filter(|&j| j != i)
                .map(|j| {
                    let d2 = (0..3).map(|a| (points[i][a] - points[j][a]).powi(2)).sum();
                    (d2, j)
                })
                .collect();
            brute.sort_by(|a, b| a.0.total_cmp(&b.0));
            let distances = |v: &[(f64, usize)]| v.iter().map(|x| x.0).collect::<Vec<_>>();
            assert_eq!(distances(&got), distances(&brute[..16]), "point {i}");
        }
    }
}
