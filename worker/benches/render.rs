//! Rasterizer benchmark: `cargo bench -p nrgs-worker --bench render`.
//!
//! A seeded random scene like gsplat's test setup (100k Gaussians in a [−2, 2]³ box, scales
//! U(0, 0.02), random unit quaternions, opacities U(0, 1)) seen by a 648×420 camera; prints ms
//! per view at 1 and 2 rayon threads for C = 3, C = 0 with significance and C = 512.

use std::hint::black_box;
use std::time::Instant;

use nrgs_schemas::stage::RasterParams;
use nrgs_worker::gaussians::Gaussians;
use nrgs_worker::splat::{Camera, project, render};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const NUM_GAUSSIANS: usize = 100_000;
const WIDTH: u32 = 648;
const HEIGHT: u32 = 420;

fn scene(rng: &mut ChaCha8Rng) -> Gaussians {
    let n = NUM_GAUSSIANS;
    let mut unit_quaternion = || loop {
        // Uniform in the 4-ball, normalized: uniform on the unit sphere S³.
        let q: [f32; 4] = std::array::from_fn(|_| rng.random_range(-1.0f32..1.0));
        let norm2: f32 = q.iter().map(|v| v * v).sum();
        if norm2 > 1e-4 && norm2 <= 1.0 {
            break q.map(|v| v / norm2.sqrt());
        }
    };
    let rotations = (0..n).map(|_| unit_quaternion()).collect();
    Gaussians {
        positions: (0..n)
            .map(|_| std::array::from_fn(|_| rng.random_range(-2.0..2.0)))
            .collect(),
        scales: (0..n)
            .map(|_| std::array::from_fn(|_| rng.random_range(0.0..0.02)))
            .collect(),
        rotations,
        opacities: (0..n).map(|_| rng.random_range(0.0..1.0)).collect(),
        rgb: (0..n)
            .map(|_| std::array::from_fn(|_| rng.random_range(0.0..1.0)))
            .collect(),
    }
}

/// Median wall time in ms of `repeats` runs after one warm-up.
fn time_ms(repeats: usize, mut run: impl FnMut()) -> f64 {
    run();
    let mut times: Vec<f64> = (0..repeats)
        .map(|_| {
            let start = Instant::now();
            run();
            start.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

fn main() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let gaussians = scene(&mut rng);
    // fx = 0.5 W / tan(30°): a 60° horizontal field of view; the box spans depths 4 to 8.
    let fx = 0.5 * WIDTH as f32 / (30.0f32.to_radians()).tan();
    let identity = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let intrinsics = [fx, fx, WIDTH as f32 / 2.0, HEIGHT as f32 / 2.0];
    let camera = Camera::new(WIDTH, HEIGHT, intrinsics, identity, [0.0, 0.0, 6.0]).unwrap();
    let params = RasterParams::default();
    let features_512: Vec<f32> = (0..NUM_GAUSSIANS * 512)
        .map(|i| ((i % 1031) as f32) / 1031.0)
        .collect();
    let projection = project(&gaussians, &camera, &params).unwrap();

    println!(
        "machine: {} ({} hardware threads)",
        nrgs_worker::machine::cpu_model(),
        num_threads_available()
    );
    println!(
        "scene: {} Gaussians ({} visible), {WIDTH}x{HEIGHT} px, fx = {fx:.1}, tile {}",
        gaussians.len(),
        projection.num_visible(),
        params.tile_size
    );
    let rgb = gaussians.rgb.as_flattened();
    let mut table: Vec<(&str, [f64; 2])> = Vec::new();
    let cases: [(&str, usize); 4] = [
        ("project only", 20),
        ("C = 3 (RGB)", 10),
        ("C = 0 + significance", 10),
        ("C = 512", 3),
    ];
    for (name, repeats) in cases {
        let mut row = [0.0; 2];
        for (slot, threads) in [1usize, 2].into_iter().enumerate() {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            row[slot] = pool.install(|| {
                time_ms(repeats, || match name {
                    "project only" => {
                        black_box(project(&gaussians, &camera, &params).unwrap());
                    }
                    "C = 3 (RGB)" => {
                        let features = Some((rgb, 3));
                        black_box(
                            render(&gaussians, &camera, &params, features, &[], false).unwrap(),
                        );
                    }
                    "C = 0 + significance" => {
                        black_box(render(&gaussians, &camera, &params, None, &[], true).unwrap());
                    }
                    _ => {
                        let features = Some((&features_512[..], 512));
                        black_box(
                            render(&gaussians, &camera, &params, features, &[], false).unwrap(),
                        );
                    }
                })
            });
        }
        table.push((name, row));
    }
    println!(
        "{:<22} {:>12} {:>12} {:>16}",
        "ms per view", "1 thread", "2 threads", "speedup 1t/2t"
    );
    for (name, [one, two]) in &table {
        println!("{name:<22} {one:>12.2} {two:>12.2} {:>16.2}", one / two);
    }
    for (threads, ms) in [(1, table[0].1[0]), (2, table[0].1[1])] {
        let rate = NUM_GAUSSIANS as f64 / (ms * 1e-3);
        println!(
            "projected per second, {threads} thread(s): {:.1} M",
            rate / 1e6
        );
    }
}

fn num_threads_available() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}
