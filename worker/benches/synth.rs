//! Synthetic generator benchmark: `cargo bench -p nrgs-worker --bench synth`.
//!
//! Generates one `tiny` and one `small` scene (default noise) into a memory store, at 1 and 2
//! rayon threads, and prints wall time, sizes and what the noise model did. Set
//! `NRGS_SYNTH_BENCH_OUT=/some/folder` to write the datasets there instead (to look at the
//! previews); `NRGS_SYNTH_BENCH_PRESETS=tiny` limits the presets.

use std::time::Instant;

use nrgs_schemas::DatasetName;
use nrgs_schemas::synth::{SynthParams, SynthPreset};
use nrgs_store::Store;
use nrgs_worker::stages::synth::run_synth;

fn main() {
    let out = std::env::var("NRGS_SYNTH_BENCH_OUT").ok();
    let presets = std::env::var("NRGS_SYNTH_BENCH_PRESETS").unwrap_or("tiny,small".into());
    let runtime = tokio::runtime::Builder::new_current_thread()
        .build()
        .unwrap();
    println!(
        "machine: {} logical cpus, {}",
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        std::env::consts::ARCH
    );
    for preset in presets.split(',') {
        let preset: SynthPreset = preset.parse().unwrap();
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let params = SynthParams {
                preset,
                ..SynthParams::default()
            };
            let store = match &out {
                Some(folder) => Store::open(&format!("{folder}/{}-{threads}t", preset.as_str())),
                None => Store::open("memory://"),
            }
            .unwrap();
            let dataset = DatasetName::new(format!("synth-{}", preset.as_str())).unwrap();
            let started = Instant::now();
            let summary = pool.install(|| {
                runtime
                    .block_on(run_synth(&store, &dataset, &params, |_, _, _| {}))
                    .unwrap()
            });
            let seconds = started.elapsed().as_secs_f64();
            let sizes = params.sizes();
            let scene = &summary.scenes[0];
            println!(
                "{:<5} {threads} thread(s): {seconds:7.2} s  {} gaussians, {} + {} views at {}x{}, nodes {:?}, {} queries, {} files, {:.1} MB",
                preset.as_str(),
                scene.num_gaussians,
                sizes.num_train_views,
                sizes.num_test_views,
                sizes.width,
                sizes.height,
                scene.num_nodes,
                scene.queries.len(),
                summary.num_files,
                summary.num_bytes as f64 / 1e6
            );
            println!("      noise counts: {:?}", scene.noise);
        }
    }
}
