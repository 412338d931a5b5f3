//! The machine a benchmark runs on, printed beside every figure, and the size of candle's own
//! thread pool.

/// The CPU model from `/proc/cpuinfo`, or `unknown`.
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|text| {
            let line = text.lines().find(|line| line.starts_with("model name"))?;
            Some(line.split(':').nth(1)?.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".to_string())
}

/// `<cpu model>, <n> logical cores`.
pub fn describe() -> String {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    format!("{}, {cores} logical cores", cpu_model())
}

/// Sizes candle's pool for element-wise ops to `threads`, unless the user set
/// `CANDLE_NUM_THREADS`.
///
/// candle runs element-wise ops on a pool of its own, apart from the rayon pool that
/// `--threads` sizes: `CANDLE_NUM_THREADS` − 1 spinning threads plus the caller, by default one
/// per physical core. With two one-thread workers on two cores each worker then spun a second
/// thread; sized to the worker's threads, a one-thread worker trained 1.3–2× more samples per
/// second at batch 1024 while another worker ran (benches/regularize.rs).
///
/// # Safety
/// It sets an environment variable, so no other thread may exist yet: call it at the start of
/// `main`, before a tokio runtime, a rayon pool or candle starts one.
#[allow(unsafe_code)]
pub unsafe fn size_candle_pool(threads: usize) {
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        // SAFETY: the caller guarantees that this is the only thread.
        unsafe { std::env::set_var("CANDLE_NUM_THREADS", threads.to_string()) };
    }
}
