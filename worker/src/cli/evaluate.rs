//! `nrgs-worker stage evaluate --store URL --dataset D --scene S --features lifted|<trial>
//! [--json] [--dump-relevancy DIR]`: evaluates one scene's features with the LangSplat protocol
//! (running ingest, lift and, for a trial, regularize first when their artifacts are missing)
//! and prints the figures.

use crate::cli::args::{RegularizeArgs, SceneArgs};
use crate::stages::evaluate::{
    BASELINE_TRIAL, EvaluateOptions, run_evaluate_with, scene_evaluation,
};
use crate::stages::{StageContext, ingest, lift, regularize};
use anyhow::{Context, Result, bail};
use nrgs_schemas::Manifest;
use nrgs_schemas::stage::{EvaluateParams, IngestParams, LiftParams, RegularizeParams};
use std::path::PathBuf;

/// Arguments of `stage evaluate`.
#[derive(Debug, clap::Args)]
pub struct EvaluateArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// `lifted` (the lift-only baseline) or a trial name as the coordinator writes them,
    /// `g<gamma>_l<lambda_cos>_<shared|independent>[_unweighted][_s<seed>]` (e.g.
    /// `g3_l1_shared_s0`): its regularized artifact is read, or trained first when missing,
    /// with the other regularize params from the flags below. With `--features-manifest` the
    /// name is only the label of the results.
    #[arg(long, default_value = "lifted")]
    pub features: String,
    /// Store key of the manifest of a regularized artifact to evaluate instead of the one the
    /// trial name gives.
    #[arg(long)]
    pub features_manifest: Option<String>,
    /// The regularize params a trial name does not carry (epochs, width, ...).
    #[command(flatten)]
    pub regularize: RegularizeArgs,
    /// Edge of the mean filter in pixels (the reference protocol: 30).
    #[arg(long)]
    pub box_filter_size: Option<u32>,
    /// Edge of the majority filter in pixels (the reference protocol: 7).
    #[arg(long)]
    pub majority_filter_size: Option<u32>,
    /// Do not L2-normalize rendered pixels (OccamLGS's own evaluation).
    #[arg(long)]
    pub no_pixel_norm: bool,
    /// Also render the Gaussians the lift pruned.
    #[arg(long)]
    pub include_pruned: bool,
    /// Which views are scored: `nrgs` (the paper's: labelled test views only) or `langsplat`
    /// (every labelled view, lifted or not). The coordinator takes it from the dataset.
    #[arg(long, default_value = "nrgs")]
    pub protocol: nrgs_schemas::stage::Protocol,
    /// Print the scene figures and per-query rows as JSON.
    #[arg(long)]
    pub json: bool,
    /// Write the raw relevancy maps, GT masks and results.json into this folder.
    #[arg(long)]
    pub dump_relevancy: Option<PathBuf>,
}

async fn read_features_manifest(store: &nrgs_store::Store, key: &str) -> Result<Manifest> {
    let bytes = store
        .get(key)
        .await
        .with_context(|| format!("read {key}"))?;
    let manifest: Manifest = serde_json::from_slice(&bytes)
        .with_context(|| format!("{key}: expected an artifact manifest"))?;
    // Validate it the way every reader does.
    nrgs_store::artifact::require_manifest(store, &manifest.location)
        .await
        .with_context(|| format!("{key}: not a committed manifest"))
}

/// The regularize params of a trial name; the flags give the fields the name does not carry
/// and may not repeat the ones it does.
fn trial_params(trial: &str, flags: &RegularizeArgs) -> Result<RegularizeParams> {
    if flags.gamma.is_some()
        || flags.lambda_cos.is_some()
        || flags.variant.is_some()
        || flags.no_variance_weighting
        || flags.seed.is_some()
    {
        bail!(
            "--features {trial}: the trial name sets gamma, lambda_cos, the variant, the \
             weighting and the seed; drop --gamma, --lambda-cos, --variant, \
             --no-variance-weighting and --seed"
        );
    }
    RegularizeParams::from_trial_name(trial, &flags.params())
        .map_err(|message| anyhow::anyhow!("--features {trial}: {message}, or `lifted`"))
}

/// The scene's gaussians and lifted artifacts, made first when missing (cache hits otherwise),
/// for the commands that read a scene's features.
pub(crate) async fn ingest_and_lift(
    ctx: &StageContext,
    scene: &SceneArgs,
) -> Result<(Manifest, Manifest)> {
    let label = format!("{}/{}", scene.dataset, scene.scene);
    let gaussians = ingest::run_ingest(ctx, &scene.dataset, &scene.scene, &IngestParams::default())
        .await
        .with_context(|| format!("ingest {label}"))?;
    let lifted = lift::run_lift(ctx, &gaussians, &LiftParams::default())
        .await
        .with_context(|| format!("lift {label}"))?;
    Ok((gaussians, lifted))
}

/// A trial's regularized artifact (the name gives its params, the flags the rest), trained
/// first when missing.
pub(crate) async fn trial_features(
    ctx: &StageContext,
    scene: &SceneArgs,
    (gaussians, lifted): (&Manifest, &Manifest),
    trial: &str,
    flags: &RegularizeArgs,
) -> Result<Manifest> {
    let params = trial_params(trial, flags)?;
    regularize::run_regularize(ctx, gaussians, lifted, &params)
        .await
        .with_context(|| {
            format!(
                "regularize {}/{} for trial {trial}",
                scene.dataset, scene.scene
            )
        })
}

/// Runs `stage evaluate`.
pub async fn run(args: EvaluateArgs) -> Result<()> {
    let scene = &args.scene;
    let store = nrgs_store::Store::open(&scene.store)?;
    let ctx = StageContext::new(store.clone())
        .with_progress(std::sync::Arc::new(crate::cli::progress::Bars::new()).callback());
    let (gaussians, lifted) = ingest_and_lift(&ctx, scene).await?;
    let (features, trial) = match (args.features.as_str(), &args.features_manifest) {
        ("lifted", None) => (lifted.clone(), BASELINE_TRIAL.to_string()),
        ("lifted", Some(_)) => bail!("--features lifted takes no --features-manifest"),
        (trial, Some(key)) => (
            read_features_manifest(&store, key).await?,
            trial.to_string(),
        ),
        (trial, None) => (
            trial_features(&ctx, scene, (&gaussians, &lifted), trial, &args.regularize).await?,
            trial.to_string(),
        ),
    };
    let defaults = EvaluateParams::default();
    let params = EvaluateParams {
        pixel_norm: !args.no_pixel_norm,
        include_pruned: args.include_pruned,
        protocol: args.protocol,
        box_filter_size: args.box_filter_size.unwrap_or(defaults.box_filter_size),
        majority_filter_size: args
            .majority_filter_size
            .unwrap_or(defaults.majority_filter_size),
        ..defaults
    };
    let options = EvaluateOptions {
        dump_dir: args.dump_relevancy.clone(),
        ..Default::default()
    };
    let manifest = run_evaluate_with(
        &ctx, &gaussians, &lifted, &features, &trial, &params, &options,
    )
    .await
    .with_context(|| format!("evaluate {}/{}", scene.dataset, scene.scene))?;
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
    use crate::stages::evaluate::test_support::{names, put_scene};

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
            regularize: RegularizeArgs::default(),
            box_filter_size: None,
            majority_filter_size: None,
            no_pixel_norm: false,
            include_pruned: false,
            protocol: Default::default(),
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
        put_scene(&nrgs_store::Store::open(&url).unwrap()).await;
        let dump = folder.path().join("dump");
        run(args(&url, "lifted", Some(dump.clone()))).await.unwrap();
        let results: Vec<serde_json::Value> =
            serde_json::from_slice(&std::fs::read(dump.join("results.json")).unwrap()).unwrap();
        assert_eq!(results.len(), 4);
        assert!(results.iter().all(|r| r["hit"] == true), "{results:?}");
        for name in ["relevancy_frame_00101_1_2.npy", "gt_frame_00101_0.npy"] {
            assert!(dump.join(name).exists(), "{name}");
        }
        let error = format!("{:#}", run(args(&url, "g3_l1", None)).await.unwrap_err());
        assert!(error.contains("expected g<gamma>_l<lambda_cos>"), "{error}");
        let mut repeated = args(&url, "g3_l1_shared_s0", None);
        repeated.regularize.gamma = Some(1.0);
        let error = format!("{:#}", run(repeated).await.unwrap_err());
        assert!(error.contains("drop --gamma"), "{error}");
    }

    #[tokio::test]
    async fn a_trial_name_trains_its_regularized_features_once_then_reads_them() {
        let folder = tempfile::tempdir().unwrap();
        let url = folder.path().display().to_string();
        let store = nrgs_store::Store::open(&url).unwrap();
        put_scene(&store).await;
        let mut trial = args(&url, "g0_l1_independent_unweighted_s4", None);
        trial.regularize.epochs = Some(2);
        trial.box_filter_size = Some(3);
        run(trial).await.unwrap();
        let keys = async || -> Vec<String> {
            let objects = store.list("artifacts").await.unwrap();
            objects
                .iter()
                .map(|meta| meta.location.to_string())
                .collect()
        };
        let evaluations = keys().await;
        let regularized: Vec<_> = evaluations
            .iter()
            .filter(|key| key.contains("/regularized/") && key.ends_with("/manifest.json"))
            .collect();
        assert_eq!(regularized.len(), 1, "{evaluations:?}");
        let manifest: Manifest =
            serde_json::from_slice(&store.get(regularized[0]).await.unwrap()).unwrap();
        let params: RegularizeParams = serde_json::from_value(manifest.params.clone()).unwrap();
        assert_eq!(
            (
                params.gamma,
                params.lambda_cos,
                params.variant,
                params.variance_weighted
            ),
            (0.0, 1.0, nrgs_schemas::stage::Variant::Independent, false)
        );
        assert_eq!((params.seed, params.epochs), (4, 2));
        // The second evaluation of the same trial finds the artifact instead of training again.
        let mut again = args(&url, "g0_l1_independent_unweighted_s4", None);
        again.regularize.epochs = Some(2);
        run(again).await.unwrap();
        let after = keys().await;
        let count = |keys: &[String]| keys.iter().filter(|k| k.contains("/regularized/")).count();
        assert_eq!(count(&after), count(&evaluations));
    }

    /// The dump is what an external check needs: `tests/python/langsplat_check.py` recomputes
    /// the LangSplat metrics from the dumped raw relevancy with OpenCV (its `filter2D` mean
    /// filter, its `fillPoly` GT masks from the label files) and must find the same levels,
    /// IoUs and hits as `results.json`, on a noisy synthetic `tiny` scene.
    #[tokio::test]
    async fn dumped_relevancy_gives_the_same_results_under_opencv() {
        use crate::formats::test_support::{python_has, python_script};
        if !python_has("cv2, numpy") {
            return;
        }
        let folder = tempfile::tempdir().unwrap();
        let root = folder.path().join("store");
        let url = root.display().to_string();
        let store = nrgs_store::Store::open(&url).unwrap();
        let dataset = nrgs_schemas::DatasetName::new("synth").unwrap();
        let params = nrgs_schemas::synth::SynthParams {
            seed: 3,
            ..Default::default()
        };
        crate::stages::synth::run_synth(&store, &dataset, &params, |_, _, _| {})
            .await
            .unwrap();
        let scene = crate::stages::synth::scene_name(0);
        let dump = folder.path().join("dump");
        let mut evaluate = args(&url, "lifted", Some(dump.clone()));
        evaluate.scene.dataset = dataset.clone();
        evaluate.scene.scene = scene.clone();
        run(evaluate).await.unwrap();
        let labels = root.join(format!("datasets/{dataset}/{scene}/label"));
        let output = std::process::Command::new("python3")
            .arg(python_script("langsplat_check.py"))
            .arg(&dump)
            .arg(&labels)
            .output()
            .unwrap();
        let report = String::from_utf8_lossy(&output.stdout);
        assert!(
            output.status.success(),
            "{report}{}",
            String::from_utf8_lossy(&output.stderr)
        );
        let report: serde_json::Value = serde_json::from_str(&report).unwrap();
        eprintln!(
            "OpenCV agrees on {} pairs (mIoU {}, localization {}, {} near ties)",
            report["pairs"],
            report["miou"][1],
            report["localization_accuracy"][1],
            report["near_ties"]
        );
        assert!(report["pairs"].as_u64().unwrap() >= 20, "{report}");
    }
}
