//! The embedding model (docs/benchmarks.md §Embedding geometry): unit "text" embeddings per node,
//! hierarchically related, generic canonical negatives, and noisy image features per mask with a
//! shared component and a modality gap, as CLIP image features have. Formulas on
//! `EmbeddingParams`.

use super::random::{blend, name_key, normalized, purpose, stream, unit_vector};
use super::scene::{Node, TextRecipe};
use nrgs_schemas::synth::EmbeddingParams;
use rand::Rng;

/// The embedding space of one dataset: everything is a function of the dataset seed and the
/// names, so a name has one embedding in every scene.
#[derive(Debug, Clone)]
pub struct EmbeddingSpace {
    seed: u64,
    params: EmbeddingParams,
    common_text: Vec<f64>,
    shared_image: Vec<f64>,
}

impl EmbeddingSpace {
    /// The space of a dataset seed.
    pub fn new(seed: u64, params: &EmbeddingParams) -> Self {
        let dim = params.dim as usize;
        let common_text = unit_vector(&mut stream(seed, &[purpose::TEXT]), dim);
        let mut shared_image = unit_vector(&mut stream(seed, &[purpose::IMAGE_SHARED]), dim);
        if params.orthogonal_modalities {
            let overlap: f64 = shared_image
                .iter()
                .zip(&common_text)
                .map(|(s, c)| s * c)
                .sum();
            let rest: Vec<f64> = shared_image
                .iter()
                .zip(&common_text)
                .map(|(s, c)| s - overlap * c)
                .collect();
            shared_image = normalized(&rest);
        }
        Self {
            seed,
            params: params.clone(),
            common_text,
            shared_image,
        }
    }

    /// Feature dimension.
    pub fn dim(&self) -> usize {
        self.params.dim as usize
    }

    /// r(key): the random unit direction of a name.
    fn direction(&self, key: &str) -> Vec<f64> {
        let mut rng = stream(self.seed, &[purpose::TEXT, name_key(key)]);
        unit_vector(&mut rng, self.dim())
    }

    /// normalize(α c_text + r(kind)).
    fn root(&self, kind: &str) -> Vec<f64> {
        let weighted: Vec<f64> = self
            .common_text
            .iter()
            .map(|c| c * self.params.text_common_weight)
            .collect();
        blend(&weighted, 1.0, &self.direction(&format!("root:{kind}")))
    }

    /// A canonical negative ("object", "things", …): a generic text embedding.
    pub fn negative(&self, name: &str) -> Vec<f32> {
        let root = self.root(&format!("negative:{name}"));
        if self.params.negative_image_weight > 0.0 {
            to_f32(&blend(
                &root,
                self.params.negative_image_weight,
                &self.shared_image,
            ))
        } else {
            to_f32(&root)
        }
    }

    /// The text embeddings and image directions of a scene's nodes.
    pub fn nodes(&self, nodes: &[Node]) -> NodeEmbeddings {
        NodeEmbeddings {
            texts: self.node_texts(nodes),
            images: self.node_images(nodes),
        }
    }

    /// e(n), the own image direction of every node; empty vectors when the model has none
    /// (`image_node_weight` 0).
    pub fn node_images(&self, nodes: &[Node]) -> Vec<Vec<f64>> {
        if self.params.image_node_weight == 0.0 {
            return vec![Vec::new(); nodes.len()];
        }
        let mut images: Vec<Option<Vec<f64>>> = vec![None; nodes.len()];
        for index in 0..nodes.len() {
            self.resolve_image(nodes, index, &mut images, 0);
        }
        images.into_iter().map(Option::unwrap_or_default).collect()
    }

    fn resolve_image(
        &self,
        nodes: &[Node],
        index: usize,
        images: &mut Vec<Option<Vec<f64>>>,
        depth: usize,
    ) -> Vec<f64> {
        if let Some(image) = &images[index] {
            return image.clone();
        }
        let own = self.direction(&format!("image:{}", nodes[index].name));
        let image = match nodes[index].parent {
            // A cycle cannot come from the generator; labelled files are checked for one.
            Some(parent) if parent < nodes.len() && depth < nodes.len() => {
                let base = self.resolve_image(nodes, parent, images, depth + 1);
                blend(&base, self.params.image_node_spread, &own)
            }
            _ => own,
        };
        images[index] = Some(image.clone());
        image
    }

    /// The unit text embedding of every node (children after parents or not).
    pub fn node_texts(&self, nodes: &[Node]) -> Vec<Vec<f64>> {
        let mut texts: Vec<Option<Vec<f64>>> = vec![None; nodes.len()];
        for index in 0..nodes.len() {
            self.resolve(nodes, index, &mut texts, 0);
        }
        texts.into_iter().map(Option::unwrap_or_default).collect()
    }

    fn resolve(
        &self,
        nodes: &[Node],
        index: usize,
        texts: &mut Vec<Option<Vec<f64>>>,
        depth: usize,
    ) -> Vec<f64> {
        if let Some(text) = &texts[index] {
            return text.clone();
        }
        let p = &self.params;
        let text = match &nodes[index].recipe {
            TextRecipe::Root { kind, colour } => {
                let base = self.root(kind);
                match colour {
                    Some(colour) => blend(
                        &base,
                        p.colour_spread,
                        &self.direction(&format!("colour:{colour}")),
                    ),
                    None => base,
                }
            }
            TextRecipe::Part { kind, name } => blend(
                &self.root(kind),
                p.part_spread,
                &self.direction(&format!("part:{name}")),
            ),
            TextRecipe::Child {
                parent,
                name,
                level,
            } => {
                // A cycle cannot come from the generator; labelled files are checked for one.
                let base = if depth < nodes.len() {
                    self.resolve(nodes, *parent, texts, depth + 1)
                } else {
                    self.root(name)
                };
                let spread = if *level == 2 {
                    p.part_spread
                } else {
                    p.subpart_spread
                };
                blend(&base, spread, &self.direction(&format!("child:{name}")))
            }
        };
        texts[index] = Some(text.clone());
        text
    }

    /// The image feature of a mask showing node `node` of `embeddings`:
    /// normalize(g · (t − β · c_text) + w · c_image + v · e + σ · ε), ε a unit vector drawn
    /// from `rng` (the names on `EmbeddingParams`).
    pub fn image_feature(
        &self,
        embeddings: &NodeEmbeddings,
        node: usize,
        rng: &mut impl Rng,
    ) -> Vec<f32> {
        let p = &self.params;
        let text = &embeddings.texts[node];
        let mut sum: Vec<f64> = text
            .iter()
            .zip(&self.common_text)
            .zip(&self.shared_image)
            .map(|((t, c), s)| {
                p.image_text_weight * (t - p.image_text_centring * c) + p.image_shared_weight * s
            })
            .collect();
        if p.image_node_weight > 0.0 {
            for (value, e) in sum.iter_mut().zip(&embeddings.images[node]) {
                *value += p.image_node_weight * e;
            }
        }
        if p.view_noise > 0.0 {
            let noise = unit_vector(rng, self.dim());
            for (value, e) in sum.iter_mut().zip(noise) {
                *value += p.view_noise * e;
            }
        }
        to_f32(&normalized(&sum))
    }
}

/// The text embeddings and the own image directions of a scene's nodes, by node index.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeEmbeddings {
    pub texts: Vec<Vec<f64>>,
    /// Empty vectors when the model has no own image directions.
    pub images: Vec<Vec<f64>>,
}

/// f64 → f32, renormalized in f32 so that the stored rows are unit within f32 rounding.
pub fn to_f32(v: &[f64]) -> Vec<f32> {
    let v: Vec<f32> = v.iter().map(|&x| x as f32).collect();
    let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    if norm > 0.0 {
        v.into_iter().map(|x| x / norm).collect()
    } else {
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cosine(a: &[f64], b: &[f64]) -> f64 {
        a.iter().zip(b).map(|(x, y)| x * y).sum()
    }

    #[test]
    fn hierarchy_is_reflected_in_similarities() {
        let space = EmbeddingSpace::new(7, &EmbeddingParams::default());
        let node = |name: &str, parent, recipe| Node {
            name: name.into(),
            level: 1,
            parent,
            recipe,
            queried: true,
        };
        let nodes = vec![
            node(
                "red mug",
                None,
                TextRecipe::Root {
                    kind: "mug".into(),
                    colour: Some("red".into()),
                },
            ),
            node(
                "mug body",
                Some(0),
                TextRecipe::Part {
                    kind: "mug".into(),
                    name: "mug body".into(),
                },
            ),
            node(
                "mug rim",
                Some(1),
                TextRecipe::Child {
                    parent: 1,
                    name: "mug rim".into(),
                    level: 1,
                },
            ),
            node(
                "teapot",
                None,
                TextRecipe::Root {
                    kind: "teapot".into(),
                    colour: None,
                },
            ),
        ];
        let embeddings = space.nodes(&nodes);
        let t = &embeddings.texts;
        assert!(cosine(&t[1], &t[2]) > cosine(&t[3], &t[2]));
        assert!(cosine(&t[0], &t[1]) > cosine(&t[0], &t[3]));
        // Same name, same embedding, in any scene of the dataset.
        assert_eq!(space.node_texts(&nodes[..2]), t[..2].to_vec());
        let mut rng = stream(0, &[1]);
        let feature = space.image_feature(&embeddings, 2, &mut rng);
        let norm: f32 = feature.iter().map(|x| x * x).sum();
        assert!((norm - 1.0).abs() < 1e-5);
    }
}
