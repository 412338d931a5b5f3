//! The `synth` subcommand: `nrgs-worker synth --preset tiny|small|lerf --scenes N --seed S
//! --store URL --dataset NAME [--<rate> X …] [--from-ply FILE --labels FILE]`.
//!
//! The binary wires [`SynthArgs`] and [`run_cli`] into its command enum.

use super::labelled::{labelled_scene, read_label_file, run_labelled};
use super::run_synth;
use crate::formats::ply::read_gaussian_ply;
use crate::formats::read_file;
use anyhow::Context;
use nrgs_schemas::synth::{EmbeddingParams, GeometryParams, SynthParams, SynthPreset};
use nrgs_schemas::{DatasetName, SceneName};
use nrgs_store::Store;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `nrgs-worker synth`. Unset rates keep the defaults of `NoiseParams`.
#[derive(Debug, Clone, clap::Args)]
pub struct SynthArgs {
    /// Size preset: tiny, small or lerf.
    #[arg(long, default_value = "tiny")]
    pub preset: SynthPreset,
    /// Number of scenes (synthetic mode).
    #[arg(long, default_value_t = 1)]
    pub scenes: u32,
    /// Seed; the same seed and parameters give the same bytes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Store URL (file:///abs/path, a folder, s3://bucket/prefix, memory://).
    #[arg(long, env = "NRGS_STORE", default_value = nrgs_store::DEFAULT_STORE_PATH)]
    pub store: String,
    /// Dataset name, e.g. synth-tiny.
    #[arg(long)]
    pub dataset: DatasetName,
    /// Scene name in labelled mode.
    #[arg(long, default_value = "scene_000")]
    pub scene: SceneName,
    /// Parameters as a JSON file (`SynthParams`); flags override it.
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Overrides the preset's Gaussians per scene.
    #[arg(long)]
    pub gaussians: Option<u32>,
    /// Overrides the preset's training views.
    #[arg(long)]
    pub train_views: Option<u32>,
    /// Overrides the preset's test views.
    #[arg(long)]
    pub test_views: Option<u32>,
    /// Overrides the preset's image width.
    #[arg(long)]
    pub width: Option<u32>,
    /// Overrides the preset's image height.
    #[arg(long)]
    pub height: Option<u32>,
    /// Rate of masks taking a wrong node's feature.
    #[arg(long)]
    pub wrong_node_rate: Option<f64>,
    /// Rate of masks taking the parent's or a child's feature.
    #[arg(long)]
    pub granularity_rate: Option<f64>,
    /// Rate of masks whose boundary is dilated or eroded.
    #[arg(long)]
    pub boundary_rate: Option<f64>,
    /// Largest boundary shift in pixels.
    #[arg(long)]
    pub boundary_max_px: Option<u32>,
    /// Rate of occluded fragments merged into their occluder.
    #[arg(long)]
    pub occlusion_merge_rate: Option<f64>,
    /// Rate of missing masks.
    #[arg(long)]
    pub missing_rate: Option<f64>,
    /// Sets every noise rate to 0 (before the rate flags apply).
    #[arg(long)]
    pub clean: bool,
    /// Multiplies every noise rate (capped at 1) and the largest boundary shift, before the
    /// rate flags apply: 2 is the noise study's "2× noise".
    #[arg(long)]
    pub noise_scale: Option<f64>,
    /// Embedding model: calibrated (CLIP's geometry, the default) or legacy (the generator
    /// before calibration, to reproduce old figures).
    #[arg(long, value_enum)]
    pub embedding: Option<Model>,
    /// Geometry of the PLY: calibrated (trained-3DGS statistics, the default) or legacy (the
    /// surface discs the ground truth is rendered from).
    #[arg(long, value_enum)]
    pub geometry: Option<Model>,
    /// Labelled mode: a 3DGS PLY.
    #[arg(long, requires = "labels")]
    pub from_ply: Option<PathBuf>,
    /// Labelled mode: `{"names": [...], "labels": [...], "parents": optional}`.
    #[arg(long, requires = "from_ply")]
    pub labels: Option<PathBuf>,
}

/// A named model of the generator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Model {
    Calibrated,
    Legacy,
}

impl SynthArgs {
    /// The parameters the flags describe.
    pub fn params(&self) -> anyhow::Result<SynthParams> {
        let mut params = match &self.params {
            Some(path) => {
                let bytes = read_file(path)?;
                serde_json::from_slice(&bytes)
                    .with_context(|| format!("{}: expected synth params json", path.display()))?
            }
            None => SynthParams::default(),
        };
        params.preset = self.preset;
        params.num_scenes = self.scenes;
        params.seed = self.seed;
        params.num_gaussians = self.gaussians.or(params.num_gaussians);
        params.num_train_views = self.train_views.or(params.num_train_views);
        params.num_test_views = self.test_views.or(params.num_test_views);
        params.width = self.width.or(params.width);
        params.height = self.height.or(params.height);
        match self.embedding {
            Some(Model::Calibrated) => params.embedding = EmbeddingParams::calibrated(),
            Some(Model::Legacy) => params.embedding = EmbeddingParams::legacy(),
            None => {}
        }
        match self.geometry {
            Some(Model::Calibrated) => params.geometry = GeometryParams::calibrated(),
            Some(Model::Legacy) => params.geometry = GeometryParams::legacy(),
            None => {}
        }
        if self.clean {
            params.noise = nrgs_schemas::synth::NoiseParams::none();
        }
        if let Some(scale) = self.noise_scale {
            params.noise = params.noise.scaled(scale);
        }
        let noise = &mut params.noise;
        let rates = [
            (&mut noise.wrong_node_rate, self.wrong_node_rate),
            (&mut noise.granularity_rate, self.granularity_rate),
            (&mut noise.boundary_rate, self.boundary_rate),
            (&mut noise.occlusion_merge_rate, self.occlusion_merge_rate),
            (&mut noise.missing_rate, self.missing_rate),
        ];
        for (target, value) in rates {
            if let Some(value) = value {
                *target = value;
            }
        }
        if let Some(px) = self.boundary_max_px {
            noise.boundary_max_px = px;
        }
        params.validate().map_err(anyhow::Error::msg)?;
        Ok(params)
    }
}

/// Runs the subcommand: generates the dataset and prints its summary as JSON.
pub async fn run_cli(args: SynthArgs) -> anyhow::Result<()> {
    let params = args.params()?;
    let store = Store::open(&args.store)?;
    let started = Instant::now();
    let bars = crate::cli::progress::Bars::new();
    let progress =
        |done: u64, total: u64, message: &str| bars.report("synth", done, total, message);
    let summary = match (&args.from_ply, &args.labels) {
        (Some(ply), Some(labels)) => {
            let ply_name = ply.display().to_string();
            let cloud = read_gaussian_ply(&read_file(ply)?, &ply_name)?;
            let labels_name = labels.display().to_string();
            let label_file = read_label_file(&read_file(labels)?, &labels_name)?;
            let scene = labelled_scene(cloud, &label_file, &labels_name)?;
            run_labelled(
                &store,
                &args.dataset,
                &args.scene,
                &scene,
                &params,
                progress,
            )
            .await?
        }
        _ => run_synth(&store, &args.dataset, &params, progress).await?,
    };
    let elapsed = started.elapsed().as_secs_f64();
    println!("{}", serde_json::to_string_pretty(&summary)?);
    eprintln!(
        "synth: {} files, {:.1} MB in {elapsed:.2} s on {} threads",
        summary.num_files,
        summary.num_bytes as f64 / 1e6,
        rayon::current_num_threads()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Command {
        #[command(flatten)]
        args: SynthArgs,
    }

    fn parse(line: &[&str]) -> Result<SynthArgs, clap::Error> {
        Command::try_parse_from(std::iter::once("synth").chain(line.iter().copied()))
            .map(|c| c.args)
    }

    #[test]
    fn flags_become_params() {
        let args = parse(&[
            "--preset",
            "small",
            "--scenes",
            "4",
            "--seed",
            "9",
            "--dataset",
            "synth-small",
            "--missing-rate",
            "0.2",
            "--store",
            "memory://",
        ])
        .unwrap();
        let params = args.params().unwrap();
        assert_eq!(
            (params.preset, params.num_scenes, params.seed),
            (SynthPreset::Small, 4, 9)
        );
        assert_eq!(params.noise.missing_rate, 0.2);
        assert_eq!(
            params.noise.wrong_node_rate, 0.12,
            "unset rates keep their default"
        );
        let clean = parse(&["--dataset", "d", "--clean", "--granularity-rate", "0.3"]).unwrap();
        let noise = clean.params().unwrap().noise;
        assert_eq!((noise.wrong_node_rate, noise.granularity_rate), (0.0, 0.3));
        assert!(parse(&["--dataset", "d", "--preset", "huge"]).is_err());
        assert!(parse(&["--dataset", "../x"]).is_err());
        assert!(
            parse(&["--dataset", "d", "--from-ply", "a.ply"]).is_err(),
            "needs --labels"
        );
        let bad = parse(&["--dataset", "d", "--missing-rate", "2"]).unwrap();
        assert!(
            bad.params()
                .unwrap_err()
                .to_string()
                .contains("noise.missing_rate")
        );
    }

    #[test]
    fn the_command_writes_a_dataset() {
        let folder = tempfile::tempdir().unwrap();
        let store = folder.path().display().to_string();
        let args = parse(&[
            "--dataset",
            "d",
            "--store",
            &store,
            "--gaussians",
            "2000",
            "--train-views",
            "2",
            "--test-views",
            "1",
            "--width",
            "48",
            "--height",
            "32",
        ])
        .unwrap();
        let runtime = tokio::runtime::Builder::new_current_thread()
            .build()
            .unwrap();
        runtime.block_on(run_cli(args)).unwrap();
        let scene = folder.path().join("datasets/d/scene_000");
        for file in [
            "point_cloud.ply",
            "sparse/0/cameras.bin",
            "sparse/0/images.bin",
            "test.txt",
        ] {
            assert!(scene.join(file).is_file(), "{file}");
        }
        assert!(
            folder
                .path()
                .join("datasets/d/text_embeddings.parquet")
                .is_file()
        );
    }
}
