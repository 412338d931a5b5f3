//! The lift of a constructed LERF-size scene (300k Gaussians in a 4 m cube, 986×728 training
//! views on an orbit, 192 masks of 512-d features per view, block-shaped segment maps per
//! level) through the real stage: store reads, npy parsing, rasterization, accumulation, shard
//! writes, in a temporary folder store.

use super::{Figure, Mode, pool};
use crate::formats::cameras_json::write_cameras_json;
use crate::formats::npy::write_npy_f32;
use crate::formats::ply::write_gaussian_ply;
use crate::gaussians::GaussianCloud;
use crate::stages::synth::cameras::{frame_camera, look_at};
use crate::stages::{Progress, StageContext, ingest, lift};
use anyhow::Result;
use bytes::Bytes;
use nrgs_schemas::artifact::dataset_file_key;
use nrgs_schemas::stage::{IngestParams, LiftParams};
use nrgs_schemas::{CameraRecord, CamerasFile, DatasetName, Manifest, SceneName, Split};
use nrgs_store::Store;
use rand::{Rng, SeedableRng};
use std::time::Instant;

/// The scene's sizes.
#[derive(Debug, Clone, Copy)]
pub struct LiftScene {
    pub num_gaussians: usize,
    pub num_views: usize,
    pub width: u32,
    pub height: u32,
}

/// What the lift took.
#[derive(Debug, Clone, Copy)]
pub struct LiftTimes {
    pub seconds: f64,
    pub raster_seconds: f64,
    pub read_seconds: f64,
}

/// A camera on a circle of radius 5 at height 1.5, looking at the origin, 60° horizontal FoV
/// (+y points down in the camera's OpenCV axes, so the image's up is −y).
fn orbit_camera(index: usize, count: usize, width: u32, height: u32) -> CameraRecord {
    let angle = index as f64 / count as f64 * std::f64::consts::TAU;
    let centre = [5.0 * angle.cos(), -1.5, 5.0 * angle.sin()];
    let world_to_camera = look_at(centre, [0.0; 3], [0.0, -1.0, 0.0]);
    frame_camera(index, width, height, world_to_camera, Split::Train)
}

/// Writes the scene into `store` and ingests it; returns the gaussians manifest.
pub async fn prepare(ctx: &StageContext, scene: LiftScene) -> Result<Manifest> {
    let store = &ctx.store;
    let (dataset, name) = (DatasetName::new("bench")?, SceneName::new("lerf_like")?);
    let key = |relative: &str| dataset_file_key(&dataset, &name, relative);
    let n = scene.num_gaussians;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let cloud = GaussianCloud {
        positions: (0..n)
            .map(|_| [0; 3].map(|_| rng.random::<f32>() * 4.0 - 2.0))
            .collect(),
        f_dc: (0..n)
            .map(|_| [0; 3].map(|_| rng.random::<f32>() - 0.5))
            .collect(),
        sh_degree: 0,
        f_rest: vec![],
        opacity_raw: (0..n).map(|_| rng.random::<f32>() * 4.0 - 2.0).collect(),
        // exp(−4.5 .. −3.5): 0.011 .. 0.030 world units.
        scale_raw: (0..n)
            .map(|_| [0; 3].map(|_| -4.5 + rng.random::<f32>()))
            .collect(),
        rotation_raw: (0..n)
            .map(|_| [0; 4].map(|_| rng.random::<f32>() - 0.5))
            .collect(),
    };
    store
        .put(
            &key("point_cloud.ply"),
            Bytes::from(write_gaussian_ply(&cloud)),
        )
        .await?;
    let cameras: Vec<CameraRecord> = (0..scene.num_views)
        .map(|i| orbit_camera(i, scene.num_views, scene.width, scene.height))
        .collect();
    let file = CamerasFile {
        cameras: cameras.clone(),
    };
    store
        .put(&key("cameras.json"), Bytes::from(write_cameras_json(&file)))
        .await?;
    // Segment maps: masks as blocks of 24 / 64 / 160 px per level.
    let (w, h) = (scene.width as usize, scene.height as usize);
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
    let segment_bytes = Bytes::from(write_npy_f32(&[4, h, w], &segments)?);
    for camera in &cameras {
        let features: Vec<f32> = (0..192 * 512).map(|_| rng.random::<f32>() - 0.5).collect();
        let prefix = format!("language_features/{}", camera.name);
        store
            .put(
                &key(&format!("{prefix}_f.npy")),
                Bytes::from(write_npy_f32(&[192, 512], &features)?),
            )
            .await?;
        store
            .put(&key(&format!("{prefix}_s.npy")), segment_bytes.clone())
            .await?;
    }
    Ok(ingest::run_ingest(ctx, &dataset, &name, &IngestParams::default()).await?)
}

/// A stage context on a fresh temporary folder store, without progress output.
pub fn quiet_context(folder: &tempfile::TempDir) -> Result<StageContext> {
    let store = Store::open(&folder.path().display().to_string())?;
    Ok(StageContext {
        progress: std::sync::Arc::new(|_: &Progress| {}),
        ..StageContext::new(store)
    })
}

/// Builds the scene and times its lift.
pub async fn measure(scene: LiftScene) -> Result<LiftTimes> {
    let folder = tempfile::tempdir()?;
    let ctx = quiet_context(&folder)?;
    let gaussians = prepare(&ctx, scene).await?;
    let started = Instant::now();
    let manifest = lift::run_lift(&ctx, &gaussians, &LiftParams::default()).await?;
    let seconds = started.elapsed().as_secs_f64();
    let number = |key: &str| manifest.summary[key].as_f64().unwrap_or(f64::NAN);
    Ok(LiftTimes {
        seconds,
        raster_seconds: number("raster_seconds"),
        read_seconds: number("read_seconds"),
    })
}

pub fn run(runtime: &tokio::runtime::Runtime, mode: Mode) -> Result<Vec<Figure>> {
    let scene = LiftScene {
        num_gaussians: 300_000,
        num_views: match mode {
            Mode::Short => 12,
            Mode::Full => 150,
        },
        width: 986,
        height: 728,
    };
    let times = pool(2)?.install(|| runtime.block_on(measure(scene)))?;
    let views = scene.num_views as f64;
    let per_view = (times.raster_seconds + times.read_seconds) / views;
    let rest = times.seconds - times.raster_seconds - times.read_seconds;
    // Views cost the same each; finalize + write does not grow with them.
    let at_150 = per_view * 150.0 + rest;
    println!(
        "lift: {} Gaussians, {} views at {}x{}, 2 threads: {:.1} s; rasterize {:.0} ms/view, read + parse {:.0} ms/view, finalize + write {:.1} s",
        scene.num_gaussians,
        scene.num_views,
        scene.width,
        scene.height,
        times.seconds,
        times.raster_seconds * 1e3 / views,
        times.read_seconds * 1e3 / views,
        rest
    );
    let (measured, met) = if scene.num_views == 150 {
        (
            format!("{:.0} s", times.seconds),
            Some(times.seconds <= 180.0),
        )
    } else {
        (
            format!(
                "{:.0} s for {} views; ≈ {at_150:.0} s for 150 at this per-view rate",
                times.seconds, scene.num_views
            ),
            None,
        )
    };
    Ok(vec![Figure::new(
        "lift, 300k Gaussians, 986×728, 2 threads",
        measured,
        "≤ 3 min for 150 views",
        met,
    )])
}
