//! The variance-weighted loss (paper Eq. 6-8, docs/protocol.md §5):
//! p_i = exp(−γ ṽ_i), ṽ_i = (v_i − min v) / (max v − min v + ε) over the scene's level;
//! L = (1/N) Σ p_i · [‖f_i − f̂_i‖² + λ_cos · (1 − cos(f_i, f̂_i))].

use candle_core::Tensor;
use rayon::prelude::*;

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
///
/// The per-sample term ‖f − f̂‖² + λ_cos (1 − cos) and its gradient are one fused operation
/// (`SampleTerms`): composed from candle's element-wise ops they took about 20 passes over
/// B × 512 values per step, more time than the MLP's matmuls at batch 1024.
pub fn weighted_loss(
    predicted: &Tensor,
    target: &Tensor,
    weights: &Tensor,
    lambda_cos: f64,
) -> candle_core::Result<Tensor> {
    let per_sample = predicted.apply_op2(
        &target.detach(),
        SampleTerms {
            lambda_cos: lambda_cos as f32,
        },
    )?;
    (per_sample * weights)?.mean_all()
}

/// Per row i of f̂ (arg 1) and f (arg 2), both B × D f32: ℓ_i = ‖f̂_i − f_i‖² + λ_cos ·
/// (1 − f̂_i·f_i / max(‖f̂_i‖ ‖f_i‖, ε)), ε = [`COSINE_EPSILON`]. Backward gives ∂ℓ_i/∂f̂_i =
/// 2 (f̂_i − f_i) − λ_cos ∂cos/∂f̂_i with ∂cos/∂f̂ = f/n − cos f̂/‖f̂‖² where n = ‖f̂‖ ‖f‖ > ε,
/// and f/ε where the norm product is clamped; the target gets no gradient.
#[derive(Debug, Clone, Copy)]
struct SampleTerms {
    lambda_cos: f32,
}

/// Lane count of the row sums (the compiler keeps each lane in a SIMD register).
const LANES: usize = 8;

/// (f̂·f̂, f·f, f̂·f, ‖f̂ − f‖²) of one row, summed in [`LANES`] interleaved partial sums.
fn row_sums(predicted: &[f32], target: &[f32]) -> [f32; 4] {
    let mut sums = [[0f32; LANES]; 4];
    let (p_chunks, t_chunks) = (predicted.chunks_exact(LANES), target.chunks_exact(LANES));
    let (p_rest, t_rest) = (p_chunks.remainder(), t_chunks.remainder());
    for (p, t) in p_chunks.zip(t_chunks) {
        for lane in 0..LANES {
            let (a, b) = (p[lane], t[lane]);
            let d = a - b;
            sums[0][lane] += a * a;
            sums[1][lane] += b * b;
            sums[2][lane] += a * b;
            sums[3][lane] += d * d;
        }
    }
    for (lane, (&a, &b)) in p_rest.iter().zip(t_rest).enumerate() {
        let d = a - b;
        sums[0][lane] += a * a;
        sums[1][lane] += b * b;
        sums[2][lane] += a * b;
        sums[3][lane] += d * d;
    }
    sums.map(|lanes| lanes.iter().sum())
}

/// The cosine of a row from its sums, and the norm product it was divided by (clamped at ε).
fn cosine(sums: &[f32; 4]) -> (f32, f32) {
    let norms = (sums[0].sqrt() * sums[1].sqrt()).max(COSINE_EPSILON as f32);
    (sums[2] / norms, norms)
}

/// ℓ of one row: ‖f̂ − f‖² + λ_cos (1 − cos(f̂, f)) (see [`SampleTerms`]).
pub(crate) fn sample_term(predicted: &[f32], target: &[f32], lambda_cos: f32) -> f32 {
    let sums = row_sums(predicted, target);
    if lambda_cos == 0.0 {
        sums[3]
    } else {
        sums[3] + lambda_cos * (1.0 - cosine(&sums).0)
    }
}

/// `upstream` · ∂ℓ/∂f̂ of one row into `out` (see [`SampleTerms`]).
pub(crate) fn sample_term_gradient(
    predicted: &[f32],
    target: &[f32],
    upstream: f32,
    lambda_cos: f32,
    out: &mut [f32],
) {
    let g = upstream;
    if lambda_cos == 0.0 {
        for ((o, &a), &b) in out.iter_mut().zip(predicted).zip(target) {
            *o = g * 2.0 * (a - b);
        }
        return;
    }
    let sums = row_sums(predicted, target);
    let (cos, norms) = cosine(&sums);
    let clamped = norms <= COSINE_EPSILON as f32;
    // ∂cos/∂f̂ = t_coef · f − p_coef · f̂.
    let t_coef = 1.0 / norms;
    let p_coef = if clamped || sums[0] == 0.0 {
        0.0
    } else {
        cos / sums[0]
    };
    for ((o, &a), &b) in out.iter_mut().zip(predicted).zip(target) {
        let dcos = t_coef * b - p_coef * a;
        *o = g * (2.0 * (a - b) - lambda_cos * dcos);
    }
}

/// The values of a contiguous f32 tensor.
fn contiguous<'a>(
    storage: &'a candle_core::CpuStorage,
    layout: &candle_core::Layout,
    what: &str,
) -> candle_core::Result<&'a [f32]> {
    let values = storage.as_slice::<f32>()?;
    let (start, end) = layout.contiguous_offsets().ok_or_else(|| {
        candle_core::Error::Msg(format!("sample loss: {what} must be contiguous"))
    })?;
    Ok(&values[start..end])
}

/// The prediction and the target of the same B × D shape: (f̂, f, B, D).
fn prediction_and_target<'a>(
    (s1, l1): (&'a candle_core::CpuStorage, &candle_core::Layout),
    (s2, l2): (&'a candle_core::CpuStorage, &candle_core::Layout),
) -> candle_core::Result<(&'a [f32], &'a [f32], usize, usize)> {
    if l1.shape() != l2.shape() {
        return Err(candle_core::Error::Msg(format!(
            "sample loss: prediction {:?} and target {:?} differ in shape",
            l1.shape(),
            l2.shape()
        )));
    }
    let (rows, dim) = l1.shape().dims2()?;
    Ok((
        contiguous(s1, l1, "the prediction")?,
        contiguous(s2, l2, "the target")?,
        rows,
        dim,
    ))
}

impl candle_core::CustomOp2 for SampleTerms {
    fn name(&self) -> &'static str {
        "nrgs-sample-terms"
    }

    fn cpu_fwd(
        &self,
        s1: &candle_core::CpuStorage,
        l1: &candle_core::Layout,
        s2: &candle_core::CpuStorage,
        l2: &candle_core::Layout,
    ) -> candle_core::Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let (predicted, target, rows, dim) = prediction_and_target((s1, l1), (s2, l2))?;
        let lambda = self.lambda_cos;
        let terms: Vec<f32> = predicted
            .par_chunks(dim.max(1))
            .zip(target.par_chunks(dim.max(1)))
            .map(|(p, t)| sample_term(p, t, lambda))
            .collect();
        debug_assert_eq!(terms.len(), rows);
        Ok((candle_core::CpuStorage::F32(terms), rows.into()))
    }

    fn bwd(
        &self,
        predicted: &Tensor,
        target: &Tensor,
        _terms: &Tensor,
        grad_terms: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let grad = predicted.apply_op3_no_bwd(target, grad_terms, &SampleTermsGradient(*self))?;
        Ok((Some(grad), None))
    }
}

/// ∂L/∂f̂ of [`SampleTerms`] given ∂L/∂ℓ (B values): B × D.
struct SampleTermsGradient(SampleTerms);

impl candle_core::CustomOp3 for SampleTermsGradient {
    fn name(&self) -> &'static str {
        "nrgs-sample-terms-gradient"
    }

    fn cpu_fwd(
        &self,
        s1: &candle_core::CpuStorage,
        l1: &candle_core::Layout,
        s2: &candle_core::CpuStorage,
        l2: &candle_core::Layout,
        s3: &candle_core::CpuStorage,
        l3: &candle_core::Layout,
    ) -> candle_core::Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let (predicted, target, rows, dim) = prediction_and_target((s1, l1), (s2, l2))?;
        let upstream = contiguous(s3, l3, "the upstream gradient")?;
        if upstream.len() != rows {
            return Err(candle_core::Error::Msg(format!(
                "sample loss: {} upstream gradients for {rows} rows",
                upstream.len()
            )));
        }
        let lambda = self.0.lambda_cos;
        let mut grad = vec![0f32; rows * dim];
        grad.par_chunks_mut(dim.max(1))
            .zip(predicted.par_chunks(dim.max(1)))
            .zip(target.par_chunks(dim.max(1)))
            .zip(upstream.par_iter())
            .for_each(|(((out, p), t), &g)| sample_term_gradient(p, t, g, lambda, out));
        Ok((candle_core::CpuStorage::F32(grad), (rows, dim).into()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{D, Device};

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

    /// The loss composed from candle's own ops, as it was before the fused operation.
    fn composed_loss(
        predicted: &Tensor,
        target: &Tensor,
        weights: &Tensor,
        lambda_cos: f64,
    ) -> Tensor {
        let squared_error = (predicted - target)
            .unwrap()
            .sqr()
            .unwrap()
            .sum(D::Minus1)
            .unwrap();
        let dot = (predicted * target).unwrap().sum(D::Minus1).unwrap();
        let norms = (predicted
            .sqr()
            .unwrap()
            .sum(D::Minus1)
            .unwrap()
            .sqrt()
            .unwrap()
            * target
                .sqr()
                .unwrap()
                .sum(D::Minus1)
                .unwrap()
                .sqrt()
                .unwrap())
        .unwrap();
        let cosine = (dot / norms.clamp(COSINE_EPSILON, f64::INFINITY).unwrap()).unwrap();
        let per_sample = (squared_error + ((1.0 - cosine).unwrap() * lambda_cos).unwrap()).unwrap();
        (per_sample * weights).unwrap().mean_all().unwrap()
    }

    /// The fused loss and its gradient equal candle's autograd through the composed ops, on
    /// random rows and a row equal to its target; at an all-zero prediction (clamped cosine) the
    /// composed ops give NaN and the fused one a finite gradient.
    #[test]
    fn fused_loss_and_gradient_equal_the_composed_ops() {
        use candle_core::Var;
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let (rows, dim) = (9, 21);
        let mut predicted: Vec<f32> = (0..rows * dim)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let target: Vec<f32> = (0..rows * dim)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        predicted[..dim].copy_from_slice(&target[..dim]);
        predicted[dim..2 * dim].iter_mut().for_each(|v| *v = 0.0);
        let weights: Vec<f32> = (0..rows).map(|_| rng.random_range(0.1..1.0)).collect();
        let device = Device::Cpu;
        let target = Tensor::from_vec(target, (rows, dim), &device).unwrap();
        let weights = Tensor::from_vec(weights, rows, &device).unwrap();
        for lambda in [0.0, 0.5, 2.0] {
            let gradient_of = |fused: bool| -> (f32, Vec<f32>) {
                let var = Var::from_tensor(
                    &Tensor::from_vec(predicted.clone(), (rows, dim), &device).unwrap(),
                )
                .unwrap();
                let loss = if fused {
                    weighted_loss(var.as_tensor(), &target, &weights, lambda).unwrap()
                } else {
                    composed_loss(var.as_tensor(), &target, &weights, lambda)
                };
                let grads = loss.backward().unwrap();
                let grad = grads.get(var.as_tensor()).unwrap();
                (
                    loss.to_scalar().unwrap(),
                    grad.flatten_all().unwrap().to_vec1().unwrap(),
                )
            };
            let (fused_loss, fused_grad) = gradient_of(true);
            let (loss, grad) = gradient_of(false);
            assert!(
                (fused_loss - loss).abs() < 1e-5 * loss.abs().max(1.0),
                "λ {lambda}: {fused_loss} vs {loss}"
            );
            for (i, (a, b)) in fused_grad.iter().zip(&grad).enumerate() {
                if (dim..2 * dim).contains(&i) && lambda != 0.0 {
                    // At f̂ = 0 candle's sqrt backward gives NaN; the fused gradient is the
                    // clamped formula's, finite.
                    assert!(
                        b.is_nan() && a.is_finite(),
                        "λ {lambda}, value {i}: {a} vs {b}"
                    );
                    continue;
                }
                assert!((a - b).abs() < 1e-5, "λ {lambda}, value {i}: {a} vs {b}");
            }
            assert!(grad.iter().any(|g| g.abs() > 1e-3));
        }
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
