//! `nrgs-worker stage evaluate --store URL --dataset D --scene S --features lifted [--json]
//! [--dump-relevancy DIR]`: evaluates one scene's features with the LangSplat protocol
//! (running ingest and lift first when their artifacts are missing) and prints the figures.

use crate::cli::stage::SceneArgs;
use crate::stages::evaluate::{
    BASELINE_TRIAL, EvaluateOptions, run_evaluate_with, scene_evaluation,
};
use crate::stages::{StageContext, ingest, lift};
use anyhow::{Context, Result, bail};
use nrgs_schemas::Manifest;
use nrgs_schemas::stage::{EvaluateParams, IngestParams, LiftParams};
use std::path::PathBuf;

/// Arguments of `stage evaluate`.
#[derive(Debug, clap::Args)]
pub struct EvaluateArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// `lifted` (the lift-only baseline) or the name of a trial whose regularized artifact
    /// `--features-manifest` names.
    #[arg(long, default_value = "lifted")]
    pub features: String,
    /// Store key of the manifest of a regularized artifact to evaluate (with `--features
    /// <trial>`).
    #[arg(long)]
    pub features_manifest: Option<String>,
    /// Do not L2-normalize rendered pixels (OccamLGS's own evaluation).
    #[arg(long)]
    pub no_pixel_norm: bool,
    /// Also render the Gaussians the lift pruned.
    #[arg(long)]
    pub include_pruned: bool,
    /// Print the scene figures and per-query rows as JSON.
    #[arg(long)]
    pub json: bool,
    /// Write the raw relevancy maps, GT masks and results.json into this folder.
    #[arg(long)]
    pub dump_relevancy: Option<PathBuf>,
}

async fn read_features_manifest(store: &crate::store::Store, key: &str) -> Result<Manifest> {
    let bytes = store
        .get(key)
        .await
        .with_context(|| format!("read {key}"))?;
    let manifest: Manifest = serde_json::from_slice(&bytes)
        .with_context(|| format!("{key}: expected an artifact manifest"))?;
    // Validate it the way every reader does.
    crate::store::artifact::require_manifest(store, &manifest.location)
        .await
        .with_context(|| format!("{key}: not a committed manifest"))
}

/// Runs `stage evaluate`.
pub async fn run(args: EvaluateArgs) -> Result<()> {
    let scene = &args.scene;
    let store = crate::store::Store::open(&scene.store)?;
    let ctx = StageContext::new(store.clone())
        .with_progress(std::sync::Arc::new(crate::cli::progress::Bars::new()).callback());
    let label = format!("{}/{}", scene.dataset, scene.scene);
    let gaussians =
        ingest::run_ingest(&ctx, &scene.dataset, &scene.scene, &IngestParams::default())
            .await
            .with_context(|| format!("ingest {label}"))?;
    let lifted = lift::run_lift(&ctx, &gaussians, &LiftParams::default())
        .await
        .with_context(|| format!("lift {label}"))?;
    let (features, trial) = match (args.features.as_str(), &args.features_manifest) {
        ("lifted", None) => (lifted.clone(), BASELINE_TRIAL.to_string()),
        ("lifted", Some(_)) => bail!("--features lifted takes no --features-manifest"),
        (trial, Some(key)) => (
            read_features_manifest(&store, key).await?,
            trial.to_string(),
        ),
        (trial, None) => bail!(
            "--features {trial}: expected --features-manifest KEY naming its regularized artifact"
        ),
    };
    let params = EvaluateParams {
        pixel_norm: !args.no_pixel_norm,
        include_pruned: args.include_pruned,
        ..Default::default()
    };
    let options = EvaluateOptions {
        dump_dir: args.dump_relevancy.clone(),
    };
    let manifest = run_evaluate_with(
        &ctx, &gaussians, &lifted, &features, &trial, &params, &options,
    )
    .await
    .with_context(|| format!("evaluate {label}"))?;
    let evaluation = scene_evaluation(&manifest)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&evaluation)?);
    } else {
        println!("{}", manifest.location.manifest_key());
        println!(
            "scene {} trial {}: mIoU {:.4}, localization accuracy {:.4} over {} (frame, query) \
             pairs; pixel_norm {}",
            evaluation.scene,
            evaluation.trial,
            evaluation.figures.miou,
            evaluation.figures.localization_accuracy,
            evaluation.figures.num_pairs,
            evaluation.pixel_norm
        );
        for row in &evaluation.rows {
            println!(
                "  {} {:>2} {:<24} seg level {} iou {:.4}  loc level {} hit {}",
                row.frame,
                row.query_index,
                row.query,
                row.seg_level,
                row.iou,
                row.loc_level,
                row.hit
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stages::evaluate::tests::{names, put_scene};

    fn args(store: &str, features: &str, dump: Option<PathBuf>) -> EvaluateArgs {
        let (dataset, scene) = names();
        EvaluateArgs {
            scene: SceneArgs {
                store: store.to_string(),
                dataset,
                scene,
            },
            features: features.to_string(),
            features_manifest: None,
            no_pixel_norm: false,
            include_pruned: false,
            json: true,
            dump_relevancy: dump,
        }
    }

    #[tokio::test]
    async fn stage_evaluate_runs_ingest_and_lift_first_and_dumps() {
        let folder = tempfile::tempdir().unwrap();
        let root = folder.path().join("store");
        std::fs::create_dir_all(&root).unwrap();
        let url = root.display().to_string();
        put_scene(&crate::store::Store::open(&url).unwrap()).await;
        let dump = folder.path().join("dump");
        run(args(&url, "lifted", Some(dump.clone()))).await.unwrap();
        let results: Vec<serde_json::Value> =
            serde_json::from_slice(&std::fs::read(dump.join("results.json")).unwrap()).unwrap();
        assert_eq!(results.len(), 4);
        assert!(results.iter().all(|r| r["hit"] == true), "{results:?}");
        for name in ["relevancy_frame_00101_1_2.npy", "gt_frame_00101_0.npy"] {
            assert!(dump.join(name).exists(), "{name}");
        }
        let error = run(args(&url, "g3_l1", None))
            .await
            .unwrap_err()
            .to_string();
        assert!(error.contains("--features-manifest"), "{error}");
    }
}
