//! `nrgs-worker export relevancy --store URL --dataset D --scene S --features lifted|<trial>
//! --query TEXT --out FILE.ply [--level 1|2|3] [--threshold T]`: the scene's own Gaussians as a
//! 3DGS PLY whose colours are the query's relevancy (turbo), for any 3DGS viewer (SuperSplat,
//! gsplat's viewer): what the features say, in 3D.
//!
//! Per Gaussian, the feature φ (L2-normalized; a zero feature, as a pruned Gaussian has in
//! the lifted artifact, counts as no relevancy) gives the LERF relevancy
//! r = sigmoid(τ (φ·t_q − max_j φ·t_neg_j)) with τ = 10 (docs/protocol.md §6); r is min–max
//! normalized over the Gaussians that have a feature, and the colour is turbo(normalized r),
//! written as the band-0 SH coefficient (f_dc = (rgb − ½) / C0) with no higher bands, so the
//! colour is the same from every side. `--level` picks the granularity; without it, the level
//! whose largest r is highest, as the evaluation chooses per frame. `--threshold` keeps only
//! the Gaussians whose normalized r reaches it (the evaluation's mask threshold is 0.4).

use crate::cli::args::{RegularizeArgs, SceneArgs};
use crate::cli::evaluate::{ingest_and_lift, trial_features};
use crate::eval::heatmap::turbo;
use crate::eval::relevancy::{PIXEL_NORM_EPSILON, relevancy};
use crate::gaussians::GaussianCloud;
use crate::stages::evaluate::{load_text_embeddings, read_feature_level};
use crate::stages::{StageContext, ingest};
use anyhow::{Context, Result, bail};
use nrgs_schemas::Manifest;
use nrgs_schemas::stage::EvaluateParams;
use nrgs_store::Store;
use rayon::prelude::*;
use std::path::PathBuf;

/// The band-0 SH constant: colour = ½ + C0 · f_dc.
pub const SH_C0: f32 = 0.282_094_8;

/// `nrgs-worker export …`.
#[derive(Debug, clap::Subcommand)]
pub enum ExportCommand {
    /// A scene's Gaussians coloured by a query's relevancy, as a 3DGS PLY.
    Relevancy(RelevancyArgs),
}

/// The arguments of `export relevancy`.
#[derive(Debug, clap::Args)]
pub struct RelevancyArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// `lifted` (the lift-only baseline) or a trial name (`g3_l1_shared_s0`), trained first
    /// when its artifact is missing, with the other regularize params from the flags.
    #[arg(long, default_value = "lifted")]
    pub features: String,
    #[command(flatten)]
    pub regularize: RegularizeArgs,
    /// The query: a text of the dataset's text embeddings.
    #[arg(long)]
    pub query: String,
    /// The granularity level 1, 2 or 3; default: the level with the highest relevancy.
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=3))]
    pub level: Option<u8>,
    /// Keep only the Gaussians whose normalized relevancy is at least this (0..=1).
    #[arg(long)]
    pub threshold: Option<f32>,
    /// The PLY to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// What an export computed.
#[derive(Debug, Clone, PartialEq)]
pub struct RelevancyCloud {
    /// The Gaussians kept, coloured.
    pub cloud: GaussianCloud,
    pub level: u8,
    /// Per kept Gaussian, its normalized relevancy.
    pub normalized: Vec<f32>,
    /// The raw relevancy range over the Gaussians with a feature.
    pub raw_range: (f32, f32),
    /// Gaussians of the scene, and of them those with no feature.
    pub num_gaussians: usize,
    pub num_without_feature: usize,
}

/// Per Gaussian, the raw relevancy of `query` (None for a zero feature).
fn raw_relevancy(
    features: &[f32],
    dim: usize,
    query: &[f32],
    negatives: &[(String, Vec<f32>)],
    temperature: f32,
) -> Vec<Option<f32>> {
    features
        .par_chunks_exact(dim)
        .map(|phi| {
            let norm = phi.iter().map(|v| v * v).sum::<f32>().sqrt();
            if norm <= PIXEL_NORM_EPSILON {
                return None;
            }
            let dot = |t: &[f32]| phi.iter().zip(t).map(|(a, b)| a * b).sum::<f32>() / norm;
            let negative_dots: Vec<f32> = negatives.iter().map(|(_, n)| dot(n)).collect();
            Some(relevancy(dot(query), &negative_dots, temperature))
        })
        .collect()
}

/// Colours the scene's Gaussians by the relevancy of `query` in `features` (a lifted or
/// regularized manifest) and keeps those at or above `threshold`.
pub async fn relevancy_cloud(
    store: &Store,
    gaussians: &Manifest,
    features: &Manifest,
    query: &str,
    level: Option<u8>,
    threshold: Option<f32>,
) -> Result<RelevancyCloud> {
    if let Some(t) = threshold
        && !(0.0..=1.0).contains(&t)
    {
        bail!("--threshold {t}: expected a value in 0..=1 (of the normalized relevancy)");
    }
    let (cloud, _) = ingest::load_gaussians(store, gaussians).await?;
    let n = cloud.len();
    let temperature = EvaluateParams::default().relevancy_temperature;
    let levels: Vec<u8> = match level {
        Some(level) => vec![level],
        None => vec![1, 2, 3],
    };
    let mut best: Option<(u8, Vec<Option<f32>>, f32)> = None;
    // Read once, at the first level's feature size (the same at every level).
    let mut embeddings = None;
    for level in levels {
        let (values, dim) = read_feature_level(store, features, level, n).await?;
        let texts = match embeddings.take() {
            Some(texts) => texts,
            None => load_text_embeddings(store, &gaussians.location.dataset, dim).await?,
        };
        let query_embedding = texts
            .query(query)
            .map_err(|message| anyhow::anyhow!("--query: {message}"))?;
        let raw = raw_relevancy(&values, dim, query_embedding, &texts.negatives, temperature);
        embeddings = Some(texts);
        let top = raw
            .iter()
            .flatten()
            .copied()
            .fold(f32::NEG_INFINITY, f32::max);
        if best.as_ref().is_none_or(|(_, _, best_top)| top > *best_top) {
            best = Some((level, raw, top));
        }
    }
    let Some((level, raw, _)) = best else {
        bail!("no level to read");
    };
    let with_feature: Vec<f32> = raw.iter().flatten().copied().collect();
    if with_feature.is_empty() {
        bail!(
            "{}: no gaussian has a feature at level {level}",
            features.location.prefix()
        );
    }
    let low = with_feature.iter().copied().fold(f32::INFINITY, f32::min);
    let high = with_feature
        .iter()
        .copied()
        .fold(f32::NEG_INFINITY, f32::max);
    let span = (high - low).max(f32::MIN_POSITIVE);
    let normalized: Vec<f32> = raw
        .iter()
        .map(|r| r.map_or(0.0, |r| ((r - low) / span).clamp(0.0, 1.0)))
        .collect();
    let keep: Vec<usize> = (0..n)
        .filter(|&i| threshold.is_none_or(|t| raw[i].is_some() && normalized[i] >= t))
        .collect();
    let mut out = GaussianCloud {
        sh_degree: 0,
        f_rest: Vec::new(),
        ..Default::default()
    };
    for &i in &keep {
        let rgb = turbo(normalized[i]);
        out.positions.push(cloud.positions[i]);
        out.f_dc
            .push(rgb.map(|c| (f32::from(c) / 255.0 - 0.5) / SH_C0));
        out.opacity_raw.push(cloud.opacity_raw[i]);
        out.scale_raw.push(cloud.scale_raw[i]);
        out.rotation_raw.push(cloud.rotation_raw[i]);
    }
    Ok(RelevancyCloud {
        cloud: out,
        level,
        normalized: keep.iter().map(|&i| normalized[i]).collect(),
        raw_range: (low, high),
        num_gaussians: n,
        num_without_feature: raw.iter().filter(|r| r.is_none()).count(),
    })
}

/// Runs `export relevancy`.
pub async fn run(args: RelevancyArgs) -> Result<()> {
    let scene = &args.scene;
    let store = Store::open(&scene.store)?;
    let ctx = StageContext::new(store.clone())
        .with_progress(std::sync::Arc::new(crate::cli::progress::Bars::new()).callback());
    let (gaussians, lifted) = ingest_and_lift(&ctx, scene).await?;
    let features = if args.features == "lifted" {
        lifted
    } else {
        trial_features(
            &ctx,
            scene,
            (&gaussians, &lifted),
            &args.features,
            &args.regularize,
        )
        .await?
    };
    let result = relevancy_cloud(
        &store,
        &gaussians,
        &features,
        &args.query,
        args.level,
        args.threshold,
    )
    .await?;
    let bytes = crate::formats::ply::write_gaussian_ply(&result.cloud);
    let temporary = args.out.with_extension("ply.partial");
    std::fs::write(&temporary, bytes)
        .and_then(|()| std::fs::rename(&temporary, &args.out))
        .with_context(|| format!("writing {}", args.out.display()))?;
    println!(
        "{}: {} of {} gaussians ({} without a feature), level {}, relevancy {:.4}..{:.4} \
         normalized to turbo colours, features {}",
        args.out.display(),
        result.cloud.len(),
        result.num_gaussians,
        result.num_without_feature,
        result.level,
        result.raw_range.0,
        result.raw_range.1,
        args.features
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::formats::test_support::python_has;
    use nrgs_schemas::DatasetName;
    use nrgs_schemas::synth::{SynthParams, SynthPreset, scene_name};

    #[tokio::test]
    async fn a_relevancy_ply_reads_back_with_the_scenes_gaussians() {
        let folder = tempfile::tempdir().unwrap();
        let root = folder.path().join("store");
        let store = Store::open(root.to_str().unwrap()).unwrap();
        let dataset = DatasetName::new("synth").unwrap();
        let params = SynthParams {
            preset: SynthPreset::Tiny,
            num_scenes: 1,
            num_gaussians: Some(3000),
            num_train_views: Some(6),
            num_test_views: Some(1),
            width: Some(80),
            height: Some(60),
            ..SynthParams::default()
        };
        crate::stages::synth::run_synth(&store, &dataset, &params, |_, _, _| {})
            .await
            .unwrap();
        let scene = SceneArgs {
            store: root.to_str().unwrap().to_string(),
            dataset: dataset.clone(),
            scene: scene_name(0),
        };
        let ctx = StageContext::new(store.clone());
        let (gaussians, lifted) = ingest_and_lift(&ctx, &scene).await.unwrap();
        let embeddings = load_text_embeddings(&store, &dataset, 512).await.unwrap();
        let query = embeddings.queries[0].0.clone();

        let all = relevancy_cloud(&store, &gaussians, &lifted, &query, None, None)
            .await
            .unwrap();
        assert_eq!(all.cloud.len(), 3000, "every gaussian of the scene");
        assert!((1..=3).contains(&all.level));
        let (low, high) = all.raw_range;
        assert!(0.0 < low && low < high && high < 1.0, "{low} {high}");
        assert!(all.normalized.contains(&0.0) && all.normalized.contains(&1.0));
        let bytes = crate::formats::ply::write_gaussian_ply(&all.cloud);
        let back = crate::formats::ply::read_gaussian_ply(&bytes, "relevancy.ply").unwrap();
        assert_eq!(back.len(), 3000);
        assert_eq!(back.sh_degree, 0);
        // The most relevant Gaussian is red-ish, the least near black (turbo's ends).
        let colour = |i: usize| back.f_dc[i].map(|c| 0.5 + SH_C0 * c);
        let hot = all.normalized.iter().position(|&t| t == 1.0).unwrap();
        let cold = all.normalized.iter().position(|&t| t == 0.0).unwrap();
        assert!(colour(hot)[0] > colour(hot)[2], "{:?}", colour(hot));
        assert!(colour(cold).iter().sum::<f32>() < 0.5, "{:?}", colour(cold));

        let kept = relevancy_cloud(&store, &gaussians, &lifted, &query, Some(2), Some(0.5))
            .await
            .unwrap();
        assert_eq!(kept.level, 2);
        assert!(
            !kept.cloud.is_empty() && kept.cloud.len() < 3000,
            "{}",
            kept.cloud.len()
        );
        assert!(kept.normalized.iter().all(|&t| t >= 0.5));

        let error = relevancy_cloud(&store, &gaussians, &lifted, "no such query", None, None)
            .await
            .unwrap_err()
            .to_string();
        assert!(
            error.contains("no embedding for query \"no such query\""),
            "{error}"
        );

        // An independent reader: numpy over the PLY's header and binary body.
        if python_has("numpy") {
            let path = folder.path().join("relevancy.ply");
            std::fs::write(&path, &bytes).unwrap();
            let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/python/read_ply.py");
            let output = std::process::Command::new("python3")
                .args([script, path.to_str().unwrap()])
                .output()
                .unwrap();
            assert!(
                output.status.success(),
                "{}",
                String::from_utf8_lossy(&output.stderr)
            );
            let text = String::from_utf8(output.stdout).unwrap();
            assert!(text.starts_with("3000 "), "{text}");
        }
    }
}
