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

use nrgs_schemas::DatasetName;
use nrgs_schemas::stage::{EvaluateParams, IngestParams, LiftParams, RegularizeParams};
use nrgs_schemas::synth::{SynthParams, SynthPreset};
use nrgs_store::Store;
use nrgs_worker::stages::evaluate::{
    BASELINE_TRIAL, EvaluateOptions, SceneEvaluation, evaluate_scene,
};
use nrgs_worker::stages::synth::{run_synth, scene_name};
use nrgs_worker::stages::{StageContext, ingest, lift, regularize};
use std::time::Instant;

fn main() {
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let folder = tempfile::tempdir().unwrap();
    let store = Store::open(&folder.path().display().to_string()).unwrap();
    let dataset = DatasetName::new("synth-lerf").unwrap();
    let scene = scene_name(0);
    let synth = SynthParams {
        preset: SynthPreset::Lerf,
        num_scenes: 1,
        num_train_views: Some(12),
        num_test_views: Some(3),
        ..Default::default()
    };
    let sizes = synth.sizes();
    println!(
        "evaluate benchmark, synthetic lerf preset: {} | {} Gaussians, {}x{}, {} test views, 3 levels, 512-d features",
        nrgs_worker::machine::describe(),
        sizes.num_gaussians,
        sizes.width,
        sizes.height,
        sizes.num_test_views
    );
    let ctx = StageContext::new(store.clone());
    let started = Instant::now();
    let (gaussians, lifted, regularized) = runtime.block_on(async {
        run_synth(&store, &dataset, &synth, |_, _, _| {})
            .await
            .unwrap();
        let gaussians = ingest::run_ingest(&ctx, &dataset, &scene, &IngestParams::default())
            .await
            .unwrap();
        let lifted = lift::run_lift(&ctx, &gaussians, &LiftParams::default())
            .await
            .unwrap();
        let params = RegularizeParams {
            epochs: 1,
            ..Default::default()
        };
        let regularized = regularize::run_regularize(&ctx, &gaussians, &lifted, &params)
            .await
            .unwrap();
        (gaussians, lifted, regularized)
    });
    println!(
        "prepared (synth, ingest, lift, 1-epoch regularize) in {:.0} s",
        started.elapsed().as_secs_f64()
    );
    let evaluate = |features: &nrgs_schemas::Manifest, trial: &str, full_render: bool| {
        runtime.block_on(async {
            let options = EvaluateOptions {
                full_render,
                ..Default::default()
            };
            let (evaluation, _) = evaluate_scene(
                &ctx,
                &gaussians,
                &lifted,
                features,
                trial,
                &EvaluateParams::default(),
                &options,
            )
            .await
            .unwrap();
            evaluation
        })
    };
    let per_view = |e: &SceneEvaluation| e.seconds / e.num_frames.max(1) as f64;
    for threads in [1usize, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let baseline = evaluate(&lifted, BASELINE_TRIAL, false);
            let full = evaluate(&regularized, "regularized", true);
            let span = evaluate(&regularized, "regularized", false);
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
