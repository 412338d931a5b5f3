//! `nrgs-worker stage <ingest|lift|regularize|evaluate> --store URL --dataset D --scene S`: runs
//! one stage of one scene locally, without a coordinator, and prints the manifest's key and
//! summary. The stages it needs first come from the scene's plan, as a coordinator would run
//! them.

use crate::cli::args::{RegularizeArgs, SceneArgs};
use crate::cli::progress::Bars;
use crate::stages::StageContext;
use crate::stages::dispatch::run_job;
use anyhow::{Context, Result, bail};
use nrgs_schemas::api::BASELINE_TRIAL;
use nrgs_schemas::plan::{self, PlannedTrial, SceneFiles, SceneParams};
use nrgs_schemas::stage::{
    EvaluateParams, FeaturePrecision, IngestParams, LiftParams, RegularizeParams,
};
use nrgs_schemas::{Manifest, Stage};
use nrgs_store::Store;
use std::sync::Arc;

/// The stages that run from the command line.
#[derive(Debug, clap::Subcommand)]
pub enum StageCommand {
    /// Read point_cloud.ply and the cameras into the gaussians artifact.
    Ingest {
        #[command(flatten)]
        scene: SceneArgs,
    },
    /// Lift the LangSplat features of the training views onto the Gaussians (runs ingest
    /// first when its artifact is not there yet).
    Lift {
        #[command(flatten)]
        scene: SceneArgs,
        /// Store the lifted features as float32 instead of float16.
        #[arg(long)]
        f32: bool,
    },
    /// Train the NRGS MLP on the lifted features and write the regularized features (runs
    /// ingest and lift first when their artifacts are not there yet).
    Regularize {
        #[command(flatten)]
        scene: SceneArgs,
        #[command(flatten)]
        params: RegularizeArgs,
    },
    /// Evaluate a scene's features with the LangSplat protocol (runs ingest and lift first
    /// when their artifacts are not there yet).
    Evaluate(crate::cli::evaluate::EvaluateArgs),
}

/// Runs a stage command.
pub async fn run(command: StageCommand) -> Result<()> {
    match command {
        StageCommand::Ingest { scene } => {
            let manifest = run_planned(&scene, &LiftParams::default(), None, Stage::Ingest).await?;
            print_manifest(&manifest)?;
        }
        StageCommand::Lift { scene, f32 } => {
            let params = LiftParams {
                precision: if f32 {
                    FeaturePrecision::F32
                } else {
                    FeaturePrecision::F16
                },
                ..Default::default()
            };
            let manifest = run_planned(&scene, &params, None, Stage::Lift).await?;
            print_manifest(&manifest)?;
        }
        StageCommand::Regularize { scene, params } => {
            let params = params.params();
            // Refused before the stages it needs run: a width of 10^8 would otherwise be
            // found out only after ingest and lift, or not at all (an allocation abort).
            params
                .validate()
                .map_err(|problem| anyhow::anyhow!("regularize params: {problem}"))?;
            let manifest = run_planned(
                &scene,
                &LiftParams::default(),
                Some(params),
                Stage::Regularize,
            )
            .await?;
            println!("{}", manifest.location.manifest_key());
            let mut summary = manifest.summary.clone();
            if let Some(object) = summary.as_object_mut() {
                object.remove("training_log");
            }
            println!("{}", serde_json::to_string_pretty(&summary)?);
        }
        StageCommand::Evaluate(args) => crate::cli::evaluate::run(args).await?,
    }
    Ok(())
}

/// Runs the jobs the plan of a scene (`nrgs_schemas::plan`, the coordinator's) gives, in its
/// order and through the runner a worker uses, up to the first job of `target`; returns that
/// job's manifest. Committed artifacts are cache hits.
async fn run_planned(
    scene: &SceneArgs,
    lift: &LiftParams,
    regularize: Option<RegularizeParams>,
    target: Stage,
) -> Result<Manifest> {
    let store = Store::open(&scene.store)?;
    let ctx = StageContext::new(store).with_progress(Arc::new(Bars::new()).callback());
    let trial = PlannedTrial {
        name: regularize
            .as_ref()
            .map_or_else(|| BASELINE_TRIAL.to_string(), RegularizeParams::trial_name),
        params: regularize,
    };
    let params = SceneParams {
        ingest: &IngestParams::default(),
        lift,
        evaluate: &EvaluateParams::default(),
    };
    // The files' digests enter the cache keys as the coordinator's do; a synthetic dataset
    // (one with its synth_params.json) has none: its files follow from its params.
    let synth_params = format!("datasets/{}/synth_params.json", scene.dataset);
    let files = if ctx.store.head(&synth_params).await?.is_some() {
        SceneFiles::default()
    } else {
        nrgs_store::dataset_files::scene_files(&ctx.store, &scene.dataset, &scene.scene).await?
    };
    for job in plan::scene_jobs(&scene.dataset, &scene.scene, params, &[trial], &files) {
        let output = run_job(&ctx, &job.spec)
            .await
            .with_context(|| format!("{} {}/{}", job.spec.stage, scene.dataset, scene.scene))?;
        if job.spec.stage == target {
            return Ok(output.manifest);
        }
    }
    bail!("the plan of a scene has no {target} job")
}

fn print_manifest(manifest: &nrgs_schemas::Manifest) -> Result<()> {
    println!("{}", manifest.location.manifest_key());
    println!("{}", serde_json::to_string_pretty(&manifest.summary)?);
    Ok(())
}
