//! Training and prediction: minibatches drawn from a seeded shuffle of the training samples
//! (for the shared variant across the three levels), AdamW with a cosine learning-rate
//! decay, the loss of Eq. 8. The same inputs, seed and thread count give bitwise the same
//! weights (candle's CPU matmul is deterministic for a fixed thread count).

use super::encoding::Encoding;
use super::fused::FusedTrainer;
use super::loss::weighted_loss;
use super::model::ResidualMlp;
use candle_core::{Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use half::f16;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use std::time::Instant;

/// Mixed into the seed of the minibatch shuffle so it differs from the weight initialization.
const SHUFFLE_SEED_SALT: u64 = 0x5eed_5eed_5eed;

/// The final learning rate as a fraction of the initial one (cosine decay).
pub const FINAL_LEARNING_RATE_FRACTION: f64 = 0.05;

/// Everything the MLP trains on, for one scene.
pub struct TrainingSet {
    pub encoding: Encoding,
    /// N × `encoding.base_dim()`.
    pub encoded: Vec<f32>,
    pub num_gaussians: usize,
    /// Feature dimension (512).
    pub dim: usize,
    /// Per level (index g − 1): the lifted features f, N × dim, as stored (f16 holds them
    /// exactly when the lift wrote f16).
    pub targets: [Vec<f16>; 3],
    /// Per level: p_i of each Gaussian (Eq. 7; 1 for all when unweighted).
    pub weights: [Vec<f32>; 3],
}

/// Optimizer and schedule settings.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainConfig {
    pub hidden_width: usize,
    pub num_blocks: usize,
    pub epochs: usize,
    pub batch_size: usize,
    pub learning_rate: f64,
    pub weight_decay: f64,
    pub lambda_cos: f64,
    pub seed: u64,
}

/// One epoch of the training log.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EpochLog {
    pub epoch: usize,
    /// Mean batch loss over the epoch.
    pub loss: f64,
    pub seconds: f64,
    pub samples_per_second: f64,
}

/// A (Gaussian, level g ∈ {1, 2, 3}) training sample.
pub type Sample = (u32, u8);

impl TrainingSet {
    pub(crate) fn batch(
        &self,
        samples: &[Sample],
    ) -> candle_core::Result<(Tensor, Tensor, Tensor)> {
        let device = Device::Cpu;
        let mut inputs = Vec::with_capacity(samples.len() * self.encoding.input_dim());
        let mut targets = Vec::with_capacity(samples.len() * self.dim);
        let mut weights = Vec::with_capacity(samples.len());
        for &(gaussian, level) in samples {
            let g = gaussian as usize;
            let l = usize::from(level - 1);
            self.encoding
                .push_sample(&self.encoded, g, level, &mut inputs);
            targets.extend(
                self.targets[l][g * self.dim..(g + 1) * self.dim]
                    .iter()
                    .map(|v| v.to_f32()),
            );
            weights.push(self.weights[l][g]);
        }
        let n = samples.len();
        Ok((
            Tensor::from_vec(inputs, (n, self.encoding.input_dim()), &device)?,
            Tensor::from_vec(targets, (n, self.dim), &device)?,
            Tensor::from_vec(weights, n, &device)?,
        ))
    }
}

/// The learning rate of step `step` of `total_steps` as a fraction of the initial one: cosine
/// from 1 to [`FINAL_LEARNING_RATE_FRACTION`].
pub fn decay(step: usize, total_steps: usize) -> f64 {
    let progress = step as f64 / total_steps.max(1) as f64;
    FINAL_LEARNING_RATE_FRACTION
        + (1.0 - FINAL_LEARNING_RATE_FRACTION)
            * 0.5
            * (1.0 + (std::f64::consts::PI * progress).cos())
}

/// The sample order of each epoch: one seeded shuffle per epoch, each of the previous order.
pub struct EpochOrders {
    order: Vec<Sample>,
    rng: rand_chacha::ChaCha8Rng,
}

impl EpochOrders {
    /// The orders training with `seed` uses.
    pub fn new(samples: &[Sample], seed: u64) -> Self {
        Self {
            order: samples.to_vec(),
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ SHUFFLE_SEED_SALT),
        }
    }

    /// The next epoch's order (batches are its consecutive chunks of the batch size).
    pub fn next_epoch(&mut self) -> &[Sample] {
        self.order.shuffle(&mut self.rng);
        &self.order
    }
}

/// How a training step is computed. Both give the same model up to the summation order of
/// the products (see the tests of [`super::fused`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Engine {
    /// The hand-written forward and backward pass and AdamW of [`super::fused`]: the default,
    /// and independent of the thread count.
    Fused,
    /// candle's autograd and candle-nn's AdamW: the reference the fused path is tested
    /// against, bitwise deterministic for a fixed thread count.
    Autograd,
}

/// Trains one MLP on `samples` with the fused engine. `after_epoch` is called with each
/// epoch's log; an error from it (cancellation) stops training.
pub fn train_model<E>(
    set: &TrainingSet,
    samples: &[Sample],
    config: &TrainConfig,
    after_epoch: impl FnMut(&EpochLog) -> Result<(), E>,
) -> Result<(ResidualMlp, Vec<EpochLog>), E>
where
    E: From<candle_core::Error>,
{
    train_model_with(Engine::Fused, set, samples, config, after_epoch)
}

/// [`train_model`] with the engine chosen.
pub fn train_model_with<E>(
    engine: Engine,
    set: &TrainingSet,
    samples: &[Sample],
    config: &TrainConfig,
    mut after_epoch: impl FnMut(&EpochLog) -> Result<(), E>,
) -> Result<(ResidualMlp, Vec<EpochLog>), E>
where
    E: From<candle_core::Error>,
{
    let model = ResidualMlp::new(
        set.encoding.input_dim(),
        config.hidden_width,
        config.num_blocks,
        set.dim,
        config.seed,
    )?;
    let mut step_engine = match engine {
        Engine::Fused => StepEngine::Fused(FusedTrainer::new(
            &model,
            config.lambda_cos,
            config.weight_decay,
        )?),
        Engine::Autograd => StepEngine::Autograd(AdamW::new(
            model.vars(),
            ParamsAdamW {
                lr: config.learning_rate,
                weight_decay: config.weight_decay,
                ..Default::default()
            },
        )?),
    };
    let batch_size = config.batch_size.max(1);
    let steps_per_epoch = samples.len().div_ceil(batch_size);
    let total_steps = (steps_per_epoch * config.epochs).max(1);
    let mut orders = EpochOrders::new(samples, config.seed);
    let mut log = Vec::with_capacity(config.epochs);
    let mut step = 0usize;
    for epoch in 0..config.epochs {
        let started = Instant::now();
        let order = orders.next_epoch();
        let mut loss_sum = 0f64;
        for chunk in order.chunks(batch_size) {
            let learning_rate = config.learning_rate * decay(step, total_steps);
            loss_sum += match &mut step_engine {
                StepEngine::Fused(trainer) => trainer.step(set, chunk, learning_rate),
                StepEngine::Autograd(optimizer) => {
                    optimizer.set_learning_rate(learning_rate);
                    let (x, y, p) = set.batch(chunk)?;
                    let loss = weighted_loss(&model.forward(&x)?, &y, &p, config.lambda_cos)?;
                    optimizer.backward_step(&loss)?;
                    f64::from(loss.to_scalar::<f32>()?)
                }
            };
            step += 1;
        }
        let seconds = started.elapsed().as_secs_f64();
        let entry = EpochLog {
            epoch,
            loss: loss_sum / steps_per_epoch.max(1) as f64,
            seconds,
            samples_per_second: samples.len() as f64 / seconds.max(1e-9),
        };
        after_epoch(&entry)?;
        log.push(entry);
    }
    if let StepEngine::Fused(trainer) = &step_engine {
        trainer.store_into(&model)?;
    }
    Ok((model, log))
}

/// The state of an [`Engine`] across steps.
enum StepEngine {
    Fused(FusedTrainer),
    Autograd(AdamW),
}

/// f̂ of Gaussians `range` at `level`, `range.len()` × dim values.
pub fn predict(
    model: &ResidualMlp,
    set: &TrainingSet,
    level: u8,
    range: std::ops::Range<usize>,
) -> candle_core::Result<Vec<f32>> {
    let mut inputs = Vec::with_capacity(range.len() * set.encoding.input_dim());
    for gaussian in range.clone() {
        set.encoding
            .push_sample(&set.encoded, gaussian, level, &mut inputs);
    }
    let x = Tensor::from_vec(
        inputs,
        (range.len(), set.encoding.input_dim()),
        &Device::Cpu,
    )?;
    model.forward(&x)?.flatten_all()?.to_vec1()
}
