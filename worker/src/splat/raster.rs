//! Tile binning and front-to-back compositing (PROTOCOL.md §3 steps 6–7), with the lift's
//! significance weight (PROTOCOL.md §4) recorded by the same kernel.
//!
//! Determinism: the visible Gaussians are sorted once per view by depth (stable, so ties keep
//! the input order) and binned in that order, which makes every tile's list front to back.
//! Each pixel is composited by one thread in list order, so the result does not depend on
//! the number of rayon threads, and for distinct depths not on the input order.

use nrgs_schemas::stage::RasterParams;
use rayon::prelude::*;

use super::bins::{TileBins, bin_tiles};
use super::{Camera, Projection, SplatError};

/// What [`rasterize`] produces for one view.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderOutput {
    pub width: u32,
    pub height: u32,
    /// Channels per pixel, C ≥ 0.
    pub num_channels: usize,
    /// H × W × C, row-major, channel fastest: Σ f α T + T · background (step 7).
    pub channels: Vec<f32>,
    /// H × W, 1 − T after the last composited Gaussian.
    pub alpha: Vec<f32>,
    /// Per Gaussian, when requested.
    pub significance: Option<Significance>,
}

/// The lift's per-Gaussian weight in one view (PROTOCOL.md §4), indexed like the input.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Significance {
    /// w = α T at the pixel whose centre c has 0 ≤ μ2 − c < 1 (the max if taken twice);
    /// 0 when not taken.
    pub weights: Vec<f32>,
    /// Whether the Gaussian was composited at that pixel; false when culled, skipped there
    /// (σ < 0 or α < alpha_min) or behind the pixel's termination point.
    pub taken: Vec<bool>,
}

impl RenderOutput {
    /// The C channels of pixel (row, col).
    pub fn pixel(&self, row: u32, col: u32) -> &[f32] {
        let start = (row as usize * self.width as usize + col as usize) * self.num_channels;
        &self.channels[start..start + self.num_channels]
    }

    /// The alpha of pixel (row, col).
    pub fn alpha_at(&self, row: u32, col: u32) -> f32 {
        self.alpha[row as usize * self.width as usize + col as usize]
    }
}

/// Composites a projected view (steps 6–7). `features` is a flat N × C slice (`None`: C = 0,
/// only alpha and, if asked, the significance: the cheap pass the lift runs per view);
/// `background` has C values, or none for black. Tiles are rasterized in parallel.
pub fn rasterize(
    projection: &Projection,
    camera: &Camera,
    params: &RasterParams,
    features: Option<(&[f32], usize)>,
    background: &[f32],
    want_significance: bool,
) -> Result<RenderOutput, SplatError> {
    let n = projection.len();
    check_lengths(projection)?;
    if params.tile_size == 0 {
        return Err(SplatError::InvalidParams(
            "tile_size must be > 0, got 0".to_string(),
        ));
    }
    let (features, num_channels) = features.unwrap_or((&[], 0));
    if features.len() != n * num_channels {
        let (what, expected, got) = ("features (N × C)", n * num_channels, features.len());
        return Err(SplatError::LengthMismatch {
            what,
            expected,
            got,
        });
    }
    if !background.is_empty() && background.len() != num_channels {
        let (what, expected, got) = ("background", num_channels, background.len());
        return Err(SplatError::LengthMismatch {
            what,
            expected,
            got,
        });
    }
    let bins = bin_tiles(projection, camera, params.tile_size);
    let kernel = Kernel {
        projection,
        bins: &bins,
        features,
        num_channels,
        background,
        width: camera.width() as usize,
        height: camera.height() as usize,
        tile_size: params.tile_size as usize,
        params,
        want_significance,
    };

    let band_pixels = kernel.tile_size * kernel.width;
    let mut channels = vec![0.0f32; camera.num_pixels() * num_channels];
    let mut alpha = vec![0.0f32; camera.num_pixels()];
    let channel_bands: Vec<&mut [f32]> = if num_channels > 0 {
        channels.chunks_mut(band_pixels * num_channels).collect()
    } else {
        (0..bins.tiles_y).map(|_| <&mut [f32]>::default()).collect()
    };
    let records: Vec<Vec<(u32, f32)>> = alpha
        .par_chunks_mut(band_pixels)
        .zip(channel_bands.into_par_iter())
        .enumerate()
        .map(|(ty, (alpha_band, channel_band))| kernel.band(ty, alpha_band, channel_band))
        .collect();

    let significance = want_significance.then(|| {
        let mut significance = Significance {
            weights: vec![0.0; n],
            taken: vec![false; n],
        };
        for (g, weight) in records.into_iter().flatten() {
            let g = g as usize;
            if !significance.taken[g] || weight > significance.weights[g] {
                significance.weights[g] = weight;
            }
            significance.taken[g] = true;
        }
        significance
    });
    Ok(RenderOutput {
        width: camera.width(),
        height: camera.height(),
        num_channels,
        channels,
        alpha,
        significance,
    })
}

fn check_lengths(projection: &Projection) -> Result<(), SplatError> {
    let n = projection.len();
    if u32::try_from(n).is_err() {
        return Err(SplatError::InvalidParams(format!(
            "at most 2^32 - 1 Gaussians, got {n}"
        )));
    }
    for (what, got) in [
        ("projection means2d", projection.means2d.len()),
        ("projection conics", projection.conics.len()),
        ("projection depths", projection.depths.len()),
        ("projection opacities", projection.opacities.len()),
    ] {
        if got != n {
            return Err(SplatError::LengthMismatch {
                what,
                expected: n,
                got,
            });
        }
    }
    Ok(())
}

/// A Gaussian as a tile's pixels read it: gathered once per tile, contiguous.
#[derive(Debug, Clone, Copy)]
struct TileGaussian {
    mean: [f32; 2],
    conic: [f32; 3],
    opacity: f32,
    /// Above this σ, o · exp(−σ) < alpha_min for certain: the pixel skips the exp. The bound
    /// has a margin of 1e-3 over ln(o / alpha_min), far above f32 rounding, so the shortcut
    /// never changes a result.
    sigma_skip: f32,
    id: u32,
    /// Image pixel index of the significance pixel, `usize::MAX` if none is wanted.
    target: usize,
}

/// Everything the per-pixel loop reads, shared by all threads.
struct Kernel<'a> {
    projection: &'a Projection,
    bins: &'a TileBins,
    features: &'a [f32],
    num_channels: usize,
    background: &'a [f32],
    width: usize,
    height: usize,
    tile_size: usize,
    params: &'a RasterParams,
    want_significance: bool,
}

impl Kernel<'_> {
    /// One row of tiles: `alpha_band` and `channel_band` hold its image rows. Returns the
    /// significance records (Gaussian, α T) of the band.
    fn band(&self, ty: usize, alpha_band: &mut [f32], channel_band: &mut [f32]) -> Vec<(u32, f32)> {
        let mut scratch = Vec::new();
        let mut records = Vec::new();
        for tx in 0..self.bins.tiles_x {
            self.gather(ty * self.bins.tiles_x + tx, &mut scratch);
            self.tile(tx, ty, &scratch, alpha_band, channel_band, &mut records);
        }
        records
    }

    fn gather(&self, tile: usize, scratch: &mut Vec<TileGaussian>) {
        let p = self.projection;
        let alpha_min = self.params.alpha_min;
        let ids = &self.bins.ids[self.bins.offsets[tile]..self.bins.offsets[tile + 1]];
        scratch.clear();
        scratch.extend(ids.iter().map(|&id| {
            let g = id as usize;
            let [x, y] = p.means2d[g];
            // PROTOCOL.md §4: the pixel floor(μ2 − 0.5), if it lies in the image.
            let (col, row) = ((x - 0.5).floor(), (y - 0.5).floor());
            let inside =
                col >= 0.0 && row >= 0.0 && col < self.width as f32 && row < self.height as f32;
            let target = if self.want_significance && inside {
                row as usize * self.width + col as usize
            } else {
                usize::MAX
            };
            let opacity = p.opacities[g];
            TileGaussian {
                mean: p.means2d[g],
                conic: p.conics[g],
                opacity,
                sigma_skip: (opacity / alpha_min).ln() + 1e-3,
                id,
                target,
            }
        }));
    }

    /// Step 7 for every pixel of one tile.
    fn tile(
        &self,
        tx: usize,
        ty: usize,
        scratch: &[TileGaussian],
        alpha_band: &mut [f32],
        channel_band: &mut [f32],
        records: &mut Vec<(u32, f32)>,
    ) {
        let (ts, c) = (self.tile_size, self.num_channels);
        let (x0, y0) = (tx * ts, ty * ts);
        let (x1, y1) = ((x0 + ts).min(self.width), (y0 + ts).min(self.height));
        let RasterParams {
            alpha_min,
            alpha_max,
            transmittance_min,
            ..
        } = *self.params;
        for i in y0..y1 {
            let py = i as f32 + 0.5;
            for j in x0..x1 {
                let px = j as f32 + 0.5;
                let pixel = i * self.width + j;
                let local = (i - y0) * self.width + j;
                let out = &mut channel_band[local * c..(local + 1) * c];
                let mut transmittance = 1.0f32;
                for g in scratch {
                    let dx = g.mean[0] - px;
                    let dy = g.mean[1] - py;
                    let sigma =
                        0.5 * (g.conic[0] * dx * dx + g.conic[2] * dy * dy) + g.conic[1] * dx * dy;
                    if sigma < 0.0 || sigma > g.sigma_skip {
                        continue;
                    }
                    let alpha = alpha_max.min(g.opacity * (-sigma).exp());
                    if alpha < alpha_min {
                        continue;
                    }
                    let next = transmittance * (1.0 - alpha);
                    if next <= transmittance_min {
                        break; // the pixel is done; this Gaussian is not added
                    }
                    let visibility = alpha * transmittance;
                    if c > 0 {
                        let start = g.id as usize * c;
                        let feature = &self.features[start..start + c];
                        for (o, f) in out.iter_mut().zip(feature) {
                            *o += f * visibility;
                        }
                    }
                    if g.target == pixel {
                        records.push((g.id, visibility));
                    }
                    transmittance = next;
                }
                alpha_band[local] = 1.0 - transmittance;
                for (o, b) in out.iter_mut().zip(self.background) {
                    *o += transmittance * b;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gaussians::Gaussians;
    use crate::splat::{project, render};

    const IDENTITY: [[f32; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

    /// 64×64, fx = fy = 128, principal point (c, c), world = camera frame.
    fn camera(c: f32) -> Camera {
        Camera::new(64, 64, [128.0, 128.0, c, c], IDENTITY, [0.0; 3]).unwrap()
    }

    /// Isotropic Gaussians on the optical axis, (depth, opacity) each, with scale z/64 so that
    /// Σ2 = (128/z)² (z/64)² I = 4 I at every depth (4.3 I after the low-pass).
    fn on_axis(spec: &[(f32, f32)]) -> Gaussians {
        Gaussians {
            positions: spec.iter().map(|&(z, _)| [0.0, 0.0, z]).collect(),
            scales: spec.iter().map(|&(z, _)| [z / 64.0; 3]).collect(),
            rotations: vec![[1.0, 0.0, 0.0, 0.0]; spec.len()],
            opacities: spec.iter().map(|&(_, o)| o).collect(),
            rgb: vec![[0.0; 3]; spec.len()],
        }
    }

    /// Alpha and significance only (C = 0) of on-axis Gaussians, principal point 32.5.
    fn on_axis_significance(spec: &[(f32, f32)]) -> RenderOutput {
        let params = RasterParams::default();
        render(&on_axis(spec), &camera(32.5), &params, None, &[], true).unwrap()
    }

    fn close(got: f32, want: f32) {
        assert!((got - want).abs() < 1e-6, "got {got}, want {want}");
    }

    #[test]
    fn single_isotropic_gaussian_by_hand() {
        let params = RasterParams::default();
        let g = on_axis(&[(2.0, 0.8)]);
        let out = render(&g, &camera(32.5), &params, Some((&[1.0], 1)), &[0.25], true).unwrap();
        // Centre pixel (32, 32): p = (32.5, 32.5) = μ2, σ = 0, α = min(0.999, 0.8) = 0.8;
        // out = 1 · 0.8 · 1 + T · bg = 0.8 + 0.2 · 0.25 = 0.85.
        close(out.alpha_at(32, 32), 0.8);
        close(out.pixel(32, 32)[0], 0.85);
        // Neighbour (32, 33): Δ = (−1, 0), σ = 0.5 · 1/4.3 = 0.116279, α = 0.8 e^−σ = 0.712181.
        close(out.alpha_at(32, 33), 0.712_181_4);
        // (32, 40): Δ = −8, σ = 0.5 · 64/4.3 = 7.44, 0.8 e^−σ = 0.00047 < 1/255: skipped.
        assert_eq!(out.alpha_at(32, 40), 0.0);
        assert_eq!(out.pixel(32, 40), [0.25]);
        let significance = out.significance.unwrap();
        assert_eq!(
            (significance.weights[0], significance.taken[0]),
            (0.8, true)
        );
    }

    #[test]
    fn second_gaussian_weight_uses_the_transmittance_of_the_first() {
        // Input order back first: the depth sort must put the z = 2 one in front.
        let g = on_axis(&[(3.0, 0.6), (2.0, 0.5)]);
        let features = [10.0, 1.0];
        let params = RasterParams::default();
        let out = render(&g, &camera(32.5), &params, Some((&features, 1)), &[], true).unwrap();
        // Front: α₁ = 0.5, w₁ = 0.5, T = 0.5; back: α₂ = 0.6, w₂ = 0.6 · (1 − α₁) = 0.3.
        // out = 0.5 · 1 + 0.3 · 10 = 3.5; alpha = 1 − 0.5 · 0.4 = 0.8.
        let significance = out.significance.as_ref().unwrap();
        close(significance.weights[1], 0.5);
        close(significance.weights[0], 0.3);
        close(out.pixel(32, 32)[0], 3.5);
        close(out.alpha_at(32, 32), 0.8);
    }

    #[test]
    fn termination_excludes_the_terminating_gaussian() {
        let spec: Vec<(f32, f32)> = (0..5).map(|k| (2.0 + k as f32, 0.95)).collect();
        let features = [1.0, 2.0, 3.0, 4.0, 5.0];
        let params = RasterParams::default();
        let g = on_axis(&spec);
        let out = render(&g, &camera(32.5), &params, Some((&features, 1)), &[], true).unwrap();
        // T: 1 → 0.05 → 0.0025 → 0.000125; the fourth gives 6.25e-6 ≤ 1e-4: stop, not added.
        // out = 0.95 · 1 + 0.0475 · 2 + 0.002375 · 3 = 1.052125; alpha = 1 − 0.000125.
        close(out.pixel(32, 32)[0], 1.052_125);
        close(out.alpha_at(32, 32), 0.999_875);
        let significance = out.significance.unwrap();
        assert_eq!(significance.taken, [true, true, true, false, false]);
        assert_eq!(&significance.weights[3..], [0.0, 0.0]);
        close(significance.weights[2], 0.002_375);
    }

    #[test]
    fn alpha_is_clamped_and_faint_gaussians_skipped() {
        // o = 1 → α = 0.999 (not 1, which would end the pixel at once); behind it o = 0.5
        // gets w = 0.5 · 0.001 = 0.0005 (T' = 0.0005 > 1e-4, so it is added).
        let out = on_axis_significance(&[(2.0, 1.0), (3.0, 0.5)]);
        let significance = out.significance.unwrap();
        close(significance.weights[0], 0.999);
        close(significance.weights[1], 0.0005);
        assert!(significance.taken[1]);
        // o = 0.0039 < 1/255 = 0.0039216: skipped, and the one behind sees T = 1.
        let out = on_axis_significance(&[(2.0, 0.0039), (3.0, 0.5)]);
        let significance = out.significance.as_ref().unwrap();
        assert_eq!(significance.taken, [false, true]);
        assert_eq!(significance.weights, [0.0, 0.5]);
        assert_eq!(out.alpha_at(32, 32), 0.5);
        // o = 0.004 ≥ 1/255: composited, the one behind gets 0.5 · 0.996 = 0.498.
        let out = on_axis_significance(&[(2.0, 0.004), (3.0, 0.5)]);
        let significance = out.significance.unwrap();
        assert_eq!(significance.weights[0], 0.004);
        close(significance.weights[1], 0.498);
    }

    #[test]
    fn weight_pixel_is_floor_mean_minus_half_and_feature_pixel_floor_mean() {
        let params = RasterParams::default();
        // cx = cy = 32: μ2 = (32, 32) lies between pixels. Weight at floor(31.5) = 31, centre
        // (31.5, 31.5): Δ = (0.5, 0.5), σ = 0.5 · (0.25 + 0.25)/4.3 = 0.058140,
        // w = 0.8 e^−σ = 0.754815. The feature is read at floor(32) = 32.
        let g = on_axis(&[(2.0, 0.8)]);
        let projection = project(&g, &camera(32.0), &params).unwrap();
        let out = rasterize(&projection, &camera(32.0), &params, None, &[], true).unwrap();
        close(out.significance.unwrap().weights[0], 0.754_814_6);
        assert_eq!(
            projection.significance_pixel(0, &camera(32.0)),
            Some((31, 31))
        );
        assert_eq!(projection.feature_pixel(0, &camera(32.0)), Some((32, 32)));
        // μ2 = (128 · 0.75/128 + 32, 128 · 0.25/128 + 32) = (32.75, 32.25): weight at
        // (row, col) = (floor(31.75), floor(32.25)) = (31, 32), feature at (32, 32).
        let mut g = on_axis(&[(2.0, 0.8)]);
        g.positions[0] = [0.75 / 64.0, 0.25 / 64.0, 2.0];
        let projection = project(&g, &camera(32.0), &params).unwrap();
        assert_eq!(projection.means2d[0], [32.75, 32.25]);
        let out = rasterize(&projection, &camera(32.0), &params, None, &[], true).unwrap();
        let weight = out.significance.as_ref().unwrap().weights[0];
        close(weight, out.alpha_at(31, 32));
        assert!((weight - out.alpha_at(32, 32)).abs() > 1e-3);
        assert_eq!(
            projection.significance_pixel(0, &camera(32.0)),
            Some((31, 32))
        );
        assert_eq!(projection.feature_pixel(0, &camera(32.0)), Some((32, 32)));
    }

    #[test]
    fn gaussian_straddling_tiles_has_no_seams() {
        // Centred on the corner of four 16-px tiles; its support (α ≥ 1/255 within ~9 px)
        // lies inside them, so one 64-px tile must give the same bits.
        let mut g = on_axis(&[(2.0, 0.9), (3.0, 0.7)]);
        g.positions[1] = [0.1, -0.05, 3.0];
        let features = [0.2, 0.4, 0.6, 1.0, 0.5, 0.25];
        let small = RasterParams::default();
        let large = RasterParams {
            tile_size: 64,
            ..RasterParams::default()
        };
        let render_with = |params: &RasterParams| {
            render(
                &g,
                &camera(16.0),
                params,
                Some((&features, 3)),
                &[0.1, 0.1, 0.1],
                true,
            )
            .unwrap()
        };
        let (tiled, whole) = (render_with(&small), render_with(&large));
        assert_eq!(tiled, whole);
        assert!(tiled.alpha_at(15, 16) > 0.5 && tiled.alpha_at(16, 15) > 0.5);
    }

    #[test]
    fn no_channels_gives_the_same_alpha_and_significance() {
        let g = on_axis(&[(2.0, 0.6), (3.0, 0.7), (4.0, 0.3)]);
        let params = RasterParams::default();
        let ones = [1.0; 3];
        let with = render(&g, &camera(30.2), &params, Some((&ones, 1)), &[], true).unwrap();
        let without = render(&g, &camera(30.2), &params, None, &[], true).unwrap();
        assert!(without.channels.is_empty() && without.num_channels == 0);
        assert_eq!(
            (with.alpha, with.significance),
            (without.alpha, without.significance)
        );
        let (camera, ones) = (camera(30.2), &ones[..]);
        let bad = render(&g, &camera, &params, Some((&ones[..2], 1)), &[], false);
        assert!(matches!(bad, Err(SplatError::LengthMismatch { .. })));
        let bad = render(&g, &camera, &params, Some((ones, 1)), &[0.0, 0.0], false);
        assert!(matches!(bad, Err(SplatError::LengthMismatch { .. })));
    }
}
