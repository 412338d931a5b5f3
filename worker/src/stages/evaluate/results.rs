//! The evaluation's results: one row per (scene, trial, frame, query) and the scene figures,
//! as the metrics artifact stores them (Parquet rows and the manifest summary).

use crate::eval::metrics::SceneFigures;
use crate::stages::StageError;
use arrow_array::{
    ArrayRef, BooleanArray, Float32Array, Float64Array, RecordBatch, StringArray, UInt8Array,
    UInt32Array,
};
use nrgs_schemas::arrow::metrics_schema;
use nrgs_schemas::artifact::Manifest;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// One evaluated (scene, trial, frame, query): a row of `arrow::metrics_schema`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MetricsRow {
    pub scene: String,
    pub trial: String,
    pub frame: String,
    pub query: String,
    pub query_index: u32,
    pub seg_level: u8,
    pub iou: f64,
    pub loc_level: u8,
    pub hit: bool,
    pub max_relevancy: f32,
}

/// A scene's evaluation: the figures, how it was made, and the rows. The metrics manifest's
/// summary is this, as JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneEvaluation {
    pub scene: String,
    pub trial: String,
    #[serde(flatten)]
    pub figures: SceneFigures,
    /// Whether rendered pixels were L2-normalized before the relevancy.
    pub pixel_norm: bool,
    pub include_pruned: bool,
    pub num_frames: usize,
    /// Test views skipped because they have no label file.
    pub num_unlabelled_test_views: usize,
    /// Frames whose camera was rescaled to the label's size.
    pub num_rescaled_frames: usize,
    pub num_gaussians_rendered: usize,
    pub seconds: f64,
    pub render_seconds: f64,
    /// Per level, the rank of the features' span when `pixel_norm` rendered its coordinates
    /// instead of all channels (`evaluate/subspace.rs`); null where all channels were rendered.
    #[serde(default)]
    pub subspace_ranks: [Option<usize>; 3],
    pub rows: Vec<MetricsRow>,
}

/// The scene evaluation recorded in a metrics manifest's summary.
pub fn scene_evaluation(manifest: &Manifest) -> Result<SceneEvaluation, StageError> {
    serde_json::from_value(manifest.summary.clone()).map_err(|e| {
        StageError::bad_input(format!(
            "{}: summary is not a scene evaluation: {e}",
            manifest.location.manifest_key()
        ))
    })
}

/// The metrics rows as a record batch of `arrow::metrics_schema`.
pub fn metrics_batch(rows: &[MetricsRow]) -> RecordBatch {
    fn strings<'a>(values: impl Iterator<Item = &'a str>) -> ArrayRef {
        Arc::new(StringArray::from_iter_values(values))
    }
    let columns: Vec<ArrayRef> = vec![
        strings(rows.iter().map(|r| r.scene.as_str())),
        strings(rows.iter().map(|r| r.trial.as_str())),
        strings(rows.iter().map(|r| r.frame.as_str())),
        strings(rows.iter().map(|r| r.query.as_str())),
        Arc::new(UInt32Array::from_iter_values(
            rows.iter().map(|r| r.query_index),
        )),
        Arc::new(UInt8Array::from_iter_values(
            rows.iter().map(|r| r.seg_level),
        )),
        Arc::new(Float64Array::from_iter_values(rows.iter().map(|r| r.iou))),
        Arc::new(UInt8Array::from_iter_values(
            rows.iter().map(|r| r.loc_level),
        )),
        Arc::new(BooleanArray::from(
            rows.iter().map(|r| r.hit).collect::<Vec<_>>(),
        )),
        Arc::new(Float32Array::from_iter_values(
            rows.iter().map(|r| r.max_relevancy),
        )),
    ];
    RecordBatch::try_new(Arc::new(metrics_schema()), columns)
        .expect("columns match the metrics schema")
}
