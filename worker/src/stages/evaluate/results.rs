//! The evaluation's results as the metrics artifact stores them: the rows as Parquet (their
//! types, and the summary's, are contracts in `nrgs_schemas::evaluation`).

use crate::stages::StageError;
use arrow_array::{
    ArrayRef, BooleanArray, Float32Array, Float64Array, RecordBatch, StringArray, UInt8Array,
    UInt32Array,
};
use nrgs_schemas::arrow::metrics_schema;
use nrgs_schemas::artifact::Manifest;
pub use nrgs_schemas::evaluation::{MetricsRow, SceneEvaluation};
use std::sync::Arc;

/// The scene evaluation recorded in a metrics manifest's summary.
pub fn scene_evaluation(manifest: &Manifest) -> Result<SceneEvaluation, StageError> {
    SceneEvaluation::from_manifest(manifest).map_err(StageError::BadInput)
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
