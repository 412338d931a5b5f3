//! The whole chain synth → ingest → lift → evaluate on the synthetic `tiny` preset with every
//! 2D noise rate at zero (seed 0). Measured: mIoU 0.511 and localization accuracy 0.532 over
//! 62 (frame, query) pairs with the reference constants: whole objects reach IoU 0.8–0.98 and
//! are localized, small parts and subparts (lamp pole, mug handle, teapot spout) are blurred
//! away by the 30 px filter at 160×120; with a 5 px filter localization reaches 0.968.

use super::*;
use crate::stages::ingest::run_ingest;
use crate::stages::lift::run_lift;
use crate::stages::synth::{run_synth, scene_name};
use crate::store::Store;
use nrgs_schemas::DatasetName;
use nrgs_schemas::stage::{IngestParams, LiftParams};
use nrgs_schemas::synth::{NoiseParams, SynthParams, SynthPreset};

#[tokio::test]
async fn tiny_synthetic_scene_without_noise_is_segmented_and_localized() {
    let store = Store::open("memory://").unwrap();
    let dataset = DatasetName::new("synth").unwrap();
    let params = SynthParams {
        preset: SynthPreset::Tiny,
        num_scenes: 1,
        noise: NoiseParams::none(),
        ..Default::default()
    };
    run_synth(&store, &dataset, &params, |_, _, _| {})
        .await
        .unwrap();
    let scene = scene_name(0);
    let ctx = StageContext::new(store.clone());
    let gaussians = run_ingest(&ctx, &dataset, &scene, &IngestParams::default())
        .await
        .unwrap();
    let lifted = run_lift(&ctx, &gaussians, &LiftParams::default())
        .await
        .unwrap();
    let manifest = run_evaluate(
        &ctx,
        &gaussians,
        &lifted,
        &lifted,
        BASELINE_TRIAL,
        &EvaluateParams::default(),
    )
    .await
    .unwrap();
    let evaluation = scene_evaluation(&manifest).unwrap();
    eprintln!(
        "synthetic tiny, noise 0, baseline: mIoU {:.4}, localization accuracy {:.4} over {} \
         pairs in {} frames ({} gaussians rendered)",
        evaluation.figures.miou,
        evaluation.figures.localization_accuracy,
        evaluation.figures.num_pairs,
        evaluation.num_frames,
        evaluation.num_gaussians_rendered
    );
    assert!(evaluation.figures.num_pairs >= 20, "{evaluation:?}");
    assert!(evaluation.figures.miou > 0.4, "{:?}", evaluation.figures);
    assert!(
        evaluation.figures.localization_accuracy > 0.4,
        "{:?}",
        evaluation.figures
    );
    // The 30 px mean filter is LangSplat's for ~1000 px images; at 160×120 it blurs the small
    // parts away. With a 5 px filter the same features localize nearly every query, which
    // shows the chain itself is sound.
    let fine = EvaluateParams {
        box_filter_size: 5,
        majority_filter_size: 3,
        ..Default::default()
    };
    let manifest = run_evaluate(&ctx, &gaussians, &lifted, &lifted, BASELINE_TRIAL, &fine)
        .await
        .unwrap();
    let fine = scene_evaluation(&manifest).unwrap();
    eprintln!(
        "  with a 5 px mean filter: mIoU {:.4}, localization accuracy {:.4}",
        fine.figures.miou, fine.figures.localization_accuracy
    );
    assert!(
        fine.figures.localization_accuracy > 0.85,
        "{:?}",
        fine.figures
    );
}
