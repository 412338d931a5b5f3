//! Flags several commands share: where a scene is, and the regularize params a user sets.

use nrgs_schemas::stage::{RegularizeParams, Variant};
use nrgs_schemas::{DatasetName, SceneName};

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
