//! `nrgs-worker stage <ingest|lift> --store URL --dataset D --scene S`: runs one stage of one
//! scene locally, without a coordinator, and prints the manifest's key and summary.

use crate::stages::{StageContext, ingest};
use anyhow::{Context, Result};
use nrgs_schemas::stage::IngestParams;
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
            println!("{}", manifest.location.manifest_key());
            println!("{}", serde_json::to_string_pretty(&manifest.summary)?);
        }
    }
    Ok(())
}
