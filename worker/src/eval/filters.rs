//! The two image filters of the LangSplat protocol (docs/protocol.md §6): the 30×30 mean filter
//! (OpenCV `filter2D` with a k×k kernel of 1/k², anchor at its centre, borders reflect-101)
//! and the 7×7 majority filter with the reference's edge rule.
//!
//! Images are `height × width`, row-major.

use rayon::prelude::*;

/// OpenCV's `borderInterpolate` for `BORDER_REFLECT_101` (`gfedcb|abcdefgh|gfedcba`): the
/// source index of position `p` in a line of `len` samples, reflecting as often as needed
/// (a window wider than the line reflects more than once). `len == 1` always gives 0.
pub fn reflect_101(mut p: i64, len: usize) -> usize {
    let n = len as i64;
    if n <= 1 {
        return 0;
    }
    while p < 0 || p >= n {
        p = if p < 0 { -p } else { 2 * n - 2 - p };
    }
    p as usize
}

/// Mean filter with a `size × size` window: out(i, j) = (1/size²) Σ in(i + di, j + dj) for
/// di, dj ∈ [−a, size − 1 − a], a = size / 2 (for 30: offsets −15..+14, OpenCV's anchor
/// (15, 15)), indices outside the image reflected by [`reflect_101`].
///
/// Separable: column sums then row sums, both in f64 (so that equal windows give equal
/// results whatever their position), rounded to f32 at the end as OpenCV's f32 output is.
pub fn box_filter(image: &[f32], width: usize, height: usize, size: usize) -> Vec<f32> {
    assert_eq!(image.len(), width * height, "image is height × width");
    if image.is_empty() || size == 0 {
        return image.to_vec();
    }
    let anchor = (size / 2) as i64;
    let offsets = || (0..size as i64).map(move |k| k - anchor);
    // Vertical pass: per pixel the sum over rows i + di (reflected).
    let mut vertical = vec![0.0f64; width * height];
    vertical
        .par_chunks_mut(width)
        .enumerate()
        .for_each(|(i, out)| {
            for di in offsets() {
                let source = reflect_101(i as i64 + di, height);
                let row = &image[source * width..(source + 1) * width];
                for (o, &v) in out.iter_mut().zip(row) {
                    *o += f64::from(v);
                }
            }
        });
    // Horizontal pass with the reflected column indices precomputed. Each pixel's window sum
    // runs k = 0..size from −0.0, as `Iterator::sum` over the window does, but for a whole row
    // at once (the additions vectorize across pixels; each pixel's sequence is unchanged).
    let scale = 1.0 / (size * size) as f64;
    let mut out = vec![0.0f32; width * height];
    out.par_chunks_mut(width)
        .zip(vertical.par_chunks(width))
        .for_each_init(
            || (Vec::new(), Vec::new()),
            |(padded, sums): &mut (Vec<f64>, Vec<f64>), (out, row)| {
                padded.clear();
                // position j in the padded line is image column j − anchor (reflected)
                padded.extend(
                    (-anchor..width as i64 + size as i64 - 1 - anchor)
                        .map(|j| row[reflect_101(j, width)]),
                );
                sums.clear();
                sums.resize(width, -0.0);
                // sums[j] = Σ_{k < size} padded[j + k]: columns j − anchor + k.
                for k in 0..size {
                    for (sum, &v) in sums.iter_mut().zip(&padded[k..k + width]) {
                        *sum += v;
                    }
                }
                for (o, &sum) in out.iter_mut().zip(sums.iter()) {
                    *o = (sum * scale) as f32;
                }
            },
        );
    out
}

/// The reference's 7×7 majority filter (LangSplat `smooth`, `scale` = size / 2 = 3): pixel
/// (i, j) becomes 1 iff its window holds more ones than zeros (a tie is 0, as
/// `argmax(bincount)` picks the first). The window is rows `max(0, i − s) .. min(i + s + 1,
/// H − 1)` and columns likewise, upper bounds exclusive: the clamp at H − 1 (not H) means the
/// last row and column never enter any window. An empty window (H or W below 2) gives 0.
pub fn majority_filter(mask: &[u8], width: usize, height: usize, size: usize) -> Vec<u8> {
    assert_eq!(mask.len(), width * height, "mask is height × width");
    let s = size / 2;
    // Integral image of the ones: sums[(i) (W + 1) + j] = ones in rows < i, columns < j.
    let stride = width + 1;
    let mut sums = vec![0u32; (height + 1) * stride];
    for i in 0..height {
        let mut row_sum = 0u32;
        for j in 0..width {
            row_sum += u32::from(mask[i * width + j] != 0);
            sums[(i + 1) * stride + j + 1] = sums[i * stride + j + 1] + row_sum;
        }
    }
    let window =
        |p: usize, len: usize| (p.saturating_sub(s), (p + s + 1).min(len.saturating_sub(1)));
    let mut out = vec![0u8; width * height];
    out.par_chunks_mut(width.max(1))
        .enumerate()
        .for_each(|(i, row)| {
            let (r0, r1) = window(i, height);
            for (j, o) in row.iter_mut().enumerate() {
                let (c0, c1) = window(j, width);
                if r1 <= r0 || c1 <= c0 {
                    *o = 0;
                    continue;
                }
                let ones = sums[r1 * stride + c1] + sums[r0 * stride + c0]
                    - sums[r0 * stride + c1]
                    - sums[r1 * stride + c0];
                let area = ((r1 - r0) * (c1 - c0)) as u32;
                *o = u8::from(2 * ones > area);
            }
        });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reflect_101_mirrors_without_repeating_the_edge() {
        // gfedcb|abcdefgh|gfedcba for len 8.
        let got: Vec<usize> = (-3..11).map(|p| reflect_101(p, 8)).collect();
        assert_eq!(got, [3, 2, 1, 0, 1, 2, 3, 4, 5, 6, 7, 6, 5, 4]);
        // A window wider than the line reflects twice: len 3 is abc|b a b c b a...
        let got: Vec<usize> = (-5..8).map(|p| reflect_101(p, 3)).collect();
        assert_eq!(got, [1, 0, 1, 2, 1, 0, 1, 2, 1, 0, 1, 2, 1]);
        assert_eq!(reflect_101(-7, 1), 0);
    }

    #[test]
    fn box_filter_one_dimensional_borders_by_hand() {
        // One row 1 2 3 4 5, a window of 4 (offsets −2..+1), rows reflected (height 1 = same).
        // Column 0: in[−2] in[−1] in[0] in[1] = in[2] in[1] in[0] in[1] = 3 2 1 2 → 8/4 = 2
        // but a 4×4 kernel divides by 16 and sums 4 rows (all the same row): 4·8/16 = 2.
        let row = [1.0, 2.0, 3.0, 4.0, 5.0];
        let out = box_filter(&row, 5, 1, 4);
        // col 1: in[−1] in[0] in[1] in[2] = 2 1 2 3 = 8 → 2
        // col 2: 1 2 3 4 = 10 → 2.5; col 3: 2 3 4 5 = 14 → 3.5; col 4: 3 4 5 in[5]=4 → 4.
        assert_eq!(out, [2.0, 2.0, 2.5, 3.5, 4.0]);
    }

    #[test]
    fn box_filter_two_dimensional_matches_a_direct_sum() {
        // A 3×4 image with a 3×3 window (offsets −1..+1) at the corner (0, 0): rows −1 0 1 →
        // 1 0 1, columns −1 0 1 → 1 0 1: in[1][1] + in[1][0] + in[1][1] + ... by hand:
        let image: Vec<f32> = (0..12).map(|v| v as f32).collect(); // in[i][j] = 4 i + j
        let out = box_filter(&image, 4, 3, 3);
        // Σ over rows {1, 0, 1} and columns {1, 0, 1} of 4 i + j = 3·(4+0+4) + 3·(1+0+1) = 30.
        assert!((out[0] - 30.0 / 9.0).abs() < 1e-6);
        // Centre (1, 1): rows 0..3, columns 0..3: mean of 4 i + j = 4 + 1 = 5.
        assert!((out[5] - 5.0).abs() < 1e-6);
        // Even window 2 (offsets −1..0) at (2, 3): rows 1 2, columns 2 3 → (6+7+10+11)/4.
        let out = box_filter(&image, 4, 3, 2);
        assert!((out[11] - 8.5).abs() < 1e-6);
        // At (0, 0): rows −1 0 → 1 0, columns −1 0 → 1 0: (5 + 4 + 1 + 0) / 4.
        assert!((out[0] - 2.5).abs() < 1e-6);
    }

    /// The definition, one window at a time: the reference for the row-at-once sums.
    fn box_filter_direct(image: &[f32], width: usize, height: usize, size: usize) -> Vec<f32> {
        let anchor = (size / 2) as i64;
        let mut vertical = vec![0.0f64; width * height];
        for i in 0..height {
            for di in 0..size as i64 {
                let source = reflect_101(i as i64 + di - anchor, height);
                for j in 0..width {
                    vertical[i * width + j] += f64::from(image[source * width + j]);
                }
            }
        }
        let scale = 1.0 / (size * size) as f64;
        let mut out = vec![0.0f32; width * height];
        for i in 0..height {
            for j in 0..width {
                let sum: f64 = (0..size as i64)
                    .map(|k| vertical[i * width + reflect_101(j as i64 + k - anchor, width)])
                    .sum();
                out[i * width + j] = (sum * scale) as f32;
            }
        }
        out
    }

    #[test]
    fn box_filter_equals_the_window_by_window_sums_bit_for_bit() {
        // Values spread over many binades (f64 sums of them round), a block of −0.0, windows
        // wider than the image, odd and even sizes.
        let (width, height) = (47, 23);
        let mut image: Vec<f32> = (0..width * height)
            .map(|k| ((k as f32 * 0.618).sin() * 10f32.powi((k % 11) as i32 - 6)).abs())
            .collect();
        for row in 0..5 {
            for col in 0..40 {
                image[row * width + col] = -0.0;
            }
        }
        for size in [1, 2, 3, 7, 30, 60] {
            let got = box_filter(&image, width, height, size);
            let want = box_filter_direct(&image, width, height, size);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&got), bits(&want), "size {size}");
        }
    }

    #[test]
    fn box_filter_of_a_constant_is_the_constant() {
        let image = vec![0.25f32; 40 * 31];
        assert!(
            box_filter(&image, 40, 31, 30)
                .iter()
                .all(|&v| (v - 0.25).abs() < 1e-7)
        );
    }

    #[test]
    fn majority_ties_are_zero_and_the_last_row_and_column_never_count() {
        // 4×4: windows with s = 1 are rows max(0, i−1)..min(i+2, 3), so row 3 and column 3 are
        // never read. Ones only in the last row and column: everything becomes 0.
        let mut mask = vec![0u8; 16];
        for k in 0..4 {
            mask[3 * 4 + k] = 1;
            mask[k * 4 + 3] = 1;
        }
        assert_eq!(majority_filter(&mask, 4, 4, 3), vec![0u8; 16]);

        // The top-left 3×3 block set: pixel (0, 0) reads rows 0..2, cols 0..2 (4 ones of 4) → 1;
        // pixel (2, 2) reads rows 1..3, cols 1..3 (4 ones) → 1; pixel (3, 3) reads rows 2..3,
        // cols 2..3: one pixel (2, 2) = 1 → 1.
        let mut block = vec![0u8; 16];
        for i in 0..3 {
            for j in 0..3 {
                block[i * 4 + j] = 1;
            }
        }
        let out = majority_filter(&block, 4, 4, 3);
        assert_eq!(out, vec![1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1]);

        // A tie: a 2×2 window (pixel (3, 0): rows 2..3 → 1 row, cols 0..2 → 2 columns) with
        // one 1 and one 0 → 0; with two ones → 1.
        let mut tie = vec![0u8; 16];
        tie[2 * 4] = 1; // (2, 0)
        let out = majority_filter(&tie, 4, 4, 3);
        assert_eq!(out[3 * 4], 0, "1 one, 1 zero: a tie is 0");
        tie[2 * 4 + 1] = 1;
        let out = majority_filter(&tie, 4, 4, 3);
        assert_eq!(out[3 * 4], 1);
        // Pixel (1, 1) reads rows 0..3, cols 0..3 (9 pixels, 2 ones) → 0.
        assert_eq!(out[4 + 1], 0);
    }

    #[test]
    fn majority_of_a_single_row_is_zero() {
        assert_eq!(majority_filter(&[1, 1, 1], 3, 1, 7), vec![0, 0, 0]);
    }
}
