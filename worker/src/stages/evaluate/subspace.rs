//! The span of a level's features, for `pixel_norm` in fewer channels than 512.
//!
//! ‖φ‖ of φ = Σ w_i f̂_i is not linear in the w_i, so it needs the rendered features, not just
//! their projections. But when every f̂_i lies in a subspace with orthonormal basis Q (r × D),
//! f̂_i = Qᵀ c_i with c_i = Q f̂_i, and ‖φ‖ = ‖Σ w_i c_i‖: r channels give the norm exactly.
//! Regularized features are such a case: f = W h + b with h the MLP's last hidden layer, so
//! they span at most `hidden_width` + 1 dimensions (129 of 512 with the default width). Lifted
//! features are weighted means of many distinct CLIP vectors and span all 512.
//!
//! [`feature_subspace`] finds Q by Gram-Schmidt with pivoting (in f64) from a strided sample of
//! rows, then checks every row: the residual ‖f̂_i − Qᵀ Q f̂_i‖ must be at most
//! [`SUBSPACE_TOLERANCE`] (the f16 rounding of stored features leaves ≈ 3e-4); the rows still
//! off it join the basis, round after round. Since
//! Σ w_i ≤ 1, the norm from the basis then differs from the full one by at most
//! tol² (Σ w_i)² / (2 ‖φ‖) ≤ 2e-6 / ‖φ‖, below the f32 rounding of the 512-channel render
//! for covered pixels. Where any row is further out, or the rank is too high to save time, it
//! returns `None` and the stage renders all channels.

use rayon::prelude::*;

/// Largest residual norm of a unit feature row outside the subspace.
pub const SUBSPACE_TOLERANCE: f32 = 2e-3;

/// Rows of the sample the basis is built from.
pub const SUBSPACE_SAMPLE_ROWS: usize = 1024;

/// A level's features in an orthonormal basis of their span.
#[derive(Debug, Clone)]
pub struct Subspace {
    pub rank: usize,
    /// N × rank: the coordinates c_i = Q f̂_i.
    pub coefficients: Vec<f32>,
    /// Largest residual norm over the rows.
    pub max_residual: f32,
}

/// Rounds of adding the rows furthest off the span to the basis before giving up.
const MAX_ROUNDS: usize = 12;

/// Rows reconstructed at a time when checking the residuals (small in tests, so that they
/// cross block boundaries).
const RESIDUAL_BLOCK_ROWS: usize = if cfg!(test) { 700 } else { 16_384 };

/// Rows furthest off the span added per round.
const ROWS_PER_ROUND: usize = 256;

/// The span of the rows of `features` (N × dim) when its rank is at most `max_rank` and every
/// row lies within [`SUBSPACE_TOLERANCE`] of it; `None` otherwise.
///
/// The basis grows from a strided sample of rows; every row is then checked, and while some
/// lie off the span the furthest ones join the basis (a trained MLP's outputs have a steep
/// spectrum, so a sample alone finds only the leading directions).
pub fn feature_subspace(
    features: &[f32],
    dim: usize,
    max_rank: usize,
) -> candle_core::Result<Option<Subspace>> {
    let rows = features.len() / dim.max(1);
    if rows == 0 || dim == 0 {
        return Ok(None);
    }
    let take = rows.min(SUBSPACE_SAMPLE_ROWS);
    let mut candidates: Vec<usize> = (0..take).map(|s| s * rows / take).collect();
    let mut basis: Vec<f64> = Vec::new();
    let device = candle_core::Device::Cpu;
    let f = candle_core::Tensor::from_slice(features, (rows, dim), &device)?;
    for _ in 0..MAX_ROUNDS {
        if !extend_basis(&mut basis, features, dim, &candidates, max_rank) {
            tracing::debug!("features span more than {max_rank} of {dim} dimensions: all channels");
            return Ok(None);
        }
        let rank = basis.len() / dim;
        if rank == 0 {
            return Ok(None);
        }
        let q_values: Vec<f32> = basis.iter().map(|&v| v as f32).collect();
        let q = candle_core::Tensor::from_vec(q_values, (rank, dim), &device)?;
        let c = f.matmul(&q.t()?)?;
        // Residuals block by block, so the reconstruction never holds all N × dim values.
        let mut residuals: Vec<f32> = Vec::with_capacity(rows);
        for start in (0..rows).step_by(RESIDUAL_BLOCK_ROWS) {
            let len = RESIDUAL_BLOCK_ROWS.min(rows - start);
            let back: Vec<f32> = c
                .narrow(0, start, len)?
                .matmul(&q)?
                .flatten_all()?
                .to_vec1()?;
            let block = &features[start * dim..(start + len) * dim];
            residuals.par_extend(block.par_chunks(dim).zip(back.par_chunks(dim)).map(
                |(row, back)| {
                    row.iter()
                        .zip(back)
                        .map(|(a, b)| f64::from(a - b).powi(2))
                        .sum::<f64>()
                        .sqrt() as f32
                },
            ));
        }
        let max_residual = residuals.iter().copied().fold(0.0, f32::max);
        if max_residual <= SUBSPACE_TOLERANCE {
            tracing::debug!(
                "features span rank {rank} of {dim} (largest residual {max_residual:.2e})"
            );
            return Ok(Some(Subspace {
                rank,
                coefficients: c.flatten_all()?.to_vec1()?,
                max_residual,
            }));
        }
        let mut off: Vec<usize> = (0..rows)
            .filter(|&row| residuals[row] > SUBSPACE_TOLERANCE)
            .collect();
        off.sort_by(|&a, &b| residuals[b].total_cmp(&residuals[a]).then(a.cmp(&b)));
        off.truncate(ROWS_PER_ROUND);
        candidates = off;
    }
    tracing::debug!(
        "features still off a span of rank {} after {MAX_ROUNDS} rounds: all channels",
        basis.len() / dim
    );
    Ok(None)
}

/// Extends the orthonormal `basis` (rank × dim, row-major, f64) by Gram-Schmidt with pivoting
/// on the largest residual of the `candidates` rows, until none is further than a quarter of
/// the tolerance from it; false past `max_rank`.
fn extend_basis(
    basis: &mut Vec<f64>,
    features: &[f32],
    dim: usize,
    candidates: &[usize],
    max_rank: usize,
) -> bool {
    let squared = |row: &[f64]| row.iter().map(|v| v * v).sum::<f64>();
    let project_out = |row: &mut [f64], basis: &[f64]| {
        for b in basis.chunks(dim) {
            let dot: f64 = row.iter().zip(b).map(|(x, y)| x * y).sum();
            row.iter_mut().zip(b).for_each(|(x, y)| *x -= dot * y);
        }
    };
    let mut residuals: Vec<f64> = candidates
        .iter()
        .flat_map(|&row| {
            features[row * dim..(row + 1) * dim]
                .iter()
                .map(|&v| f64::from(v))
        })
        .collect();
    let existing: &[f64] = basis;
    residuals
        .par_chunks_mut(dim)
        .for_each(|row| project_out(row, existing));
    let mut norms: Vec<f64> = residuals.chunks(dim).map(squared).collect();
    let stop = f64::from(SUBSPACE_TOLERANCE / 4.0).powi(2);
    loop {
        let Some((best, &largest)) = norms.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))
        else {
            return true;
        };
        if largest <= stop {
            return true;
        }
        if basis.len() / dim >= max_rank {
            return false;
        }
        let mut q = residuals[best * dim..(best + 1) * dim].to_vec();
        // Orthogonalize once more against the basis, for rounding, then normalize.
        project_out(&mut q, basis);
        let norm = squared(&q).sqrt();
        q.iter_mut().for_each(|x| *x /= norm);
        residuals
            .par_chunks_mut(dim)
            .zip(norms.par_iter_mut())
            .for_each(|(row, norm)| {
                project_out(row, &q);
                *norm = squared(row);
            });
        basis.extend_from_slice(&q);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stages::evaluate::normalize_rows;
    use rand::{Rng, SeedableRng};

    /// Rows W h + b (rank ≤ hidden + 1), stored as f16 like a regularized artifact.
    fn model_like_rows(rows: usize, dim: usize, hidden: usize, seed: u64) -> Vec<f32> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let w: Vec<f32> = (0..dim * hidden)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let b: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut out = vec![0f32; rows * dim];
        for row in out.chunks_mut(dim) {
            let h: Vec<f32> = (0..hidden).map(|_| rng.random_range(0.0f32..1.0)).collect();
            for (d, value) in row.iter_mut().enumerate() {
                *value = b[d] + (0..hidden).map(|j| w[d * hidden + j] * h[j]).sum::<f32>();
            }
        }
        normalize_rows(&mut out, dim);
        out.iter()
            .map(|&v| half::f16::from_f32(v).to_f32())
            .collect()
    }

    #[test]
    fn features_of_a_model_output_span_hidden_plus_one_dimensions() {
        let (rows, dim, hidden) = (3000, 64, 12);
        let features = model_like_rows(rows, dim, hidden, 5);
        let subspace = feature_subspace(&features, dim, dim / 2).unwrap().unwrap();
        assert_eq!(subspace.rank, hidden + 1);
        assert!(subspace.max_residual < 1e-3, "{}", subspace.max_residual);
        // Each row's coefficients keep its norm (1 up to the f16 rounding).
        for c in subspace.coefficients.chunks(subspace.rank) {
            let norm = c.iter().map(|v| v * v).sum::<f32>().sqrt();
            assert!((norm - 1.0).abs() < 1e-3, "{norm}");
        }
    }

    #[test]
    fn full_rank_features_are_refused_and_rows_off_the_sample_join_the_basis() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let (rows, dim) = (2000, 48);
        let mut random: Vec<f32> = (0..rows * dim)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        normalize_rows(&mut random, dim);
        assert!(feature_subspace(&random, dim, dim / 2).unwrap().is_none());
        // A low-rank set with one row (not in the strided sample) pointing elsewhere: found
        // by the check and added to the basis.
        let mut features = model_like_rows(rows, dim, 6, 2);
        let take = rows.min(SUBSPACE_SAMPLE_ROWS);
        let outlier = (0..rows)
            .rev()
            .find(|row| !(0..take).any(|s| s * rows / take == *row))
            .unwrap();
        features[outlier * dim..(outlier + 1) * dim].copy_from_slice(&random[..dim]);
        let subspace = feature_subspace(&features, dim, dim / 2).unwrap().unwrap();
        assert_eq!(subspace.rank, 6 + 1 + 1);
        assert!(subspace.max_residual < 1e-3);
        // Too many such rows for the rank limit: all channels.
        for row in (1..rows).step_by(7).take(dim) {
            features[row * dim..(row + 1) * dim]
                .copy_from_slice(&random[row * dim..(row + 1) * dim]);
        }
        assert!(feature_subspace(&features, dim, dim / 2).unwrap().is_none());
        assert!(feature_subspace(&[], dim, dim / 2).unwrap().is_none());
    }
}
