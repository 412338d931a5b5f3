//! The LERF relevancy (docs/protocol.md §6): r = min_j softmax(τ [φ·t_q, φ·t_neg_j])_0 =
//! sigmoid(τ (φ·t_q − max_j φ·t_neg_j)), from the dot products of a pixel's feature φ with
//! the query and the negatives.

use rayon::prelude::*;

/// Below this pixel norm a feature counts as zero: φ / max(‖φ‖, ε), as
/// `torch.nn.functional.normalize` does, so an empty pixel keeps φ = 0 (relevancy 0.5).
pub const PIXEL_NORM_EPSILON: f32 = 1e-12;

/// The logistic function, computed without overflow for large |x|.
pub fn sigmoid(x: f32) -> f32 {
    if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}

/// Relevancy of one pixel from its dot products p = φ·t_q and n_j = φ·t_neg_j:
/// sigmoid(τ (p − max_j n_j)). At least one negative is required.
pub fn relevancy(query_dot: f32, negative_dots: &[f32], temperature: f32) -> f32 {
    assert!(!negative_dots.is_empty(), "at least one negative");
    let max_negative = negative_dots
        .iter()
        .copied()
        .fold(f32::NEG_INFINITY, f32::max);
    sigmoid(temperature * (query_dot - max_negative))
}

/// Rendered dot products of one view: per pixel, K values φ·d_k for the frame's directions
/// (its queries first, then the negatives), and optionally ‖φ‖.
#[derive(Debug, Clone, PartialEq)]
pub struct PixelDots {
    pub width: usize,
    pub height: usize,
    /// Directions per pixel: `num_queries + num_negatives`.
    pub num_directions: usize,
    pub num_queries: usize,
    /// H × W × K, pixel-major.
    pub dots: Vec<f32>,
    /// H × W pixel norms ‖φ‖ when `pixel_norm` is on; `None` leaves the dot products as they
    /// are (OccamLGS's own evaluation).
    pub norms: Option<Vec<f32>>,
}

impl PixelDots {
    /// The H × W relevancy map of query `query` (0-based among the frame's queries):
    /// dot products divided by max(‖φ‖, ε) when norms are present, then [`relevancy`].
    pub fn relevancy_map(&self, query: usize, temperature: f32) -> Vec<f32> {
        assert!(query < self.num_queries, "query index in range");
        assert!(
            self.num_directions > self.num_queries,
            "at least one negative direction"
        );
        let k = self.num_directions;
        let q = self.num_queries;
        let mut out = vec![0.0f32; self.width * self.height];
        out.par_iter_mut().enumerate().for_each(|(pixel, o)| {
            let dots = &self.dots[pixel * k..(pixel + 1) * k];
            let scale = match &self.norms {
                Some(norms) => 1.0 / norms[pixel].max(PIXEL_NORM_EPSILON),
                None => 1.0,
            };
            // scale > 0 and rounding is monotonic: max_j (s n_j) = s max_j n_j exactly.
            let max_negative = dots[q..].iter().copied().fold(f32::NEG_INFINITY, f32::max);
            *o = sigmoid(temperature * (dots[query] * scale - max_negative * scale));
        });
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn unit(rng: &mut ChaCha8Rng, dim: usize) -> Vec<f32> {
        let v: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        v.iter().map(|x| x / norm).collect()
    }

    fn dot(a: &[f32], b: &[f32]) -> f32 {
        a.iter().zip(b).map(|(x, y)| x * y).sum()
    }

    #[test]
    fn relevancy_is_the_min_over_negatives_of_the_pairwise_softmax() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..200 {
            let phi = unit(&mut rng, 16);
            let query = unit(&mut rng, 16);
            let negatives: Vec<Vec<f32>> = (0..4).map(|_| unit(&mut rng, 16)).collect();
            let p = dot(&phi, &query);
            let n: Vec<f32> = negatives.iter().map(|t| dot(&phi, t)).collect();
            // LangSplat: softmax(10 [p, n_j])[0] for each j, then the minimum.
            let softmax_min = n
                .iter()
                .map(|&nj| {
                    let (a, b) = ((10.0 * p).exp(), (10.0 * nj).exp());
                    a / (a + b)
                })
                .fold(f32::INFINITY, f32::min);
            let max_n = n.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let expected = 1.0 / (1.0 + (-10.0 * (p - max_n)).exp());
            let got = relevancy(p, &n, 10.0);
            assert!((got - expected).abs() < 1e-6, "{got} vs {expected}");
            assert!((got - softmax_min).abs() < 1e-5, "{got} vs {softmax_min}");
        }
    }

    #[test]
    fn sigmoid_is_stable_at_the_extremes() {
        assert_eq!(sigmoid(-200.0), 0.0);
        assert_eq!(sigmoid(200.0), 1.0);
        assert_eq!(sigmoid(0.0), 0.5);
    }

    #[test]
    fn maps_divide_by_the_pixel_norm_and_empty_pixels_are_one_half() {
        // Two pixels, one query and one negative: pixel 0 has φ·t = (2, 1) and ‖φ‖ = 4;
        // pixel 1 is empty.
        let mut dots = PixelDots {
            width: 2,
            height: 1,
            num_directions: 2,
            num_queries: 1,
            dots: vec![2.0, 1.0, 0.0, 0.0],
            norms: Some(vec![4.0, 0.0]),
        };
        let map = dots.relevancy_map(0, 10.0);
        assert!((map[0] - sigmoid(10.0 * 0.25)).abs() < 1e-7);
        assert_eq!(map[1], 0.5);
        dots.norms = None;
        let map = dots.relevancy_map(0, 10.0);
        assert!((map[0] - sigmoid(10.0)).abs() < 1e-7);
    }
}
