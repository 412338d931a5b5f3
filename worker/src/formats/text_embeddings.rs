//! The text-embeddings Parquet file of a dataset (docs/store.md §Dataset files): one row per query
//! and per canonical negative, columns `text` (string), `role` ("query" | "negative") and
//! `embedding` (FixedSizeList<Float32, dim>, unit norm). CLIP is not run here; for real data
//! the README shows how to make the file with open_clip.

use super::FormatError;
use arrow_array::{Array, RecordBatch, StringArray};
use bytes::Bytes;
use nrgs_schemas::arrow::text_embeddings_schema;
use nrgs_store::columns::{fixed_list_f32, read_fixed_list_f32};
use parquet::arrow::ArrowWriter;
use std::sync::Arc;

/// Norms further than this from 1 are refused.
pub const UNIT_NORM_TOLERANCE: f32 = 1e-3;

/// The embeddings of one dataset's queries and negatives.
#[derive(Debug, Clone, PartialEq)]
pub struct TextEmbeddings {
    pub dim: usize,
    /// (text, unit embedding), in file order.
    pub queries: Vec<(String, Vec<f32>)>,
    pub negatives: Vec<(String, Vec<f32>)>,
}

impl TextEmbeddings {
    /// The embedding of a query, or an error naming the query and the file's queries.
    pub fn query(&self, text: &str) -> Result<&[f32], String> {
        self.queries
            .iter()
            .find(|(name, _)| name == text)
            .map(|(_, embedding)| embedding.as_slice())
            .ok_or_else(|| {
                let known: Vec<&str> = self.queries.iter().map(|(name, _)| name.as_str()).collect();
                format!("no embedding for query {text:?}; the file has {known:?}")
            })
    }
}

/// Reads and validates a text-embeddings file: the size `expected_dim` when given (checked
/// first), known roles, unit norms, finite values, at least one negative, no query twice.
/// Any compression pyarrow and the Parquet writers use (Snappy, gzip, LZ4, zstd) reads.
pub fn read_text_embeddings(
    bytes: Bytes,
    file: &str,
    expected_dim: Option<usize>,
) -> Result<TextEmbeddings, FormatError> {
    let error = |problem: String| FormatError::new(file, problem);
    let reader = nrgs_store::shards::open_parquet(bytes)
        .map_err(error)?
        .build()
        .map_err(|e| error(format!("not a readable parquet file: {e}")))?;
    let mut result = TextEmbeddings {
        dim: 0,
        queries: Vec::new(),
        negatives: Vec::new(),
    };
    for batch in reader {
        let batch = batch.map_err(|e| error(format!("cannot decode: {e}")))?;
        let column = |name: &str| {
            batch.column_by_name(name).cloned().ok_or_else(|| {
                error(format!(
                    "expected a column {name:?} (columns: text, role, embedding)"
                ))
            })
        };
        let strings = |name: &str| -> Result<Vec<String>, FormatError> {
            let array = column(name)?;
            let strings = array
                .as_any()
                .downcast_ref::<StringArray>()
                .ok_or_else(|| {
                    error(format!(
                        "column {name:?} must be utf8 strings, got {}",
                        array.data_type()
                    ))
                })?;
            if strings.null_count() > 0 {
                return Err(error(format!("column {name:?} has nulls")));
            }
            Ok(strings
                .iter()
                .map(|s| s.unwrap_or_default().to_string())
                .collect())
        };
        let texts = strings("text")?;
        let roles = strings("role")?;
        let embeddings = column("embedding")?;
        let values = read_fixed_list_f32(embeddings.as_ref(), None)
            .map_err(|e| error(format!("column \"embedding\": {e}")))?;
        let dim = values.len().checked_div(texts.len()).unwrap_or(0);
        if dim == 0 && !texts.is_empty() {
            return Err(error("embeddings must not be empty".into()));
        }
        if result.dim != 0 && dim != 0 && dim != result.dim {
            return Err(error(format!(
                "embedding size changes from {} to {dim}",
                result.dim
            )));
        }
        if let Some(expected) = expected_dim
            && dim != 0
            && dim != expected
        {
            return Err(error(format!(
                "embeddings have {dim} values, expected {expected} (the size of the features \
                 they are compared with: the same CLIP model must make both)"
            )));
        }
        if dim != 0 {
            result.dim = dim;
        }
        for (row, (text, role)) in texts.into_iter().zip(roles).enumerate() {
            let embedding = values[row * dim..(row + 1) * dim].to_vec();
            if embedding.iter().any(|v| !v.is_finite()) {
                return Err(error(format!(
                    "embedding of {text:?} has a non-finite value"
                )));
            }
            let norm = embedding.iter().map(|v| v * v).sum::<f32>().sqrt();
            if (norm - 1.0).abs() > UNIT_NORM_TOLERANCE {
                return Err(error(format!(
                    "embedding of {text:?} must have unit norm, has norm {norm}"
                )));
            }
            match role.as_str() {
                "query" => {
                    if result.queries.iter().any(|(name, _)| name == &text) {
                        return Err(error(format!("query {text:?} appears twice")));
                    }
                    result.queries.push((text, embedding));
                }
                "negative" => result.negatives.push((text, embedding)),
                other => {
                    return Err(error(format!(
                        "role of {text:?} must be \"query\" or \"negative\", got {other:?}"
                    )));
                }
            }
        }
    }
    if result.negatives.is_empty() {
        return Err(error(
            "expected at least one row with role \"negative\" (object, things, stuff, texture)"
                .into(),
        ));
    }
    Ok(result)
}

/// Writes a text-embeddings file (zstd Parquet) in the layout [`read_text_embeddings`] reads.
pub fn write_text_embeddings(
    embeddings: &TextEmbeddings,
) -> Result<Vec<u8>, parquet::errors::ParquetError> {
    let rows: Vec<(&str, &str, &[f32])> = embeddings
        .queries
        .iter()
        .map(|(text, e)| (text.as_str(), "query", e.as_slice()))
        .chain(
            embeddings
                .negatives
                .iter()
                .map(|(text, e)| (text.as_str(), "negative", e.as_slice())),
        )
        .collect();
    let schema = Arc::new(text_embeddings_schema(embeddings.dim as u32));
    let values: Vec<f32> = rows
        .iter()
        .flat_map(|(_, _, e)| e.iter().copied())
        .collect();
    let batch = RecordBatch::try_new(
        schema.clone(),
        vec![
            Arc::new(StringArray::from_iter_values(rows.iter().map(|r| r.0))),
            Arc::new(StringArray::from_iter_values(rows.iter().map(|r| r.1))),
            Arc::new(fixed_list_f32(&values, embeddings.dim)),
        ],
    )?;
    let mut out = Vec::new();
    let mut writer = ArrowWriter::try_new(
        &mut out,
        schema,
        Some(nrgs_store::shards::writer_properties()),
    )?;
    writer.write(&batch)?;
    writer.close()?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit(dim: usize, hot: usize) -> Vec<f32> {
        (0..dim).map(|d| if d == hot { 1.0 } else { 0.0 }).collect()
    }

    fn sample() -> TextEmbeddings {
        TextEmbeddings {
            dim: 4,
            queries: vec![
                ("red mug".into(), unit(4, 0)),
                ("handle".into(), unit(4, 1)),
            ],
            negatives: vec![("object".into(), unit(4, 2)), ("things".into(), unit(4, 3))],
        }
    }

    #[test]
    fn round_trip() {
        let bytes = write_text_embeddings(&sample()).unwrap();
        let back =
            read_text_embeddings(Bytes::from(bytes), "text_embeddings.parquet", None).unwrap();
        assert_eq!(back, sample());
        assert_eq!(back.query("handle").unwrap(), unit(4, 1).as_slice());
        assert!(
            back.query("spoon")
                .unwrap_err()
                .contains("no embedding for query \"spoon\"")
        );
    }

    #[test]
    fn refuses_non_unit_norms_missing_negatives_and_garbage() {
        let mut bad = sample();
        bad.queries[0].1[0] = 2.0;
        let text = read_text_embeddings(
            Bytes::from(write_text_embeddings(&bad).unwrap()),
            "t.parquet",
            None,
        )
        .unwrap_err()
        .to_string();
        assert!(
            text.starts_with("t.parquet:") && text.contains("unit norm"),
            "{text}"
        );
        let mut none = sample();
        none.negatives.clear();
        let text = read_text_embeddings(
            Bytes::from(write_text_embeddings(&none).unwrap()),
            "t.parquet",
            None,
        )
        .unwrap_err()
        .to_string();
        assert!(
            text.contains("at least one row with role \"negative\""),
            "{text}"
        );
        let text = read_text_embeddings(Bytes::from_static(b"PAR1 garbage"), "t.parquet", None)
            .unwrap_err()
            .to_string();
        assert!(text.contains("not a readable parquet file"), "{text}");
    }

    #[test]
    fn the_size_is_checked_before_the_norms() {
        let mut short = sample();
        for (_, embedding) in short.queries.iter_mut().chain(short.negatives.iter_mut()) {
            embedding.truncate(2);
        }
        short.dim = 2;
        let text = read_text_embeddings(
            Bytes::from(write_text_embeddings(&short).unwrap()),
            "t.parquet",
            Some(4),
        )
        .unwrap_err()
        .to_string();
        assert!(text.contains("have 2 values, expected 4"), "{text}");
    }

    /// pyarrow writes Snappy unless told otherwise, and others gzip or LZ4: all must read.
    #[test]
    fn every_common_compression_reads() {
        use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
        use parquet::basic::{Compression, GzipLevel};
        use parquet::file::properties::WriterProperties;
        let embeddings = sample();
        let zstd = write_text_embeddings(&embeddings).unwrap();
        let batch = ParquetRecordBatchReaderBuilder::try_new(Bytes::from(zstd))
            .unwrap()
            .build()
            .unwrap()
            .next()
            .unwrap()
            .unwrap();
        for compression in [
            Compression::SNAPPY,
            Compression::GZIP(GzipLevel::default()),
            Compression::LZ4_RAW,
            Compression::UNCOMPRESSED,
        ] {
            let mut out = Vec::new();
            let properties = WriterProperties::builder()
                .set_compression(compression)
                .build();
            let mut writer =
                ArrowWriter::try_new(&mut out, batch.schema(), Some(properties)).unwrap();
            writer.write(&batch).unwrap();
            writer.close().unwrap();
            let back = read_text_embeddings(Bytes::from(out), "t.parquet", Some(4))
                .unwrap_or_else(|e| panic!("{compression:?}: {e}"));
            assert_eq!(back, embeddings, "{compression:?}");
        }
    }

    /// Found by fuzzing: a footer whose column chunk starts at a negative offset made the
    /// parquet crate panic; it is refused with a message.
    #[test]
    fn a_parquet_footer_with_a_negative_chunk_offset_is_refused_not_a_panic() {
        let bytes = include_bytes!("testdata/negative_chunk_offset.parquet");
        let error = read_text_embeddings(Bytes::from_static(bytes), "t.parquet", None)
            .unwrap_err()
            .to_string();
        assert!(
            error.starts_with("t.parquet: not a readable parquet file"),
            "{error}"
        );
    }
}
