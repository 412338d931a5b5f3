//! e^x for eight f32 lanes at once, with the bits of glibc's `expf` (what `f32::exp` calls
//! on Linux), for the rasterizer's Gaussian walk: [`exp8`] with AVX2 (two halves of four f64
//! lanes, the table read by gathers), [`exp8_avx512`] with AVX-512 (one register of eight,
//! the table read by permutes), the same operations per lane.
//!
//! The algorithm is the one glibc (and musl) use since 2018, from Arm's optimized-routines:
//! x · 32/ln 2 = k + r with k an integer and |r| ≤ 1/2, then
//! e^x = 2^(k/32) · 2^(r/32) ≈ s · (c0 r³ + c1 r² + c2 r + 1), where s = 2^(k/32) is a table
//! entry for k mod 32 with ⌊k/32⌋ added to its exponent bits. Every step is in f64 and only
//! the last one rounds to f32, so the result has about 29 bits to spare and the order of the
//! f64 operations hardly matters: with fused multiply-adds (as glibc's `__expf_fma` does),
//! it equals glibc's `expf` (Debian 12's glibc 2.36) for every float in (−88, 0], all
//! 1,118,830,592 of them checked one by one against `f32::exp`, through both variants (this
//! module's ignored test, 4.2 s for both in release); without them, one input (−63.09946)
//! differs. The rasterizer needs only −σ ∈ [−sigma_skip, 0] with sigma_skip < 87, and NaN,
//! which stays NaN.
//!
//! The constants are facts of the algorithm: the polynomial is glibc's `__exp2f_data`
//! `poly_scaled`, the table is 2^(i/32) rounded to the nearest f64 (computed here in the
//! tests), each with i · 2^47 taken from its bits so that k's bits can be added whole.

/// 2^(i/32) rounded to f64, less `i << 47` in its bits, for i in 0..32.
const TABLE: [u64; 32] = [
    0x3ff0000000000000,
    0x3fefd9b0d3158574,
    0x3fefb5586cf9890f,
    0x3fef9301d0125b51,
    0x3fef72b83c7d517b,
    0x3fef54873168b9aa,
    0x3fef387a6e756238,
    0x3fef1e9df51fdee1,
    0x3fef06fe0a31b715,
    0x3feef1a7373aa9cb,
    0x3feedea64c123422,
    0x3feece086061892d,
    0x3feebfdad5362a27,
    0x3feeb42b569d4f82,
    0x3feeab07dd485429,
    0x3feea47eb03a5585,
    0x3feea09e667f3bcd,
    0x3fee9f75e8ec5f74,
    0x3feea11473eb0187,
    0x3feea589994cce13,
    0x3feeace5422aa0db,
    0x3feeb737b0cdc5e5,
    0x3feec49182a3f090,
    0x3feed503b23e255d,
    0x3feee89f995ad3ad,
    0x3feeff76f2fb5e47,
    0x3fef199bdd85529c,
    0x3fef3720dcef9069,
    0x3fef5818dcfba487,
    0x3fef7c97337b9b5f,
    0x3fefa4afa2a490da,
    0x3fefd0765b6e4540,
];

/// Table entries: 2^5.
const N: f64 = 32.0;
/// 32 / ln 2.
const INV_LN2_N: f64 = f64::from_bits(0x3ff71547652b82fe) * N;
/// 1.5 · 2^52: adding it rounds an f64 of magnitude below 2^51 to an integer (ties to even),
/// which then sits in the low bits.
const SHIFT: f64 = 6755399441055744.0;
/// c0, c1, c2 of the polynomial in r, scaled for r in units of 1/32.
const POLY: [f64; 3] = [
    f64::from_bits(0x3fac6af84b912394) / (N * N * N),
    f64::from_bits(0x3fcebfce50fac4f3) / (N * N),
    f64::from_bits(0x3fe62e42ff0c52d6) / N,
];

/// Below this magnitude of x the main path holds; [`exp8`] is only for −88 < x ≤ 0 (the
/// tests check that range) and NaN.
pub(crate) const EXP8_MIN: f32 = -88.0;

/// The algorithm one lane at a time, with the same fused multiply-adds as [`exp8`]: the
/// reference its tests hold against `f32::exp`.
#[cfg(test)]
fn exp_scalar(x: f32) -> f32 {
    let xd = f64::from(x);
    let shifted = INV_LN2_N.mul_add(xd, SHIFT);
    let r = INV_LN2_N.mul_add(xd, -(shifted - SHIFT));
    let ki = shifted.to_bits();
    let s = f64::from_bits(TABLE[(ki % 32) as usize].wrapping_add(ki << 47));
    let z = POLY[0].mul_add(r, POLY[1]);
    let y = POLY[2].mul_add(r, 1.0);
    let y = z.mul_add(r * r, y);
    (y * s) as f32
}

/// e^x of four lanes in f64 ([`exp8`]'s halves).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(unsafe_code)]
fn exp4(x: std::arch::x86_64::__m128) -> std::arch::x86_64::__m128 {
    use std::arch::x86_64::*;
    let xd = _mm256_cvtps_pd(x);
    let inv = _mm256_set1_pd(INV_LN2_N);
    let shift = _mm256_set1_pd(SHIFT);
    let shifted = _mm256_fmadd_pd(inv, xd, shift);
    let r = _mm256_fmsub_pd(inv, xd, _mm256_sub_pd(shifted, shift));
    let ki = _mm256_castpd_si256(shifted);
    let index = _mm256_and_si256(ki, _mm256_set1_epi64x(31));
    // SAFETY: every index is in 0..32 (masked just above), inside TABLE.
    let entry = unsafe { _mm256_i64gather_epi64::<8>(TABLE.as_ptr().cast(), index) };
    let s = _mm256_castsi256_pd(_mm256_add_epi64(entry, _mm256_slli_epi64::<47>(ki)));
    let z = _mm256_fmadd_pd(_mm256_set1_pd(POLY[0]), r, _mm256_set1_pd(POLY[1]));
    let y = _mm256_fmadd_pd(_mm256_set1_pd(POLY[2]), r, _mm256_set1_pd(1.0));
    let y = _mm256_fmadd_pd(z, _mm256_mul_pd(r, r), y);
    _mm256_cvtpd_ps(_mm256_mul_pd(y, s))
}

/// [`exp8`] with AVX-512: the eight lanes in one f64 register, the table read by two
/// permutes instead of gathers; the same operations per lane, so the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(unsafe_code)]
pub(crate) fn exp8_avx512(x: std::arch::x86_64::__m256) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    let xd = _mm512_cvtps_pd(x);
    let inv = _mm512_set1_pd(INV_LN2_N);
    let shift = _mm512_set1_pd(SHIFT);
    let shifted = _mm512_fmadd_pd(inv, xd, shift);
    let r = _mm512_fmsub_pd(inv, xd, _mm512_sub_pd(shifted, shift));
    let ki = _mm512_castpd_si512(shifted);
    // SAFETY: TABLE holds 32 u64s, read as four registers of 8.
    let table = unsafe {
        let at = |i: usize| _mm512_loadu_si512(TABLE.as_ptr().add(i).cast());
        [at(0), at(8), at(16), at(24)]
    };
    // Entries 0..16 and 16..32 by the index's low four bits, then bit 4 picks between them.
    let low = _mm512_permutex2var_epi64(table[0], ki, table[1]);
    let high = _mm512_permutex2var_epi64(table[2], ki, table[3]);
    let entry =
        _mm512_mask_blend_epi64(_mm512_test_epi64_mask(ki, _mm512_set1_epi64(16)), low, high);
    let s = _mm512_castsi512_pd(_mm512_add_epi64(entry, _mm512_slli_epi64::<47>(ki)));
    let z = _mm512_fmadd_pd(_mm512_set1_pd(POLY[0]), r, _mm512_set1_pd(POLY[1]));
    let y = _mm512_fmadd_pd(_mm512_set1_pd(POLY[2]), r, _mm512_set1_pd(1.0));
    let y = _mm512_fmadd_pd(z, _mm512_mul_pd(r, r), y);
    _mm512_cvtpd_ps(_mm512_mul_pd(y, s))
}

/// e^x of eight lanes, each equal to `f32::exp` (glibc's `expf`) where −88 < x ≤ 0 or x is
/// NaN; other lanes get some value (no fault), for the caller to mask away.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(crate) fn exp8(x: std::arch::x86_64::__m256) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    let low = exp4(_mm256_castps256_ps128(x));
    let high = exp4(_mm256_extractf128_ps::<1>(x));
    _mm256_set_m128(high, low)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Whether this CPU runs [`exp8`]; the tests of it pass trivially where it does not.
    fn has_avx2_fma() -> bool {
        #[cfg(target_arch = "x86_64")]
        return std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma");
        #[allow(unreachable_code)]
        false
    }

    /// Whether this CPU runs [`exp8_avx512`] as well.
    fn has_avx512() -> bool {
        #[cfg(target_arch = "x86_64")]
        return has_avx2_fma() && std::arch::is_x86_feature_detected!("avx512f");
        #[allow(unreachable_code)]
        false
    }

    #[cfg(target_arch = "x86_64")]
    #[allow(unsafe_code)]
    fn exp8_of(xs: [f32; 8]) -> [f32; 8] {
        use std::arch::x86_64::*;
        let mut out = [0.0f32; 8];
        // SAFETY: the callers check has_avx2_fma(); both arrays hold 8 values.
        unsafe {
            let v = exp8(_mm256_loadu_ps(xs.as_ptr()));
            _mm256_storeu_ps(out.as_mut_ptr(), v);
        }
        out
    }

    /// [`exp8_avx512`] of the lanes, or [`exp8_of`]'s where the CPU lacks AVX-512F.
    #[cfg(target_arch = "x86_64")]
    #[allow(unsafe_code)]
    fn exp8_avx512_of(xs: [f32; 8]) -> [f32; 8] {
        use std::arch::x86_64::*;
        if !has_avx512() {
            return exp8_of(xs);
        }
        let mut out = [0.0f32; 8];
        // SAFETY: the CPU has AVX-512F (checked above); both arrays hold 8 values.
        unsafe {
            let v = exp8_avx512(_mm256_loadu_ps(xs.as_ptr()));
            _mm256_storeu_ps(out.as_mut_ptr(), v);
        }
        out
    }

    #[test]
    fn the_table_is_two_to_the_i_over_32() {
        for (i, &bits) in TABLE.iter().enumerate() {
            let value = f64::from_bits(bits + ((i as u64) << 47));
            let want = (i as f64 / 32.0).exp2();
            // exp2 is within an ulp; the table is the nearest f64
            assert!(
                (value - want).abs() <= f64::EPSILON * want,
                "entry {i}: {value} against 2^({i}/32) = {want}"
            );
            assert!((1.0..2.0).contains(&value));
        }
        assert_eq!(f64::from_bits(TABLE[0]), 1.0);
    }

    /// One float in every 509 of (−88, 0] (an odd stride, so every mantissa pattern is
    /// sampled), the edges, and NaN: the scalar form and the lanes equal `f32::exp`.
    #[test]
    fn exp8_equals_libm_expf_on_the_rasterizers_range() {
        let mut xs: Vec<f32> = vec![-0.0, 0.0, -f32::MIN_POSITIVE, -1e-30, -1.0, -5.545, -87.99];
        let mut bits = (-0.0f32).to_bits();
        while f32::from_bits(bits) > EXP8_MIN {
            xs.push(f32::from_bits(bits));
            bits += 509;
        }
        for &x in &xs {
            assert_eq!(exp_scalar(x).to_bits(), x.exp().to_bits(), "exp({x:e})");
        }
        assert!(exp_scalar(f32::NAN).is_nan());
        if !has_avx2_fma() {
            eprintln!("skipped the AVX2 lanes: this CPU lacks AVX2 or FMA");
            return;
        }
        #[cfg(target_arch = "x86_64")]
        {
            xs.push(f32::NAN);
            if !has_avx512() {
                eprintln!("skipped the AVX-512 lanes: this CPU lacks AVX-512F");
            }
            for chunk in xs.chunks(8) {
                let mut lanes = [0.0f32; 8];
                lanes[..chunk.len()].copy_from_slice(chunk);
                for (name, got) in [
                    ("exp8", exp8_of(lanes)),
                    ("exp8_avx512", exp8_avx512_of(lanes)),
                ] {
                    for (x, e) in lanes.iter().zip(got) {
                        if x.is_nan() {
                            assert!(e.is_nan(), "{name} of NaN");
                        } else {
                            assert_eq!(e.to_bits(), x.exp().to_bits(), "{name} lane of {x:e}");
                        }
                    }
                }
            }
        }
    }

    /// Every float of (−88, −0], 1,118,830,592 of them, through both [`exp8`] and
    /// [`exp8_avx512`]: `cargo test --release -p nrgs-worker --lib
    /// exp8_equals_libm_for_every_float -- --ignored` (4.2 s for both on 2 cores, after a
    /// build of about a minute).
    #[test]
    #[ignore = "exhaustive; meant for a release build"]
    fn exp8_equals_libm_for_every_float() {
        if !has_avx2_fma() {
            eprintln!("skipped: this CPU lacks AVX2 or FMA");
            return;
        }
        #[cfg(target_arch = "x86_64")]
        {
            use rayon::prelude::*;
            let first = (-0.0f32).to_bits();
            let last = EXP8_MIN.to_bits(); // excluded
            let differ: u64 = (first..last)
                .into_par_iter()
                .step_by(8)
                .map(|start| {
                    let lanes: [f32; 8] =
                        std::array::from_fn(|l| f32::from_bits((start + l as u32).min(last - 1)));
                    let differ = |got: [f32; 8]| {
                        lanes
                            .iter()
                            .zip(got)
                            .filter(|(x, e)| e.to_bits() != x.exp().to_bits())
                            .count() as u64
                    };
                    differ(exp8_of(lanes)) + differ(exp8_avx512_of(lanes))
                })
                .sum();
            assert_eq!(differ, 0, "{differ} floats differ from f32::exp");
        }
    }
}
