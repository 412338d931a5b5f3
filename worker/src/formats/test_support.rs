//! Helpers shared by the format tests: the real data folder and a seeded fuzz loop.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;

/// `/work/shared/data` seen from the worker crate, or `None` (with a message) when absent.
pub(crate) fn data_dir() -> Option<PathBuf> {
    let dir = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data"));
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!("skipping: ../shared/data not found");
        None
    }
}

/// Reads a file of the data folder, `None` when the folder is absent.
pub(crate) fn data_file(name: &str) -> Option<Vec<u8>> {
    let dir = data_dir()?;
    Some(std::fs::read(dir.join(name)).unwrap_or_else(|error| panic!("{name}: {error}")))
}

/// Calls `read` on random bytes, random truncations and random bit flips of `valid`
/// (`cases` of each kind, seeded). The reader's result is ignored: the test is that it
/// returns at all, without panicking or allocating without bound.
pub(crate) fn fuzz<T, E>(
    valid: &[u8],
    cases: usize,
    seed: u64,
    mut read: impl FnMut(&[u8]) -> Result<T, E>,
) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for _ in 0..cases {
        let len = rng.random_range(0..=valid.len().clamp(1, 4096));
        let random: Vec<u8> = (0..len).map(|_| rng.random()).collect();
        let _ = read(&random);

        let cut = rng.random_range(0..=valid.len());
        let _ = read(&valid[..cut]);

        let mut flipped = valid.to_vec();
        if !flipped.is_empty() {
            for _ in 0..rng.random_range(1..=8) {
                let at = rng.random_range(0..flipped.len());
                flipped[at] ^= 1 << rng.random_range(0..8);
            }
        }
        let _ = read(&flipped);
    }
}

/// Whether `python3` can import every module of `modules` (for the checks against an
/// independent implementation: pyarrow, OpenCV). `.ci/run` installs them, so under `CI=true`
/// a missing one fails the test instead of skipping it.
pub(crate) fn python_has(modules: &str) -> bool {
    let ok = std::process::Command::new("python3")
        .args(["-c", &format!("import {modules}")])
        .status()
        .map(|status| status.success())
        .unwrap_or(false);
    if !ok {
        assert!(
            std::env::var("CI").is_err(),
            "CI must have python3 with {modules} (see .ci/run)"
        );
        eprintln!("skipping: python3 with {modules} not found");
    }
    ok
}

/// A script of the workspace's `tests/python` folder.
pub(crate) fn python_script(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/python")).join(name)
}
