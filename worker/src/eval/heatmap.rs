//! Relevancy heatmaps for the dashboard: a map min–max normalized, colour-mapped with turbo,
//! with the GT mask's outline drawn in white.

/// Turbo (Google, 2019) by its published 5th-degree polynomial fit, t ∈ [0, 1] → 8-bit RGB.
pub fn turbo(t: f32) -> [u8; 3] {
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    let poly = |c: [f32; 6]| c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))));
    let r = poly([
        0.135_721_38,
        4.615_392_6,
        -42.660_323,
        132.131_08,
        -152.942_39,
        59.286_38,
    ]);
    let g = poly([
        0.091_402_61,
        2.194_188_4,
        4.842_966_6,
        -14.185_033,
        4.277_298_6,
        2.829_566,
    ]);
    let b = poly([
        0.106_673_3,
        12.641_946,
        -60.582_05,
        110.362_77,
        -89.903_11,
        27.348_25,
    ]);
    [r, g, b].map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
}

/// Quantizes a map to 0..=255 by its own min and max (a constant map gives 0).
pub fn quantize(map: &[f32]) -> Vec<u8> {
    let min = map.iter().copied().fold(f32::INFINITY, f32::min);
    let max = map.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let range = max - min;
    map.iter()
        .map(|&v| {
            if range > 0.0 {
                ((v - min) / range * 255.0).round().clamp(0.0, 255.0) as u8
            } else {
                0
            }
        })
        .collect()
}

/// The RGB image (H × W × 3) of a quantized map with the outline of `gt_mask` in white: a GT
/// pixel is on the outline when a 4-neighbour is outside the mask or outside the image.
pub fn heatmap_rgb(quantized: &[u8], gt_mask: &[u8], width: usize, height: usize) -> Vec<u8> {
    assert_eq!(quantized.len(), width * height, "map is height × width");
    assert_eq!(gt_mask.len(), width * height, "mask is height × width");
    let lut: Vec<[u8; 3]> = (0..=255u32).map(|v| turbo(v as f32 / 255.0)).collect();
    let mut rgb = Vec::with_capacity(width * height * 3);
    let set = |i: isize, j: isize| {
        i >= 0
            && j >= 0
            && (i as usize) < height
            && (j as usize) < width
            && gt_mask[i as usize * width + j as usize] != 0
    };
    for i in 0..height {
        for j in 0..width {
            let (ii, jj) = (i as isize, j as isize);
            let outline = set(ii, jj)
                && !(set(ii - 1, jj) && set(ii + 1, jj) && set(ii, jj - 1) && set(ii, jj + 1));
            let colour = if outline {
                [255, 255, 255]
            } else {
                lut[quantized[i * width + j] as usize]
            };
            rgb.extend_from_slice(&colour);
        }
    }
    rgb
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turbo_runs_from_dark_through_blue_and_green_to_red() {
        assert!(turbo(0.0).iter().all(|&c| c < 60), "{:?}", turbo(0.0));
        let [r, g, b] = turbo(0.2);
        assert!(b > 200 && b > r && b > g, "{r} {g} {b}");
        let [_, g, _] = turbo(0.5);
        assert!(g > 240, "green in the middle: {g}");
        let [r, g, b] = turbo(1.0);
        assert!(r > 120 && r > 5 * g.max(b), "{r} {g} {b}");
    }

    #[test]
    fn quantize_and_outline() {
        assert_eq!(quantize(&[0.5, 1.0, 0.75]), [0, 255, 128]);
        assert_eq!(quantize(&[0.3; 3]), [0; 3]);
        // A 3×3 mask fully set: the centre has all 4 neighbours set, the rest is outline.
        let rgb = heatmap_rgb(&[0; 9], &[1; 9], 3, 3);
        let white = |p: usize| rgb[p * 3..p * 3 + 3] == [255, 255, 255];
        assert!((0..9).filter(|&p| p != 4).all(white));
        assert!(!white(4));
    }
}
