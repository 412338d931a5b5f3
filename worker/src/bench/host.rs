//! A fixed workload timed at the start and at the end of a bench run, so that the table says
//! how fast the host was while it ran. The machines this project is measured on are virtual
//! and share their host: its speed has been seen to drift by 2× and more within an hour, and a
//! table taken in a slow hour fails goals that the same code meets in a calm one. The figures
//! here do not change with the project's code, so comparing them between runs tells a
//! slow host from a slow change.

use std::hint::black_box;
use std::time::Instant;

/// Steps of the dependent multiply chain: about 100 million cycles of latency-bound work.
const CHAIN_STEPS: u64 = 20_000_000;
/// Steps of each of the eight interleaved chains: 40 million multiplies the core can overlap,
/// so bound by its throughput, which a busy sibling thread on the host's core takes half of.
const LANES_STEPS: u64 = 5_000_000;
/// Entries (8 bytes each) of the pointer chase's cycle: 8 MiB, in the last-level cache that a
/// noisy neighbour on the host shares.
const CHASE_ENTRIES: usize = 1 << 20;
/// Loads of one pointer chase.
const CHASE_STEPS: usize = 4_000_000;
/// Bytes of the buffer read once per timing: larger than the caches, so memory speed.
const READ_BYTES: usize = 64 << 20;
/// Timings per figure; the median is printed.
const REPEATS: usize = 5;

/// The figures of one host check, in milliseconds (medians of five timings, on one thread
/// but where said).
#[derive(Debug, Clone, Copy)]
pub struct HostCheck {
    /// A chain of 20 million dependent multiply-xorshift steps: the core's clock.
    pub chain_ms: f64,
    /// Eight independent chains of 5 million steps, interleaved: the core's throughput, which
    /// the host's other tenant on the same physical core shares (SMT).
    pub lanes_ms: f64,
    /// The same eight chains on every thread of the machine at once, the slowest thread's
    /// time: above [`HostCheck::lanes_ms`] when a virtual core is shared on the host.
    pub lanes_all_ms: f64,
    /// The threads of [`HostCheck::lanes_all_ms`].
    pub threads: usize,
    /// 4 million dependent loads at random places of 8 MiB: the cache the host shares.
    pub chase_ms: f64,
    /// One pass summing a 64 MiB buffer: the memory bandwidth left to this machine.
    pub read_ms: f64,
}

impl std::fmt::Display for HostCheck {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "multiply chain {:.1} ms, 8 chains at once {:.1} ms (on each of {} threads at once \
             {:.1} ms), 8 MiB pointer chase {:.1} ms, 64 MiB read {:.1} ms (1 thread but where \
             said, medians of {REPEATS})",
            self.chain_ms,
            self.lanes_ms,
            self.threads,
            self.lanes_all_ms,
            self.chase_ms,
            self.read_ms
        )
    }
}

/// Times the fixed workload on the calling thread.
pub fn check() -> HostCheck {
    let words = vec![1u64; READ_BYTES / 8];
    let cycle = random_cycle(CHASE_ENTRIES);
    let mut chain = Vec::with_capacity(REPEATS);
    let mut lanes = Vec::with_capacity(REPEATS);
    let mut lanes_all = Vec::with_capacity(REPEATS);
    let threads = std::thread::available_parallelism().map_or(1, |count| count.get());
    let mut chase_times = Vec::with_capacity(REPEATS);
    let mut read = Vec::with_capacity(REPEATS);
    for _ in 0..REPEATS {
        let begun = Instant::now();
        black_box(multiply_chain(black_box(CHAIN_STEPS)));
        chain.push(begun.elapsed().as_secs_f64() * 1e3);
        let begun = Instant::now();
        black_box(interleaved_chains(black_box(LANES_STEPS)));
        lanes.push(begun.elapsed().as_secs_f64() * 1e3);
        lanes_all.push(on_every_thread(threads));
        let begun = Instant::now();
        black_box(chase(black_box(&cycle), CHASE_STEPS));
        chase_times.push(begun.elapsed().as_secs_f64() * 1e3);
        let begun = Instant::now();
        black_box(sum(black_box(&words)));
        read.push(begun.elapsed().as_secs_f64() * 1e3);
    }
    HostCheck {
        chain_ms: super::median(chain),
        lanes_ms: super::median(lanes),
        lanes_all_ms: super::median(lanes_all),
        threads,
        chase_ms: super::median(chase_times),
        read_ms: super::median(read),
    }
}

/// A multiply-xorshift sequence: each step needs the one before, and a shift between the
/// multiplies keeps a compiler from folding steps together.
fn multiply_chain(steps: u64) -> u64 {
    let mut state = 0x9e37_79b9_7f4a_7c15_u64;
    for _ in 0..steps {
        state = step(state);
    }
    state
}

/// One step of the chains: a xorshift, then a multiply.
#[inline(always)]
fn step(state: u64) -> u64 {
    (state ^ (state >> 29)).wrapping_mul(0xbf58_476d_1ce4_e5b9)
}

/// Eight chains of [`step`] from eight starts, a step of each in turn.
fn interleaved_chains(steps: u64) -> [u64; 8] {
    let mut states: [u64; 8] = std::array::from_fn(|lane| 0x9e37_79b9_7f4a_7c15 ^ lane as u64);
    for _ in 0..steps {
        for state in &mut states {
            *state = step(*state);
        }
    }
    states
}

/// [`interleaved_chains`] on `threads` threads started together; the slowest one's
/// milliseconds.
fn on_every_thread(threads: usize) -> f64 {
    let start = std::sync::Barrier::new(threads);
    std::thread::scope(|scope| {
        let timings: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    start.wait();
                    let begun = Instant::now();
                    black_box(interleaved_chains(black_box(LANES_STEPS)));
                    begun.elapsed().as_secs_f64() * 1e3
                })
            })
            .collect();
        timings
            .into_iter()
            .map(|timing| timing.join().unwrap_or(f64::NAN))
            .fold(0.0, f64::max)
    })
}

/// One cycle through every entry in a fixed pseudo-random order (Sattolo's shuffle, driven by
/// the multiply chain's step, so the same on every run).
fn random_cycle(entries: usize) -> Vec<u32> {
    let mut order: Vec<u32> = (0..entries as u32).collect();
    let mut state = 0x2545_f491_4f6c_dd1d_u64;
    for last in (1..entries).rev() {
        state = step(state);
        let pick = (state % last as u64) as usize;
        order.swap(last, pick);
    }
    let mut next = vec![0u32; entries];
    for (position, &entry) in order.iter().enumerate() {
        next[entry as usize] = order[(position + 1) % entries];
    }
    next
}

fn chase(next: &[u32], steps: usize) -> u32 {
    let mut at = 0u32;
    for _ in 0..steps {
        at = next[at as usize];
    }
    at
}

fn sum(words: &[u64]) -> u64 {
    words
        .iter()
        .fold(0u64, |total, &word| total.wrapping_add(word))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_chain_is_the_sequence_it_names() {
        let step = |s: u64| (s ^ (s >> 29)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        assert_eq!(multiply_chain(2), step(step(0x9e37_79b9_7f4a_7c15)));
        assert_eq!(sum(&[u64::MAX, 2, 3]), 4);
        let lanes = interleaved_chains(2);
        assert_eq!(lanes[3], step(step(0x9e37_79b9_7f4a_7c15 ^ 3)));
    }

    #[test]
    fn the_chase_visits_every_entry_once_per_cycle() {
        let next = random_cycle(1000);
        let mut seen = vec![false; 1000];
        let mut at = 0u32;
        for _ in 0..1000 {
            assert!(!seen[at as usize], "entry {at} visited twice");
            seen[at as usize] = true;
            at = next[at as usize];
        }
        assert_eq!(at, 0);
        assert_eq!(chase(&next, 1000), 0);
    }
}
