//! MLP training speed: the default MLP (`RegularizeParams`) trained by the fused step (the
//! stage's engine) at batch 8192 and at the default batch, 1 and 2 threads, on synthetic
//! targets; and, when `python3` imports torch, the same MLP, loss, AdamW and batch in PyTorch on
//! the CPU (`worker/benches/regularize_torch.py` of the source tree).

use super::{Figure, Mode, median, pool};
use crate::nrgs::encoding::Encoding;
use crate::nrgs::train::{Engine, TrainConfig, TrainingSet, train_model_with};
use anyhow::Result;
use half::f16;
use nrgs_schemas::stage::RegularizeParams;
use rand::{Rng, SeedableRng};

pub const DIM: usize = 512;

/// Synthetic inputs and targets for `num_gaussians` Gaussians × 3 levels.
pub fn training_set(encoding: Encoding, num_gaussians: usize) -> TrainingSet {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let encoded: Vec<f32> = (0..num_gaussians * encoding.base_dim())
        .map(|_| rng.random::<f32>() * 2.0 - 1.0)
        .collect();
    let target = |rng: &mut rand_chacha::ChaCha8Rng| -> Vec<f16> {
        (0..num_gaussians * DIM)
            .map(|_| f16::from_f32(rng.random::<f32>() * 0.1 - 0.05))
            .collect()
    };
    TrainingSet {
        encoding,
        encoded,
        num_gaussians,
        dim: DIM,
        targets: [target(&mut rng), target(&mut rng), target(&mut rng)],
        weights: [
            vec![0.7; num_gaussians],
            vec![0.8; num_gaussians],
            vec![0.9; num_gaussians],
        ],
    }
}

/// The median samples/s over `epochs` epochs of `engine` at `batch` (after a warm-up batch),
/// with the loss of the first epoch.
pub fn samples_per_second(
    engine: Engine,
    set: &TrainingSet,
    batch: usize,
    epochs: usize,
) -> Result<(f64, f64)> {
    let params = RegularizeParams::default();
    let config = TrainConfig {
        hidden_width: params.hidden_width as usize,
        num_blocks: params.num_blocks as usize,
        epochs,
        batch_size: batch,
        learning_rate: 1e-3,
        weight_decay: 0.0,
        lambda_cos: 1.0,
        seed: 0,
    };
    let samples: Vec<(u32, u8)> = (0..set.num_gaussians as u32)
        .flat_map(|g| [(g, 1u8), (g, 2), (g, 3)])
        .collect();
    let warm = &samples[..batch.min(samples.len())];
    train_model_with(engine, set, warm, &config, |_| {
        Ok::<(), candle_core::Error>(())
    })?;
    let (_, log) = train_model_with(engine, set, &samples, &config, |_| {
        Ok::<(), candle_core::Error>(())
    })?;
    let rates = log.iter().map(|e| e.samples_per_second).collect();
    Ok((median(rates), log[0].loss))
}

/// PyTorch's samples per second with 1 and 2 threads for the same MLP at `batch`; `None`,
/// saying why, when torch does not import.
pub fn pytorch_rates(input: usize, width: usize, blocks: usize, batch: usize) -> Option<[f64; 2]> {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/benches/regularize_torch.py");
    let output = std::process::Command::new("python3")
        .args([
            script,
            &input.to_string(),
            &width.to_string(),
            &blocks.to_string(),
            &batch.to_string(),
        ])
        .output();
    let output = match output {
        Ok(output) if output.status.success() => output,
        Ok(output) => {
            println!(
                "  pytorch column skipped: {}",
                String::from_utf8_lossy(&output.stderr)
                    .lines()
                    .last()
                    .unwrap_or("")
            );
            return None;
        }
        Err(error) => {
            println!("  pytorch column skipped: python3: {error}");
            return None;
        }
    };
    let text = String::from_utf8_lossy(&output.stdout).to_string();
    for line in text.lines() {
        println!("  batch {batch}: {line}");
    }
    // Lines "pytorch VERSION threads N: RATE samples/s".
    let rate = |threads: usize| -> Option<f64> {
        text.lines()
            .find(|line| line.contains(&format!("threads {threads}:")))?
            .split(':')
            .nth(1)?
            .split_whitespace()
            .next()?
            .parse()
            .ok()
    };
    Some([rate(1)?, rate(2)?])
}

pub fn run(mode: Mode) -> Result<Vec<Figure>> {
    let params = RegularizeParams::default();
    let (width, blocks) = (params.hidden_width as usize, params.num_blocks as usize);
    let encoding = Encoding {
        pe_frequencies: params.pe_frequencies as usize,
        with_level: true,
    };
    let (num_gaussians, epochs) = match mode {
        Mode::Short => (8192, 3),
        Mode::Full => (4 * 8192, 5),
    };
    println!(
        "mlp: {} -> {width} x (1 + 2x{blocks} residual) -> {DIM}, {num_gaussians} Gaussians x 3 levels per epoch, median of {epochs} epochs, fused step",
        encoding.input_dim()
    );
    let set = training_set(encoding, num_gaussians);
    let mut figures = Vec::new();
    for batch in [8192usize, params.batch_size as usize] {
        let torch = pytorch_rates(encoding.input_dim(), width, blocks, batch);
        let mut rates = [0.0f64; 2];
        for threads in [1usize, 2] {
            let (rate, loss) = pool(threads)?
                .install(|| samples_per_second(Engine::Fused, &set, batch, epochs))?;
            println!(
                "  batch {batch}, {threads} thread(s): {rate:.0} samples/s (first epoch loss {loss:.4})"
            );
            rates[threads - 1] = rate;
            let (measured, met) = match torch {
                Some(torch) => {
                    let ratio = rate / torch[threads - 1];
                    (
                        format!(
                            "{rate:.0} samples/s = {ratio:.2}× PyTorch's {:.0}",
                            torch[threads - 1]
                        ),
                        Some(ratio >= 1.0),
                    )
                }
                None => (format!("{rate:.0} samples/s (PyTorch skipped)"), None),
            };
            figures.push(Figure::new(
                format!("MLP training, batch {batch}, {threads} thread(s)"),
                measured,
                "≥ 1.0× PyTorch CPU",
                met,
            ));
        }
        let scaling = rates[1] / rates[0];
        figures.push(Figure::new(
            format!("MLP training, batch {batch}, 2 threads ÷ 1 thread"),
            format!("{scaling:.2}×"),
            "≥ 1.7×",
            Some(scaling >= 1.7),
        ));
    }
    Ok(figures)
}
