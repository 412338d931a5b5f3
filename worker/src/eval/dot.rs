//! Dot products of f32 slices in 16 independent lanes, which the compiler turns into SIMD
//! multiplies and adds (the baseline x86-64 target has no FMA, and `mul_add` would call libm).
//! A plain `zip().map().sum()` must add in order, one product at a time; these sum lane-wise
//! and then the lanes, so results differ from it by rounding only.

const LANES: usize = 16;

/// Σ a_i b_i over the common length.
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut lanes = [0.0f32; LANES];
    let (a_blocks, b_blocks) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let (a_rest, b_rest) = (a_blocks.remainder(), b_blocks.remainder());
    for (x, y) in a_blocks.zip(b_blocks) {
        for lane in 0..LANES {
            lanes[lane] += x[lane] * y[lane];
        }
    }
    let tail: f32 = a_rest.iter().zip(b_rest).map(|(x, y)| x * y).sum();
    lanes.iter().sum::<f32>() + tail
}

/// Σ a_i².
pub fn squared_norm(a: &[f32]) -> f32 {
    dot(a, a)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lane_sums_equal_the_sequential_sum_on_exact_values() {
        // Small integers: every partial sum is exact, so the order does not matter.
        for n in [0usize, 1, 15, 16, 17, 40, 512] {
            let a: Vec<f32> = (0..n).map(|i| (i % 7) as f32 - 3.0).collect();
            let b: Vec<f32> = (0..n).map(|i| (i % 5) as f32 - 2.0).collect();
            let expected: f32 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
            assert_eq!(dot(&a, &b), expected, "n = {n}");
            assert_eq!(squared_norm(&a), a.iter().map(|x| x * x).sum::<f32>());
        }
        assert_eq!(dot(&[1.0, 2.0, 3.0], &[4.0, 5.0]), 14.0);
    }
}
