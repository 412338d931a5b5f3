//! Hand-computed cases of the compositing rules (docs/protocol.md §3 step 7, §4).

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

#[test]
fn traversals_agree_bitwise_on_a_dense_scene() {
    // 300 overlapping Gaussians with opacities up to 1: pixels terminate, α clamps, faint
    // edges beyond 3σ are composited; the Gaussian-major walk must reproduce every bit.
    let camera = Camera::new(80, 48, [60.0, 60.0, 40.3, 23.7], IDENTITY, [0.0; 3]).unwrap();
    let params = RasterParams::default();
    let n = 300;
    let unit = |k: usize, m: usize| ((k * m) % 97) as f32 / 97.0;
    let g = Gaussians {
        positions: (0..n)
            .map(|k| {
                [
                    unit(k, 13) * 2.0 - 1.0,
                    unit(k, 31) * 1.2 - 0.6,
                    1.5 + unit(k, 7) * 2.0,
                ]
            })
            .collect(),
        scales: (0..n)
            .map(|k| [0.02 + 0.1 * unit(k, 3), 0.02 + 0.1 * unit(k, 5), 0.05])
            .collect(),
        rotations: (0..n)
            .map(|k| crate::gaussians::normalize_quaternion([1.0, unit(k, 11), unit(k, 17), 0.3]))
            .collect(),
        opacities: (0..n)
            .map(|k| if k % 5 == 0 { 1.0 } else { unit(k, 19) })
            .collect(),
        rgb: (0..n)
            .map(|k| [unit(k, 23), unit(k, 29), unit(k, 37)])
            .collect(),
    };
    let projection = project(&g, &camera, &params).unwrap();
    let features = Some((g.rgb.as_flattened(), 3));
    let run = |traversal| {
        rasterize_with(
            &projection,
            &camera,
            &params,
            features,
            &[0.5; 3],
            true,
            traversal,
        )
        .unwrap()
    };
    let (reference, fast) = (run(Traversal::PixelMajor), run(Traversal::GaussianMajor));
    assert_eq!(reference, run(Traversal::GaussianMajorScalar));
    assert_eq!(reference, run(Traversal::GaussianMajorAvx2));
    assert!(
        reference.alpha.iter().any(|&a| a > 0.999),
        "some pixels get nearly opaque"
    );
    assert_eq!(reference, fast);
    let none = |traversal| {
        rasterize_with(&projection, &camera, &params, None, &[], true, traversal).unwrap()
    };
    assert_eq!(none(Traversal::PixelMajor), none(Traversal::GaussianMajor));
    assert_eq!(
        none(Traversal::PixelMajor),
        none(Traversal::GaussianMajorScalar)
    );
    assert_eq!(
        none(Traversal::PixelMajor),
        none(Traversal::GaussianMajorAvx2)
    );

    // 24 channels: the pixel walk takes its AVX-512 or AVX2 variant where the CPU has one (16 or
    // 8 lanes of the channel loop); the Gaussian walk never does. Their bits must still agree.
    let wide: Vec<f32> = (0..n * 24)
        .map(|i| ((i as f32) * 0.618).sin() * 3.0)
        .collect();
    let background: Vec<f32> = (0..24).map(|i| i as f32 / 24.0).collect();
    let wide_run = |traversal| {
        rasterize_with(
            &projection,
            &camera,
            &params,
            Some((&wide, 24)),
            &background,
            true,
            traversal,
        )
        .unwrap()
    };
    let wide_reference = wide_run(Traversal::PixelMajor);
    assert_eq!(wide_reference, wide_run(Traversal::GaussianMajor));
    assert_eq!(wide_reference, wide_run(Traversal::GaussianMajorScalar));
    assert_eq!(wide_reference, wide_run(Traversal::GaussianMajorAvx2));
    assert_eq!(wide_reference, wide_run(Traversal::PixelMajorAvx2));
}
