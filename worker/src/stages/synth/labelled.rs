//! Labelled-scene mode: a real 3DGS PLY plus per-Gaussian labels
//! (`{"names": [...], "labels": [int per Gaussian, −1 = none], "parents": optional}`) become a
//! dataset scene: cameras on a sphere around the scene, the labels rendered into 2D masks, and
//! features and test labels synthesized with the same noise and embedding models.
//!
//! Levels: without `parents` the one granularity given is used for all three levels. With
//! `parents` (per name, the parent's index or −1), level 3 is a label's root, level 2 the
//! root's child on its path (the root itself for a root), level 1 the label itself.

use super::cameras::scene_cameras;
use super::embedding::EmbeddingSpace;
use super::scene::{CameraLayout, Node, Scene, TextRecipe};
use super::{Output, write_embeddings, write_scene};
use crate::formats::FormatError;
use crate::gaussians::GaussianCloud;
use crate::stages::StageError;
use nrgs_schemas::synth::{SynthParams, SynthSummary};
use nrgs_schemas::{DatasetName, SceneName};
use nrgs_store::Store;
use serde::Deserialize;

/// The summary's granularity note without parents.
pub const ONE_GRANULARITY: &str =
    "labelled scene with one granularity: the given labels are used for all three levels";
/// The summary's granularity note with parents.
pub const WITH_PARENTS: &str = "labelled scene with parents: level 3 = root, level 2 = the root's child on the path, level 1 = the label";

/// A labels file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabelFile {
    /// One query text per label.
    pub names: Vec<String>,
    /// Per Gaussian its label index, −1 = none.
    pub labels: Vec<i64>,
    /// Per name, the index of its parent or −1.
    #[serde(default)]
    pub parents: Option<Vec<i64>>,
}

/// Reads and checks a labels file: unique non-empty names, labels in −1..names, parents in
/// −1..names without cycles.
pub fn read_label_file(bytes: &[u8], file: &str) -> Result<LabelFile, FormatError> {
    let labels: LabelFile = serde_json::from_slice(bytes).map_err(|error| {
        FormatError::new(
            file,
            format!(
                r#"expected {{"names": [...], "labels": [...], "parents": optional}}: {error}"#
            ),
        )
    })?;
    let n = labels.names.len() as i64;
    for (index, name) in labels.names.iter().enumerate() {
        if name.trim().is_empty() || labels.names[..index].contains(name) {
            return Err(FormatError::new(
                file,
                format!("expected unique non-empty names, name {index} is {name:?}"),
            ));
        }
    }
    if let Some(bad) = labels.labels.iter().position(|&l| l < -1 || l >= n) {
        return Err(FormatError::new(
            file,
            format!(
                "expected labels in -1..{n}, gaussian {bad} has {}",
                labels.labels[bad]
            ),
        ));
    }
    if let Some(parents) = &labels.parents {
        if parents.len() != labels.names.len() {
            return Err(FormatError::new(
                file,
                format!("expected one parent per name ({n}), got {}", parents.len()),
            ));
        }
        for (index, &parent) in parents.iter().enumerate() {
            if parent < -1 || parent >= n {
                return Err(FormatError::new(
                    file,
                    format!("expected parents in -1..{n}, name {index} has {parent}"),
                ));
            }
            let mut at = index as i64;
            for _ in 0..=n {
                at = parents[at as usize];
                if at < 0 {
                    break;
                }
            }
            if at >= 0 {
                return Err(FormatError::new(
                    file,
                    format!("parents form a cycle through name {index}"),
                ));
            }
        }
    }
    Ok(labels)
}

/// The scene of a labelled PLY: nodes from the names, three levels per Gaussian, cameras on
/// a sphere of twice the radius of the scene's robust bounding box (2nd-98th percentiles).
pub fn labelled_scene(
    cloud: GaussianCloud,
    labels: &LabelFile,
    file: &str,
) -> Result<Scene, FormatError> {
    if labels.labels.len() != cloud.len() {
        return Err(FormatError::new(
            file,
            format!(
                "expected one label per gaussian of the ply ({}), got {}",
                cloud.len(),
                labels.labels.len()
            ),
        ));
    }
    let parent = |index: usize| -> Option<usize> {
        let parents = labels.parents.as_ref()?;
        usize::try_from(parents[index]).ok()
    };
    let chain = |index: usize| {
        let mut path = vec![index];
        while let Some(up) = parent(path[path.len() - 1]) {
            path.push(up);
        }
        path
    };
    let nodes: Vec<Node> = (0..labels.names.len())
        .map(|index| {
            let depth = chain(index).len() - 1;
            let level = 3 - depth.min(2) as u8;
            let name = labels.names[index].clone();
            let recipe = match parent(index) {
                None => TextRecipe::Root {
                    kind: name.clone(),
                    colour: None,
                },
                Some(up) => TextRecipe::Child {
                    parent: up,
                    name: name.clone(),
                    level,
                },
            };
            Node {
                name,
                level,
                parent: parent(index),
                recipe,
                queried: true,
            }
        })
        .collect();
    let per_gaussian: Vec<[i32; 3]> = labels
        .labels
        .iter()
        .map(|&label| {
            let Ok(label) = usize::try_from(label) else {
                return [-1; 3];
            };
            let path = chain(label);
            let root = path[path.len() - 1];
            let below_root = if path.len() >= 2 {
                path[path.len() - 2]
            } else {
                root
            };
            [label as i32, below_root as i32, root as i32]
        })
        .collect();
    let mut low = [0.0f64; 3];
    let mut high = [0.0f64; 3];
    for axis in 0..3 {
        let mut values: Vec<f32> = cloud.positions.iter().map(|p| p[axis]).collect();
        values.sort_by(f32::total_cmp);
        let at = |q: f64| f64::from(values[((values.len() - 1) as f64 * q) as usize]);
        (low[axis], high[axis]) = (at(0.02), at(0.98));
    }
    let target = [0, 1, 2].map(|k| 0.5 * (low[k] + high[k]));
    let radius = 0.5
        * (0..3)
            .map(|k| (high[k] - low[k]).powi(2))
            .sum::<f64>()
            .sqrt();
    let mut queried_nodes = nodes;
    let mut used = vec![false; queried_nodes.len()];
    for labels in &per_gaussian {
        for &label in labels {
            if let Ok(label) = usize::try_from(label) {
                used[label] = true;
            }
        }
    }
    for (node, used) in queried_nodes.iter_mut().zip(used) {
        node.queried = used;
    }
    let placement = vec![super::scene::Placement::Surface; cloud.len()];
    Ok(Scene {
        cloud,
        world: None,
        labels: per_gaussian,
        placement,
        nodes: queried_nodes,
        layout: CameraLayout::Sphere {
            target,
            distance: 2.0 * radius.max(1e-3),
            up: [0.0, 0.0, 1.0],
        },
    })
}

/// Writes a labelled scene `scene` of `dataset` (views and image size from `params`' preset
/// and overrides; its Gaussian counts and scene model are not used) and the dataset's text
/// embeddings.
pub async fn run_labelled(
    store: &Store,
    dataset: &DatasetName,
    scene_name: &SceneName,
    scene: &Scene,
    params: &SynthParams,
    progress: impl Fn(u64, u64, &str),
) -> Result<SynthSummary, StageError> {
    params
        .validate()
        .map_err(|problem| StageError::bad_input(format!("synth params: {problem}")))?;
    let sizes = params.sizes();
    let space = EmbeddingSpace::new(params.seed, &params.embedding);
    let cameras = scene_cameras(&scene.layout, &sizes, params.seed, 0);
    let mut output = Output {
        store,
        num_files: 0,
        num_bytes: 0,
    };
    let total = u64::from(sizes.num_train_views + sizes.num_test_views) + 2;
    let report = |step: u64, message: &str| progress(step, total, message);
    let (summary, queries) = write_scene(
        &mut output,
        (dataset, scene_name, 0),
        scene,
        &cameras,
        &space,
        params,
        &report,
    )
    .await?;
    let num_queries = queries.len() as u32;
    write_embeddings(&mut output, dataset, &space, queries).await?;
    progress(total, total, "text embeddings written");
    let with_parents = scene.nodes.iter().any(|n| n.parent.is_some());
    Ok(SynthSummary {
        dataset: dataset.to_string(),
        mode: "labelled".into(),
        granularity: if with_parents {
            WITH_PARENTS
        } else {
            ONE_GRANULARITY
        }
        .into(),
        scenes: vec![summary],
        num_queries,
        num_files: output.num_files,
        num_bytes: output.num_bytes,
    })
}
