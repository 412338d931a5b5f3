//! The whole chain synth → ingest → lift → evaluate on the synthetic `tiny` preset with every
//! 2D noise rate at zero (seed 0), with the figures split by the granularity of the query, on
//! the legacy generator (`EmbeddingParams::legacy`, `GeometryParams::legacy`): these tests also
//! hold that the legacy generator still reproduces its recorded figures. The calibrated
//! generator's figures are in docs/benchmarks.md §Claims.
//!
//! Measured (reference constants, 160×120): mIoU 0.511, localization 0.532 over 62 pairs in
//! all; the 16 pairs of whole objects alone reach mIoU 0.921 and localization 0.875, the 35 of
//! parts 0.407 / 0.429, the 11 of subparts 0.245 / 0.364. Parts and subparts score low for two
//! reasons that are the protocol's, not the chain's:
//! - The 30 px mean filter is LangSplat's for ~1000 px images and blurs a 3 px lamp pole away at
//!   160×120. With a 5 px filter localization reaches 0.97 here; on `small` (320×240) a 10 px
//!   filter localizes 0.99 of the pairs, and with the filters off 0.98.
//! - The segmentation threshold keeps every pixel above 70 % of the map's range. In the
//!   generator's embedding space (the synth params' doc) a part's siblings have text cosine
//!   ≈ 0.67 to it and the canonical negatives ≈ 0.41, so a sibling's relevancy normalizes to
//!   ≈ 0.78 and enters the mask: the "lamp pole" mask is the whole lamp. With the filters off
//!   the clean `small` scene still has mIoU 0.51, so resolution does not explain it.
//!
//! At 480×360, where the 30 px filter is in proportion as at LERF's ~1000 px, the same clean
//! scene localizes 0.936 of its 62 pairs with the reference constants (mIoU 0.521). With
//! embeddings the protocol separates perfectly (mutually orthogonal texts, image feature =
//! text), no floaters, the filters and `pixel_norm` off, 160×120 reaches mIoU 0.743 and
//! localization 1.0: what remains is the rasterized boundary of parts a few pixels wide.
//! `pixel_norm` costs most where floaters are: it lifts a faint floater's few-percent
//! coverage of a background pixel to a full-strength feature (0.555 against 0.741 with those
//! embeddings and filters off).

use super::*;
use crate::stages::ingest::run_ingest;
use crate::stages::lift::run_lift;
use crate::stages::synth::scene::synthetic_scene;
use crate::stages::synth::{run_synth, scene_name};
use nrgs_schemas::DatasetName;
use nrgs_schemas::stage::{IngestParams, LiftParams};
use nrgs_schemas::synth::{EmbeddingParams, GeometryParams, NoiseParams, SynthParams, SynthPreset};
use nrgs_store::Store;

/// Generates one synthetic scene with `params` in a `memory://` store, ingests and lifts it and
/// evaluates the lift-only baseline with the reference constants.
async fn baseline_of(params: &SynthParams) -> (StageContext, Manifest, Manifest, SceneEvaluation) {
    let store = Store::open("memory://").unwrap();
    let dataset = DatasetName::new("synth").unwrap();
    run_synth(&store, &dataset, params, |_, _, _| {})
        .await
        .unwrap();
    let ctx = StageContext::new(store.clone());
    let gaussians = run_ingest(&ctx, &dataset, &scene_name(0), &IngestParams::default())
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
    (ctx, gaussians, lifted, evaluation)
}

#[tokio::test]
async fn tiny_synthetic_scene_without_noise_is_segmented_and_localized() {
    let params = SynthParams {
        preset: SynthPreset::Tiny,
        num_scenes: 1,
        noise: NoiseParams::none(),
        embedding: EmbeddingParams::legacy(),
        geometry: GeometryParams::legacy(),
        ..Default::default()
    };
    let (ctx, gaussians, lifted, evaluation) = baseline_of(&params).await;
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
    // The figures recorded before the calibrated generator existed (module doc).
    assert_eq!(evaluation.figures.num_pairs, 62);
    assert!(
        (evaluation.figures.miou - 0.5111).abs() < 5e-4,
        "{:?}",
        evaluation.figures
    );
    assert!(
        (evaluation.figures.localization_accuracy - 33.0 / 62.0).abs() < 1e-9,
        "{:?}",
        evaluation.figures
    );
    assert!(
        evaluation.figures.localization_accuracy > 0.4,
        "{:?}",
        evaluation.figures
    );
    // By granularity: the level of each query's node in the generated scene.
    let scene_truth = synthetic_scene(&params, &params.sizes(), 0);
    let level_of = |query: &str| {
        scene_truth
            .nodes
            .iter()
            .find(|node| node.name == query)
            .map(|node| node.level)
            .unwrap_or_else(|| panic!("query {query:?} is no node of the scene"))
    };
    let mut by_level = [(0.0f64, 0usize, 0usize); 3];
    for row in &evaluation.rows {
        let entry = &mut by_level[usize::from(level_of(&row.query)) - 1];
        entry.0 += row.iou;
        entry.1 += usize::from(row.hit);
        entry.2 += 1;
    }
    for (level, (iou, hits, pairs)) in by_level.iter().enumerate().rev() {
        eprintln!(
            "  queries of granularity {}: mIoU {:.4}, localization {:.4} over {pairs} pairs",
            level + 1,
            iou / *pairs.max(&1) as f64,
            *hits as f64 / *pairs.max(&1) as f64
        );
    }
    let (whole_iou, whole_hits, whole_pairs) = by_level[2];
    assert!(whole_pairs >= 10, "{by_level:?}");
    assert!(whole_iou / whole_pairs as f64 > 0.85, "{by_level:?}");
    assert!(whole_hits as f64 / whole_pairs as f64 > 0.8, "{by_level:?}");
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

/// The same clean scene rendered at 480×360, where LangSplat's 30 px mean filter is in
/// proportion to the objects as it is at LERF's ~1000 px: localization is then high with the
/// reference constants, and segmentation is where the embedding geometry puts it (the module
/// doc).
#[tokio::test]
async fn clean_tiny_scene_at_480_px_is_localized_with_the_reference_constants() {
    let params = SynthParams {
        preset: SynthPreset::Tiny,
        num_scenes: 1,
        width: Some(480),
        height: Some(360),
        noise: NoiseParams::none(),
        embedding: EmbeddingParams::legacy(),
        geometry: GeometryParams::legacy(),
        ..Default::default()
    };
    let (_, _, _, evaluation) = baseline_of(&params).await;
    eprintln!(
        "synthetic tiny at 480x360, noise 0, baseline: mIoU {:.4}, localization accuracy {:.4} \
         over {} pairs",
        evaluation.figures.miou,
        evaluation.figures.localization_accuracy,
        evaluation.figures.num_pairs
    );
    assert!(evaluation.figures.num_pairs >= 20, "{evaluation:?}");
    assert!(
        evaluation.figures.localization_accuracy > 0.9,
        "{:?}",
        evaluation.figures
    );
    assert!(evaluation.figures.miou > 0.45, "{:?}", evaluation.figures);
}
