//! Tile binning (docs/protocol.md §3 step 6): one stable depth sort per view, then compressed
//! per-tile lists that are front to back by construction.

use rayon::prelude::*;

use super::{Camera, Projection};

/// The Gaussians overlapping each tile (step 6), front to back, in compressed rows.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct TileBins {
    pub tiles_x: usize,
    pub tiles_y: usize,
    /// Tile t's Gaussians are `ids[offsets[t]..offsets[t + 1]]`, tiles in row-major order.
    pub offsets: Vec<usize>,
    pub ids: Vec<u32>,
}

/// Bins the visible Gaussians into tiles (step 6): one stable depth sort per view, then each
/// Gaussian goes to tiles [floor((μ2 − r)/ts), ceil((μ2 + r)/ts)) clamped to the grid.
pub(crate) fn bin_tiles(projection: &Projection, camera: &Camera, tile_size: u32) -> TileBins {
    let ts = tile_size as usize;
    let tiles_x = (camera.width() as usize).div_ceil(ts);
    let tiles_y = (camera.height() as usize).div_ceil(ts);
    let depths = &projection.depths;
    // Keys (depth in f32::total_cmp order, index): sorted, the depths in order and equal
    // depths in input order, as a stable sort by depth gives and gsplat's radix sort of
    // intersections does. Sorting the keys themselves spares the comparator's reads of
    // `depths` at random (garden view 0, 71k visible: 4.6 ms → 1 thread).
    let mut keys: Vec<u64> = (0..projection.len() as u32)
        .filter(|&g| projection.radii[g as usize] > 0)
        .map(|g| (u64::from(depth_order(depths[g as usize])) << 32) | u64::from(g))
        .collect();
    keys.par_sort_unstable();
    let order: Vec<u32> = keys.iter().map(|&key| key as u32).collect();

    let tile = tile_size as f32;
    let rects: Vec<[usize; 4]> = order
        .par_iter()
        .with_min_len(4096)
        .map(|&g| {
            let [x, y] = projection.means2d[g as usize];
            let r = projection.radii[g as usize] as f32;
            let low = |v: f32, n: usize| floor_clamped((v - r) / tile, n);
            let high = |v: f32, n: usize| ceil_clamped((v + r) / tile, n);
            [
                low(x, tiles_x),
                high(x, tiles_x),
                low(y, tiles_y),
                high(y, tiles_y),
            ]
        })
        .collect();
    let mut offsets = vec![0usize; tiles_x * tiles_y + 1];
    for &[x0, x1, y0, y1] in &rects {
        for ty in y0..y1 {
            for count in &mut offsets[ty * tiles_x + x0 + 1..ty * tiles_x + x1 + 1] {
                *count += 1;
            }
        }
    }
    for t in 1..offsets.len() {
        offsets[t] += offsets[t - 1];
    }
    let mut cursor = offsets.clone();
    let mut ids = vec![0u32; offsets[offsets.len() - 1]];
    for (&g, &[x0, x1, y0, y1]) in order.iter().zip(&rects) {
        for ty in y0..y1 {
            for t in ty * tiles_x + x0..ty * tiles_x + x1 {
                ids[cursor[t]] = g;
                cursor[t] += 1;
            }
        }
    }
    TileBins {
        tiles_x,
        tiles_y,
        offsets,
        ids,
    }
}

/// `t.floor().clamp(0.0, n as f32) as usize` without libm's `floorf` (the baseline x86-64
/// has no rounding instruction): 0 for NaN and t < 0, n for t ≥ n, else the truncation.
#[inline]
fn floor_clamped(t: f32, n: usize) -> usize {
    if t.is_nan() || t < 0.0 {
        0
    } else if t >= n as f32 {
        n
    } else {
        t as usize
    }
}

/// `t.ceil().clamp(0.0, n as f32) as usize`, as [`floor_clamped`]: 0 for NaN and t ≤ 0, n
/// for t ≥ n, else the truncation plus one where t has a fraction.
#[inline]
fn ceil_clamped(t: f32, n: usize) -> usize {
    if t.is_nan() || t <= 0.0 {
        0
    } else if t >= n as f32 {
        n
    } else {
        let whole = t as usize;
        whole + usize::from(t > whole as f32)
    }
}

/// A u32 whose order is `f32::total_cmp`'s: negative values (sign bit set) reversed below
/// the non-negative ones (−NaN < −∞ < … < −0 < +0 < … < +∞ < +NaN).
fn depth_order(depth: f32) -> u32 {
    let bits = depth.to_bits();
    if bits >> 31 == 1 {
        !bits
    } else {
        bits | 0x8000_0000
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gaussians::Gaussians;
    use crate::splat::project;
    use nrgs_schemas::stage::RasterParams;

    const IDENTITY: [[f32; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

    fn camera(c: f32) -> Camera {
        Camera::new(64, 64, [128.0, 128.0, c, c], IDENTITY, [0.0; 3]).unwrap()
    }

    fn on_axis(spec: &[(f32, f32)]) -> Gaussians {
        Gaussians {
            positions: spec.iter().map(|&(z, _)| [0.0, 0.0, z]).collect(),
            scales: spec.iter().map(|&(z, _)| [z / 64.0; 3]).collect(),
            rotations: vec![[1.0, 0.0, 0.0, 0.0]; spec.len()],
            opacities: spec.iter().map(|&(_, o)| o).collect(),
            rgb: vec![[0.0; 3]; spec.len()],
        }
    }

    /// NaN of both signs, the infinities and both zeros: the edges of every f32 rule.
    const SPECIAL: [f32; 6] = [
        f32::NAN,
        -f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        0.0,
        -0.0,
    ];

    #[test]
    fn clamped_floor_and_ceil_equal_libms() {
        let mut values = SPECIAL.to_vec();
        values.extend([
            -0.5,
            -1.0,
            0.5,
            1.0,
            40.0,
            40.5,
            41.0,
            39.999998,
            1e30,
            -1e30,
            f32::MIN_POSITIVE,
        ]);
        let mut bits = 0u32;
        while let Some(next) = bits.checked_add(0x0001_0001) {
            values.push(f32::from_bits(bits));
            bits = next;
        }
        for t in values {
            for n in [0usize, 1, 7, 41] {
                let floor = t.floor().clamp(0.0, n as f32) as usize;
                let ceil = t.ceil().clamp(0.0, n as f32) as usize;
                assert_eq!(floor_clamped(t, n), floor, "floor of {t:e}, n = {n}");
                assert_eq!(ceil_clamped(t, n), ceil, "ceil of {t:e}, n = {n}");
            }
        }
    }

    #[test]
    fn depth_order_is_total_cmp() {
        let mut depths = SPECIAL.to_vec();
        depths.extend([1.0, -1.0, 1e-40, -1e-40, 3.5, 3.5000002]);
        for &a in &depths {
            for &b in &depths {
                assert_eq!(
                    depth_order(a).cmp(&depth_order(b)),
                    a.total_cmp(&b),
                    "{a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn tile_binning_follows_the_range_rule() {
        // μ2 = (16, 16), r = 7: tiles [floor(9/16), ceil(23/16)) = [0, 2) on both axes.
        let projection = project(
            &on_axis(&[(2.0, 0.9)]),
            &camera(16.0),
            &RasterParams::default(),
        )
        .unwrap();
        assert_eq!(projection.radii[0], 7);
        let bins = bin_tiles(&projection, &camera(16.0), 16);
        assert_eq!((bins.tiles_x, bins.tiles_y), (4, 4));
        let covered: Vec<usize> = (0..16)
            .filter(|&t| bins.offsets[t + 1] > bins.offsets[t])
            .collect();
        assert_eq!(covered, [0, 1, 4, 5]);
    }

    #[test]
    fn tile_lists_are_front_to_back_and_ties_keep_input_order() {
        let g = on_axis(&[(3.0, 0.5), (2.0, 0.5), (3.0, 0.5), (2.5, 0.5)]);
        let projection = project(&g, &camera(32.0), &RasterParams::default()).unwrap();
        let bins = bin_tiles(&projection, &camera(32.0), 16);
        let tile = 2 * bins.tiles_x + 2;
        assert_eq!(
            &bins.ids[bins.offsets[tile]..bins.offsets[tile + 1]],
            [1, 3, 0, 2]
        );
    }
}
