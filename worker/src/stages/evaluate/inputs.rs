//! What the evaluate stage reads: per-Gaussian features of a level (lifted or regularized,
//! one reader), the lift's pruned flags, and the annotated test views with their GT.

use crate::formats::lerf_labels::{LerfLabels, PixelBox, read_lerf_labels};
use crate::formats::text_embeddings::{TextEmbeddings, read_text_embeddings};
use crate::stages::StageError;
use crate::stages::lift::level_set;
use arrow_array::{Array, BooleanArray, UInt32Array};
use nrgs_schemas::artifact::{ArtifactKind, Manifest, dataset_file_key};
use nrgs_schemas::stage::{CANONICAL_NEGATIVES, Protocol};
use nrgs_schemas::{CameraRecord, DatasetName, SceneName, Split};
use nrgs_store::columns::extend_fixed_list_f32;
use nrgs_store::shards::for_each_batch;
use nrgs_store::{Store, StoreError};

/// Largest relative difference of the aspect ratios (W_label / W_camera against H_label /
/// H_camera) for which a label of another size is evaluated on the rescaled camera.
pub const ASPECT_TOLERANCE: f64 = 0.01;

fn corrupt(manifest: &Manifest, set: &str, problem: String) -> StoreError {
    StoreError::Corrupt {
        key: format!("{} set {set}", manifest.location.prefix()),
        problem,
    }
}

fn ids_of<'a>(
    manifest: &Manifest,
    set: &str,
    batch: &'a arrow_array::RecordBatch,
    first_row: u64,
) -> Result<&'a UInt32Array, StoreError> {
    let ids = batch
        .column_by_name("id")
        .and_then(|c| c.as_any().downcast_ref::<UInt32Array>())
        .ok_or_else(|| corrupt(manifest, set, "expected a uint32 column \"id\"".into()))?;
    if ids
        .values()
        .iter()
        .enumerate()
        .any(|(i, &id)| u64::from(id) != first_row + i as u64)
    {
        return Err(corrupt(
            manifest,
            set,
            format!("ids are not consecutive from row {first_row}"),
        ));
    }
    Ok(ids)
}

/// Reads (id, feature) of one level (g ∈ {1, 2, 3}) from a lifted or a regularized artifact:
/// both write shard sets `level_<g>` whose columns include `id` (consecutive from 0) and
/// `feature` (fixed-size list of f16 or f32). Returns the N × dim features and dim; N must be
/// `num_gaussians`.
pub async fn read_feature_level(
    store: &Store,
    manifest: &Manifest,
    level: u8,
    num_gaussians: usize,
) -> Result<(Vec<f32>, usize), StageError> {
    read_feature_rows(store, manifest, level, num_gaussians, None).await
}

/// [`read_feature_level`] of the Gaussians `keep` only (ascending ids below `num_gaussians`),
/// in that order: the rows are converted from the shards' batches straight into the result,
/// so the level is never held whole (300k × 512 f32 is 614 MB).
pub async fn read_feature_rows(
    store: &Store,
    manifest: &Manifest,
    level: u8,
    num_gaussians: usize,
    keep: Option<&[usize]>,
) -> Result<(Vec<f32>, usize), StageError> {
    let kind = manifest.location.kind;
    if !matches!(kind, ArtifactKind::Lifted | ArtifactKind::Regularized) {
        return Err(StageError::bad_input(format!(
            "{}: expected a lifted or regularized artifact to read features from, got {kind}",
            manifest.location.manifest_key()
        )));
    }
    debug_assert!(
        keep.is_none_or(|keep| keep.is_sorted() && keep.last().is_none_or(|&l| l < num_gaussians))
    );
    let set = level_set(level);
    let mut features = Vec::new();
    let mut dim = 0usize;
    // The next entry of `keep` to take, and the batch's rows among them.
    let mut next = 0usize;
    let mut rows_here = Vec::new();
    let rows = for_each_batch(store, manifest.shards_of(&set), None, |first_row, batch| {
        ids_of(manifest, &set, batch, first_row)?;
        let column = batch
            .column_by_name("feature")
            .ok_or_else(|| corrupt(manifest, &set, "expected a column \"feature\"".into()))?;
        let expected = (dim > 0).then_some(dim);
        let chosen = keep.map(|keep| {
            let end = first_row as usize + batch.num_rows();
            rows_here.clear();
            while next < keep.len() && keep[next] < end {
                rows_here.push(keep[next] - first_row as usize);
                next += 1;
            }
            rows_here.as_slice()
        });
        dim = extend_fixed_list_f32(column.as_ref(), expected, chosen, &mut features)
            .map_err(|problem| corrupt(manifest, &set, format!("column \"feature\": {problem}")))?;
        if expected.is_none() {
            // Once dim is known, room for the whole result: no doubling (and copying) as it
            // grows.
            let num_rows = keep.map_or(num_gaussians, <[usize]>::len);
            features.reserve_exact(num_rows.saturating_mul(dim).saturating_sub(features.len()));
        }
        Ok(())
    })
    .await?;
    if rows as usize != num_gaussians || dim == 0 {
        return Err(StageError::bad_input(format!(
            "{} set {set}: expected features of {num_gaussians} gaussians, got {rows} rows",
            manifest.location.prefix()
        )));
    }
    Ok((features, dim))
}

/// The lift's pruned flags (Gaussians no valid pixel saw at any level), from its `level_1` set.
pub async fn read_pruned(
    store: &Store,
    lifted: &Manifest,
    num_gaussians: usize,
) -> Result<Vec<bool>, StageError> {
    if lifted.location.kind != ArtifactKind::Lifted {
        return Err(StageError::bad_input(format!(
            "{}: expected the lifted artifact (it says which gaussians are pruned), got {}",
            lifted.location.manifest_key(),
            lifted.location.kind
        )));
    }
    let set = level_set(1);
    let mut pruned = Vec::with_capacity(num_gaussians);
    let rows = for_each_batch(store, lifted.shards_of(&set), None, |first_row, batch| {
        ids_of(lifted, &set, batch, first_row)?;
        let flags = batch
            .column_by_name("pruned")
            .and_then(|c| c.as_any().downcast_ref::<BooleanArray>())
            .ok_or_else(|| corrupt(lifted, &set, "expected a boolean column \"pruned\"".into()))?;
        pruned.extend(flags.values().iter());
        Ok(())
    })
    .await?;
    if rows as usize != num_gaussians {
        return Err(StageError::bad_input(format!(
            "{} set {set}: expected {num_gaussians} gaussians, got {rows}",
            lifted.location.prefix()
        )));
    }
    Ok(pruned)
}

/// One annotated test view, ready to evaluate.
#[derive(Debug, Clone)]
pub struct Frame {
    /// The camera at the label's size (rescaled when the label is smaller or larger).
    pub camera: CameraRecord,
    /// Whether the camera was rescaled to the label's size.
    pub rescaled: bool,
    /// The label file's store key.
    pub label_key: String,
    /// The categories in order of first appearance in the label file (the query index).
    pub queries: Vec<String>,
    /// Per query: the GT mask (H × W of 0/1) and its boxes.
    pub gt_masks: Vec<Vec<u8>>,
    pub gt_boxes: Vec<Vec<PixelBox>>,
}

/// The camera at the label's size: the same camera when the sizes agree, the camera rescaled
/// (field of view kept, `CameraRecord::rescaled`) when the aspect ratios agree within
/// [`ASPECT_TOLERANCE`], an error otherwise.
pub fn camera_for_label(
    camera: &CameraRecord,
    labels: &LerfLabels,
) -> Result<(CameraRecord, bool), StageError> {
    if (labels.width, labels.height) == (camera.width, camera.height) {
        return Ok((camera.clone(), false));
    }
    let sx = f64::from(labels.width) / f64::from(camera.width);
    let sy = f64::from(labels.height) / f64::from(camera.height);
    if (sx / sy - 1.0).abs() > ASPECT_TOLERANCE {
        return Err(StageError::bad_input(format!(
            "{}: label size {}×{} does not match camera {:?} ({}×{}); expected the same size or \
             the same aspect ratio",
            labels.file, labels.width, labels.height, camera.name, camera.width, camera.height
        )));
    }
    Ok((camera.rescaled(labels.width, labels.height), true))
}

/// Refuses a `label/<name>.json` whose view is not a test view: a training view (the lift saw
/// it) or no view at all (its camera was removed, or the name has a typo). Either way the
/// frame would be left out of the score with no word.
async fn check_every_label_has_a_test_view(
    store: &Store,
    dataset: &DatasetName,
    scene: &SceneName,
    cameras: &[CameraRecord],
    protocol: Protocol,
) -> Result<(), StageError> {
    let folder = dataset_file_key(dataset, scene, "label");
    let prefix = format!("{folder}/");
    for object in store.list(&folder).await? {
        let Some(stem) = object
            .location
            .as_ref()
            .strip_prefix(prefix.as_str())
            .and_then(|name| name.strip_suffix(".json"))
        else {
            continue;
        };
        if stem.contains('/') {
            continue;
        }
        match cameras.iter().find(|camera| camera.name == stem) {
            Some(camera) if camera.split == Split::Test => {}
            Some(_) if protocol == Protocol::Langsplat => {}
            Some(_) => {
                return Err(StageError::bad_input(format!(
                    "{}: labels training view {stem:?}, which the lift saw; expected labels of \
                     test views only under protocol nrgs (list {stem:?} in test.txt before \
                     ingest, or register the dataset with protocol langsplat)",
                    object.location
                )));
            }
            None => {
                return Err(StageError::bad_input(format!(
                    "{}: no camera of the scene is named {stem:?}; every label file must belong \
                     to a test view (is its camera missing from the reconstruction?)",
                    object.location
                )));
            }
        }
    }
    Ok(())
}

/// The test views that have a label file `label/<camera name>.json`, in camera order, with
/// their GT; test views without one are skipped (their number is returned). Refused: a label
/// whose image name is another view's, a size that no rescale explains, an empty GT mask, a
/// query without an embedding (checked by [`query_directions`]), a label file of no test
/// view (it would silently leave the score), no labelled view at all.
pub async fn load_frames(
    store: &Store,
    dataset: &DatasetName,
    scene: &SceneName,
    cameras: &[CameraRecord],
    protocol: Protocol,
) -> Result<(Vec<Frame>, usize), StageError> {
    check_every_label_has_a_test_view(store, dataset, scene, cameras, protocol).await?;
    let mut frames = Vec::new();
    let mut unlabelled = 0;
    // Under protocol langsplat every view with a label file is scored, lifted or not; a
    // training view without one is not counted as unlabelled (it was never meant to be scored).
    for camera in cameras
        .iter()
        .filter(|c| c.split == Split::Test || protocol == Protocol::Langsplat)
    {
        let key = dataset_file_key(dataset, scene, &format!("label/{}.json", camera.name));
        let bytes = match store.get(&key).await {
            Ok(bytes) => bytes,
            Err(StoreError::NotFound { .. }) => {
                if camera.split == Split::Test {
                    unlabelled += 1;
                }
                continue;
            }
            Err(error) => return Err(error.into()),
        };
        let labels = read_lerf_labels(&bytes, &key)?;
        let stem = labels.stem().rsplit('/').next().unwrap_or_default();
        if stem != camera.name {
            return Err(StageError::bad_input(format!(
                "{key}: the label is for image {:?}, expected {:?}",
                labels.image_name, camera.name
            )));
        }
        let (camera, rescaled) = camera_for_label(camera, &labels)?;
        let queries: Vec<String> = labels.categories().iter().map(|c| c.to_string()).collect();
        let mut gt_masks = Vec::with_capacity(queries.len());
        let mut gt_boxes = Vec::with_capacity(queries.len());
        for query in &queries {
            let mask = labels.category_mask(query);
            if !mask.contains(&1) {
                return Err(StageError::bad_input(format!(
                    "{key}: the gt mask of {query:?} is empty (its polygons cover no pixel of \
                     the {}×{} image); expected at least one pixel",
                    labels.width, labels.height
                )));
            }
            gt_masks.push(mask);
            gt_boxes.push(labels.category_bboxes(query));
        }
        frames.push(Frame {
            camera,
            rescaled,
            label_key: key,
            queries,
            gt_masks,
            gt_boxes,
        });
    }
    if frames.is_empty() {
        let problem = if protocol == Protocol::Langsplat {
            format!(
                "no view has a label file under {}",
                dataset_file_key(dataset, scene, "label/")
            )
        } else if unlabelled == 0 {
            // A LangSplat-prepared LERF-OVS scene has no test.txt: its labelled frames are
            // training images there, and must be named test views here (docs/protocol.md §4, §6).
            "the scene has no test view; list the labelled frames' image names in test.txt \
             (or give them \"split\": \"test\" in nrgs_cameras.json) before ingest, which reads \
             the splits, or register the dataset with protocol langsplat"
                .to_string()
        } else {
            format!(
                "none of its {unlabelled} test views has a label file under {}",
                dataset_file_key(dataset, scene, "label/")
            )
        };
        return Err(StageError::bad_input(format!(
            "scene {dataset}/{scene}: {problem}"
        )));
    }
    Ok((frames, unlabelled))
}

/// Reads the dataset's `text_embeddings.parquet`, whose embeddings must have the features'
/// `dim` values.
pub async fn load_text_embeddings(
    store: &Store,
    dataset: &DatasetName,
    dim: usize,
) -> Result<TextEmbeddings, StageError> {
    let key = nrgs_schemas::artifact::text_embeddings_key(dataset);
    let bytes = match store.get(&key).await {
        Err(StoreError::NotFound { .. }) => {
            return Err(StageError::bad_input(format!(
                "{key}: missing; evaluate needs the embeddings of the queries and negatives"
            )));
        }
        other => other?,
    };
    Ok(read_text_embeddings(bytes, &key, Some(dim))?)
}

/// The scene's unit directions (queries, then negatives) and per frame the indices of its
/// queries among them.
pub type Directions = (Vec<Vec<f32>>, Vec<Vec<usize>>);

/// The scene's directions: every query of the frames (order of first appearance), then the
/// four canonical negatives. Returns the embeddings and, per frame, the indices of its
/// queries among them. Errors name the label file of a query without an embedding, or a
/// missing negative.
pub fn query_directions(
    embeddings: &TextEmbeddings,
    frames: &[Frame],
    dim: usize,
) -> Result<Directions, StageError> {
    if embeddings.dim != dim {
        return Err(StageError::bad_input(format!(
            "text embeddings have {} values, the features {dim}; expected the same size",
            embeddings.dim
        )));
    }
    let mut names: Vec<&str> = Vec::new();
    let mut directions = Vec::new();
    let mut per_frame = Vec::with_capacity(frames.len());
    for frame in frames {
        let mut indices = Vec::with_capacity(frame.queries.len());
        for query in &frame.queries {
            let index = match names.iter().position(|n| *n == query.as_str()) {
                Some(index) => index,
                None => {
                    let embedding = embeddings.query(query).map_err(|problem| {
                        StageError::bad_input(format!("{}: {problem}", frame.label_key))
                    })?;
                    names.push(query.as_str());
                    directions.push(embedding.to_vec());
                    names.len() - 1
                }
            };
            indices.push(index);
        }
        per_frame.push(indices);
    }
    for negative in CANONICAL_NEGATIVES {
        let (_, embedding) = embeddings
            .negatives
            .iter()
            .find(|(name, _)| name == negative)
            .ok_or_else(|| {
                StageError::bad_input(format!(
                    "text embeddings: no negative {negative:?}; expected the four canonical \
                     negatives {CANONICAL_NEGATIVES:?}"
                ))
            })?;
        directions.push(embedding.clone());
    }
    Ok((directions, per_frame))
}
