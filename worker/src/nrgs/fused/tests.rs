//! The fused step against candle's autograd through the same model and loss.

use super::*;
use crate::nrgs::encoding::Encoding;
use crate::nrgs::loss::weighted_loss;
use crate::nrgs::train::{Engine, TrainConfig, train_model_with};
use half::f16;
use rand::{Rng, SeedableRng};

const WIDTH: usize = 16;
const BLOCKS: usize = 2;
const DIM: usize = 24;

fn encoding() -> Encoding {
    Encoding {
        pe_frequencies: 1,
        with_level: true,
    }
}

/// A random training set of `n` Gaussians (targets in f16, weights in (0.1, 1)).
fn training_set(n: usize, seed: u64) -> TrainingSet {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let encoding = encoding();
    let encoded = (0..n * encoding.base_dim())
        .map(|_| rng.random_range(-1.0f32..1.0))
        .collect();
    let mut target = || -> Vec<f16> {
        (0..n * DIM)
            .map(|_| f16::from_f32(rng.random_range(-0.5f32..0.5)))
            .collect()
    };
    let targets = [target(), target(), target()];
    let mut weights = || -> Vec<f32> { (0..n).map(|_| rng.random_range(0.1f32..1.0)).collect() };
    let weights = [weights(), weights(), weights()];
    TrainingSet {
        encoding,
        encoded,
        num_gaussians: n,
        dim: DIM,
        targets,
        weights,
    }
}

fn all_samples(n: usize) -> Vec<Sample> {
    (0..n as u32)
        .flat_map(|g| [(g, 1u8), (g, 2), (g, 3)])
        .collect()
}

fn fresh_model(seed: u64) -> ResidualMlp {
    ResidualMlp::new(encoding().input_dim(), WIDTH, BLOCKS, DIM, seed).unwrap()
}

/// The loss and the flat gradient (the fused layout's order) by candle's autograd.
fn autograd_gradient(
    model: &ResidualMlp,
    set: &TrainingSet,
    samples: &[Sample],
    lambda_cos: f64,
) -> (f64, Vec<f32>) {
    let (x, y, p) = set.batch(samples).unwrap();
    let loss = weighted_loss(&model.forward(&x).unwrap(), &y, &p, lambda_cos).unwrap();
    let grads = loss.backward().unwrap();
    let mut flat = Vec::new();
    for (weight, bias) in model.layer_vars() {
        for var in [weight, bias] {
            let grad = grads
                .get(var.as_tensor())
                .expect("every variable has a gradient");
            flat.extend(grad.flatten_all().unwrap().to_vec1::<f32>().unwrap());
        }
    }
    (f64::from(loss.to_scalar::<f32>().unwrap()), flat)
}

fn fused_gradient(
    model: &ResidualMlp,
    set: &TrainingSet,
    samples: &[Sample],
    lambda_cos: f64,
) -> (f64, Vec<f32>) {
    let mut trainer = FusedTrainer::new(model, lambda_cos, 0.0).unwrap();
    let loss = trainer.gradient(set, samples);
    (loss, trainer.grad.clone())
}

/// Largest |a − b| over the largest |b| (at least 1e-3), and the index where it is.
fn relative_difference(a: &[f32], b: &[f32]) -> (f32, usize) {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(1e-3f32, |m, v| m.max(v.abs()));
    a.iter()
        .zip(b)
        .enumerate()
        .map(|(i, (x, y))| ((x - y).abs() / scale, i))
        .fold((0.0, 0), |best, d| if d.0 > best.0 { d } else { best })
}

fn assert_same_gradient(model: &ResidualMlp, set: &TrainingSet, samples: &[Sample], what: &str) {
    for lambda_cos in [0.0, 1.0, 2.5] {
        let (loss, grad) = autograd_gradient(model, set, samples, lambda_cos);
        let (fused_loss, fused_grad) = fused_gradient(model, set, samples, lambda_cos);
        assert!(
            (fused_loss - loss).abs() <= 1e-5 * loss.abs().max(1.0),
            "{what}, λ_cos {lambda_cos}: loss {fused_loss} vs autograd {loss}"
        );
        assert!(
            fused_grad.iter().all(|g| g.is_finite()),
            "{what}: a gradient is not finite"
        );
        let (difference, at) = relative_difference(&fused_grad, &grad);
        assert!(
            difference <= 1e-5,
            "{what}, λ_cos {lambda_cos}: gradient {at} is {} vs autograd {} ({difference:e} of the largest)",
            fused_grad[at],
            grad[at]
        );
    }
}

/// Random batches of 1, 37 and 1,100 rows (one chunk, and three chunks of 512, 512, 76).
#[test]
fn the_gradient_equals_autograd_on_random_batches() {
    let set = training_set(400, 1);
    let samples = all_samples(400);
    let model = fresh_model(5);
    for rows in [1, 37, 1100] {
        assert_same_gradient(&model, &set, &samples[..rows], &format!("{rows} rows"));
    }
    // A second model and an unordered batch.
    let model = fresh_model(9);
    let picked: Vec<Sample> = samples.iter().rev().step_by(3).copied().take(300).collect();
    assert_same_gradient(&model, &set, &picked, "300 rows picked");
}

/// Other depths than the default: no residual block (input layer straight to the output),
/// one, and three.
#[test]
fn the_gradient_equals_autograd_at_other_depths() {
    let set = training_set(300, 7);
    let samples = all_samples(300);
    for blocks in [0, 1, 3] {
        let model = ResidualMlp::new(encoding().input_dim(), WIDTH, blocks, DIM, 13).unwrap();
        assert_same_gradient(&model, &set, &samples[..700], &format!("{blocks} blocks"));
    }
}

/// The edge rows of the loss: with the output layer zeroed, f̂ = its bias on every row. Bias 0
/// gives f̂ = 0 (the clamped cosine); a bias equal to the targets gives f̂ = f (zero error,
/// cos = 1).
#[test]
fn the_gradient_equals_autograd_on_the_edge_rows() {
    let n = 20;
    let mut set = training_set(n, 2);
    let model = fresh_model(3);
    let layers = model.layer_vars();
    let (weight, bias) = layers.last().unwrap();
    weight
        .set(&weight.as_tensor().zeros_like().unwrap())
        .unwrap();
    bias.set(&bias.as_tensor().zeros_like().unwrap()).unwrap();
    let samples = all_samples(n);
    assert_same_gradient(&model, &set, &samples, "f̂ = 0");

    // f̂ = f: every target row of every level equal to a bias that f16 holds exactly.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    let row: Vec<f16> = (0..DIM)
        .map(|_| f16::from_f32(rng.random_range(-0.5f32..0.5)))
        .collect();
    for level in &mut set.targets {
        for target in level.chunks_exact_mut(DIM) {
            target.copy_from_slice(&row);
        }
    }
    let values: Vec<f32> = row.iter().map(|v| v.to_f32()).collect();
    bias.set(&Tensor::from_vec(values, DIM, &Device::Cpu).unwrap())
        .unwrap();
    let (loss, _) = autograd_gradient(&model, &set, &samples, 1.0);
    assert!(
        loss.abs() < 1e-6,
        "f̂ = f should give a zero loss, got {loss}"
    );
    assert_same_gradient(&model, &set, &samples, "f̂ = f");
    // Half the rows at f̂ = f, half not.
    let mixed: Vec<Sample> = samples.iter().map(|&(g, _)| (g, 1)).collect();
    set.targets[0][..DIM * n / 2]
        .iter_mut()
        .for_each(|v| *v = f16::from_f32(0.25));
    assert_same_gradient(&model, &set, &mixed, "half the rows at f̂ = f");
}

fn config() -> TrainConfig {
    TrainConfig {
        hidden_width: WIDTH,
        num_blocks: BLOCKS,
        epochs: 3,
        batch_size: 700,
        learning_rate: 3e-3,
        weight_decay: 0.01,
        lambda_cos: 1.0,
        seed: 11,
    }
}

fn flat_weights(model: &ResidualMlp) -> Vec<f32> {
    let mut flat = Vec::new();
    for (weight, bias) in model.layer_vars() {
        flat.extend(
            weight
                .as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap(),
        );
        flat.extend(bias.as_tensor().to_vec1::<f32>().unwrap());
    }
    flat
}

fn trained_weights(engine: Engine, threads: usize) -> (Vec<f32>, Vec<f64>) {
    let set = training_set(500, 6);
    let samples = all_samples(500);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let (model, log) = train_model_with(engine, &set, &samples, &config(), |_| {
            Ok::<(), candle_core::Error>(())
        })
        .unwrap();
        (flat_weights(&model), log.iter().map(|e| e.loss).collect())
    })
}

/// The same seed gives bitwise the same weights with one thread and with three.
#[test]
fn the_thread_count_does_not_change_the_weights() {
    let (one, one_log) = trained_weights(Engine::Fused, 1);
    let (three, three_log) = trained_weights(Engine::Fused, 3);
    assert_eq!(one_log, three_log);
    assert!(
        one.iter()
            .zip(&three)
            .all(|(a, b)| a.to_bits() == b.to_bits())
    );
}

/// Three epochs of 1,500 samples (batches of 700: two of 700 and one of 100, with weight
/// decay) through both engines end at the same weights and losses up to summation order.
#[test]
fn fused_training_follows_autograd_training() {
    let (fused, fused_log) = trained_weights(Engine::Fused, 2);
    let (reference, reference_log) = trained_weights(Engine::Autograd, 2);
    for (epoch, (a, b)) in fused_log.iter().zip(&reference_log).enumerate() {
        assert!(
            (a - b).abs() <= 1e-5 * b.abs().max(1.0),
            "epoch {epoch}: loss {a} vs {b}"
        );
    }
    let (difference, at) = relative_difference(&fused, &reference);
    assert!(
        difference <= 1e-4,
        "weight {at}: {} vs autograd {} ({difference:e} of the largest)",
        fused[at],
        reference[at]
    );
    // Training moved the weights (the comparison is not of two untouched models).
    let untouched = flat_weights(&fresh_model(11));
    assert!(relative_difference(&fused, &untouched).0 > 1e-3);
}

/// The products on a case worked by hand, with and without accumulation and transposed; a
/// view larger than its buffer is caught.
#[test]
fn matmul_computes_hand_worked_products() {
    let data = [0f32; 6];
    assert!(View::rows(&data, 2, 3).fits());
    assert!(View::transposed(&data, 2, 3).fits());
    assert!(!View::rows(&data, 3, 3).fits());
    let mut dst = [0f32; 4];
    // [[1, 2, 3], [4, 5, 6]] · its transpose = [[14, 32], [32, 77]].
    let a = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
    matmul(
        &mut dst,
        View::rows(&a, 2, 3),
        View::transposed(&a, 2, 3),
        false,
    );
    assert_eq!(dst, [14.0, 32.0, 32.0, 77.0]);
    matmul(
        &mut dst,
        View::rows(&a, 2, 3),
        View::transposed(&a, 2, 3),
        true,
    );
    assert_eq!(dst, [28.0, 64.0, 64.0, 154.0]);
    // Its transpose times itself: 3 × 3.
    let mut square = [0f32; 9];
    matmul(
        &mut square,
        View::transposed(&a, 2, 3),
        View::rows(&a, 2, 3),
        false,
    );
    assert_eq!(
        square,
        [17.0, 22.0, 27.0, 22.0, 29.0, 36.0, 27.0, 36.0, 45.0]
    );
}
