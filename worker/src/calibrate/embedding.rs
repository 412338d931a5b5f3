//! Embedding-geometry statistics of a dataset's features against its text embeddings
//! (docs/benchmarks.md §Embedding geometry). Each statistic is a mean over masks (rows of
//! `_f.npy`) or pairs; the ground truth of a row (the node whose feature it took) comes from
//! the generator for synthetic datasets.

use crate::formats::text_embeddings::TextEmbeddings;
use serde::Serialize;
use std::collections::HashMap;

/// The rows of one training view with, per row, the node whose feature it took.
#[derive(Debug, Clone)]
pub struct ViewRows {
    pub dim: usize,
    /// num_rows × dim.
    pub features: Vec<f32>,
    /// Per row, the node (index into the scene's nodes).
    pub nodes: Vec<usize>,
}

/// What the statistics need of a scene's hierarchy.
#[derive(Debug, Clone)]
pub struct SceneNodes {
    pub names: Vec<String>,
    pub levels: Vec<u8>,
    pub parents: Vec<Option<usize>>,
}

impl SceneNodes {
    fn whole(&self, mut node: usize) -> usize {
        for _ in 0..self.names.len() {
            match self.parents[node] {
                Some(parent) if parent < self.names.len() => node = parent,
                _ => break,
            }
        }
        node
    }
}

/// The statistics; `None` where nothing was there to measure.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct EmbeddingSummary {
    /// Rows measured (rows whose node has a text embedding).
    pub num_rows: usize,
    pub matched: Option<f64>,
    pub other_whole: Option<f64>,
    /// Fraction of (row, other whole) pairs whose cosine is below the row's matched one.
    pub matched_above_other: Option<f64>,
    pub sibling: Option<f64>,
    pub image_different_wholes: Option<f64>,
    pub image_same_node: Option<f64>,
    pub text_text: Option<f64>,
    /// Median LangSplat relevancy of the matched query on its own mask.
    pub relevancy_median: Option<f64>,
}

#[derive(Default)]
struct Mean {
    sum: f64,
    count: u64,
}

impl Mean {
    fn add(&mut self, value: f64) {
        self.sum += value;
        self.count += 1;
    }
    fn get(&self) -> Option<f64> {
        (self.count > 0).then(|| self.sum / self.count as f64)
    }
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| f64::from(*x) * f64::from(*y))
        .sum()
}

fn cosine(a: &[f32], b: &[f32]) -> f64 {
    let norm = (dot(a, a) * dot(b, b)).sqrt();
    if norm > 0.0 { dot(a, b) / norm } else { 0.0 }
}

/// LangSplat's relevancy of a query against the canonical negatives (docs/protocol.md §5):
/// minₖ exp(10 c_q) / (exp(10 c_q) + exp(10 c_k)).
pub fn relevancy(query_cosine: f64, negative_cosines: &[f64]) -> f64 {
    negative_cosines
        .iter()
        .map(|&c| 1.0 / (1.0 + (10.0 * (c - query_cosine)).exp()))
        .fold(1.0, f64::min)
}

/// Pairs (a, b), a < b, of `n` items, at most about `limit` of them, spread evenly.
fn pairs(n: usize, limit: usize) -> impl Iterator<Item = (usize, usize)> {
    let total = n * n.saturating_sub(1) / 2;
    let stride = total.div_ceil(limit.max(1)).max(1);
    (0..n)
        .flat_map(move |a| (a + 1..n).map(move |b| (a, b)))
        .step_by(stride)
}

/// Statistics over the scenes' rows. `texts` gives the text embedding of a node name (the
/// dataset's queries); rows whose node has none are skipped.
pub fn embedding_statistics(
    scenes: &[(SceneNodes, Vec<ViewRows>)],
    texts: &TextEmbeddings,
) -> EmbeddingSummary {
    let text_of: HashMap<&str, &[f32]> = texts
        .queries
        .iter()
        .map(|(name, embedding)| (name.as_str(), embedding.as_slice()))
        .collect();
    let (mut matched, mut other, mut above, mut sibling): (Mean, Mean, Mean, Mean) =
        Default::default();
    let (mut different, mut same) = (Mean::default(), Mean::default());
    let mut relevancies = Vec::new();
    let mut num_rows = 0;
    for (nodes, views) in scenes {
        let text = |node: usize| text_of.get(nodes.names[node].as_str()).copied();
        let wholes: Vec<usize> = (0..nodes.names.len())
            .filter(|&n| nodes.levels[n] == 3 && text(n).is_some())
            .collect();
        // (view, row, node) of whole-level rows, for the image–image pairs.
        let mut whole_rows: Vec<(usize, &[f32], usize)> = Vec::new();
        for (v, view) in views.iter().enumerate() {
            for (r, &node) in view.nodes.iter().enumerate() {
                let row = &view.features[r * view.dim..(r + 1) * view.dim];
                if nodes.levels[node] == 3 && text(node).is_some() {
                    whole_rows.push((v, row, node));
                }
                let Some(own) = text(node) else { continue };
                num_rows += 1;
                let c = cosine(row, own);
                Mean::add(&mut matched, c);
                let own_whole = nodes.whole(node);
                for &w in wholes.iter().filter(|&&w| w != own_whole) {
                    let o = cosine(row, text(w).unwrap_or(own));
                    Mean::add(&mut other, o);
                    Mean::add(&mut above, f64::from(u8::from(o < c)));
                }
                let siblings = (0..nodes.names.len()).filter(|&s| {
                    s != node
                        && nodes.parents[s] == nodes.parents[node]
                        && nodes.levels[s] == nodes.levels[node]
                        && nodes.parents[node].is_some()
                });
                for s in siblings {
                    if let Some(t) = text(s) {
                        Mean::add(&mut sibling, cosine(row, t));
                    }
                }
                let negatives: Vec<f64> = texts
                    .negatives
                    .iter()
                    .map(|(_, n)| cosine(row, n))
                    .collect();
                relevancies.push(relevancy(c, &negatives));
            }
        }
        for (a, b) in pairs(whole_rows.len(), 200_000) {
            let (va, ra, na) = whole_rows[a];
            let (vb, rb, nb) = whole_rows[b];
            if na != nb {
                different.add(cosine(ra, rb));
            } else if va != vb {
                same.add(cosine(ra, rb));
            }
        }
    }
    let mut text_text = Mean::default();
    for (a, b) in pairs(texts.queries.len(), 200_000) {
        text_text.add(cosine(&texts.queries[a].1, &texts.queries[b].1));
    }
    relevancies.sort_by(f64::total_cmp);
    EmbeddingSummary {
        num_rows,
        matched: matched.get(),
        other_whole: other.get(),
        matched_above_other: above.get(),
        sibling: sibling.get(),
        image_different_wholes: different.get(),
        image_same_node: same.get(),
        text_text: text_text.get(),
        relevancy_median: (!relevancies.is_empty())
            .then(|| super::geometry::quantile(&relevancies, 0.5)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relevancy_is_one_half_at_equal_cosines_and_takes_the_worst_negative() {
        assert!((relevancy(0.3, &[0.3]) - 0.5).abs() < 1e-12);
        let r = relevancy(0.3, &[0.1, 0.25]);
        assert!((r - 1.0 / (1.0 + (-0.5f64).exp())).abs() < 1e-12);
    }

    #[test]
    fn statistics_of_a_hand_made_scene() {
        // Two wholes with one part each; texts along axes, rows built to known cosines.
        let e = |k: usize| -> Vec<f32> { (0..4).map(|i| f32::from(u8::from(i == k))).collect() };
        let nodes = SceneNodes {
            names: vec!["a".into(), "a part".into(), "b".into()],
            levels: vec![3, 2, 3],
            parents: vec![None, Some(0), None],
        };
        let texts = TextEmbeddings {
            dim: 4,
            queries: vec![
                ("a".into(), e(0)),
                ("a part".into(), e(1)),
                ("b".into(), e(2)),
            ],
            negatives: vec![("object".into(), e(3))],
        };
        // Row of "a" in two views: 0.6 on a, 0.8 on the negative axis.
        let row_a = vec![0.6, 0.0, 0.0, 0.8];
        let row_b = vec![0.0, 0.0, 1.0, 0.0];
        let view = |rows: Vec<Vec<f32>>, nodes: Vec<usize>| ViewRows {
            dim: 4,
            features: rows.concat(),
            nodes,
        };
        let views = vec![
            view(vec![row_a.clone(), row_b.clone()], vec![0, 2]),
            view(vec![row_a.clone()], vec![0]),
        ];
        let s = embedding_statistics(&[(nodes, views)], &texts);
        assert_eq!(s.num_rows, 3);
        assert!(
            (s.matched.unwrap() - (0.6 + 1.0 + 0.6) / 3.0).abs() < 1e-6,
            "{s:?}"
        );
        assert_eq!(s.other_whole, Some(0.0));
        assert_eq!(s.matched_above_other, Some(1.0));
        // Same node in two views: the two rows of "a" (cosine 1); different wholes: a vs b.
        assert!((s.image_same_node.unwrap() - 1.0).abs() < 1e-9);
        assert_eq!(s.image_different_wholes, Some(0.0));
        assert_eq!(s.text_text, Some(0.0));
        assert!(s.sibling.is_none());
    }
}
