//! Segmentation, localization and level selection of the LangSplat protocol (docs/protocol.md §6),
//! per (frame, query), and the scene figures over all (frame, query) pairs.
//!
//! Arithmetic follows the reference's float32 order where it matters for ties and thresholds.

use super::filters::{box_filter, majority_filter};
use crate::formats::lerf_labels::PixelBox;

/// The protocol's constants (defaults: LangSplat's; see `EvaluateParams`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProtocolConstants {
    /// Edge of the mean filter (30).
    pub box_filter_size: usize,
    /// Weight w of the filtered map in r' = w·box + (1 − w)·r (0.5).
    pub blend: f32,
    /// Threshold on the normalized map (0.4).
    pub threshold: f32,
    /// Edge of the majority filter (7).
    pub majority_filter_size: usize,
}

impl Default for ProtocolConstants {
    fn default() -> Self {
        Self {
            box_filter_size: 30,
            blend: 0.5,
            threshold: 0.4,
            majority_filter_size: 7,
        }
    }
}

/// What one level gives for one (frame, query).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LevelOutcome {
    /// max r' of the blended map: the segmentation level score.
    pub seg_score: f32,
    /// IoU of this level's predicted mask with the GT mask.
    pub iou: f64,
    /// max of the mean-filtered raw relevancy: the localization level score.
    pub loc_score: f32,
    /// Whether a pixel tied at `loc_score` lies in a GT box.
    pub hit: bool,
}

/// The blend r' = w·box + (1 − w)·r; for w = 0.5 this is bit for bit LangSplat's
/// `0.5 * (box + r)` (halving is exact).
pub fn blend(raw: &[f32], boxed: &[f32], weight: f32) -> Vec<f32> {
    raw.iter()
        .zip(boxed)
        .map(|(&r, &b)| {
            if weight == 0.5 {
                0.5 * (b + r)
            } else {
                weight * b + (1.0 - weight) * r
            }
        })
        .collect()
}

/// The thresholded mask before smoothing: o = clip(2 (r' − min) / (max(r' − min) + 1e-9) − 1,
/// 0, 1) > threshold, in LangSplat's float32 order.
pub fn threshold_mask(blended: &[f32], threshold: f32) -> Vec<u8> {
    let min = blended.iter().copied().fold(f32::INFINITY, f32::min);
    let max_shifted = blended
        .iter()
        .map(|&v| v - min)
        .fold(f32::NEG_INFINITY, f32::max);
    let denominator = max_shifted + 1e-9;
    blended
        .iter()
        .map(|&v| {
            let o = ((v - min) / denominator * 2.0 - 1.0).clamp(0.0, 1.0);
            u8::from(o > threshold)
        })
        .collect()
}

/// |pred ∧ gt| / |pred ∨ gt|; 0 when both are empty (the stage refuses an empty GT mask, so
/// this never reaches a result).
pub fn iou(pred: &[u8], gt: &[u8]) -> f64 {
    assert_eq!(pred.len(), gt.len(), "masks of one size");
    let (mut intersection, mut union) = (0u64, 0u64);
    for (&p, &g) in pred.iter().zip(gt) {
        let (p, g) = (p != 0, g != 0);
        intersection += u64::from(p && g);
        union += u64::from(p || g);
    }
    if union == 0 {
        0.0
    } else {
        intersection as f64 / union as f64
    }
}

/// The maximum of a map and whether any pixel equal to it (all ties count) lies inside any
/// of the boxes (inclusive bounds): LangSplat's localization test.
pub fn argmax_hit(map: &[f32], width: usize, boxes: &[PixelBox]) -> (f32, bool) {
    let max = map.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let hit = map.iter().enumerate().any(|(pixel, &v)| {
        v == max && {
            let (x, y) = ((pixel % width) as i64, (pixel / width) as i64);
            boxes.iter().any(|b| b.contains(x, y))
        }
    });
    (max, hit)
}

/// One level of one (frame, query): segmentation (box filter, blend, normalize, threshold,
/// majority filter, IoU) and localization (box filter of the raw map, argmax set, boxes).
/// Returns the outcome and the blended map r' (for the heatmap).
pub fn evaluate_level(
    raw: &[f32],
    width: usize,
    height: usize,
    gt_mask: &[u8],
    gt_boxes: &[PixelBox],
    constants: &ProtocolConstants,
) -> (LevelOutcome, Vec<f32>) {
    let boxed = box_filter(raw, width, height, constants.box_filter_size);
    let (loc_score, hit) = argmax_hit(&boxed, width, gt_boxes);
    let blended = blend(raw, &boxed, constants.blend);
    let seg_score = blended.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mask = threshold_mask(&blended, constants.threshold);
    let mask = majority_filter(&mask, width, height, constants.majority_filter_size);
    let outcome = LevelOutcome {
        seg_score,
        iou: iou(&mask, gt_mask),
        loc_score,
        hit,
    };
    (outcome, blended)
}

/// The index of the largest score; the first wins ties (`torch.argmax`, `np.argmax`).
pub fn choose_level(scores: &[f32]) -> usize {
    let mut best = 0;
    for (index, &score) in scores.iter().enumerate() {
        if score > scores[best] {
            best = index;
        }
    }
    best
}

/// The result of one (frame, query) once its levels are chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QueryOutcome {
    /// Index into the levels of the segmentation level (largest max r').
    pub seg_level: usize,
    pub iou: f64,
    /// Index of the localization level (largest max of the filtered raw map).
    pub loc_level: usize,
    pub hit: bool,
    /// max r' at the segmentation level.
    pub max_relevancy: f32,
}

/// Chooses the segmentation and localization levels independently, as the reference does.
pub fn choose(levels: &[LevelOutcome]) -> QueryOutcome {
    let seg_scores: Vec<f32> = levels.iter().map(|l| l.seg_score).collect();
    let loc_scores: Vec<f32> = levels.iter().map(|l| l.loc_score).collect();
    let (seg_level, loc_level) = (choose_level(&seg_scores), choose_level(&loc_scores));
    QueryOutcome {
        seg_level,
        iou: levels[seg_level].iou,
        loc_level,
        hit: levels[loc_level].hit,
        max_relevancy: levels[seg_level].seg_score,
    }
}

pub use nrgs_schemas::evaluation::SceneFigures;

/// mIoU and localization accuracy over the pairs; both 0 when there are none.
pub fn scene_figures(outcomes: &[QueryOutcome]) -> SceneFigures {
    let n = outcomes.len();
    let (iou_sum, hits) = outcomes.iter().fold((0.0, 0usize), |(s, h), o| {
        (s + o.iou, h + usize::from(o.hit))
    });
    SceneFigures {
        miou: if n == 0 { 0.0 } else { iou_sum / n as f64 },
        localization_accuracy: if n == 0 { 0.0 } else { hits as f64 / n as f64 },
        num_pairs: n,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn level_selection_picks_the_first_on_ties() {
        assert_eq!(choose_level(&[0.7, 0.9, 0.9]), 1);
        assert_eq!(choose_level(&[0.5, 0.5, 0.5]), 0);
        assert_eq!(choose_level(&[0.1, 0.2, 0.3]), 2);
        let level = |seg_score, iou, loc_score, hit| LevelOutcome {
            seg_score,
            iou,
            loc_score,
            hit,
        };
        let chosen = choose(&[
            level(0.8, 0.1, 0.6, false),
            level(0.8, 0.9, 0.7, true),
            level(0.7, 0.5, 0.7, false),
        ]);
        assert_eq!((chosen.seg_level, chosen.loc_level), (0, 1));
        assert_eq!(
            (chosen.iou, chosen.hit, chosen.max_relevancy),
            (0.1, true, 0.8)
        );
    }

    #[test]
    fn threshold_follows_the_normalization() {
        // min 0.2, max − min 0.8: o = 2 (v − 0.2)/0.8 − 1 → 0.2: 0 (−1 clipped), 0.6: 0,
        // 0.7: 0.25, 0.8: 0.5, 1.0: 1.
        let mask = threshold_mask(&[0.2, 0.6, 0.7, 0.8, 1.0], 0.4);
        assert_eq!(mask, [0, 0, 0, 1, 1]);
        // A constant map normalizes to −1 everywhere: nothing is selected.
        assert_eq!(threshold_mask(&[0.5; 4], 0.4), [0; 4]);
    }

    #[test]
    fn iou_and_ties_of_the_argmax() {
        assert_eq!(iou(&[1, 1, 0, 0], &[0, 1, 1, 0]), 1.0 / 3.0);
        assert_eq!(iou(&[0, 0], &[0, 0]), 0.0);
        // 3×2 map with the maximum at (x 0, y 0) and (x 2, y 1); a box around (2, 1) hits.
        let map = [0.9, 0.1, 0.2, 0.3, 0.4, 0.9];
        let inside = PixelBox {
            x_min: 2,
            y_min: 1,
            x_max: 2,
            y_max: 1,
        };
        assert_eq!(argmax_hit(&map, 3, &[inside]), (0.9, true));
        let elsewhere = PixelBox {
            x_min: 1,
            y_min: 0,
            x_max: 1,
            y_max: 1,
        };
        assert_eq!(argmax_hit(&map, 3, &[elsewhere]), (0.9, false));
    }

    /// An 80×60 map, relevancy 0.9 on the rectangle rows 20..30 × columns 30..45 (150 px) and
    /// 0.3 elsewhere. The 30×30 mean filter lies in [0.3, 0.4], so the blend is ≥ 0.6 inside
    /// and ≤ 0.35 outside with min 0.3 and max − min ≤ 0.35: o > 0.4 ⇔ r' > 0.545 selects the
    /// rectangle exactly. The 7×7 majority filter then drops 5 pixels at each corner (a corner
    /// pixel at (a, b) inside keeps (4 + a)(4 + b) > 24.5 ones of 49: (0,0) 16, (0,1) 20,
    /// (0,2) 24 and their mirrors fail, (1,1) 25 passes): 130 pixels, IoU 130/150 against
    /// the rectangle. The filtered raw map peaks at 0.3 + 0.6·150/900 = 0.4 wherever the
    /// window covers the whole blob (rows 15..=35, columns 30..=45), which overlaps the blob.
    #[test]
    fn a_known_blob_gives_the_known_iou_and_hit() {
        let (w, h) = (80usize, 60usize);
        let inside = |i: usize, j: usize| (20..30).contains(&i) && (30..45).contains(&j);
        let raw: Vec<f32> = (0..w * h)
            .map(|p| if inside(p / w, p % w) { 0.9 } else { 0.3 })
            .collect();
        let gt: Vec<u8> = (0..w * h).map(|p| u8::from(inside(p / w, p % w))).collect();
        let blob_box = PixelBox {
            x_min: 30,
            y_min: 20,
            x_max: 44,
            y_max: 29,
        };
        let constants = ProtocolConstants::default();
        let (outcome, blended) = evaluate_level(&raw, w, h, &gt, &[blob_box], &constants);
        assert_eq!(outcome.iou, 130.0 / 150.0);
        assert!(outcome.hit);
        assert_eq!(blended.len(), w * h);
        assert!((outcome.loc_score - 0.4).abs() < 1e-6);
        assert!((outcome.seg_score - 0.65).abs() < 1e-6);
        // GT = the rectangle's columns 30..38 (80 px): the prediction keeps 70 of them (the
        // two left corners lose 10), union 130 + 80 − 70 = 140: IoU 1/2. A box outside the
        // argmax region (rows 15..=35, columns 30..=45) is no hit.
        let left: Vec<u8> = (0..w * h)
            .map(|p| u8::from(inside(p / w, p % w) && p % w < 38))
            .collect();
        let far = PixelBox {
            x_min: 0,
            y_min: 40,
            x_max: 29,
            y_max: 59,
        };
        let (outcome, _) = evaluate_level(&raw, w, h, &left, &[far], &constants);
        assert_eq!(outcome.iou, 0.5);
        assert!(!outcome.hit);
        let figures = scene_figures(&[
            QueryOutcome {
                seg_level: 0,
                iou: 1.0,
                loc_level: 0,
                hit: true,
                max_relevancy: 0.9,
            },
            QueryOutcome {
                seg_level: 1,
                iou: 0.5,
                loc_level: 2,
                hit: false,
                max_relevancy: 0.8,
            },
        ]);
        assert_eq!(
            (
                figures.miou,
                figures.localization_accuracy,
                figures.num_pairs
            ),
            (0.75, 0.5, 2)
        );
    }
}
