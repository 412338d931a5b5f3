//! Lift benchmark on a constructed LERF-size scene: 300k Gaussians, 150 training views at
//! 986×728, 3 levels (`NRGS_BENCH_GAUSSIANS`, `NRGS_BENCH_VIEWS`, `NRGS_BENCH_WIDTH`,
//! `NRGS_BENCH_HEIGHT` override). The scene lives in a temporary folder store; the lift runs
//! the real stage (store reads, npy parsing, rasterization, accumulation, shard writes).
//! Prints machine, threads, sizes, Gaussian-views per second and where the time went.
//! Run with `cargo bench -p nrgs-worker --bench lift`.

use bytes::Bytes;
use nrgs_schemas::artifact::dataset_file_key;
use nrgs_schemas::stage::{IngestParams, LiftParams};
use nrgs_schemas::{CameraRecord, CamerasFile, DatasetName, SceneName, Split};
use nrgs_store::Store;
use nrgs_worker::formats::cameras_json::write_cameras_json;
use nrgs_worker::formats::npy::write_npy_f32;
use nrgs_worker::formats::ply::write_gaussian_ply;
use nrgs_worker::gaussians::GaussianCloud;
use nrgs_worker::stages::{StageContext, ingest, lift};
use rand::{Rng, SeedableRng};
use std::time::Instant;

fn env(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// A camera on a circle of radius 5 at height 1.5, looking at the origin, 60° horizontal FoV.
fn orbit_camera(index: usize, count: usize, width: u32, height: u32) -> CameraRecord {
    let angle = index as f64 / count as f64 * std::f64::consts::TAU;
    let centre = [5.0 * angle.cos(), -1.5, 5.0 * angle.sin()];
    let forward = [-centre[0], -centre[1], -centre[2]];
    let norm = |v: [f64; 3]| {
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        [v[0] / n, v[1] / n, v[2] / n]
    };
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let z = norm(forward);
    let x = norm(cross([0.0, 1.0, 0.0], z));
    let y = cross(z, x);
    let t = [0, 1, 2].map(|r| {
        -([x, y, z][r][0] * centre[0] + [x, y, z][r][1] * centre[1] + [x, y, z][r][2] * centre[2])
    });
    let focal = f64::from(width) / (2.0 * (30f64.to_radians()).tan());
    CameraRecord {
        name: format!("frame_{:05}", index + 1),
        width,
        height,
        fx: focal,
        fy: focal,
        cx: f64::from(width) / 2.0,
        cy: f64::from(height) / 2.0,
        world_to_camera: [
            [x[0], x[1], x[2], t[0]],
            [y[0], y[1], y[2], t[1]],
            [z[0], z[1], z[2], t[2]],
            [0.0, 0.0, 0.0, 1.0],
        ],
        split: Split::Train,
    }
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let num_gaussians = env("NRGS_BENCH_GAUSSIANS", 300_000);
    let num_views = env("NRGS_BENCH_VIEWS", 150);
    let width = env("NRGS_BENCH_WIDTH", 986) as u32;
    let height = env("NRGS_BENCH_HEIGHT", 728) as u32;
    let threads = rayon::current_num_threads();
    println!(
        "lift benchmark: {} | rayon threads {threads} | {num_gaussians} Gaussians, {num_views} views at {width}x{height}, 3 levels, 512-d",
        nrgs_worker::machine::describe()
    );
    let folder = tempfile::tempdir().unwrap();
    let store = Store::open(folder.path().to_str().unwrap()).unwrap();
    let (dataset, scene) = (
        DatasetName::new("bench").unwrap(),
        SceneName::new("lerf_like").unwrap(),
    );
    let key = |relative: &str| dataset_file_key(&dataset, &scene, relative);
    let started = Instant::now();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let cloud = GaussianCloud {
        positions: (0..num_gaussians)
            .map(|_| [0; 3].map(|_| rng.random::<f32>() * 4.0 - 2.0))
            .collect(),
        f_dc: (0..num_gaussians)
            .map(|_| [0; 3].map(|_| rng.random::<f32>() - 0.5))
            .collect(),
        sh_degree: 0,
        f_rest: vec![],
        opacity_raw: (0..num_gaussians)
            .map(|_| rng.random::<f32>() * 4.0 - 2.0)
            .collect(),
        // exp(−4.5 .. −3.5): 0.011 .. 0.030 world units.
        scale_raw: (0..num_gaussians)
            .map(|_| [0; 3].map(|_| -4.5 + rng.random::<f32>()))
            .collect(),
        rotation_raw: (0..num_gaussians)
            .map(|_| [0; 4].map(|_| rng.random::<f32>() - 0.5))
            .collect(),
    };
    store
        .put(
            &key("point_cloud.ply"),
            Bytes::from(write_gaussian_ply(&cloud)),
        )
        .await
        .unwrap();
    let cameras: Vec<CameraRecord> = (0..num_views)
        .map(|i| orbit_camera(i, num_views, width, height))
        .collect();
    store
        .put(
            &key("cameras.json"),
            Bytes::from(write_cameras_json(&CamerasFile {
                cameras: cameras.clone(),
            })),
        )
        .await
        .unwrap();
    // Segment maps: masks as blocks of 24 / 64 / 160 px per level, 64 rows per level.
    let (w, h) = (width as usize, height as usize);
    let mut segments = vec![-1.0f32; 4 * h * w];
    for (level, block) in [(1usize, 24usize), (2, 64), (3, 160)] {
        for row in 0..h {
            for col in 0..w {
                let mask = (row / block) * 7 + col / block;
                if mask % 11 != 0 {
                    segments[level * h * w + row * w + col] =
                        ((mask % 64) + 64 * (level - 1)) as f32;
                }
            }
        }
    }
    let segment_bytes = Bytes::from(write_npy_f32(&[4, h, w], &segments).unwrap());
    for camera in &cameras {
        let features: Vec<f32> = (0..192 * 512).map(|_| rng.random::<f32>() - 0.5).collect();
        store
            .put(
                &key(&format!("language_features/{}_f.npy", camera.name)),
                Bytes::from(write_npy_f32(&[192, 512], &features).unwrap()),
            )
            .await
            .unwrap();
        store
            .put(
                &key(&format!("language_features/{}_s.npy", camera.name)),
                segment_bytes.clone(),
            )
            .await
            .unwrap();
    }
    println!("scene written in {:.1} s", started.elapsed().as_secs_f64());

    let ctx = StageContext::new(store.clone());
    let ctx = StageContext {
        progress: std::sync::Arc::new(|_: &nrgs_worker::stages::Progress| {}),
        ..ctx
    };
    let gaussians = ingest::run_ingest(&ctx, &dataset, &scene, &IngestParams::default())
        .await
        .unwrap();
    let started = Instant::now();
    let manifest = lift::run_lift(&ctx, &gaussians, &LiftParams::default())
        .await
        .unwrap();
    let seconds = started.elapsed().as_secs_f64();
    let summary = &manifest.summary;
    let raster = summary["raster_seconds"].as_f64().unwrap();
    let read = summary["read_seconds"].as_f64().unwrap();
    println!(
        "lift: {seconds:.1} s total = {:.0} Gaussian-views/s; rasterize {raster:.1} s ({:.0} ms/view), read+parse {read:.1} s ({:.0} ms/view), \
         finalize+write {:.1} s; accumulator {:.0} MB for {} contributions; {} pruned",
        (num_gaussians * num_views) as f64 / seconds,
        raster * 1e3 / num_views as f64,
        read * 1e3 / num_views as f64,
        seconds - raster - read,
        summary["accumulator_bytes"].as_f64().unwrap() / 1e6,
        summary["num_contributions_per_level"],
        summary["num_pruned"],
    );
}
