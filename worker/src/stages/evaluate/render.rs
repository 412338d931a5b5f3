//! Feature rendering for the evaluation, exact but cheaper than rendering 512 channels and
//! taking dot products afterwards.
//!
//! Rendering is linear: φ = Σ w_i f̂_i (f̂_i the unit per-Gaussian feature, w_i = α T), so
//! φ·t = Σ w_i (f̂_i·t). The relevancy needs only φ·t for the frame's queries and the four
//! negatives. Without `pixel_norm` we render just those K ≈ 5–20 projections as channels
//! ([`render_dots`]): exact, and 7.5× faster than 512 channels at 986×728 (benches/evaluate.rs).
//!
//! `pixel_norm` also needs ‖φ‖, which is not linear in the w_i (‖Σ w_i f̂_i‖² has the cross
//! terms f̂_i·f̂_j). A basis of the features' span would make it exact in fewer channels only
//! if the span were small, but lifted features are weighted means of distinct CLIP vectors
//! (rank 512 in practice). So [`render_dots_and_norms`] renders the 512 channels and reduces
//! each pixel to its K dot products and its norm, in chunks of channels so that one pass's
//! output stays within [`FEATURE_RENDER_BUDGET_BYTES`] (one pass of 512 channels at 986×728 is
//! 1.47 GB). Each pass repeats the rasterizer's per-pixel walk, so small chunks cost time:
//! measured at 986×728 with 300k Gaussians on a loaded 2-core machine, 13–20 s per level in
//! one pass, 15–17 s in chunks of 128, 22–28 s in chunks of 64 (benches/evaluate.rs). The
//! budget of 512 MiB gives three passes (176 + 176 + 160 channels) at that size.

use crate::splat::{Camera, Projection, rasterize};
use crate::stages::StageError;
use nrgs_schemas::stage::RasterParams;
use rayon::prelude::*;

/// Largest output buffer (H × W × channels × 4 bytes) of one feature-render pass.
pub const FEATURE_RENDER_BUDGET_BYTES: usize = 512 << 20;

/// Channels per pass for an image of `num_pixels`: all `dim` when the output fits
/// [`FEATURE_RENDER_BUDGET_BYTES`], else the largest multiple of 16 that fits (at least 16).
pub fn feature_chunk_channels(num_pixels: usize, dim: usize) -> usize {
    let fitting = FEATURE_RENDER_BUDGET_BYTES / (num_pixels.max(1) * 4);
    if fitting >= dim {
        dim
    } else {
        (fitting / 16 * 16).max(16).min(dim)
    }
}

/// L2-normalizes each row of an N × dim matrix in place; a zero row stays zero.
pub fn normalize_rows(features: &mut [f32], dim: usize) {
    features.par_chunks_mut(dim).for_each(|row| {
        let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt();
        if norm > 0.0 {
            row.iter_mut().for_each(|v| *v /= norm);
        }
    });
}

/// Per row i and direction k: f_i · d_k, as an N × K matrix.
pub fn direction_dots(features: &[f32], dim: usize, directions: &[&[f32]]) -> Vec<f32> {
    let k = directions.len();
    let mut out = vec![0.0f32; features.len() / dim * k];
    out.par_chunks_mut(k.max(1))
        .zip(features.par_chunks(dim))
        .for_each(|(out, row)| {
            for (o, d) in out.iter_mut().zip(directions) {
                *o = row.iter().zip(d.iter()).map(|(a, b)| a * b).sum();
            }
        });
    out
}

/// The per-Gaussian features cut into channel chunks, each N × chunk and contiguous.
pub struct ChunkedFeatures {
    pub dim: usize,
    /// (values, first channel, channels).
    pub chunks: Vec<(Vec<f32>, usize, usize)>,
}

impl ChunkedFeatures {
    /// Cuts an N × dim matrix into chunks of at most `chunk` channels; one chunk keeps the
    /// matrix as it is.
    pub fn new(features: Vec<f32>, dim: usize, chunk: usize) -> ChunkedFeatures {
        if chunk >= dim {
            return ChunkedFeatures {
                dim,
                chunks: vec![(features, 0, dim)],
            };
        }
        let n = features.len() / dim;
        let chunks = (0..dim)
            .step_by(chunk.max(1))
            .map(|start| {
                let width = chunk.min(dim - start);
                let mut values = vec![0.0f32; n * width];
                values
                    .par_chunks_mut(width)
                    .zip(features.par_chunks(dim))
                    .for_each(|(out, row)| out.copy_from_slice(&row[start..start + width]));
                (values, start, width)
            })
            .collect();
        ChunkedFeatures { dim, chunks }
    }
}

fn raster_error(error: crate::splat::SplatError) -> StageError {
    StageError::bad_input(format!("feature rendering: {error}"))
}

/// Renders an N × K matrix of per-Gaussian values as K channels (background 0): H × W × K.
pub fn render_dots(
    projection: &Projection,
    camera: &Camera,
    raster: &RasterParams,
    dots: &[f32],
    num_directions: usize,
) -> Result<Vec<f32>, StageError> {
    let output = rasterize(
        projection,
        camera,
        raster,
        Some((dots, num_directions)),
        &[],
        false,
    )
    .map_err(raster_error)?;
    Ok(output.channels)
}

/// Renders the features chunk by chunk and reduces each pixel's φ to its dot products with
/// `directions` (H × W × K) and its norm ‖φ‖ (H × W).
pub fn render_dots_and_norms(
    projection: &Projection,
    camera: &Camera,
    raster: &RasterParams,
    features: &ChunkedFeatures,
    directions: &[&[f32]],
) -> Result<(Vec<f32>, Vec<f32>), StageError> {
    let k = directions.len();
    let mut squares = vec![0.0f32; camera.num_pixels()];
    // One slot per pixel even without directions, so the zip below visits every pixel.
    let mut dots = vec![0.0f32; camera.num_pixels() * k.max(1)];
    for (values, start, width) in &features.chunks {
        let (start, width) = (*start, *width);
        let output = rasterize(
            projection,
            camera,
            raster,
            Some((values, width)),
            &[],
            false,
        )
        .map_err(raster_error)?;
        squares
            .par_iter_mut()
            .zip(dots.par_chunks_mut(k.max(1)))
            .zip(output.channels.par_chunks(width))
            .for_each(|((square, dots), phi)| {
                *square += phi.iter().map(|v| v * v).sum::<f32>();
                for (dot, direction) in dots.iter_mut().zip(directions) {
                    let direction = &direction[start..start + width];
                    *dot += phi.iter().zip(direction).map(|(a, b)| a * b).sum::<f32>();
                }
            });
    }
    squares.par_iter_mut().for_each(|s| *s = s.sqrt());
    if k == 0 {
        dots.clear();
    }
    Ok((dots, squares))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gaussians::Gaussians;
    use crate::splat::project;

    /// 40 overlapping Gaussians in front of a 24×20 camera, projected.
    fn small_scene() -> (Camera, Projection) {
        let n = 40;
        let gaussians = Gaussians {
            positions: (0..n)
                .map(|i| {
                    [
                        ((i % 7) as f32 - 3.0) * 0.1,
                        ((i % 5) as f32 - 2.0) * 0.1,
                        (i % 3) as f32 * 0.2,
                    ]
                })
                .collect(),
            scales: vec![[0.08, 0.05, 0.06]; n],
            rotations: vec![[1.0, 0.0, 0.0, 0.0]; n],
            opacities: (0..n).map(|i| 0.3 + (i % 4) as f32 * 0.15).collect(),
            rgb: vec![[0.5; 3]; n],
        };
        let camera = Camera::new(
            24,
            20,
            [30.0, 30.0, 12.0, 10.0],
            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            [0.0, 0.0, 2.0],
        )
        .unwrap();
        let projection = project(&gaussians, &camera, &RasterParams::default()).unwrap();
        (camera, projection)
    }

    /// Projections and chunked norms equal a full render followed by dot products and norms.
    #[test]
    fn projections_and_chunked_norms_equal_the_full_render() {
        let n = 40;
        let dim = 10;
        let (camera, projection) = small_scene();
        let mut features: Vec<f32> = (0..n * dim)
            .map(|i| ((i * 37 % 23) as f32 - 11.0) / 11.0)
            .collect();
        normalize_rows(&mut features, dim);
        let directions: Vec<Vec<f32>> = (0..3)
            .map(|k| (0..dim).map(|d| ((d + k * 3) % 4) as f32 * 0.25).collect())
            .collect();
        let refs: Vec<&[f32]> = directions.iter().map(Vec::as_slice).collect();
        let raster = RasterParams::default();
        let full = rasterize(
            &projection,
            &camera,
            &raster,
            Some((&features, dim)),
            &[],
            false,
        )
        .unwrap();
        let dots = render_dots(
            &projection,
            &camera,
            &raster,
            &direction_dots(&features, dim, &refs),
            3,
        )
        .unwrap();
        let (chunk_dots, norms) = render_dots_and_norms(
            &projection,
            &camera,
            &raster,
            &ChunkedFeatures::new(features.clone(), dim, 4),
            &refs,
        )
        .unwrap();
        let (one_pass_dots, one_pass_norms) = render_dots_and_norms(
            &projection,
            &camera,
            &raster,
            &ChunkedFeatures::new(features.clone(), dim, dim),
            &refs,
        )
        .unwrap();
        let mut covered = 0;
        for pixel in 0..camera.num_pixels() {
            let phi = &full.channels[pixel * dim..(pixel + 1) * dim];
            let norm = phi.iter().map(|v| v * v).sum::<f32>().sqrt();
            assert!((norms[pixel] - norm).abs() < 1e-5);
            assert!((one_pass_norms[pixel] - norm).abs() < 1e-5);
            covered += usize::from(norm > 0.1);
            for (k, d) in directions.iter().enumerate() {
                let expected: f32 = phi.iter().zip(d).map(|(a, b)| a * b).sum();
                assert!((dots[pixel * 3 + k] - expected).abs() < 1e-5);
                assert!((chunk_dots[pixel * 3 + k] - expected).abs() < 1e-5);
                assert!((one_pass_dots[pixel * 3 + k] - expected).abs() < 1e-5);
            }
        }
        assert!(covered > 50, "the scene covers the image: {covered}");
        assert_eq!(feature_chunk_channels(1000, 512), 512);
        assert_eq!(feature_chunk_channels(986 * 728, 512), 176);
        assert_eq!(feature_chunk_channels(4000 * 3000, 512), 16);
    }

    /// Norms rendered from the coordinates in the features' span equal the norms of the full
    /// render, for features of rank 4 in 32 dimensions stored as f16.
    #[test]
    fn norms_from_span_coordinates_equal_the_full_render() {
        let (n, dim, rank) = (40, 32, 4);
        let (camera, projection) = small_scene();
        let raster = RasterParams::default();
        let basis: Vec<f32> = (0..rank * dim)
            .map(|i| ((i * 53 % 29) as f32 - 14.0) / 14.0)
            .collect();
        let mut features: Vec<f32> = (0..n)
            .flat_map(|g| {
                let basis = &basis;
                (0..dim).map(move |d| {
                    (0..rank)
                        .map(|r| basis[r * dim + d] * (1.0 + ((g * 7 + r * 3) % 5) as f32))
                        .sum::<f32>()
                })
            })
            .collect();
        normalize_rows(&mut features, dim);
        features
            .iter_mut()
            .for_each(|v| *v = half::f16::from_f32(*v).to_f32());
        let subspace = super::super::feature_subspace(&features, dim, dim / 2)
            .unwrap()
            .expect("rank 4 is found");
        assert_eq!(subspace.rank, rank);
        let (_, full) = render_dots_and_norms(
            &projection,
            &camera,
            &raster,
            &ChunkedFeatures::new(features.clone(), dim, dim),
            &[],
        )
        .unwrap();
        let (_, from_span) = render_dots_and_norms(
            &projection,
            &camera,
            &raster,
            &ChunkedFeatures::new(subspace.coefficients.clone(), rank, 2),
            &[],
        )
        .unwrap();
        let covered = full.iter().filter(|&&norm| norm > 0.1).count();
        assert!(covered > 50, "{covered}");
        for (a, b) in full.iter().zip(&from_span) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }
}
