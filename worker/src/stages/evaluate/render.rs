//! Feature rendering for the evaluation, exact but cheaper than rendering 512 channels and
//! taking dot products afterwards.
//!
//! Rendering is linear: φ = Σ w_i f̂_i (f̂_i the unit per-Gaussian feature, w_i = α T), so
//! φ·t = Σ w_i (f̂_i·t). The relevancy needs only φ·t for the frame's queries and the four
//! negatives: we render those K ≈ 5–20 projections as channels instead of 512 ([`render_dots`]).
//! `pixel_norm` also needs ‖φ‖, which is not linear in the w_i (‖Σ w_i f̂_i‖² has cross terms
//! f̂_i·f̂_j). A basis of the features' span would make it exact in fewer channels only if the
//! span were small, but lifted features are weighted means of distinct CLIP vectors (rank 512
//! in practice), so [`render_norms`] renders the 512 channels in chunks of
//! [`NORM_CHUNK_CHANNELS`] and keeps only Σ φ_c² per pixel: the same arithmetic as a 512-channel
//! render, in 1/8 of its memory (184 MB instead of 1.47 GB at 986×728), with the per-Gaussian
//! features laid out chunk-major once per level so that each pass reads them contiguously.

use crate::splat::{Camera, Projection, rasterize};
use crate::stages::StageError;
use nrgs_schemas::stage::RasterParams;
use rayon::prelude::*;

/// Channels per pass of the norm render (measured in `benches/evaluate.rs`).
pub const NORM_CHUNK_CHANNELS: usize = 64;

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
    pub chunks: Vec<(Vec<f32>, usize)>,
}

impl ChunkedFeatures {
    /// Cuts an N × dim matrix into chunks of at most `chunk` channels.
    pub fn new(features: &[f32], dim: usize, chunk: usize) -> ChunkedFeatures {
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
                (values, width)
            })
            .collect();
        ChunkedFeatures { chunks }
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

/// ‖φ‖ per pixel (H × W), φ the rendered feature, one chunk of channels at a time.
pub fn render_norms(
    projection: &Projection,
    camera: &Camera,
    raster: &RasterParams,
    features: &ChunkedFeatures,
) -> Result<Vec<f32>, StageError> {
    let mut squares = vec![0.0f32; camera.num_pixels()];
    for (values, width) in &features.chunks {
        let output = rasterize(
            projection,
            camera,
            raster,
            Some((values, *width)),
            &[],
            false,
        )
        .map_err(raster_error)?;
        squares
            .par_iter_mut()
            .zip(output.channels.par_chunks(*width))
            .for_each(|(s, pixel)| *s += pixel.iter().map(|v| v * v).sum::<f32>());
    }
    squares.par_iter_mut().for_each(|s| *s = s.sqrt());
    Ok(squares)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gaussians::Gaussians;
    use crate::splat::project;

    /// Projections and chunked norms equal a full render followed by dot products and norms.
    #[test]
    fn projections_and_chunked_norms_equal_the_full_render() {
        let n = 40;
        let dim = 10;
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
        let mut features: Vec<f32> = (0..n * dim)
            .map(|i| ((i * 37 % 23) as f32 - 11.0) / 11.0)
            .collect();
        normalize_rows(&mut features, dim);
        let directions: Vec<Vec<f32>> = (0..3)
            .map(|k| (0..dim).map(|d| ((d + k * 3) % 4) as f32 * 0.25).collect())
            .collect();
        let refs: Vec<&[f32]> = directions.iter().map(Vec::as_slice).collect();
        let raster = RasterParams::default();
        let projection = project(&gaussians, &camera, &raster).unwrap();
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
        let norms = render_norms(
            &projection,
            &camera,
            &raster,
            &ChunkedFeatures::new(&features, dim, 4),
        )
        .unwrap();
        let mut covered = 0;
        for pixel in 0..camera.num_pixels() {
            let phi = &full.channels[pixel * dim..(pixel + 1) * dim];
            let norm = phi.iter().map(|v| v * v).sum::<f32>().sqrt();
            assert!((norms[pixel] - norm).abs() < 1e-5);
            covered += usize::from(norm > 0.1);
            for (k, d) in directions.iter().enumerate() {
                let expected: f32 = phi.iter().zip(d).map(|(a, b)| a * b).sum();
                assert!((dots[pixel * 3 + k] - expected).abs() < 1e-5);
            }
        }
        assert!(covered > 50, "the scene covers the image: {covered}");
    }
}
