//! The variance-weighted loss (paper Eq. 6-8, PROTOCOL.md §5):
//! p_i = exp(−γ ṽ_i), ṽ_i = (v_i − min v) / (max v − min v + ε) over the scene's level;
//! L = (1/N) Σ p_i · [‖f_i − f̂_i‖² + λ_cos · (1 − cos(f_i, f̂_i))].

use candle_core::{D, Tensor};

/// ε of the variance normalization.
pub const VARIANCE_EPSILON: f64 = 1e-8;

/// Smallest norm product in the cosine (as PyTorch's `cosine_similarity`).
pub const COSINE_EPSILON: f64 = 1e-8;

/// The weights p_i of one level's samples from their variance norms v_i (Eq. 7). With
/// `gamma` = 0 every weight is 1.
pub fn variance_weights(variance_norms: &[f32], gamma: f64) -> Vec<f32> {
    let (min, max) = variance_norms
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(f64::from(v)), hi.max(f64::from(v)))
        });
    variance_norms
        .iter()
        .map(|&v| {
            let normalized = (f64::from(v) - min) / (max - min + VARIANCE_EPSILON);
            (-gamma * normalized).exp() as f32
        })
        .collect()
}

/// The loss of a batch (Eq. 8): `predicted` and `target` are B × D, `weights` is B.
pub fn weighted_loss(
    predicted: &Tensor,
    target: &Tensor,
    weights: &Tensor,
    lambda_cos: f64,
) -> candle_core::Result<Tensor> {
    let squared_error = (predicted - target)?.sqr()?.sum(D::Minus1)?;
    let per_sample = if lambda_cos == 0.0 {
        squared_error
    } else {
        let dot = (predicted * target)?.sum(D::Minus1)?;
        let norms =
            (predicted.sqr()?.sum(D::Minus1)?.sqrt()? * target.sqr()?.sum(D::Minus1)?.sqrt()?)?;
        let cosine = (dot / norms.clamp(COSINE_EPSILON, f64::INFINITY)?)?;
        (squared_error + ((1.0 - cosine)? * lambda_cos)?)?
    };
    (per_sample * weights)?.mean_all()
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn tensor(rows: &[[f32; 2]]) -> Tensor {
        Tensor::from_vec(rows.concat(), (rows.len(), 2), &Device::Cpu).unwrap()
    }

    #[test]
    fn loss_equals_the_hand_computation_on_three_samples() {
        // f = (1,0), (0,1), (1,1); f̂ = (1,0), (1,0), (2,2); p = 1, 0.5, 0.25; λ = 2.
        // ‖f − f̂‖² = 0, 2, 2; cos = 1, 0, 1 → 1 − cos = 0, 1, 0.
        // terms = 0 + 2·0, 2 + 2·1, 2 + 2·0 = 0, 4, 2; weighted = 0, 2, 0.5; mean = 2.5/3.
        let target = tensor(&[[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]);
        let predicted = tensor(&[[1.0, 0.0], [1.0, 0.0], [2.0, 2.0]]);
        let weights = Tensor::new(&[1.0f32, 0.5, 0.25], &Device::Cpu).unwrap();
        let loss: f32 = weighted_loss(&predicted, &target, &weights, 2.0)
            .unwrap()
            .to_scalar()
            .unwrap();
        assert!((loss - 2.5 / 3.0).abs() < 1e-6, "{loss}");
        // λ_cos = 0: the MSE term only: (0 + 1 + 0.5) / 3.
        let loss: f32 = weighted_loss(&predicted, &target, &weights, 0.0)
            .unwrap()
            .to_scalar()
            .unwrap();
        assert!((loss - 0.5).abs() < 1e-6, "{loss}");
    }

    #[test]
    fn weights_fall_as_the_variance_rises_and_gamma_zero_is_equal_weight() {
        let v = [0.0f32, 0.5, 1.0, 2.0];
        let p = variance_weights(&v, 3.0);
        // ṽ = 0, 0.25, 0.5, 1 → p = 1, e^-0.75, e^-1.5, e^-3.
        let expected = [1.0, (-0.75f64).exp(), (-1.5f64).exp(), (-3.0f64).exp()];
        for (got, want) in p.iter().zip(expected) {
            assert!((f64::from(*got) - want).abs() < 1e-6, "{p:?}");
        }
        assert!(p.windows(2).all(|w| w[1] < w[0]));
        assert_eq!(variance_weights(&v, 0.0), vec![1.0; 4]);
        // A level whose variances are all equal: every ṽ = 0, every weight 1.
        assert_eq!(variance_weights(&[0.3, 0.3], 5.0), vec![1.0; 2]);
    }
}
