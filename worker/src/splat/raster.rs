//! Tile binning and front-to-back compositing (docs/protocol.md §3 steps 6–7), with the lift's
//! significance weight (docs/protocol.md §4) recorded by the same kernel.
//!
//! Determinism: the visible Gaussians are sorted once per view by depth (stable, so ties keep
//! the input order) and binned in that order, which makes every tile's list front to back.
//! Each pixel is composited by one thread in list order, so the result does not depend on
//! the number of rayon threads, and for distinct depths not on the input order.

use nrgs_schemas::stage::RasterParams;
use rayon::prelude::*;

use super::bins::{TileBins, bin_tiles};
#[cfg(target_arch = "x86_64")]
use super::exp::{EXP8_MIN, exp8, exp8_avx512};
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

/// The lift's per-Gaussian weight in one view (docs/protocol.md §4), indexed like the input.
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
    // Both walks give the same bits. With many channels the pixel loop wins: its C
    // accumulators stay in L1, where the Gaussian walk sweeps a tile's H·W·C outputs per
    // Gaussian (measured: 1.35 s against 1.0 s per 648×420 view at C = 512).
    let traversal = if features.is_some_and(|(_, c)| c > gaussian_major_max_channels()) {
        Traversal::PixelMajor
    } else {
        Traversal::GaussianMajor
    };
    rasterize_with(
        projection,
        camera,
        params,
        features,
        background,
        want_significance,
        traversal,
    )
}

/// Up to this many channels [`rasterize`] walks tiles Gaussian by Gaussian. Garden view 0
/// on one thread (2026-12-24): with AVX2 the Gaussian walk is the faster one up to between
/// 128 and 192 channels (C = 24: 133 against 237 ms; 128: 356 against 382; 192: 494 against
/// 454); pixel by pixel, up to 16.
fn gaussian_major_max_channels() -> usize {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        return 128;
    }
    16
}

/// How a tile's pixels walk its list; both give the same bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Traversal {
    /// Each pixel walks the whole list: step 7 as written; the faster walk for many channels.
    PixelMajor,
    /// Each Gaussian visits only the pixels of its α ≥ alpha_min box, in list order, with
    /// per-pixel T and done flags in tile scratch: the same per-pixel sequence, less work.
    /// Eight pixels at a time where the CPU has AVX2; with AVX-512 as well, e^−σ of the eight
    /// in one f64 register.
    GaussianMajor,
    /// [`Traversal::GaussianMajor`] with AVX2 only, even where the CPU has AVX-512: what a CPU
    /// without AVX-512 runs, for tests to hold against the others.
    #[cfg(test)]
    GaussianMajorAvx2,
    /// [`Traversal::PixelMajor`] with AVX2 only, even where the CPU has AVX-512: what a CPU
    /// without AVX-512 runs, for tests to hold against the others.
    #[cfg(test)]
    PixelMajorAvx2,
    /// [`Traversal::GaussianMajor`] pixel by pixel whatever the CPU: what a CPU without AVX2
    /// runs, for tests to hold against the others.
    #[cfg(test)]
    GaussianMajorScalar,
}

/// [`rasterize`] with a chosen traversal.
pub(crate) fn rasterize_with(
    projection: &Projection,
    camera: &Camera,
    params: &RasterParams,
    features: Option<(&[f32], usize)>,
    background: &[f32],
    want_significance: bool,
    traversal: Traversal,
) -> Result<RenderOutput, SplatError> {
    let n = projection.len();
    let (features, num_channels) = features.unwrap_or((&[], 0));
    check_inputs(projection, params, features, num_channels)?;
    if !background.is_empty() && background.len() != num_channels {
        let (what, expected, got) = ("background", num_channels, background.len());
        return Err(SplatError::LengthMismatch {
            what,
            expected,
            got,
        });
    }
    let bins = bin_tiles(projection, camera, params.tile_size);
    let size = (camera.width() as usize, camera.height() as usize);
    let gaussians = tile_gaussians(projection, params, size, want_significance);
    let kernel = Kernel {
        bins: &bins,
        gaussians: &gaussians,
        features,
        num_channels,
        background,
        width: camera.width() as usize,
        height: camera.height() as usize,
        tile_size: params.tile_size as usize,
        params,
        traversal,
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

/// Composites like [`rasterize`] (background 0, pixel-major walk, the same bits per pixel)
/// but never holds the H × W × C channels: each band of tile rows is composited into a buffer
/// the thread reuses and handed to `reduce(first row, rows, channels)` (rows × W × C), whose
/// results come back in band order. For many channels reduced to a few numbers per pixel
/// (the evaluation's dot products and norms) this renders all channels in one walk without
/// allocating (and page-faulting) gigabytes per view.
pub fn rasterize_bands<R: Send>(
    projection: &Projection,
    camera: &Camera,
    params: &RasterParams,
    features: &[f32],
    num_channels: usize,
    reduce: impl Fn(usize, usize, &[f32]) -> R + Sync,
) -> Result<Vec<R>, SplatError> {
    check_inputs(projection, params, features, num_channels)?;
    let bins = bin_tiles(projection, camera, params.tile_size);
    let size = (camera.width() as usize, camera.height() as usize);
    let gaussians = tile_gaussians(projection, params, size, false);
    let kernel = Kernel {
        bins: &bins,
        gaussians: &gaussians,
        features,
        num_channels,
        background: &[],
        width: camera.width() as usize,
        height: camera.height() as usize,
        tile_size: params.tile_size as usize,
        params,
        traversal: Traversal::PixelMajor,
    };
    let (tile_size, width, height) = (kernel.tile_size, kernel.width, kernel.height);
    Ok((0..bins.tiles_y)
        .into_par_iter()
        .map_init(
            || (Vec::new(), Vec::new()),
            |(alpha, channels): &mut (Vec<f32>, Vec<f32>), ty| {
                let first_row = ty * tile_size;
                let rows = tile_size.min(height - first_row);
                alpha.clear();
                alpha.resize(rows * width, 0.0);
                channels.clear();
                channels.resize(rows * width * num_channels, 0.0);
                kernel.band(ty, alpha, channels);
                reduce(first_row, rows, channels)
            },
        )
        .collect())
}

fn check_inputs(
    projection: &Projection,
    params: &RasterParams,
    features: &[f32],
    num_channels: usize,
) -> Result<(), SplatError> {
    let n = projection.len();
    check_lengths(projection)?;
    if params.tile_size == 0 {
        return Err(SplatError::InvalidParams(
            "tile_size must be > 0, got 0".to_string(),
        ));
    }
    if features.len() != n * num_channels {
        let (what, expected, got) = ("features (N × C)", n * num_channels, features.len());
        return Err(SplatError::LengthMismatch {
            what,
            expected,
            got,
        });
    }
    Ok(())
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
    /// Half-extent (x, y) in pixels of the region where σ ≤ sigma_skip, plus one pixel of
    /// margin: outside it the pixel loop would skip this Gaussian. Infinite when unknown.
    extent: [f32; 2],
    id: u32,
    /// Image pixel index of the significance pixel, `usize::MAX` if none is wanted.
    target: usize,
}

/// Everything the per-pixel loop reads, shared by all threads.
struct Kernel<'a> {
    bins: &'a TileBins,
    /// [`tile_gaussians`] of the view.
    gaussians: &'a [TileGaussian],
    features: &'a [f32],
    num_channels: usize,
    background: &'a [f32],
    width: usize,
    height: usize,
    tile_size: usize,
    params: &'a RasterParams,
    traversal: Traversal,
}

impl Kernel<'_> {
    /// One row of tiles: `alpha_band` and `channel_band` hold its image rows. Returns the
    /// significance records (Gaussian, α T) of the band.
    fn band(&self, ty: usize, alpha_band: &mut [f32], channel_band: &mut [f32]) -> Vec<(u32, f32)> {
        let mut scratch = Vec::new();
        let mut records = Vec::new();
        let mut state = TileState::default();
        for tx in 0..self.bins.tiles_x {
            self.gather(ty * self.bins.tiles_x + tx, &mut scratch);
            let bands = (&mut *alpha_band, &mut *channel_band);
            match self.traversal {
                Traversal::PixelMajor => self.tile(tx, ty, &scratch, bands, &mut records),
                #[cfg(test)]
                Traversal::PixelMajorAvx2 => self.tile(tx, ty, &scratch, bands, &mut records),
                Traversal::GaussianMajor => {
                    self.tile_by_gaussian(tx, ty, &scratch, bands, &mut records, &mut state)
                }
                #[cfg(test)]
                Traversal::GaussianMajorAvx2 => {
                    self.tile_by_gaussian(tx, ty, &scratch, bands, &mut records, &mut state)
                }
                #[cfg(test)]
                Traversal::GaussianMajorScalar => {
                    self.tile_by_gaussian_scalar(tx, ty, &scratch, bands, &mut records, &mut state)
                }
            }
        }
        records
    }

    /// Copies the tile's list out of [`Kernel::gaussians`], front to back.
    fn gather(&self, tile: usize, scratch: &mut Vec<TileGaussian>) {
        let ids = &self.bins.ids[self.bins.offsets[tile]..self.bins.offsets[tile + 1]];
        scratch.clear();
        scratch.extend(ids.iter().map(|&id| self.gaussians[id as usize]));
    }

    /// Tile (tx, ty) as [x0, y0, x1, y1]: pixels [x0, x1) × [y0, y1), clipped to the image.
    fn tile_bounds(&self, tx: usize, ty: usize) -> [usize; 4] {
        let ts = self.tile_size;
        let (x0, y0) = (tx * ts, ty * ts);
        [
            x0,
            y0,
            (x0 + ts).min(self.width),
            (y0 + ts).min(self.height),
        ]
    }

    /// Whether a walk may take its AVX-512 variant where the CPU has it: always, but under the
    /// tests' AVX2-only traversals.
    fn avx512_allowed(&self) -> bool {
        #[cfg(test)]
        return !matches!(
            self.traversal,
            Traversal::GaussianMajorAvx2 | Traversal::PixelMajorAvx2
        );
        #[cfg(not(test))]
        true
    }

    /// Step 7 for every pixel of one tile. With many channels on a CPU with AVX2, the same
    /// code compiled for AVX2: the channel loop (`o += f · visibility`) then runs 8 lanes wide
    /// instead of SSE2's 4, and 16 wide with AVX-512 (not under the tests' `PixelMajorAvx2`),
    /// with the same multiplies and adds (no FMA), so the same bits.
    #[allow(unsafe_code)]
    fn tile(
        &self,
        tx: usize,
        ty: usize,
        scratch: &[TileGaussian],
        bands: (&mut [f32], &mut [f32]),
        records: &mut Vec<(u32, f32)>,
    ) {
        #[cfg(target_arch = "x86_64")]
        if self.num_channels >= 8 && std::arch::is_x86_feature_detected!("avx2") {
            if self.avx512_allowed()
                && self.num_channels >= 16
                && std::arch::is_x86_feature_detected!("avx512f")
            {
                // SAFETY: the CPU has AVX-512F, checked just above.
                return unsafe { self.tile_avx512(tx, ty, scratch, bands, records) };
            }
            // SAFETY: the CPU has AVX2, checked just above.
            return unsafe { self.tile_avx2(tx, ty, scratch, bands, records) };
        }
        self.tile_portable(tx, ty, scratch, bands, records)
    }

    /// [`Kernel::tile`] compiled with AVX-512F; the caller checks that the CPU has it.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,avx512f")]
    fn tile_avx512(
        &self,
        tx: usize,
        ty: usize,
        scratch: &[TileGaussian],
        bands: (&mut [f32], &mut [f32]),
        records: &mut Vec<(u32, f32)>,
    ) {
        self.tile_portable(tx, ty, scratch, bands, records)
    }

    /// [`Kernel::tile`] compiled with AVX2; the caller checks that the CPU has it.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn tile_avx2(
        &self,
        tx: usize,
        ty: usize,
        scratch: &[TileGaussian],
        bands: (&mut [f32], &mut [f32]),
        records: &mut Vec<(u32, f32)>,
    ) {
        self.tile_portable(tx, ty, scratch, bands, records)
    }

    /// The body of [`Kernel::tile`], inlined into each of its instruction-set variants.
    #[inline(always)]
    fn tile_portable(
        &self,
        tx: usize,
        ty: usize,
        scratch: &[TileGaussian],
        (alpha_band, channel_band): (&mut [f32], &mut [f32]),
        records: &mut Vec<(u32, f32)>,
    ) {
        let c = self.num_channels;
        let [x0, y0, x1, y1] = self.tile_bounds(tx, ty);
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

/// Every Gaussian of the view as the tiles read it, computed once per view in parallel
/// (a Gaussian binned into many tiles is read by each): indexed like the projection; the
/// culled ones (radius 0, never binned) get a placeholder.
fn tile_gaussians(
    projection: &Projection,
    params: &RasterParams,
    (width, height): (usize, usize),
    want_significance: bool,
) -> Vec<TileGaussian> {
    let p = projection;
    let alpha_min = params.alpha_min;
    (0..p.len() as u32)
        .into_par_iter()
        .with_min_len(4096)
        .map(|id| {
            let g = id as usize;
            let [x, y] = p.means2d[g];
            if p.radii[g] == 0 {
                return TileGaussian {
                    mean: [x, y],
                    conic: p.conics[g],
                    opacity: 0.0,
                    sigma_skip: f32::NEG_INFINITY,
                    extent: [0.0; 2],
                    id,
                    target: usize::MAX,
                };
            }
            // docs/protocol.md §4: the pixel floor(μ2 − 0.5), if it lies in the image.
            let (col, row) = ((x - 0.5).floor(), (y - 0.5).floor());
            let inside = col >= 0.0 && row >= 0.0 && col < width as f32 && row < height as f32;
            let target = if want_significance && inside {
                row as usize * width + col as usize
            } else {
                usize::MAX
            };
            let opacity = p.opacities[g];
            let sigma_skip = (opacity / alpha_min).ln() + 1e-3;
            TileGaussian {
                mean: [x, y],
                conic: p.conics[g],
                opacity,
                sigma_skip,
                extent: extent(p.conics[g], sigma_skip),
                id,
                target,
            }
        })
        .collect()
}

/// Half-extents of {Δ : 0.5 Δᵀ Σ2⁻¹ Δ ≤ s}: max |Δx| = sqrt(2 s Σxx), Σxx = C / (AC − B²),
/// plus one pixel so that f32 rounding cannot drop a pixel the exact loop would composite.
fn extent(conic: [f32; 3], sigma_skip: f32) -> [f32; 2] {
    let [a, b, c] = conic;
    let det = a * c - b * b;
    let (sxx, syy) = (c / det, a / det);
    let ok = det > 0.0 && sxx.is_finite() && syy.is_finite() && sigma_skip.is_finite();
    if !ok {
        return [f32::INFINITY; 2];
    }
    let s = sigma_skip.max(0.0);
    [(2.0 * s * sxx).sqrt() + 1.0, (2.0 * s * syy).sqrt() + 1.0]
}

impl TileGaussian {
    /// The Gaussian's box clipped to the tile [x0, x1) × [y0, y1), as [j0, j1, i0, i1]
    /// (columns, then rows); `None` when o · e^−σ < alpha_min for every σ ≥ 0.
    fn box_in(&self, [x0, y0, x1, y1]: [usize; 4]) -> Option<[usize; 4]> {
        if self.sigma_skip < 0.0 {
            return None;
        }
        let (j0, j1) = pixel_span(self.mean[0], self.extent[0], x0, x1);
        let (i0, i1) = pixel_span(self.mean[1], self.extent[1], y0, y1);
        Some([j0, j1, i0, i1])
    }
}

/// The pixels j with |μ − (j + 0.5)| ≤ e, clipped to [lo, hi): a Gaussian's box along one axis.
fn pixel_span(mean: f32, e: f32, lo: usize, hi: usize) -> (usize, usize) {
    let first = (mean - e - 0.5).ceil().max(lo as f32).min(hi as f32) as usize;
    let last = (mean + e - 0.5)
        .floor()
        .max(lo as f32 - 1.0)
        .min(hi as f32 - 1.0)
        + 1.0;
    (first, (last as usize).max(first))
}

/// Per-tile scratch of the Gaussian-major traversal, reused across a band's tiles.
#[derive(Debug, Default)]
struct TileState {
    transmittance: Vec<f32>,
    done: Vec<bool>,
    /// The AVX2 walk's: all-ones while a pixel composites, 0 once it has terminated.
    live: Vec<u32>,
    /// The AVX2 walk's channel-major sums Σ f α T: channel `ch` of pixel k at `ch * stride + k`
    /// (stride: the tile's pixels plus 8 of padding).
    sums: Vec<f32>,
}

impl Kernel<'_> {
    /// Step 7 for one tile, Gaussian by Gaussian: each pixel still sees the Gaussians in list
    /// order and stops at the same one, so the bits equal [`Traversal::PixelMajor`]'s. With
    /// AVX2, eight pixels of a row at a time ([`Kernel::tile_by_gaussian_lanes`]); with
    /// AVX-512 too, the same walk compiled for it (not under the tests' `GaussianMajorAvx2`).
    #[allow(unsafe_code)]
    fn tile_by_gaussian(
        &self,
        tx: usize,
        ty: usize,
        scratch: &[TileGaussian],
        bands: (&mut [f32], &mut [f32]),
        records: &mut Vec<(u32, f32)>,
        state: &mut TileState,
    ) {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            if has!("avx2") && has!("fma") && has!("popcnt") {
                if self.avx512_allowed() && has!("avx512f") && has!("avx512vl") {
                    // SAFETY: the CPU has AVX2, FMA, POPCNT, AVX-512F and AVX-512VL, checked
                    // just above.
                    return unsafe {
                        self.tile_by_gaussian_avx512(tx, ty, scratch, bands, records, state)
                    };
                }
                // SAFETY: the CPU has AVX2, FMA and POPCNT, checked just above.
                return unsafe {
                    self.tile_by_gaussian_avx2(tx, ty, scratch, bands, records, state)
                };
            }
        }
        self.tile_by_gaussian_scalar(tx, ty, scratch, bands, records, state)
    }

    /// [`Kernel::tile_by_gaussian_lanes`] for a CPU with AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,popcnt")]
    #[allow(unsafe_code)]
    fn tile_by_gaussian_avx2(
        &self,
        tx: usize,
        ty: usize,
        scratch: &[TileGaussian],
        bands: (&mut [f32], &mut [f32]),
        records: &mut Vec<(u32, f32)>,
        state: &mut TileState,
    ) {
        // SAFETY: without AVX512 the walk needs no more than this function's features.
        unsafe { self.tile_by_gaussian_lanes::<false>(tx, ty, scratch, bands, records, state) }
    }

    /// [`Kernel::tile_by_gaussian_lanes`] for a CPU with AVX-512 as well: e^−σ by
    /// [`exp8_avx512`], and the compiler free to keep more of the loop's values in the 32
    /// vector registers AVX-512VL gives the AVX2 instructions (garden view 0, one thread:
    /// 65 → 56 ms, 2026-12-24).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,popcnt,avx512f,avx512vl")]
    #[allow(unsafe_code)]
    fn tile_by_gaussian_avx512(
        &self,
        tx: usize,
        ty: usize,
        scratch: &[TileGaussian],
        bands: (&mut [f32], &mut [f32]),
        records: &mut Vec<(u32, f32)>,
        state: &mut TileState,
    ) {
        // SAFETY: this function runs only where the CPU has AVX-512F.
        unsafe { self.tile_by_gaussian_lanes::<true>(tx, ty, scratch, bands, records, state) }
    }

    /// [`Kernel::tile_by_gaussian`] eight pixels of a row at a time: the same operations per
    /// pixel as the scalar walk, lane by lane (no FMA in the f32 arithmetic; e^−σ from
    /// [`exp8`] or, with `AVX512`, [`exp8_avx512`], which equal libm's `expf` on the range they
    /// are given), so the same bits. A lane outside the Gaussian's box, terminated, or skipped
    /// by the α tests keeps its transmittance and adds +0.0 to its sums, which leaves them as
    /// they are (a sum of products started at +0.0 is never −0.0). The buffers have 8 pixels
    /// of padding past the tile, for the last lanes of the last row. Inlined into its two
    /// callers, each compiled for its instruction set.
    ///
    /// # Safety
    /// With `AVX512`, the CPU must have AVX-512F.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,popcnt")]
    #[inline]
    #[allow(unsafe_code)]
    unsafe fn tile_by_gaussian_lanes<const AVX512: bool>(
        &self,
        tx: usize,
        ty: usize,
        scratch: &[TileGaussian],
        (alpha_band, channel_band): (&mut [f32], &mut [f32]),
        records: &mut Vec<(u32, f32)>,
        state: &mut TileState,
    ) {
        use std::arch::x86_64::*;
        const LANES: usize = 8;
        let (c, w) = (self.num_channels, self.width);
        let [x0, y0, x1, y1] = self.tile_bounds(tx, ty);
        let tile_width = x1 - x0;
        let num_pixels = tile_width * (y1 - y0);
        let stride = num_pixels + LANES;
        state.transmittance.clear();
        state.transmittance.resize(stride, 1.0);
        state.live.clear();
        state.live.resize(stride, u32::MAX);
        state.sums.clear();
        state.sums.resize(stride * c, 0.0);
        let mut remaining = num_pixels;
        let RasterParams {
            alpha_min,
            alpha_max,
            transmittance_min,
            ..
        } = *self.params;
        let lane_index = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
        let (zero, half, one) = (
            _mm256_setzero_ps(),
            _mm256_set1_ps(0.5),
            _mm256_set1_ps(1.0),
        );
        let (alpha_min_v, alpha_max_v) = (_mm256_set1_ps(alpha_min), _mm256_set1_ps(alpha_max));
        let transmittance_min_v = _mm256_set1_ps(transmittance_min);
        let negative_zero = _mm256_set1_ps(-0.0);
        for g in scratch {
            if remaining == 0 {
                break;
            }
            let Some([j0, j1, i0, i1]) = g.box_in([x0, y0, x1, y1]) else {
                continue;
            };
            let feature = &self.features[g.id as usize * c..(g.id as usize + 1) * c];
            let target = (g.target != usize::MAX).then(|| (g.target / w, g.target % w));
            let [a, b, cc] = g.conic;
            let (a_v, b_v) = (_mm256_set1_ps(a), _mm256_set1_ps(b));
            let (mean_x, opacity) = (_mm256_set1_ps(g.mean[0]), _mm256_set1_ps(g.opacity));
            let sigma_skip = _mm256_set1_ps(g.sigma_skip);
            // false for a NaN bound, whose lanes then take libm's path
            let vector_exp = -g.sigma_skip > EXP8_MIN;
            for i in i0..i1 {
                let py = i as f32 + 0.5;
                let dy = g.mean[1] - py;
                let (dy_v, c_dy_dy) = (_mm256_set1_ps(dy), _mm256_set1_ps(cc * dy * dy));
                let row = (i - y0) * tile_width;
                for first in (j0..j1).step_by(LANES) {
                    let k0 = row + (first - x0);
                    let t_slot = &mut state.transmittance[k0..k0 + LANES];
                    let live_slot = &mut state.live[k0..k0 + LANES];
                    // SAFETY: both slices hold 8 values (checked by the slicing above).
                    let (t, live) = unsafe {
                        (
                            _mm256_loadu_ps(t_slot.as_ptr()),
                            _mm256_loadu_si256(live_slot.as_ptr().cast()),
                        )
                    };
                    let live = _mm256_castsi256_ps(live);
                    if _mm256_movemask_ps(live) == 0 {
                        continue; // every pixel of these lanes has terminated
                    }
                    let valid = _mm256_cmp_ps::<_CMP_LT_OQ>(
                        lane_index,
                        _mm256_set1_ps((j1 - first) as f32),
                    );
                    let px = _mm256_add_ps(_mm256_set1_ps(first as f32 + 0.5), lane_index);
                    let dx = _mm256_sub_ps(mean_x, px);
                    // 0.5 · (a·dx·dx + c·dy·dy) + b·dx·dy, as the scalar walk groups it
                    let sigma = _mm256_add_ps(
                        _mm256_mul_ps(
                            half,
                            _mm256_add_ps(_mm256_mul_ps(_mm256_mul_ps(a_v, dx), dx), c_dy_dy),
                        ),
                        _mm256_mul_ps(_mm256_mul_ps(b_v, dx), dy_v),
                    );
                    // The scalar walk's `sigma < 0 || sigma > sigma_skip` skip, negated (so
                    // NaN passes, as there).
                    let inside = _mm256_and_ps(
                        _mm256_and_ps(valid, live),
                        _mm256_and_ps(
                            _mm256_cmp_ps::<_CMP_NLT_UQ>(sigma, zero),
                            _mm256_cmp_ps::<_CMP_NGT_UQ>(sigma, sigma_skip),
                        ),
                    );
                    let inside_lanes = _mm256_movemask_ps(inside);
                    if inside_lanes == 0 {
                        continue;
                    }
                    // e^−σ with the bits of the scalar walk's libm `expf`: all lanes at once
                    // where the inside lanes' −σ lies in exp8's range (σ ≤ sigma_skip), else
                    // by libm, lane by lane, for the lanes that need it.
                    let e = if vector_exp {
                        let x = _mm256_xor_ps(sigma, negative_zero);
                        if AVX512 {
                            // SAFETY: with AVX512 the CPU has AVX-512F (the contract).
                            unsafe { exp8_avx512(x) }
                        } else {
                            exp8(x)
                        }
                    } else {
                        let mut sigmas = [0.0f32; LANES];
                        // SAFETY: `sigmas` holds 8 values.
                        unsafe { _mm256_storeu_ps(sigmas.as_mut_ptr(), sigma) };
                        let mut exps = [0.0f32; LANES];
                        let mut bits = inside_lanes as u32;
                        while bits != 0 {
                            let l = bits.trailing_zeros() as usize;
                            bits &= bits - 1;
                            exps[l] = (-sigmas[l]).exp();
                        }
                        // SAFETY: as above.
                        unsafe { _mm256_loadu_ps(exps.as_ptr()) }
                    };
                    // min(o·e, alpha_max) is alpha_max when o·e is NaN, as f32::min gives.
                    let alpha = _mm256_min_ps(_mm256_mul_ps(opacity, e), alpha_max_v);
                    let composites =
                        _mm256_and_ps(inside, _mm256_cmp_ps::<_CMP_NLT_UQ>(alpha, alpha_min_v));
                    let next = _mm256_mul_ps(t, _mm256_sub_ps(one, alpha));
                    let done = _mm256_and_ps(
                        composites,
                        _mm256_cmp_ps::<_CMP_LE_OQ>(next, transmittance_min_v),
                    );
                    // exclusive: the Gaussian that ends a pixel is not added
                    let add = _mm256_andnot_ps(done, composites);
                    let visibility = _mm256_mul_ps(alpha, t);
                    let t = _mm256_blendv_ps(t, next, add);
                    let live = _mm256_andnot_ps(done, live);
                    // SAFETY: as for the loads.
                    unsafe {
                        _mm256_storeu_ps(t_slot.as_mut_ptr(), t);
                        _mm256_storeu_si256(
                            live_slot.as_mut_ptr().cast(),
                            _mm256_castps_si256(live),
                        );
                    }
                    remaining -= _mm256_movemask_ps(done).count_ones() as usize;
                    for (ch, &f) in feature.iter().enumerate() {
                        let slot = &mut state.sums[ch * stride + k0..ch * stride + k0 + LANES];
                        let term = _mm256_and_ps(add, _mm256_mul_ps(_mm256_set1_ps(f), visibility));
                        // SAFETY: `slot` holds 8 values.
                        unsafe {
                            let sum = _mm256_add_ps(_mm256_loadu_ps(slot.as_ptr()), term);
                            _mm256_storeu_ps(slot.as_mut_ptr(), sum);
                        }
                    }
                    if let Some((target_row, target_col)) = target
                        && target_row == i
                        && (first..j1.min(first + LANES)).contains(&target_col)
                        && _mm256_movemask_ps(add) & (1 << (target_col - first)) != 0
                    {
                        let mut lanes = [0.0f32; LANES];
                        // SAFETY: `lanes` holds 8 values.
                        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), visibility) };
                        records.push((g.id, lanes[target_col - first]));
                    }
                }
            }
        }
        for i in y0..y1 {
            for j in x0..x1 {
                let k = (i - y0) * tile_width + (j - x0);
                let transmittance = state.transmittance[k];
                let local = (i - y0) * w + j;
                alpha_band[local] = 1.0 - transmittance;
                let out = &mut channel_band[local * c..(local + 1) * c];
                for (ch, o) in out.iter_mut().enumerate() {
                    *o += state.sums[ch * stride + k];
                }
                for (o, b) in out.iter_mut().zip(self.background) {
                    *o += transmittance * b;
                }
            }
        }
    }

    /// [`Kernel::tile_by_gaussian`] pixel by pixel, on CPUs without AVX2.
    fn tile_by_gaussian_scalar(
        &self,
        tx: usize,
        ty: usize,
        scratch: &[TileGaussian],
        (alpha_band, channel_band): (&mut [f32], &mut [f32]),
        records: &mut Vec<(u32, f32)>,
        state: &mut TileState,
    ) {
        let (c, w) = (self.num_channels, self.width);
        let [x0, y0, x1, y1] = self.tile_bounds(tx, ty);
        let tile_width = x1 - x0;
        let num_pixels = tile_width * (y1 - y0);
        state.transmittance.clear();
        state.transmittance.resize(num_pixels, 1.0);
        state.done.clear();
        state.done.resize(num_pixels, false);
        let mut remaining = num_pixels;
        let RasterParams {
            alpha_min,
            alpha_max,
            transmittance_min,
            ..
        } = *self.params;
        for g in scratch {
            if remaining == 0 {
                break;
            }
            let Some([j0, j1, i0, i1]) = g.box_in([x0, y0, x1, y1]) else {
                continue;
            };
            for i in i0..i1 {
                let py = i as f32 + 0.5;
                for j in j0..j1 {
                    let k = (i - y0) * tile_width + (j - x0);
                    if state.done[k] {
                        continue;
                    }
                    let px = j as f32 + 0.5;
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
                    let transmittance = state.transmittance[k];
                    let next = transmittance * (1.0 - alpha);
                    if next <= transmittance_min {
                        state.done[k] = true; // exclusive: this Gaussian is not added
                        remaining -= 1;
                        continue;
                    }
                    let visibility = alpha * transmittance;
                    let local = (i - y0) * w + j;
                    if c > 0 {
                        let start = g.id as usize * c;
                        let feature = &self.features[start..start + c];
                        let out = &mut channel_band[local * c..(local + 1) * c];
                        for (o, f) in out.iter_mut().zip(feature) {
                            *o += f * visibility;
                        }
                    }
                    if g.target == i * w + j {
                        records.push((g.id, visibility));
                    }
                    state.transmittance[k] = next;
                }
            }
        }
        for i in y0..y1 {
            for j in x0..x1 {
                let transmittance = state.transmittance[(i - y0) * tile_width + (j - x0)];
                let local = (i - y0) * w + j;
                alpha_band[local] = 1.0 - transmittance;
                let out = &mut channel_band[local * c..(local + 1) * c];
                for (o, b) in out.iter_mut().zip(self.background) {
                    *o += transmittance * b;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests;
