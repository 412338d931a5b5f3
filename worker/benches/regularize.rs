//! Regularize benchmark: MLP training samples per second at batch 8192 and at the default
//! batch, with 1 and 2 threads, through candle's autograd (the reference, "before") and the
//! fused step (the default, "after") in the same run, and the fraction of candle's own matmul
//! throughput for the same shapes that each reaches. Where PyTorch imports (`python3` on the
//! PATH), `benches/regularize_torch.py` runs the same MLP, loss, optimizer and batch on the
//! CPU and the ratios are printed; otherwise that column is skipped.
//! Run with `cargo bench -p nrgs-worker --bench regularize`.

use candle_core::{Device, Tensor};
use nrgs_schemas::stage::RegularizeParams;
use nrgs_worker::bench::mlp::{pytorch_rates, training_set};
use nrgs_worker::nrgs::encoding::Encoding;
use nrgs_worker::nrgs::train::{Engine, TrainConfig, train_model_with};
use std::time::Instant;

use nrgs_worker::bench::mlp::DIM;
const NUM_GAUSSIANS: usize = 4 * 8192;
/// Timed epochs per engine, batch and thread count; the median is reported.
const EPOCHS: usize = 3;

/// Seconds of the matmuls alone of one training step through candle: per layer (in → out)
/// the forward x·Wᵀ, the input gradient dY·W and the weight gradient dYᵀ·x, same shapes as
/// the MLP at `batch`.
fn matmul_step_seconds(batch: usize, layers: &[(usize, usize)]) -> f64 {
    let device = Device::Cpu;
    let operands: Vec<[Tensor; 3]> = layers
        .iter()
        .map(|&(inputs, outputs)| {
            let x = Tensor::randn(0f32, 1.0, (batch, inputs), &device).unwrap();
            let w = Tensor::randn(0f32, 1.0, (outputs, inputs), &device).unwrap();
            let dy = Tensor::randn(0f32, 1.0, (batch, outputs), &device).unwrap();
            [x, w, dy]
        })
        .collect();
    let step = || {
        for [x, w, dy] in &operands {
            let _ = x.matmul(&w.t().unwrap()).unwrap();
            let _ = dy.matmul(w).unwrap();
            let _ = dy.t().unwrap().matmul(x).unwrap();
        }
    };
    step();
    let repeats = 10;
    let started = Instant::now();
    for _ in 0..repeats {
        step();
    }
    started.elapsed().as_secs_f64() / repeats as f64
}

fn main() {
    let params = RegularizeParams::default();
    let (width, blocks) = (params.hidden_width as usize, params.num_blocks as usize);
    let encoding = Encoding {
        pe_frequencies: params.pe_frequencies as usize,
        with_level: true,
    };
    let input = encoding.input_dim();
    println!(
        "regularize benchmark: {} | MLP {input} -> {width} x (1 + 2x{blocks} residual) -> {DIM}, {NUM_GAUSSIANS} Gaussians x 3 levels per epoch, median of {EPOCHS} epochs",
        nrgs_worker::machine::describe()
    );
    let set = training_set(encoding, NUM_GAUSSIANS);
    let samples: Vec<(u32, u8)> = (0..NUM_GAUSSIANS as u32)
        .flat_map(|g| [(g, 1u8), (g, 2), (g, 3)])
        .collect();
    let mut layers = vec![(input, width)];
    layers.extend(std::iter::repeat_n((width, width), 2 * blocks));
    layers.push((width, DIM));
    // Matmul FLOPs per sample: forward 2·Σ in·out; backward twice that.
    let train_flops: usize = layers.iter().map(|(i, o)| 6 * i * o).sum();
    let batches = [8192usize, params.batch_size as usize];
    let torch: Vec<Option<[f64; 2]>> = batches
        .iter()
        .map(|&batch| pytorch_rates(input, width, blocks, batch))
        .collect();
    // (batch, threads, autograd, fused) samples per second.
    let mut rows = Vec::new();
    for &batch in &batches {
        for threads in [1usize, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let rates = pool.install(|| {
                let config = TrainConfig {
                    hidden_width: width,
                    num_blocks: blocks,
                    epochs: EPOCHS,
                    batch_size: batch,
                    learning_rate: 1e-3,
                    weight_decay: 0.0,
                    lambda_cos: 1.0,
                    seed: 0,
                };
                // The same shapes' matmuls alone, once for both engines.
                let matmul_seconds = matmul_step_seconds(batch, &layers);
                let warm: Vec<(u32, u8)> = samples[..batch].to_vec();
                [Engine::Autograd, Engine::Fused].map(|engine| {
                    // Warm-up (allocations, gemm's thread pool), then the timed epochs.
                    train_model_with(engine, &set, &warm, &config, |_| {
                        Ok::<(), candle_core::Error>(())
                    })
                    .unwrap();
                    let (_, log) = train_model_with(engine, &set, &samples, &config, |_| {
                        Ok::<(), candle_core::Error>(())
                    })
                    .unwrap();
                    // The median epoch: this machine's neighbours come and go.
                    let mut rates: Vec<f64> = log.iter().map(|e| e.samples_per_second).collect();
                    rates.sort_by(f64::total_cmp);
                    let samples_per_second = rates[rates.len() / 2];
                    let step_seconds = batch as f64 / samples_per_second;
                    println!(
                        "{engine:?}, batch {batch}, threads {threads}: {samples_per_second:.0} samples/s ({:.1} steps/s, loss {:.4}), \
                         matmul-equivalent {:.1} GFLOP/s; the same step's matmuls alone in candle: {:.1} ms of the step's {:.1} ms \
                         ({:.1} GFLOP/s); training reaches {:.2} of candle's matmul throughput",
                        1.0 / step_seconds,
                        log[0].loss,
                        samples_per_second * train_flops as f64 / 1e9,
                        matmul_seconds * 1e3,
                        step_seconds * 1e3,
                        (batch * train_flops) as f64 / matmul_seconds / 1e9,
                        matmul_seconds / step_seconds
                    );
                    samples_per_second
                })
            });
            rows.push((batch, threads, rates[0], rates[1]));
        }
    }
    println!();
    println!(
        "| batch | threads | autograd (before) | fused (after) | after ÷ before | PyTorch | fused ÷ PyTorch (goal ≥ 1.0) |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (index, &(batch, threads, autograd, fused)) in rows.iter().enumerate() {
        let torch_rate = torch[index / 2].map(|rates| rates[threads - 1]);
        println!(
            "| {batch} | {threads} | {autograd:.0} | {fused:.0} | {:.2} | {} | {} |",
            fused / autograd,
            torch_rate.map_or("skipped".to_string(), |r| format!("{r:.0}")),
            torch_rate.map_or("-".to_string(), |r| format!("{:.2}", fused / r)),
        );
    }
    for pair in rows.chunks(2) {
        println!(
            "batch {}: fused 2 threads ÷ 1 thread = {:.2} (goal ≥ 1.7); autograd {:.2}",
            pair[0].0,
            pair[1].3 / pair[0].3,
            pair[1].2 / pair[0].2
        );
    }
}
