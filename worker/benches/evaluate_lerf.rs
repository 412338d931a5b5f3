//! Evaluate benchmark on the synthetic `lerf` preset (986×728, 300k Gaussians):
//! `cargo bench -p nrgs-worker --bench evaluate_lerf`.
//!
//! Synthesizes one `lerf` scene into a temporary folder store (with 12 training views instead
//! of the preset's 150, which only the lift reads, and 3 test views), lifts it, regularizes it
//! for one epoch (the features' span, not their quality, sets the cost), then times the whole
//! evaluate stage (render + relevancy + filters + metrics) per test view with 1 and 2 rayon
//! threads: the lifted baseline, and the regularized features rendered with all 512 channels
//! (`full_render`) and in their span (the stage's default). Prints the ratio and checks that
//! both give the same figures. Takes about 10 minutes on 2 cores.

use nrgs_worker::bench::chain::LerfScene;
use nrgs_worker::stages::evaluate::{BASELINE_TRIAL, SceneEvaluation};
use std::time::Instant;

fn main() {
    let runtime = tokio::runtime::Runtime::new().unwrap();
    println!(
        "evaluate benchmark, synthetic lerf preset: {}",
        nrgs_worker::machine::describe()
    );
    let started = Instant::now();
    let scene = runtime
        .block_on(LerfScene::prepare(Some(12), Some(1)))
        .unwrap();
    println!(
        "prepared (synth, ingest, lift, 1-epoch regularize) in {:.0} s",
        started.elapsed().as_secs_f64()
    );
    let evaluate = |features: &nrgs_schemas::Manifest, trial: &str, full_render: bool| {
        runtime
            .block_on(scene.evaluate(features, trial, full_render))
            .unwrap()
    };
    let per_view = |e: &SceneEvaluation| e.seconds / e.num_frames.max(1) as f64;
    for threads in [1usize, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let baseline = evaluate(&scene.lifted, BASELINE_TRIAL, false);
            let full = evaluate(&scene.regularized, "regularized", true);
            let span = evaluate(&scene.regularized, "regularized", false);
            // The two paths sum in different orders, so a level whose score ties another to
            // f32 rounding may flip; count such rows rather than demand bitwise equality.
            let differing = full
                .rows
                .iter()
                .zip(&span.rows)
                .filter(|(a, b)| {
                    (a.seg_level, a.loc_level, a.hit) != (b.seg_level, b.loc_level, b.hit)
                        || (a.iou - b.iou).abs() >= 1e-6
                })
                .count();
            let same = format!(
                "{} of {} rows differ, localization {:.4} / {:.4}",
                differing,
                full.rows.len(),
                full.figures.localization_accuracy,
                span.figures.localization_accuracy
            );
            println!(
                "threads {threads}: per test view (3 levels, {} queries in all) lifted baseline {:.2} s (render {:.2} s, spans {:?}); \
                 regularized, 512 channels {:.2} s (render {:.2} s); in its span {:.2} s (render {:.2} s, ranks {:?}): {:.2}x; \
                 same figures: {same} (mIoU {:.4} / {:.4})",
                full.rows.len(),
                per_view(&baseline),
                baseline.render_seconds / baseline.num_frames as f64,
                baseline.subspace_ranks,
                per_view(&full),
                full.render_seconds / full.num_frames as f64,
                per_view(&span),
                span.render_seconds / span.num_frames as f64,
                span.subspace_ranks,
                per_view(&full) / per_view(&span),
                full.figures.miou,
                span.figures.miou,
            );
        });
    }
}
