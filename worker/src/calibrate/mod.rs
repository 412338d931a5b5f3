//! `nrgs-worker calibrate`: measures how much a dataset looks like the data NRGS is for
//! (docs/benchmarks.md §Calibration), each statistic beside its target:
//!
//! - the embedding geometry of the features against the text embeddings (`embedding`): for a
//!   synthetic dataset the generator's ground truth is regenerated from the dataset's
//!   `synth_params.json` and paired with the stored `_f.npy` rows; a real dataset gives the
//!   text–text statistic only;
//! - the geometry of each scene's `point_cloud.ply` (`geometry`) against the real trained
//!   scene `donut_3dgs.ply` (its figures, measured by this code, are the reference).
//!
//! `calibrate --ply FILE` measures one PLY's geometry.

pub mod embedding;
pub mod geometry;

use crate::formats::langsplat::{feature_file_names, read_language_features};
use crate::formats::ply::read_gaussian_ply;
use crate::formats::text_embeddings::read_text_embeddings;
use crate::stages::synth::embedding::EmbeddingSpace;
use crate::stages::synth::noise::Hierarchy;
use crate::stages::synth::render::GroundTruthRenderer;
use crate::stages::synth::{scene_and_cameras, training_view_features};
use anyhow::{Context, Result, bail};
use embedding::{EmbeddingSummary, SceneNodes, ViewRows, embedding_statistics};
use geometry::{GeometryFigures, GeometrySummary};
use nrgs_schemas::artifact::{dataset_file_key, synth_params_key, text_embeddings_key};
use nrgs_schemas::synth::{SynthParams, scene_name};
use nrgs_schemas::{DatasetName, SceneName, Split};
use nrgs_store::Store;
use rayon::prelude::*;
use serde::Serialize;
use std::path::PathBuf;

/// Arguments of `nrgs-worker calibrate`.
#[derive(Debug, Clone, clap::Args)]
pub struct CalibrateArgs {
    /// Store URL (file:///abs/path, a folder, s3://bucket/prefix, memory://).
    #[arg(long, env = "NRGS_STORE", default_value = nrgs_store::DEFAULT_STORE_PATH)]
    pub store: String,
    /// Dataset to measure.
    #[arg(long, required_unless_present = "ply")]
    pub dataset: Option<DatasetName>,
    /// Only this scene (default: every scene of the dataset).
    #[arg(long)]
    pub scene: Option<SceneName>,
    /// Measure one 3DGS PLY file's geometry instead of a dataset.
    #[arg(long, conflicts_with = "dataset")]
    pub ply: Option<PathBuf>,
    /// Print JSON instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Synthetic datasets: also write each scene's per-Gaussian ground truth into this folder,
    /// `<scene>/truth.npy` (N × 5 float32 in PLY order: placement 0 surface / 1 off-surface /
    /// 2 floater, on a boundary 0/1, node at levels 1, 2, 3 or −1) and `<scene>/nodes.json`
    /// (node names by index), for analyses of lifted and regularized features by kind of
    /// Gaussian.
    #[arg(long)]
    pub truth_out: Option<PathBuf>,
}

/// Neighbours that decide whether a Gaussian is on a boundary.
pub const BOUNDARY_NEIGHBOURS: usize = 8;

/// Per Gaussian of a scene's PLY: whether one of its 8 nearest non-floater Gaussians has
/// another finest-level node (the Gaussian straddles a boundary between parts or objects).
pub fn boundary_flags(scene: &crate::stages::synth::scene::Scene) -> Vec<bool> {
    use crate::stages::synth::scene::Placement;
    let keep: Vec<usize> = (0..scene.labels.len())
        .filter(|&i| scene.placement[i] != Placement::Floater)
        .collect();
    let positions: Vec<[f64; 3]> = keep
        .iter()
        .map(|&i| scene.cloud.positions[i].map(f64::from))
        .collect();
    let grid = geometry::NeighbourGrid::new(&positions, BOUNDARY_NEIGHBOURS);
    let mut flags = vec![false; scene.labels.len()];
    let found: Vec<bool> = (0..positions.len())
        .into_par_iter()
        .map(|k| {
            let own = scene.labels[keep[k]][0];
            grid.nearest(&positions, k, BOUNDARY_NEIGHBOURS)
                .iter()
                .any(|&(_, j)| scene.labels[keep[j]][0] != own)
        })
        .collect();
    for (k, flag) in found.into_iter().enumerate() {
        flags[keep[k]] = flag;
    }
    flags
}

/// Writes `<dir>/<scene>/truth.npy` and `nodes.json` (see [`CalibrateArgs::truth_out`]).
pub fn write_truth(dir: &std::path::Path, params: &SynthParams, index: u32) -> Result<()> {
    use crate::stages::synth::scene::Placement;
    let (scene, _) = scene_and_cameras(params, index);
    let boundary = boundary_flags(&scene);
    let mut rows = Vec::with_capacity(scene.labels.len() * 5);
    for ((placement, on_boundary), labels) in
        scene.placement.iter().zip(&boundary).zip(&scene.labels)
    {
        rows.push(match placement {
            Placement::Surface => 0.0,
            Placement::OffSurface => 1.0,
            Placement::Floater => 2.0,
        });
        rows.push(f32::from(u8::from(*on_boundary)));
        rows.extend(labels.iter().map(|&l| l as f32));
    }
    let folder = dir.join(scene_name(index).as_str());
    std::fs::create_dir_all(&folder).with_context(|| folder.display().to_string())?;
    let npy = crate::formats::npy::write_npy_f32(&[scene.labels.len(), 5], &rows)?;
    std::fs::write(folder.join("truth.npy"), npy)?;
    let names: Vec<&str> = scene.nodes.iter().map(|n| n.name.as_str()).collect();
    std::fs::write(
        folder.join("nodes.json"),
        serde_json::to_vec_pretty(&names)?,
    )?;
    Ok(())
}

/// One statistic beside its target.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Check {
    /// The statistic, e.g. `embedding.matched` or `scene_000.opacity_q50`.
    pub statistic: String,
    pub measured: Option<f64>,
    pub low: f64,
    pub high: f64,
    /// Whether `measured` is in [low, high]; `None` when nothing was measured.
    pub in_range: Option<bool>,
    pub note: String,
}

impl Check {
    fn new(statistic: &str, measured: Option<f64>, (low, high): (f64, f64), note: &str) -> Self {
        Self {
            statistic: statistic.to_string(),
            measured,
            low,
            high,
            in_range: measured.map(|m| (low..=high).contains(&m)),
            note: note.to_string(),
        }
    }
}

/// The embedding targets (docs/benchmarks.md §Embedding geometry): CLIP ViT-B/16's geometry.
pub fn embedding_checks(s: &EmbeddingSummary) -> Vec<Check> {
    let matched = s.matched;
    let other = s.other_whole;
    let sibling_range = match (other, matched) {
        (Some(o), Some(m)) => (o, m),
        _ => (f64::NAN, f64::NAN),
    };
    vec![
        Check::new(
            "embedding.matched",
            matched,
            (0.26, 0.34),
            "cos(mask image feature, its node's text)",
        ),
        Check::new(
            "embedding.other_whole",
            other,
            (0.10, 0.20),
            "cos(mask image feature, another whole's text)",
        ),
        Check::new(
            "embedding.matched_above_other",
            s.matched_above_other,
            (0.95, 1.0),
            "fraction of (mask, other whole) pairs below the matched cosine",
        ),
        Check::new(
            "embedding.sibling",
            s.sibling,
            sibling_range,
            "cos(mask image feature, a sibling's text): between the two rows above",
        ),
        Check::new(
            "embedding.image_different_wholes",
            s.image_different_wholes,
            (0.45, 0.70),
            "cos(image features of two different wholes)",
        ),
        Check::new(
            "embedding.image_same_node",
            s.image_same_node,
            (0.75, 0.92),
            "cos(image features of one node in two views)",
        ),
        Check::new(
            "embedding.text_text",
            s.text_text,
            (0.55, 0.85),
            "cos(text embeddings of two different queries)",
        ),
        Check::new(
            "embedding.relevancy_median",
            s.relevancy_median,
            (0.55, 0.80),
            "LangSplat relevancy of the matched query on its own mask",
        ),
    ]
}

/// The geometry of `donut_3dgs.ply` (45,624 Gaussians, a real trained 3DGS scene) as
/// `calibrate --ply` measures it: the reference of the geometry checks.
pub const REFERENCE: ReferenceGeometry = ReferenceGeometry {
    opacity: [0.0721, 0.6493, 0.9776],
    faint_fraction: 0.1241,
    scale_to_spacing: [0.635, 1.682, 4.137],
    anisotropy: [3.657, 15.858, 48.694],
    off_plane: [0.050, 0.277, 0.664],
};

/// Quantiles 10 / 50 / 90 of a reference scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceGeometry {
    pub opacity: [f64; 3],
    pub faint_fraction: f64,
    pub scale_to_spacing: [f64; 3],
    pub anisotropy: [f64; 3],
    pub off_plane: [f64; 3],
}

/// Tolerance of the geometry checks: opacities within 25 % of the reference, ratios within a
/// factor 1.25 (25 % on a log scale).
pub const GEOMETRY_TOLERANCE: f64 = 0.25;

/// The geometry checks of one scene against [`REFERENCE`].
pub fn geometry_checks(prefix: &str, s: &GeometrySummary) -> Vec<Check> {
    let t = GEOMETRY_TOLERANCE;
    let linear = |r: f64| (r * (1.0 - t), r * (1.0 + t));
    let log = |r: f64| (r / (1.0 + t), r * (1.0 + t));
    let mut checks = Vec::new();
    let quantiles = ["q10", "q50", "q90"];
    for (k, q) in quantiles.iter().enumerate() {
        checks.push(Check::new(
            &format!("{prefix}.opacity_{q}"),
            Some(s.opacity[k]),
            linear(REFERENCE.opacity[k]),
            "opacity",
        ));
    }
    checks.push(Check::new(
        &format!("{prefix}.faint_fraction"),
        Some(s.faint_fraction),
        linear(REFERENCE.faint_fraction),
        "fraction with opacity below 0.1",
    ));
    let ratios = [
        (
            "scale_to_spacing",
            s.scale_to_spacing,
            REFERENCE.scale_to_spacing,
            "largest scale ÷ mean distance to the 6 nearest",
        ),
        (
            "anisotropy",
            s.anisotropy,
            REFERENCE.anisotropy,
            "largest ÷ smallest scale",
        ),
        (
            "off_plane",
            s.off_plane,
            REFERENCE.off_plane,
            "distance from the plane of the 16 nearest ÷ spacing",
        ),
    ];
    for (name, measured, reference, note) in ratios {
        for (k, q) in quantiles.iter().enumerate() {
            checks.push(Check::new(
                &format!("{prefix}.{name}_{q}"),
                Some(measured[k]),
                log(reference[k]),
                note,
            ));
        }
    }
    checks
}

/// What `calibrate` measured.
#[derive(Debug, Clone, Serialize)]
pub struct Calibration {
    pub source: String,
    pub embedding: Option<EmbeddingSummary>,
    pub geometry: Vec<(String, GeometrySummary)>,
    pub checks: Vec<Check>,
}

impl Calibration {
    /// Whether every measured statistic is in range.
    pub fn all_in_range(&self) -> bool {
        self.checks.iter().all(|c| c.in_range != Some(false))
    }
}

/// Measures one PLY file.
pub fn calibrate_ply(path: &std::path::Path) -> Result<Calibration> {
    let file = path.display().to_string();
    let bytes = crate::formats::read_file(path)?;
    let cloud = read_gaussian_ply(&bytes, &file)?;
    let summary = GeometryFigures::of(&cloud.activate()).summary(None);
    let checks = geometry_checks("ply", &summary);
    Ok(Calibration {
        source: file,
        embedding: None,
        geometry: vec![("ply".into(), summary)],
        checks,
    })
}

/// The scenes of a dataset: the synthetic ones from its params, else the folders that hold a
/// `point_cloud.ply`.
async fn dataset_scenes(
    store: &Store,
    dataset: &DatasetName,
    params: Option<&SynthParams>,
) -> Result<Vec<SceneName>> {
    if let Some(params) = params {
        return Ok((0..params.num_scenes).map(scene_name).collect());
    }
    let prefix = format!("datasets/{dataset}/");
    let mut scenes: Vec<SceneName> = store
        .list(&prefix)
        .await?
        .iter()
        .filter_map(|meta| {
            let key = meta.location.as_ref();
            let rest = key.strip_prefix(&prefix)?;
            let scene = rest.strip_suffix("/point_cloud.ply")?;
            SceneName::new(scene.to_string()).ok()
        })
        .collect();
    scenes.sort();
    scenes.dedup();
    if scenes.is_empty() {
        bail!("{prefix}: no scene with a point_cloud.ply in the store");
    }
    Ok(scenes)
}

/// The stored rows of a synthetic scene's training views paired with the regenerated truth.
async fn synthetic_rows(
    store: &Store,
    dataset: &DatasetName,
    params: &SynthParams,
    index: u32,
) -> Result<(SceneNodes, Vec<ViewRows>)> {
    let scene = scene_name(index);
    let (generated, cameras) = scene_and_cameras(params, index);
    let space = EmbeddingSpace::new(params.seed, &params.embedding);
    let embeddings = space.nodes(&generated.nodes);
    let renderer = GroundTruthRenderer::new(&generated, params.min_alpha);
    let hierarchy = Hierarchy::new(&generated);
    let train: Vec<(u64, &nrgs_schemas::CameraRecord)> = cameras
        .iter()
        .enumerate()
        .filter(|(_, c)| c.split == Split::Train)
        .map(|(i, c)| (i as u64, c))
        .collect();
    let truths: Vec<Result<Vec<usize>>> = train
        .par_iter()
        .map(|&(view_index, record)| {
            let truth = renderer
                .view(record, false)
                .map_err(|e| anyhow::anyhow!("{scene}: rendering {}: {e}", record.name))?;
            let view = training_view_features(
                &truth,
                &hierarchy,
                &embeddings,
                &space,
                params,
                (u64::from(index), view_index),
            );
            Ok(view.row_nodes.iter().map(|r| r.feature).collect())
        })
        .collect();
    let mut views = Vec::new();
    for ((_, record), nodes) in train.iter().zip(truths) {
        let nodes = nodes?;
        let (f_name, s_name) = feature_file_names(&record.name);
        let f_key = dataset_file_key(dataset, &scene, &format!("language_features/{f_name}"));
        let s_key = dataset_file_key(dataset, &scene, &format!("language_features/{s_name}"));
        let f = store.get(&f_key).await.with_context(|| f_key.clone())?;
        let s = store.get(&s_key).await.with_context(|| s_key.clone())?;
        let features = read_language_features(&f, &f_key, &s, &s_key, space.dim())?;
        if features.num_rows != nodes.len() {
            bail!(
                "{f_key}: {} rows, but its synth_params.json makes {}: the dataset was not \
                 generated with the params it records",
                features.num_rows,
                nodes.len()
            );
        }
        views.push(ViewRows {
            dim: features.dim,
            features: features.features,
            nodes,
        });
    }
    let nodes = SceneNodes {
        names: generated.nodes.iter().map(|n| n.name.clone()).collect(),
        levels: generated.nodes.iter().map(|n| n.level).collect(),
        parents: generated.nodes.iter().map(|n| n.parent).collect(),
    };
    Ok((nodes, views))
}

/// The params a synthetic dataset records (`synth_params.json`); `None` for other datasets.
async fn read_synth_params(store: &Store, dataset: &DatasetName) -> Result<Option<SynthParams>> {
    let key = synth_params_key(dataset);
    if store.head(&key).await?.is_none() {
        return Ok(None);
    }
    let bytes = store.get(&key).await?;
    let params = serde_json::from_slice(&bytes)
        .with_context(|| format!("{key}: expected synth params JSON"))?;
    Ok(Some(params))
}

/// Measures a dataset in the store.
pub async fn calibrate_dataset(
    store: &Store,
    dataset: &DatasetName,
    only: Option<&SceneName>,
) -> Result<Calibration> {
    let params = read_synth_params(store, dataset).await?;
    let texts_key = text_embeddings_key(dataset);
    let texts = read_text_embeddings(store.get(&texts_key).await?, &texts_key, None)?;
    let scenes: Vec<SceneName> = dataset_scenes(store, dataset, params.as_ref())
        .await?
        .into_iter()
        .filter(|s| only.is_none_or(|o| o == s))
        .collect();
    if scenes.is_empty() {
        bail!(
            "datasets/{dataset}: no scene {}",
            only.map_or("", |s| s.as_str())
        );
    }
    let mut geometry = Vec::new();
    let mut checks = Vec::new();
    for scene in &scenes {
        let key = dataset_file_key(dataset, scene, "point_cloud.ply");
        let bytes = store.get(&key).await.with_context(|| key.clone())?;
        let cloud = read_gaussian_ply(&bytes, &key)?;
        let summary = GeometryFigures::of(&cloud.activate()).summary(None);
        checks.extend(geometry_checks(scene.as_str(), &summary));
        geometry.push((scene.to_string(), summary));
    }
    let embedding = match &params {
        Some(params) => {
            let mut rows = Vec::new();
            for scene in &scenes {
                let index = (0..params.num_scenes)
                    .find(|&i| scene_name(i) == *scene)
                    .context("scene of the params")?;
                rows.push(synthetic_rows(store, dataset, params, index).await?);
            }
            embedding_statistics(&rows, &texts)
        }
        None => embedding_statistics(&[], &texts),
    };
    let mut all = embedding_checks(&embedding);
    all.extend(checks);
    Ok(Calibration {
        source: format!("datasets/{dataset}"),
        embedding: Some(embedding),
        geometry,
        checks: all,
    })
}

fn render_table(calibration: &Calibration) -> String {
    let mut out = format!(
        "calibrate {}\n{:<36} {:>9} {:>19}  in range  what\n",
        calibration.source, "statistic", "measured", "target"
    );
    for c in &calibration.checks {
        let measured = c.measured.map_or("n/a".to_string(), |m| format!("{m:.4}"));
        let verdict = match c.in_range {
            Some(true) => "yes",
            Some(false) => "NO",
            None => "-",
        };
        out.push_str(&format!(
            "{:<36} {:>9} {:>8.4} – {:<8.4}  {:<8}  {}\n",
            c.statistic, measured, c.low, c.high, verdict, c.note
        ));
    }
    let measured = calibration
        .checks
        .iter()
        .filter(|c| c.in_range.is_some())
        .count();
    let in_range = calibration
        .checks
        .iter()
        .filter(|c| c.in_range == Some(true))
        .count();
    out.push_str(&format!(
        "{in_range} of {measured} measured statistics in range\n"
    ));
    out
}

/// Runs the subcommand; prints the table (or JSON); its last line counts the statistics in
/// range (`in_range` per check in the JSON).
pub async fn run_cli(args: CalibrateArgs) -> Result<()> {
    let calibration = match (&args.ply, &args.dataset) {
        (Some(path), _) => calibrate_ply(path)?,
        (None, Some(dataset)) => {
            let store = Store::open(&args.store)?;
            if let Some(dir) = &args.truth_out {
                let params = read_synth_params(&store, dataset).await?.with_context(|| {
                    format!(
                        "--truth-out needs a synthetic dataset: no {}",
                        synth_params_key(dataset)
                    )
                })?;
                for index in 0..params.num_scenes {
                    if args.scene.as_ref().is_none_or(|s| *s == scene_name(index)) {
                        write_truth(dir, &params, index)?;
                    }
                }
            }
            calibrate_dataset(&store, dataset, args.scene.as_ref()).await?
        }
        (None, None) => bail!("give --dataset NAME or --ply FILE"),
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&calibration)?);
    } else {
        print!("{}", render_table(&calibration));
    }
    Ok(())
}

#[cfg(test)]
mod tests;
