//! Regularize benchmark: MLP training samples per second at batch 8192 with 1 and 2 threads,
//! and the fraction of candle's own matmul throughput for the same shapes that training
//! reaches. Where PyTorch is installed, `benches/regularize_torch.py` runs the same MLP and
//! batch on the CPU and the ratio is printed; otherwise that column is skipped.
//! Run with `cargo bench -p nrgs-worker --bench regularize`.

use candle_core::{Device, Tensor};
use half::f16;
use nrgs_schemas::stage::RegularizeParams;
use nrgs_worker::nrgs::encoding::Encoding;
use nrgs_worker::nrgs::train::{TrainConfig, TrainingSet, train_model};
use rand::{Rng, SeedableRng};
use std::time::Instant;

const DIM: usize = 512;
const NUM_GAUSSIANS: usize = 4 * 8192;

fn training_set(encoding: Encoding) -> TrainingSet {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let encoded: Vec<f32> = (0..NUM_GAUSSIANS * encoding.base_dim())
        .map(|_| rng.random::<f32>() * 2.0 - 1.0)
        .collect();
    let target = |rng: &mut rand_chacha::ChaCha8Rng| -> Vec<f16> {
        (0..NUM_GAUSSIANS * DIM)
            .map(|_| f16::from_f32(rng.random::<f32>() * 0.1 - 0.05))
            .collect()
    };
    TrainingSet {
        encoding,
        encoded,
        num_gaussians: NUM_GAUSSIANS,
        dim: DIM,
        targets: [target(&mut rng), target(&mut rng), target(&mut rng)],
        weights: [
            vec![0.7; NUM_GAUSSIANS],
            vec![0.8; NUM_GAUSSIANS],
            vec![0.9; NUM_GAUSSIANS],
        ],
    }
}

/// GFLOP/s of candle's matmul for an (m × k) @ (k × n) product.
fn matmul_gflops(m: usize, k: usize, n: usize) -> f64 {
    let a = Tensor::randn(0f32, 1.0, (m, k), &Device::Cpu).unwrap();
    let b = Tensor::randn(0f32, 1.0, (k, n), &Device::Cpu).unwrap();
    let _ = a.matmul(&b).unwrap();
    let repeats = 10;
    let started = Instant::now();
    for _ in 0..repeats {
        let _ = a.matmul(&b).unwrap();
    }
    (2 * m * k * n * repeats) as f64 / started.elapsed().as_secs_f64() / 1e9
}

fn main() {
    let params = RegularizeParams::default();
    let (width, blocks, batch) = (
        params.hidden_width as usize,
        params.num_blocks as usize,
        params.batch_size as usize,
    );
    let encoding = Encoding {
        pe_frequencies: params.pe_frequencies as usize,
        with_level: true,
    };
    let input = encoding.input_dim();
    println!(
        "regularize benchmark: {} | MLP {input} -> {width} x (1 + 2x{blocks} residual) -> {DIM}, batch {batch}, {NUM_GAUSSIANS} Gaussians x 3 levels per epoch",
        nrgs_worker::machine::describe()
    );
    let set = training_set(encoding);
    let samples: Vec<(u32, u8)> = (0..NUM_GAUSSIANS as u32)
        .flat_map(|g| [(g, 1u8), (g, 2), (g, 3)])
        .collect();
    // Matmul FLOPs per sample: forward 2·(in·W + 2·blocks·W² + W·512); backward twice that.
    let forward_flops = 2 * (input * width + 2 * blocks * width * width + width * DIM);
    let train_flops = 3 * forward_flops;
    for threads in [1usize, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let config = TrainConfig {
                hidden_width: width,
                num_blocks: blocks,
                epochs: 1,
                batch_size: batch,
                learning_rate: 1e-3,
                weight_decay: 0.0,
                lambda_cos: 1.0,
                seed: 0,
            };
            // Warm-up (allocations, gemm's thread pool), then one timed epoch.
            let warm: Vec<(u32, u8)> = samples[..batch].to_vec();
            train_model(&set, &warm, &config, |_| Ok::<(), candle_core::Error>(())).unwrap();
            let started = Instant::now();
            let (_, log) = train_model(&set, &samples, &config, |_| Ok::<(), candle_core::Error>(())).unwrap();
            let seconds = started.elapsed().as_secs_f64();
            let samples_per_second = samples.len() as f64 / seconds;
            let achieved = samples_per_second * train_flops as f64 / 1e9;
            let peak = [
                matmul_gflops(batch, input, width),
                matmul_gflops(batch, width, width),
                matmul_gflops(batch, width, DIM),
            ];
            let peak_mean = peak.iter().sum::<f64>() / peak.len() as f64;
            println!(
                "threads {threads}: {samples_per_second:.0} samples/s ({:.1} steps/s, loss {:.4}); matmul-equivalent {achieved:.1} GFLOP/s; \
                 candle matmul alone for these shapes {:.1}/{:.1}/{:.1} GFLOP/s (mean {peak_mean:.1}); fraction of matmul peak {:.2}",
                samples_per_second / batch as f64,
                log[0].loss,
                peak[0],
                peak[1],
                peak[2],
                achieved / peak_mean
            );
        });
    }
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/benches/regularize_torch.py");
    match std::process::Command::new("python3")
        .args([
            script,
            &input.to_string(),
            &width.to_string(),
            &blocks.to_string(),
            &batch.to_string(),
        ])
        .output()
    {
        Ok(output) if output.status.success() => {
            print!("{}", String::from_utf8_lossy(&output.stdout))
        }
        Ok(output) => println!(
            "pytorch column skipped: {}",
            String::from_utf8_lossy(&output.stderr)
                .lines()
                .last()
                .unwrap_or("")
        ),
        Err(error) => println!("pytorch column skipped: {error}"),
    }
}
