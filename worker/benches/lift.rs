//! Lift benchmark on a constructed LERF-size scene (`nrgs_worker::bench::lift`): 300k
//! Gaussians, 150 training views at 986×728, 3 levels (`NRGS_BENCH_GAUSSIANS`,
//! `NRGS_BENCH_VIEWS`, `NRGS_BENCH_WIDTH`, `NRGS_BENCH_HEIGHT` override), through the real
//! stage in a temporary folder store, on the global rayon pool. Prints machine, threads, sizes,
//! Gaussian-views per second and where the time went.
//! Run with `cargo bench -p nrgs-worker --bench lift`; `nrgs-worker bench --only lift` runs the
//! same scene beside its goal.

use nrgs_worker::bench::lift::{LiftScene, measure};

fn env(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let scene = LiftScene {
        num_gaussians: env("NRGS_BENCH_GAUSSIANS", 300_000),
        num_views: env("NRGS_BENCH_VIEWS", 150),
        width: env("NRGS_BENCH_WIDTH", 986) as u32,
        height: env("NRGS_BENCH_HEIGHT", 728) as u32,
    };
    println!(
        "lift benchmark: {} | rayon threads {} | {} Gaussians, {} views at {}x{}, 3 levels, 512-d",
        nrgs_worker::machine::describe(),
        rayon::current_num_threads(),
        scene.num_gaussians,
        scene.num_views,
        scene.width,
        scene.height
    );
    let times = measure(scene).await.unwrap();
    let views = scene.num_views as f64;
    println!(
        "lift: {:.1} s total = {:.0} Gaussian-views/s; rasterize {:.1} s ({:.0} ms/view), read+parse {:.1} s ({:.0} ms/view), finalize+write {:.1} s",
        times.seconds,
        (scene.num_gaussians * scene.num_views) as f64 / times.seconds,
        times.raster_seconds,
        times.raster_seconds * 1e3 / views,
        times.read_seconds,
        times.read_seconds * 1e3 / views,
        times.seconds - times.raster_seconds - times.read_seconds,
    );
}
