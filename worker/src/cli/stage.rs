//! `nrgs-worker stage <ingest|lift|regularize|evaluate> --store URL --dataset D --scene S`: runs
//! one stage of one scene locally, without a coordinator, and prints the manifest's key and summary.

use crate::cli::progress::Bars;
use crate::stages::{StageContext, ingest, lift, regularize};
use anyhow::{Context, Result};
use nrgs_schemas::stage::{FeaturePrecision, IngestParams, LiftParams, RegularizeParams, Variant};
use nrgs_schemas::{DatasetName, SceneName};
use std::sync::Arc;

/// Where a stage reads and writes.
#[derive(Debug, clap::Args)]
pub struct SceneArgs {
    /// Object store URL: a folder path, file:///abs, s3://bucket/prefix or memory://.
    #[arg(long, env = "NRGS_STORE", default_value = nrgs_store::DEFAULT_STORE_PATH)]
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

/// The regularize params a user sets on the command line; the rest keep their defaults.
#[derive(Debug, Default, clap::Args)]
pub struct RegularizeArgs {
    /// Temperature of the variance weight p = exp(−γ ṽ); 0 weights all Gaussians equally.
    #[arg(long)]
    pub gamma: Option<f64>,
    /// Weight of the cosine term.
    #[arg(long)]
    pub lambda_cos: Option<f64>,
    /// shared (one MLP conditioned on the level) or independent (one MLP per level).
    #[arg(long, value_parser = ["shared", "independent"])]
    pub variant: Option<String>,
    /// Turn the variance weighting off (the equal-weight ablation).
    #[arg(long)]
    pub no_variance_weighting: bool,
    #[arg(long)]
    pub seed: Option<u64>,
    #[arg(long)]
    pub epochs: Option<u32>,
    #[arg(long)]
    pub batch_size: Option<u32>,
    #[arg(long)]
    pub hidden_width: Option<u32>,
    #[arg(long)]
    pub num_blocks: Option<u32>,
    /// Fourier frequencies of the positional encoding (0: the normalized position only).
    #[arg(long)]
    pub pe_frequencies: Option<u32>,
    #[arg(long)]
    pub learning_rate: Option<f64>,
}

impl RegularizeArgs {
    /// The params: defaults overridden by what was given.
    pub fn params(&self) -> RegularizeParams {
        let defaults = RegularizeParams::default();
        RegularizeParams {
            gamma: self.gamma.unwrap_or(defaults.gamma),
            lambda_cos: self.lambda_cos.unwrap_or(defaults.lambda_cos),
            variant: match self.variant.as_deref() {
                Some("independent") => Variant::Independent,
                _ => defaults.variant,
            },
            variance_weighted: !self.no_variance_weighting,
            seed: self.seed.unwrap_or(defaults.seed),
            epochs: self.epochs.unwrap_or(defaults.epochs),
            batch_size: self.batch_size.unwrap_or(defaults.batch_size),
            hidden_width: self.hidden_width.unwrap_or(defaults.hidden_width),
            num_blocks: self.num_blocks.unwrap_or(defaults.num_blocks),
            pe_frequencies: self.pe_frequencies.unwrap_or(defaults.pe_frequencies),
            learning_rate: self.learning_rate.unwrap_or(defaults.learning_rate),
            ..defaults
        }
    }
}

/// Runs a stage command.
pub async fn run(command: StageCommand) -> Result<()> {
    match command {
        StageCommand::Ingest { scene } => {
            let store = nrgs_store::Store::open(&scene.store)?;
            let ctx = StageContext::new(store).with_progress(Arc::new(Bars::new()).callback());
            let manifest =
                ingest::run_ingest(&ctx, &scene.dataset, &scene.scene, &IngestParams::default())
                    .await
                    .with_context(|| format!("ingest {}/{}", scene.dataset, scene.scene))?;
            print_manifest(&manifest)?;
        }
        StageCommand::Lift { scene, f32 } => {
            let store = nrgs_store::Store::open(&scene.store)?;
            let ctx = StageContext::new(store).with_progress(Arc::new(Bars::new()).callback());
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
        StageCommand::Regularize { scene, params } => {
            let store = nrgs_store::Store::open(&scene.store)?;
            let ctx = StageContext::new(store).with_progress(Arc::new(Bars::new()).callback());
            let name = format!("{}/{}", scene.dataset, scene.scene);
            let gaussians =
                ingest::run_ingest(&ctx, &scene.dataset, &scene.scene, &IngestParams::default())
                    .await
                    .with_context(|| format!("ingest {name}"))?;
            let lifted = lift::run_lift(&ctx, &gaussians, &LiftParams::default())
                .await
                .with_context(|| format!("lift {name}"))?;
            let manifest = regularize::run_regularize(&ctx, &gaussians, &lifted, &params.params())
                .await
                .with_context(|| format!("regularize {name}"))?;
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

fn print_manifest(manifest: &nrgs_schemas::Manifest) -> Result<()> {
    println!("{}", manifest.location.manifest_key());
    println!("{}", serde_json::to_string_pretty(&manifest.summary)?);
    Ok(())
}
