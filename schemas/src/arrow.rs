//! Arrow schemas of every shard kind. Columns are plain Arrow types so that any Parquet
//! reader (pyarrow, DuckDB, polars) reads the shards without knowing this project.

use crate::stage::FeaturePrecision;
use arrow_schema::{DataType, Field, Schema};
use std::sync::Arc;

/// Key of the Parquet/Arrow metadata entry that names the shard kind.
pub const SHARD_KIND_METADATA_KEY: &str = "nrgs.shard_kind";

fn fixed_list(item: DataType, size: i32) -> DataType {
    DataType::FixedSizeList(Arc::new(Field::new("item", item, false)), size)
}

fn vec3() -> DataType {
    fixed_list(DataType::Float32, 3)
}

fn vec4() -> DataType {
    fixed_list(DataType::Float32, 4)
}

/// The Arrow type of a feature column of `dim` values.
pub fn feature_type(dim: u32, precision: FeaturePrecision) -> DataType {
    let item = match precision {
        FeaturePrecision::F16 => DataType::Float16,
        FeaturePrecision::F32 => DataType::Float32,
    };
    fixed_list(
        item,
        i32::try_from(dim).expect("feature dimension fits i32"),
    )
}

fn with_kind(fields: Vec<Field>, kind: &str) -> Schema {
    Schema::new(fields).with_metadata([(SHARD_KIND_METADATA_KEY, kind)])
}

/// Gaussians shard (ingest): id, the raw PLY values, and the activated attributes
/// (docs/protocol.md §1). `f_rest` holds the higher SH coefficients channel-major, empty for
/// degree 0.
pub fn gaussians_schema() -> Schema {
    with_kind(
        vec![
            Field::new("id", DataType::UInt32, false),
            Field::new("position", vec3(), false),
            Field::new("f_dc", vec3(), false),
            Field::new(
                "f_rest",
                DataType::List(Arc::new(Field::new("item", DataType::Float32, false))),
                false,
            ),
            Field::new("opacity_raw", DataType::Float32, false),
            Field::new("scale_raw", vec3(), false),
            Field::new("rotation_raw", vec4(), false),
            Field::new("opacity", DataType::Float32, false),
            Field::new("scale", vec3(), false),
            Field::new("rotation", vec4(), false),
            Field::new("rgb", vec3(), false),
        ],
        "gaussians",
    )
}

/// Lifted-features shard (lift), one shard set per level: the weighted mean feature f, the
/// variance norm v = ‖Var‖₂, S0 = Σ w, the number of views that gave a weight, and whether the
/// Gaussian is pruned (S0 = 0 at every level).
pub fn lifted_schema(dim: u32, precision: FeaturePrecision) -> Schema {
    with_kind(
        vec![
            Field::new("id", DataType::UInt32, false),
            Field::new("level", DataType::UInt8, false),
            Field::new("feature", feature_type(dim, precision), false),
            Field::new("variance_norm", DataType::Float32, false),
            Field::new("weight_sum", DataType::Float32, false),
            Field::new("num_views", DataType::UInt32, false),
            Field::new("pruned", DataType::Boolean, false),
        ],
        "lifted",
    )
}

/// Regularized-features shard (regularize), one shard set per level: the MLP's prediction.
pub fn regularized_schema(dim: u32, precision: FeaturePrecision) -> Schema {
    with_kind(
        vec![
            Field::new("id", DataType::UInt32, false),
            Field::new("level", DataType::UInt8, false),
            Field::new("feature", feature_type(dim, precision), false),
        ],
        "regularized",
    )
}

/// Metrics rows (evaluate): one row per (scene, trial, frame, query).
pub fn metrics_schema() -> Schema {
    with_kind(
        vec![
            Field::new("scene", DataType::Utf8, false),
            Field::new("trial", DataType::Utf8, false),
            Field::new("frame", DataType::Utf8, false),
            Field::new("query", DataType::Utf8, false),
            Field::new("query_index", DataType::UInt32, false),
            Field::new("seg_level", DataType::UInt8, false),
            Field::new("iou", DataType::Float64, false),
            Field::new("loc_level", DataType::UInt8, false),
            Field::new("hit", DataType::Boolean, false),
            Field::new("max_relevancy", DataType::Float32, false),
        ],
        "metrics",
    )
}

/// The text-embeddings file of a dataset: `text`, `role` ("query" | "negative"), and a unit
/// `embedding` of Float32 (docs/store.md §Dataset files).
pub fn text_embeddings_schema(dim: u32) -> Schema {
    Schema::new(vec![
        Field::new("text", DataType::Utf8, false),
        Field::new("role", DataType::Utf8, false),
        Field::new("embedding", feature_type(dim, FeaturePrecision::F32), false),
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn feature_columns_have_the_requested_type() {
        let schema = lifted_schema(512, FeaturePrecision::F16);
        let DataType::FixedSizeList(item, size) =
            schema.field_with_name("feature").unwrap().data_type()
        else {
            panic!("feature is a fixed-size list");
        };
        assert_eq!((item.data_type(), *size), (&DataType::Float16, 512));
        let f32_schema = regularized_schema(8, FeaturePrecision::F32);
        assert_eq!(
            f32_schema.field_with_name("feature").unwrap().data_type(),
            &feature_type(8, FeaturePrecision::F32)
        );
    }

    #[test]
    fn schemas_name_their_kind() {
        assert_eq!(
            gaussians_schema().metadata()[SHARD_KIND_METADATA_KEY],
            "gaussians"
        );
        assert_eq!(
            metrics_schema().metadata()[SHARD_KIND_METADATA_KEY],
            "metrics"
        );
        assert_eq!(gaussians_schema().field(0).name(), "id");
    }
}
