//! `nrgs-worker stage <ingest|lift|evaluate> --store URL --dataset D --scene S`: runs one stage of one
//! scene locally, without a coordinator, and prints the manifest's key and summary.

use crate::stages::{StageContext, ingest, lift};
use anyhow::{Context, Result};
use nrgs_schemas::stage::{FeaturePrecision, IngestParams, LiftParams};
use nrgs_schemas::{DatasetName, SceneName};

/// Where a stage reads and writes.
#[derive(Debug, clap::Args)]
pub struct SceneArgs {
    /// Object store URL: a folder path, file:///abs, s3://bucket/prefix or memory://.
    #[arg(long, env = "NRGS_STORE", default_value = crate::store::DEFAULT_STORE_PATH)]
    pub store: String,
    #[arg(long)]
    pub dataset: DatasetName,
    #[arg(long)]
    pub scene: SceneName,
}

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
    /// Evaluate a scene's features with the LangSplat protocol (runs ingest and lift first
    /// when their artifacts are not there yet).
    Evaluate(crate::cli::evaluate::EvaluateArgs),
}

/// Runs a stage command.
pub async fn run(command: StageCommand) -> Result<()> {
    match command {
        StageCommand::Ingest { scene } => {
            let store = crate::store::Store::open(&scene.store)?;
            let ctx = StageContext::new(store);
            let manifest =
                ingest::run_ingest(&ctx, &scene.dataset, &scene.scene, &IngestParams::default())
                    .await
                    .with_context(|| format!("ingest {}/{}", scene.dataset, scene.scene))?;
            print_manifest(&manifest)?;
        }
        StageCommand::Lift { scene, f32 } => {
            let store = crate::store::Store::open(&scene.store)?;
            let ctx = StageContext::new(store);
            let gaussians =
                ingest::run_ingest(&ctx, &scene.dataset, &scene.scene, &IngestParams::default())
                    .await
                    .with_context(|| format!("ingest {}/{}", scene.dataset, scene.scene))?;
            let params = LiftParams {
                precision: if f32 {
                    FeaturePrecision::F32
                } else {
                    FeaturePrecision::F16
                },
                ..Default::default()
            };
            let manifest = lift::run_lift(&ctx, &gaussians, &params)
                .await
                .with_context(|| format!("lift {}/{}", scene.dataset, scene.scene))?;
            print_manifest(&manifest)?;
        }
        StageCommand::Evaluate(args) => crate::cli::evaluate::run(args).await?,
    }
    Ok(())
}

fn print_manifest(manifest: &nrgs_schemas::Manifest) -> Result<()> {
    println!("{}", manifest.location.manifest_key());
    println!("{}", serde_json::to_string_pretty(&manifest.summary)?);
    Ok(())
}
