//! Property tests of the rasterizer's invariants (STYLE.md habit 6): alpha in [0, 1], weights
//! at a pixel summing to its alpha, independence of input order, thread count and tile size.

use proptest::prelude::*;
use rayon::ThreadPoolBuilder;

use super::raster::{Traversal, rasterize_with};
use super::{Camera, RenderOutput, project, render};
use crate::gaussians::{Gaussians, normalize_quaternion};
use nrgs_schemas::stage::RasterParams;

const IDENTITY: [[f32; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// 40×30 px: 3 × 2 tiles of 16, the last ones partial.
fn small_camera() -> Camera {
    Camera::new(40, 30, [40.0, 40.0, 20.0, 15.0], IDENTITY, [0.0; 3]).unwrap()
}

/// 96×64 px, turned 0.3 rad about y and shifted, so that depth mixes x and z.
fn turned_camera() -> Camera {
    let (s, c) = 0.3f32.sin_cos();
    let rotation = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]];
    Camera::new(96, 64, [80.0, 80.0, 47.0, 33.0], rotation, [0.1, 0.0, 0.5]).unwrap()
}

/// Steps of [`uniform`]: finer than any feature of the test scenes.
const UNIFORM_STEPS: u32 = 1 << 20;

/// A value in [low, high) on a grid of 2^20 steps. proptest's own `f32` range sampler trips
/// an internal debug assertion (`self.low - result < initial.step`, float_samplers.rs) on
/// some seeds and ranges, which made this suite fail at random; integers do not.
fn uniform(low: f32, high: f32) -> impl Strategy<Value = f32> {
    (0..UNIFORM_STEPS)
        .prop_map(move |step| low + (high - low) * (step as f32 / UNIFORM_STEPS as f32))
}

/// Up to `max` Gaussians in front of the cameras, opacities in [0, max_opacity).
fn scene(max: usize, max_opacity: f32) -> impl Strategy<Value = Gaussians> {
    let u = uniform;
    let gaussian = (
        (u(-1.0, 1.0), u(-0.8, 0.8), u(1.5, 4.0)),
        (u(0.01, 0.2), u(0.01, 0.2), u(0.01, 0.2)),
        (u(0.1, 1.0), u(-1.0, 1.0), u(-1.0, 1.0), u(-1.0, 1.0)),
        u(0.0, max_opacity),
        (u(0.0, 1.0), u(0.0, 1.0), u(0.0, 1.0)),
    );
    prop::collection::vec(gaussian, 0..max).prop_map(|list| Gaussians {
        positions: list.iter().map(|g| [g.0.0, g.0.1, g.0.2]).collect(),
        scales: list.iter().map(|g| [g.1.0, g.1.1, g.1.2]).collect(),
        rotations: list
            .iter()
            .map(|g| normalize_quaternion([g.2.0, g.2.1, g.2.2, g.2.3]))
            .collect(),
        opacities: list.iter().map(|g| g.3).collect(),
        rgb: list.iter().map(|g| [g.4.0, g.4.1, g.4.2]).collect(),
    })
}

fn render_rgb(g: &Gaussians, camera: &Camera, params: &RasterParams) -> RenderOutput {
    render(
        g,
        camera,
        params,
        Some((g.rgb.as_flattened(), 3)),
        &[0.1, 0.2, 0.3],
        true,
    )
    .unwrap()
}

fn permuted(g: &Gaussians, order: &[usize]) -> Gaussians {
    Gaussians {
        positions: order.iter().map(|&i| g.positions[i]).collect(),
        scales: order.iter().map(|&i| g.scales[i]).collect(),
        rotations: order.iter().map(|&i| g.rotations[i]).collect(),
        opacities: order.iter().map(|&i| g.opacities[i]).collect(),
        rgb: order.iter().map(|&i| g.rgb[i]).collect(),
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn alpha_in_unit_interval_and_weights_composite_to_alpha(g in scene(24, 1.0)) {
        let camera = small_camera();
        let params = RasterParams::default();
        let ones = vec![1.0f32; g.len()];
        let out = render(&g, &camera, &params, Some((&ones, 1)), &[], true).unwrap();
        // Σ α T over the composited Gaussians equals 1 − T: a constant-1 feature renders alpha.
        for (value, alpha) in out.channels.iter().zip(&out.alpha) {
            prop_assert!((0.0..=1.0).contains(alpha), "alpha {alpha}");
            prop_assert!((value - alpha).abs() <= 1e-5, "value {value} vs alpha {alpha}");
        }
        // The significance weights taken at one pixel are part of that sum.
        let significance = out.significance.unwrap();
        let mut per_pixel = vec![0.0f32; camera.num_pixels()];
        let projection = project(&g, &camera, &params).unwrap();
        for i in 0..g.len() {
            let weight = significance.weights[i];
            prop_assert!((0.0..=1.0).contains(&weight));
            if !significance.taken[i] {
                prop_assert_eq!(weight, 0.0);
                continue;
            }
            let (row, col) = projection.significance_pixel(i, &camera).unwrap();
            per_pixel[(row * camera.width() + col) as usize] += weight;
        }
        for (sum, alpha) in per_pixel.iter().zip(&out.alpha) {
            prop_assert!(*sum <= alpha + 1e-5, "weights {sum} > alpha {alpha}");
        }
    }

    #[test]
    fn output_does_not_depend_on_input_order(
        (g, order) in scene(24, 1.0).prop_flat_map(|g| {
            let order: Vec<usize> = (0..g.len()).collect();
            (Just(g), Just(order).prop_shuffle())
        })
    ) {
        let mut depths: Vec<f32> = g.positions.iter().map(|p| p[2]).collect();
        depths.sort_by(f32::total_cmp);
        prop_assume!(depths.windows(2).all(|w| w[0] < w[1]));
        let (camera, params) = (small_camera(), RasterParams::default());
        let original = render_rgb(&g, &camera, &params);
        let shuffled = render_rgb(&permuted(&g, &order), &camera, &params);
        prop_assert_eq!(&original.channels, &shuffled.channels);
        prop_assert_eq!(&original.alpha, &shuffled.alpha);
        let (a, b) = (original.significance.unwrap(), shuffled.significance.unwrap());
        for (k, &i) in order.iter().enumerate() {
            prop_assert_eq!((a.weights[i], a.taken[i]), (b.weights[k], b.taken[k]));
        }
    }

    #[test]
    fn output_does_not_depend_on_thread_count(g in scene(200, 1.0)) {
        let (camera, params) = (turned_camera(), RasterParams::default());
        let with_threads = |threads: usize| {
            let pool = ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| render_rgb(&g, &camera, &params))
        };
        prop_assert_eq!(with_threads(1), with_threads(2));
    }

    #[test]
    fn faint_scenes_do_not_depend_on_tile_size(g in scene(40, 0.34)) {
        // With o < 0.35, α < 0.35 e^−4.5 < 1/255 beyond the 3σ radius, so the tile lists
        // lose nothing a pixel would composite: any tile size gives the same bits.
        let camera = turned_camera();
        let reference = render_rgb(&g, &camera, &RasterParams { tile_size: 128, ..RasterParams::default() });
        for tile_size in [4, 16] {
            let tiled = render_rgb(&g, &camera, &RasterParams { tile_size, ..RasterParams::default() });
            prop_assert_eq!(&tiled, &reference);
        }
    }

    #[test]
    fn gaussian_major_walk_equals_the_pixel_loop(g in scene(80, 1.0)) {
        let (camera, params) = (turned_camera(), RasterParams::default());
        let projection = project(&g, &camera, &params).unwrap();
        let features = Some((g.rgb.as_flattened(), 3));
        let run = |traversal| {
            rasterize_with(&projection, &camera, &params, features, &[0.2; 3], true, traversal)
                .unwrap()
        };
        let reference = run(Traversal::PixelMajor);
        prop_assert_eq!(&reference, &run(Traversal::GaussianMajor));
        prop_assert_eq!(&reference, &run(Traversal::GaussianMajorScalar));
        prop_assert_eq!(&reference, &run(Traversal::GaussianMajorAvx2));
    }
}
