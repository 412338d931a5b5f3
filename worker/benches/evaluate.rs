//! Evaluate benchmark: `cargo bench -p nrgs-worker --bench evaluate`.
//!
//! A seeded LERF-sized scene (300k Gaussians on a few surfaces in a [−2, 2]² × [3, 5] slab,
//! 512-d unit features drawn near 12 "object" directions) seen by one 986×728 test view with
//! 5 queries and the 4 negatives. Prints, per test view (three levels), at 1 and 2 rayon
//! threads: `pixel_norm` off (K = 9 projection channels), `pixel_norm` on (the 512 channels
//! reduced per pixel to dots and norm: band by band as the stage does, and into one
//! H × W × 512 buffer reduced afterwards, as it did before), and the relevancy + filters +
//! metrics of the 5 queries.

use std::hint::black_box;
use std::time::Instant;

use nrgs_schemas::stage::RasterParams;
use nrgs_worker::eval::dot::{dot, squared_norm};
use nrgs_worker::eval::metrics::{ProtocolConstants, evaluate_level};
use nrgs_worker::eval::relevancy::PixelDots;
use nrgs_worker::gaussians::Gaussians;
use nrgs_worker::splat::{Camera, project, rasterize};
use nrgs_worker::stages::evaluate::{
    direction_dots, normalize_rows, render_dots, render_dots_and_norms,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

const NUM_GAUSSIANS: usize = 300_000;
const WIDTH: u32 = 986;
const HEIGHT: u32 = 728;
const DIM: usize = 512;
const NUM_QUERIES: usize = 5;
const NUM_LEVELS: usize = 3;

fn unit(rng: &mut ChaCha8Rng, dim: usize) -> Vec<f32> {
    let v: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0f32..1.0)).collect();
    let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    v.into_iter().map(|x| x / norm).collect()
}

fn scene(rng: &mut ChaCha8Rng) -> Gaussians {
    let n = NUM_GAUSSIANS;
    let positions = (0..n)
        .map(|_| {
            // Five depth layers, like a table with objects in front of a wall.
            let layer = rng.random_range(0..5) as f32;
            [
                rng.random_range(-2.0..2.0),
                rng.random_range(-1.5..1.5),
                3.0 + 0.5 * layer + rng.random_range(-0.05..0.05),
            ]
        })
        .collect();
    Gaussians {
        positions,
        scales: (0..n)
            .map(|_| std::array::from_fn(|_| rng.random_range(0.003..0.02)))
            .collect(),
        rotations: vec![[1.0, 0.0, 0.0, 0.0]; n],
        opacities: (0..n).map(|_| rng.random_range(0.2..1.0)).collect(),
        rgb: vec![[0.5; 3]; n],
    }
}

/// Median wall time in ms of `repeats` runs (no warm-up for the slow cases: repeats = 1).
fn time_ms(repeats: usize, mut run: impl FnMut()) -> f64 {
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
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let gaussians = scene(&mut rng);
    let centres: Vec<Vec<f32>> = (0..12).map(|_| unit(&mut rng, DIM)).collect();
    let mut features: Vec<f32> = (0..NUM_GAUSSIANS)
        .flat_map(|i| {
            let noise = unit(&mut rng, DIM);
            let centre = &centres[i % centres.len()];
            centre
                .iter()
                .zip(noise)
                .map(|(c, n)| c + 0.3 * n)
                .collect::<Vec<f32>>()
        })
        .collect();
    normalize_rows(&mut features, DIM);
    let mut directions: Vec<Vec<f32>> = centres[..NUM_QUERIES].to_vec();
    directions.extend((0..4).map(|_| unit(&mut rng, DIM)));
    let refs: Vec<&[f32]> = directions.iter().map(Vec::as_slice).collect();
    let k = directions.len();

    let fx = 0.5 * WIDTH as f32 / (30.0f32.to_radians()).tan();
    let identity = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let intrinsics = [fx, fx, WIDTH as f32 / 2.0, HEIGHT as f32 / 2.0];
    let camera = Camera::new(WIDTH, HEIGHT, intrinsics, identity, [0.0; 3]).unwrap();
    let raster = RasterParams::default();
    let projection = project(&gaussians, &camera, &raster).unwrap();
    let (w, h) = (WIDTH as usize, HEIGHT as usize);
    // A GT mask and box for the metrics: the central quarter of the image.
    let gt: Vec<u8> = (0..w * h)
        .map(|p| {
            u8::from((h / 4..3 * h / 4).contains(&(p / w)) && (w / 4..3 * w / 4).contains(&(p % w)))
        })
        .collect();
    let boxes = [nrgs_worker::formats::lerf_labels::PixelBox {
        x_min: (w / 4) as i64,
        y_min: (h / 4) as i64,
        x_max: (3 * w / 4) as i64,
        y_max: (3 * h / 4) as i64,
    }];
    let dots_per_gaussian = direction_dots(&features, DIM, &refs);

    println!(
        "machine: {} ({} hardware threads)",
        nrgs_worker::machine::cpu_model(),
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    println!(
        "scene: {NUM_GAUSSIANS} Gaussians ({} visible), {WIDTH}x{HEIGHT} px, {DIM}-d features, \
         {NUM_QUERIES} queries + 4 negatives (K = {k}), {NUM_LEVELS} levels per view",
        projection.num_visible()
    );
    println!(
        "load average before: {}",
        std::fs::read_to_string("/proc/loadavg")
            .unwrap_or_default()
            .trim()
    );
    let constants = ProtocolConstants::default();
    let mut table: Vec<(&str, [f64; 2])> = Vec::new();
    let cases = [
        "project (once per view)",
        "K = 9 projections",
        "512 by bands, dots+norm",
        "512 in 1 buffer, then dots",
        "relevancy + metrics, 5 q",
    ];
    for name in cases {
        let mut row = [0.0; 2];
        for (slot, threads) in [1usize, 2].into_iter().enumerate() {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            row[slot] = pool.install(|| match name {
                "project (once per view)" => time_ms(5, || {
                    black_box(project(&gaussians, &camera, &raster).unwrap());
                }),
                "K = 9 projections" => time_ms(3, || {
                    black_box(
                        render_dots(&projection, &camera, &raster, &dots_per_gaussian, k).unwrap(),
                    );
                }),
                "512 by bands, dots+norm" => time_ms(1, || {
                    black_box(
                        render_dots_and_norms(&projection, &camera, &raster, &features, DIM, &refs)
                            .unwrap(),
                    );
                }),
                "512 in 1 buffer, then dots" => time_ms(1, || {
                    let full = rasterize(
                        &projection,
                        &camera,
                        &raster,
                        Some((&features, DIM)),
                        &[],
                        false,
                    )
                    .unwrap();
                    let reduced: Vec<(f32, Vec<f32>)> = full
                        .channels
                        .par_chunks(DIM)
                        .map(|phi| {
                            let dots = refs.iter().map(|d| dot(phi, d)).collect();
                            (squared_norm(phi).sqrt(), dots)
                        })
                        .collect();
                    black_box(reduced);
                }),
                _ => {
                    let dots =
                        render_dots(&projection, &camera, &raster, &dots_per_gaussian, k).unwrap();
                    let pixel = PixelDots {
                        width: w,
                        height: h,
                        num_directions: k,
                        num_queries: NUM_QUERIES,
                        dots,
                        norms: Some(vec![1.0; w * h]),
                    };
                    time_ms(3, || {
                        for q in 0..NUM_QUERIES {
                            let raw = pixel.relevancy_map(q, 10.0);
                            black_box(evaluate_level(&raw, w, h, &gt, &boxes, &constants));
                        }
                    })
                }
            });
        }
        println!(
            "{name:<26} {:>10.1} ms {:>10.1} ms  (1 / 2 threads, per level)",
            row[0], row[1]
        );
        table.push((name, row));
    }
    let get = |name: &str, slot: usize| table.iter().find(|(n, _)| *n == name).unwrap().1[slot];
    for (slot, threads) in [(0, 1), (1, 2)] {
        let levels = NUM_LEVELS as f64;
        let metrics = get("relevancy + metrics, 5 q", slot);
        let project_ms = get("project (once per view)", slot);
        let per_view = |render: &str| project_ms + levels * (get(render, slot) + metrics);
        let on = per_view("512 by bands, dots+norm");
        let buffered = per_view("512 in 1 buffer, then dots");
        let off = per_view("K = 9 projections");
        println!(
            "per test view, {threads} thread(s): pixel_norm on {:.2} s (into one buffer {:.2} s: \
             {:.2}x), pixel_norm off {:.2} s ({:.1}x less); 512-channel rendering {:.2} Mpx/s",
            on / 1e3,
            buffered / 1e3,
            buffered / on,
            off / 1e3,
            on / off,
            f64::from(WIDTH * HEIGHT) / get("512 by bands, dots+norm", slot) / 1e3
        );
    }
    println!(
        "load average after: {}",
        std::fs::read_to_string("/proc/loadavg")
            .unwrap_or_default()
            .trim()
    );
}
