//! The garden render: view 0 of gsplat's `test_garden.npz` (the real Mip-NeRF-360 garden points
//! and cameras, 648×420; attributes the npz lacks drawn as `nrgs-worker render --npz` draws
//! them), projected and composited with 3 colour channels, file writes excluded.

use super::{Figure, median, pool};
use crate::formats::gsplat_npz::read_gsplat_npz;
use crate::splat::{Camera, render};
use anyhow::{Context, Result};
use nrgs_schemas::stage::RasterParams;
use std::path::PathBuf;
use std::time::Instant;

/// Timed renders per thread count (each after an untimed one).
const REPEATS: usize = 9;

fn garden_path(given: Option<PathBuf>) -> Option<PathBuf> {
    given.or_else(|| {
        let default = PathBuf::from("../shared/data/gsplat_test_garden.npz");
        default.exists().then_some(default)
    })
}

pub fn run(garden: Option<PathBuf>) -> Result<Vec<Figure>> {
    let Some(path) = garden_path(garden) else {
        println!(
            "render: skipped: no garden scene (give --garden PATH to gsplat's assets/test_garden.npz)"
        );
        return Ok(vec![Figure::new(
            "garden view 0 render, 2 threads",
            "skipped (no test_garden.npz)",
            "≤ 40 ms per view",
            None,
        )]);
    };
    let bytes = std::fs::read(&path).with_context(|| format!("read {}", path.display()))?;
    let (gaussians, cameras) = read_gsplat_npz(&bytes, &path.display().to_string(), 0)?;
    let record = cameras.first().context("the npz holds no camera")?;
    let camera = Camera::from_record(record)?;
    let params = RasterParams::default();
    // Two renders on 1 thread, then two on 2, alternately, the second of each pair timed: a
    // change of the host's speed during the run (it drifts by tens of percent from one minute
    // to the next) then reaches both thread counts alike instead of bending their ratio, and
    // the untimed first render wakes the pool's threads (and, on a VM, its virtual CPUs)
    // after the other pool's turn, as back-to-back renders of a lift find them.
    let pools = [pool(1)?, pool(2)?];
    let mut times = [Vec::new(), Vec::new()];
    for _ in 0..REPEATS {
        for (pool, times) in pools.iter().zip(&mut times) {
            let milliseconds = pool.install(|| -> Result<f64> {
                let mut milliseconds = 0.0;
                for _ in 0..2 {
                    let started = Instant::now();
                    let output = render(
                        &gaussians,
                        &camera,
                        &params,
                        Some((gaussians.rgb.as_flattened(), 3)),
                        &[0.0; 3],
                        false,
                    )?;
                    std::hint::black_box(&output);
                    milliseconds = started.elapsed().as_secs_f64() * 1e3;
                }
                Ok(milliseconds)
            })?;
            times.push(milliseconds);
        }
    }
    let milliseconds = times.map(median);
    println!(
        "render: garden view 0 ({} Gaussians, {}x{}): {:.1} ms on 1 thread, {:.1} ms on 2 (median of {REPEATS}, alternating)",
        gaussians.len(),
        camera.width(),
        camera.height(),
        milliseconds[0],
        milliseconds[1]
    );
    let scaling = milliseconds[0] / milliseconds[1];
    Ok(vec![
        Figure::new(
            "garden view 0 render, 2 threads",
            format!("{:.1} ms", milliseconds[1]),
            "≤ 40 ms per view",
            Some(milliseconds[1] <= 40.0),
        ),
        Figure::new(
            "garden render, 2 threads ÷ 1 thread",
            format!("{scaling:.2}×"),
            "≥ 1.8×",
            Some(scaling >= 1.8),
        ),
    ])
}
