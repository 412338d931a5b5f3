//! Feature rendering for the evaluation, exact but cheaper than rendering 512 channels and
//! taking dot products afterwards.
//!
//! Rendering is linear: φ = Σ w_i f̂_i (f̂_i the unit per-Gaussian feature, w_i = α T), so
//! φ·t = Σ w_i (f̂_i·t). The relevancy needs only φ·t for the frame's queries and the four
//! negatives. Without `pixel_norm` we render just those K ≈ 5–20 projections as channels
//! ([`render_dots`]): exact, and 7.5× faster than 512 channels at 986×728 (benches/evaluate.rs).
//!
//! `pixel_norm` also needs ‖φ‖, which is not linear in the w_i (‖Σ w_i f̂_i‖² has the cross
//! terms f̂_i·f̂_j). A basis of the features' span makes it exact in fewer channels when the
//! span is small (regularized features: `subspace`), but lifted features are weighted means
//! of distinct CLIP vectors (rank 512 in practice). So [`render_dots_and_norms`] composites
//! all 512 channels band by band of tile rows ([`rasterize_bands`]) and reduces each pixel to
//! its K dot products and its norm at once: one walk of the rasterizer, and no H × W × 512
//! buffer (1.47 GB at 986×728). It used to render into such buffers, three passes of 176
//! channels within a 512 MiB budget; the band walk with SIMD dot products took the
//! baseline evaluation of a synthetic `lerf` scene (3 views, 78 queries) from 143 s to 78 s
//! on one thread, rendering from 92 s to 35 s, with the same figures.

use crate::eval::dot::{dot, squared_norm};
use crate::splat::{Camera, Projection, rasterize, rasterize_bands};
use crate::stages::StageError;
use nrgs_schemas::stage::RasterParams;
use rayon::prelude::*;

/// L2-normalizes each row of an N × dim matrix in place; a zero row stays zero.
pub fn normalize_rows(features: &mut [f32], dim: usize) {
    features.par_chunks_mut(dim).for_each(|row| {
        let norm = squared_norm(row).sqrt();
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
                *o = dot(row, d);
            }
        });
    out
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

/// Renders the N × dim features and reduces each pixel's φ to its dot products with
/// `directions` (H × W × K) and its norm ‖φ‖ (H × W), one band of tile rows at a time.
pub fn render_dots_and_norms(
    projection: &Projection,
    camera: &Camera,
    raster: &RasterParams,
    features: &[f32],
    dim: usize,
    directions: &[&[f32]],
) -> Result<(Vec<f32>, Vec<f32>), StageError> {
    let k = directions.len();
    let bands = rasterize_bands(projection, camera, raster, features, dim, |_, _, phis| {
        let pixels = phis.len() / dim.max(1);
        let mut dots = Vec::with_capacity(pixels * k);
        let mut norms = Vec::with_capacity(pixels);
        for phi in phis.chunks_exact(dim.max(1)) {
            norms.push(squared_norm(phi).sqrt());
            dots.extend(directions.iter().map(|direction| dot(phi, direction)));
        }
        (dots, norms)
    })
    .map_err(raster_error)?;
    let mut dots = Vec::with_capacity(camera.num_pixels() * k);
    let mut norms = Vec::with_capacity(camera.num_pixels());
    for (band_dots, band_norms) in bands {
        dots.extend_from_slice(&band_dots);
        norms.extend_from_slice(&band_norms);
    }
    Ok((dots, norms))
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

    /// Projections and band-reduced norms equal a full render followed by dot products and
    /// norms; the bands themselves hold the full render's bits (20 rows: a band of 16 and
    /// one of 4).
    #[test]
    fn projections_and_band_norms_equal_the_full_render() {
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
        let bands = rasterize_bands(
            &projection,
            &camera,
            &raster,
            &features,
            dim,
            |row, rows, c| (row, rows, c.to_vec()),
        )
        .unwrap();
        let rows: Vec<(usize, usize)> = bands.iter().map(|(row, rows, _)| (*row, *rows)).collect();
        assert_eq!(rows, [(0, 16), (16, 4)]);
        let banded: Vec<f32> = bands.into_iter().flat_map(|(_, _, c)| c).collect();
        assert_eq!(banded, full.channels);
        let dots = render_dots(
            &projection,
            &camera,
            &raster,
            &direction_dots(&features, dim, &refs),
            3,
        )
        .unwrap();
        let (band_dots, norms) =
            render_dots_and_norms(&projection, &camera, &raster, &features, dim, &refs).unwrap();
        let mut covered = 0;
        for pixel in 0..camera.num_pixels() {
            let phi = &full.channels[pixel * dim..(pixel + 1) * dim];
            let norm = phi.iter().map(|v| v * v).sum::<f32>().sqrt();
            assert!((norms[pixel] - norm).abs() < 1e-5);
            covered += usize::from(norm > 0.1);
            for (k, d) in directions.iter().enumerate() {
                let expected: f32 = phi.iter().zip(d).map(|(a, b)| a * b).sum();
                assert!((dots[pixel * 3 + k] - expected).abs() < 1e-5);
                assert!((band_dots[pixel * 3 + k] - expected).abs() < 1e-5);
            }
        }
        assert!(covered > 50, "the scene covers the image: {covered}");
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
        let (_, full) =
            render_dots_and_norms(&projection, &camera, &raster, &features, dim, &[]).unwrap();
        let (_, from_span) = render_dots_and_norms(
            &projection,
            &camera,
            &raster,
            &subspace.coefficients,
            rank,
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
