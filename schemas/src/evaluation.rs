//! What the evaluate stage stores and reports: the scene figures, one row per (frame, query),
//! the summary its metrics manifest carries, and the names of the metrics the coordinator
//! keeps. A storage and REST contract: the worker writes it, the coordinator, the dashboard
//! and the report read it (docs/protocol.md §6 defines the figures).

use crate::api::MetricRow;
use crate::artifact::Manifest;
use serde::{Deserialize, Serialize};

/// The names of the metrics an evaluate job reports to the coordinator. The scene figures
/// have neither frame nor query; `IOU` and `HIT` are per (frame, query).
pub mod metric {
    /// Mean IoU over a scene's (frame, query) pairs.
    pub const MIOU: &str = "miou";
    /// Hits / pairs (the paper's "mAcc").
    pub const LOCALIZATION_ACCURACY: &str = "localization_accuracy";
    /// Number of (frame, query) pairs of a scene.
    pub const NUM_PAIRS: &str = "num_pairs";
    /// IoU of one (frame, query).
    pub const IOU: &str = "iou";
    /// 1 when one (frame, query) was localized, else 0.
    pub const HIT: &str = "hit";
}

/// A scene's figures over all its (frame, query) pairs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SceneFigures {
    /// Mean IoU over the pairs.
    pub miou: f64,
    /// Hits / pairs (the paper's "mAcc").
    pub localization_accuracy: f64,
    pub num_pairs: usize,
}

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
    /// Which views were scored (the dataset's protocol).
    #[serde(default)]
    pub protocol: crate::stage::Protocol,
    pub num_frames: usize,
    /// Test views skipped because they have no label file.
    pub num_unlabelled_test_views: usize,
    /// Frames whose camera was rescaled to the label's size.
    pub num_rescaled_frames: usize,
    pub num_gaussians_rendered: usize,
    pub seconds: f64,
    pub render_seconds: f64,
    /// Per level, the rank of the features' span when `pixel_norm` rendered its coordinates
    /// instead of all channels; null where all channels were rendered.
    #[serde(default)]
    pub subspace_ranks: [Option<usize>; 3],
    pub rows: Vec<MetricsRow>,
}

impl SceneEvaluation {
    /// The scene evaluation recorded in a metrics manifest's summary; the error names the
    /// manifest.
    pub fn from_manifest(manifest: &Manifest) -> Result<SceneEvaluation, String> {
        serde_json::from_value(manifest.summary.clone()).map_err(|e| {
            format!(
                "{}: summary is not a scene evaluation: {e}",
                manifest.location.manifest_key()
            )
        })
    }

    /// The metric rows an evaluate job reports: the scene figures ([`metric::MIOU`],
    /// [`metric::LOCALIZATION_ACCURACY`], [`metric::NUM_PAIRS`]) and per (frame, query)
    /// [`metric::IOU`] and [`metric::HIT`]. The evaluation's wall time is not a result: it
    /// stays in the manifest's summary (`seconds`), and the coordinator keeps every job's
    /// runtime in its own table (`/api/runs/{id}/jobs.csv`).
    pub fn metric_rows(&self) -> Vec<MetricRow> {
        let scene = |metric: &str, value: f64| MetricRow {
            frame: None,
            query: None,
            metric: metric.to_string(),
            value,
        };
        let mut rows = vec![
            scene(metric::MIOU, self.figures.miou),
            scene(
                metric::LOCALIZATION_ACCURACY,
                self.figures.localization_accuracy,
            ),
            scene(metric::NUM_PAIRS, self.figures.num_pairs as f64),
        ];
        for row in &self.rows {
            let hit = if row.hit { 1.0 } else { 0.0 };
            for (metric, value) in [(metric::IOU, row.iou), (metric::HIT, hit)] {
                rows.push(MetricRow {
                    frame: Some(row.frame.clone()),
                    query: Some(row.query.clone()),
                    metric: metric.to_string(),
                    value,
                });
            }
        }
        rows
    }
}

/// The numbers of a manifest's summary, as scene-level metric rows (what every stage but
/// evaluate reports).
pub fn summary_metrics(manifest: &Manifest) -> Vec<MetricRow> {
    let Some(summary) = manifest.summary.as_object() else {
        return Vec::new();
    };
    summary
        .iter()
        .filter_map(|(name, value)| {
            value.as_f64().map(|value| MetricRow {
                frame: None,
                query: None,
                metric: name.clone(),
                value,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn evaluation() -> SceneEvaluation {
        SceneEvaluation {
            protocol: Default::default(),
            scene: "scene_000".into(),
            trial: "baseline".into(),
            figures: SceneFigures {
                miou: 0.25,
                localization_accuracy: 0.5,
                num_pairs: 2,
            },
            pixel_norm: true,
            include_pruned: false,
            num_frames: 1,
            num_unlabelled_test_views: 0,
            num_rescaled_frames: 0,
            num_gaussians_rendered: 10,
            seconds: 1.5,
            render_seconds: 1.0,
            subspace_ranks: [None; 3],
            rows: ["mug", "cup"]
                .iter()
                .enumerate()
                .map(|(i, q)| MetricsRow {
                    scene: "scene_000".into(),
                    trial: "baseline".into(),
                    frame: "frame_00001".into(),
                    query: q.to_string(),
                    query_index: i as u32,
                    seg_level: 1,
                    iou: 0.5 * (1 - i) as f64,
                    loc_level: 2,
                    hit: i == 0,
                    max_relevancy: 0.9,
                })
                .collect(),
        }
    }

    #[test]
    fn metric_rows_are_the_figures_then_iou_and_hit_per_pair() {
        let rows = evaluation().metric_rows();
        let names: Vec<(&str, Option<&str>)> = rows
            .iter()
            .map(|r| (r.metric.as_str(), r.query.as_deref()))
            .collect();
        assert_eq!(
            names,
            [
                ("miou", None),
                ("localization_accuracy", None),
                ("num_pairs", None),
                ("iou", Some("mug")),
                ("hit", Some("mug")),
                ("iou", Some("cup")),
                ("hit", Some("cup")),
            ]
        );
        assert_eq!(rows[0].value, 0.25);
        assert_eq!(rows[4].value, 1.0);
        assert_eq!(rows[6].value, 0.0);
    }

    #[test]
    fn the_summary_flattens_the_figures() {
        let value = serde_json::to_value(evaluation()).unwrap();
        assert_eq!(value["miou"], 0.25);
        assert_eq!(value["num_pairs"], 2);
        let back: SceneEvaluation = serde_json::from_value(value).unwrap();
        assert_eq!(back, evaluation());
    }
}
