//! Dot products of f32 slices in 16 independent lanes, which the compiler turns into SIMD
//! multiplies and adds (the baseline x86-64 target has no FMA, and `mul_add` would call libm).
//! A plain `zip().map().sum()` must add in order, one product at a time; these sum lane-wise
//! and then the lanes, so results differ from it by rounding only.

const LANES: usize = 16;

/// Σ a_i b_i over the common length. On a CPU with AVX2, the same lanes compiled for AVX2
/// (two 8-wide vectors instead of four 4-wide ones), and with AVX-512 for it (one 16-wide
/// vector): the same multiplies and adds in the same order, so the same bits.
#[allow(unsafe_code)]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512F, checked just above.
        return unsafe { dot_avx512(a, b) };
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        return unsafe { dot_avx2(a, b) };
    }
    dot_lanes(a, b)
}

/// [`dot`] compiled with AVX-512F (the 16 lanes in one register); the caller checks that the
/// CPU has it.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,avx512f")]
fn dot_avx512(a: &[f32], b: &[f32]) -> f32 {
    dot_lanes(a, b)
}

/// [`dot`] compiled with AVX2; the caller checks that the CPU has it.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn dot_avx2(a: &[f32], b: &[f32]) -> f32 {
    dot_lanes(a, b)
}

/// The body of [`dot`], inlined into each of its instruction-set variants.
#[inline(always)]
fn dot_lanes(a: &[f32], b: &[f32]) -> f32 {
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

    #[test]
    fn the_avx2_and_avx512_variants_give_the_bits_of_the_portable_lanes() {
        // Values whose partial sums round: the lane order has to be the same to the bit.
        let a: Vec<f32> = (0..1000)
            .map(|i| ((i as f32) * 0.618).sin() * 1e3)
            .collect();
        let b: Vec<f32> = (0..1000)
            .map(|i| ((i as f32) * 0.377).cos() / 7.0)
            .collect();
        for n in [1, 16, 17, 512, 1000] {
            let portable = dot_lanes(&a[..n], &b[..n]);
            assert_eq!(
                dot(&a[..n], &b[..n]).to_bits(),
                portable.to_bits(),
                "n = {n}"
            );
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                #[allow(unsafe_code)]
                // SAFETY: the CPU has AVX2, checked just above.
                let avx2 = unsafe { dot_avx2(&a[..n], &b[..n]) };
                assert_eq!(avx2.to_bits(), portable.to_bits(), "n = {n}");
            }
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx512f") {
                #[allow(unsafe_code)]
                // SAFETY: the CPU has AVX-512F, checked just above.
                let avx512 = unsafe { dot_avx512(&a[..n], &b[..n]) };
                assert_eq!(avx512.to_bits(), portable.to_bits(), "n = {n}");
            }
        }
    }
}
