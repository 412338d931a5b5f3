//! Fault injection for tests: an [`ObjectStore`] that fails a given fraction of its writes and
//! reads, or stalls them, decided by a seeded generator so a failing run replays. The store
//! suite uses it directly; the kill storm turns it on in its worker processes through
//! `NRGS_STORE_FAULTS` (read by [`crate::Store::open`]), e.g.
//! `put=0.05,get=0.05,stall=0.02:300ms,seed=7`.
//!
//! An injected failure is an `object_store::Error::Generic` that happens *before* the wrapped
//! store sees the call, which [`crate::StoreError::is_retryable`] counts as retryable: the
//! store's own retries ([`crate::Store`]) and, past them, the job's retry take it from there.

use async_trait::async_trait;
use futures::stream::BoxStream;
use object_store::path::Path;
use object_store::{
    CopyOptions, GetOptions, GetResult, ListResult, MultipartUpload, ObjectMeta, ObjectStore,
    PutMultipartOptions, PutOptions, PutPayload, PutResult, RenameOptions, Result,
};
use std::sync::Arc;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// What to inject, as fractions of the calls.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FaultPlan {
    /// Fraction of writes (put, multipart start, copy, rename) that fail.
    pub put: f64,
    /// Fraction of reads (get, head, ranges) that fail.
    pub get: f64,
    /// Fraction of calls that stall, and for how long, before going on.
    pub stall: f64,
    pub stall_for: Duration,
    /// Seed of the decisions.
    pub seed: u64,
}

impl FaultPlan {
    /// Parses `put=0.05,get=0.05,stall=0.02:300ms,seed=7` (every part optional).
    pub fn parse(text: &str) -> std::result::Result<FaultPlan, String> {
        let mut plan = FaultPlan::default();
        let fraction = |name: &str, value: &str| -> std::result::Result<f64, String> {
            let f: f64 = value
                .parse()
                .map_err(|_| format!("store faults: {name}={value:?} is not a number"))?;
            if (0.0..=1.0).contains(&f) {
                Ok(f)
            } else {
                Err(format!("store faults: {name} must be in [0, 1], got {f}"))
            }
        };
        for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (name, value) = part
                .split_once('=')
                .ok_or_else(|| format!("store faults: expected name=value, got {part:?}"))?;
            match name {
                "put" => plan.put = fraction(name, value)?,
                "get" => plan.get = fraction(name, value)?,
                "stall" => {
                    let (rate, time) = value.split_once(':').unwrap_or((value, "100ms"));
                    plan.stall = fraction(name, rate)?;
                    plan.stall_for = humantime::parse_duration(time)
                        .map_err(|e| format!("store faults: stall time {time:?}: {e}"))?;
                }
                "seed" => {
                    plan.seed = value
                        .parse()
                        .map_err(|_| format!("store faults: seed={value:?} is not an integer"))?;
                }
                other => {
                    return Err(format!(
                        "store faults: unknown {other:?}; expected put, get, stall or seed"
                    ));
                }
            }
        }
        Ok(plan)
    }
}

/// The next number of a SplitMix64 sequence: a fault schedule that replays from its seed on
/// any machine (the store's faults here, the kill storm's in tests/).
pub fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// How many faults were injected.
#[derive(Debug, Default)]
pub struct FaultCounts {
    pub failed_puts: AtomicU64,
    pub failed_gets: AtomicU64,
    pub stalls: AtomicU64,
}

/// The wrapping store.
#[derive(Debug)]
pub struct FaultyObjectStore {
    inner: Arc<dyn ObjectStore>,
    plan: FaultPlan,
    state: Mutex<u64>,
    pub counts: Arc<FaultCounts>,
}

impl std::fmt::Display for FaultyObjectStore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "FaultyObjectStore({})", self.inner)
    }
}

enum Call {
    Write,
    Read,
    Other,
}

impl FaultyObjectStore {
    pub fn new(inner: Arc<dyn ObjectStore>, plan: FaultPlan) -> FaultyObjectStore {
        FaultyObjectStore {
            inner,
            state: Mutex::new(plan.seed),
            plan,
            counts: Arc::default(),
        }
    }

    /// A uniform draw in [0, 1).
    fn draw(&self) -> f64 {
        let mut state = self.state.lock().unwrap_or_else(|e| e.into_inner());
        (splitmix64(&mut state) >> 11) as f64 / (1u64 << 53) as f64
    }

    async fn before(&self, call: Call, location: &Path) -> Result<()> {
        if self.plan.stall > 0.0 && self.draw() < self.plan.stall {
            self.counts.stalls.fetch_add(1, Ordering::Relaxed);
            tokio::time::sleep(self.plan.stall_for).await;
        }
        let (rate, counter, what) = match call {
            Call::Write => (self.plan.put, &self.counts.failed_puts, "write"),
            Call::Read => (self.plan.get, &self.counts.failed_gets, "read"),
            Call::Other => return Ok(()),
        };
        if rate > 0.0 && self.draw() < rate {
            counter.fetch_add(1, Ordering::Relaxed);
            return Err(object_store::Error::Generic {
                store: "fault injection",
                source: format!("injected {what} failure at {location}").into(),
            });
        }
        Ok(())
    }
}

#[async_trait]
impl ObjectStore for FaultyObjectStore {
    async fn put_opts(
        &self,
        location: &Path,
        payload: PutPayload,
        opts: PutOptions,
    ) -> Result<PutResult> {
        self.before(Call::Write, location).await?;
        self.inner.put_opts(location, payload, opts).await
    }

    async fn put_multipart_opts(
        &self,
        location: &Path,
        opts: PutMultipartOptions,
    ) -> Result<Box<dyn MultipartUpload>> {
        self.before(Call::Write, location).await?;
        self.inner.put_multipart_opts(location, opts).await
    }

    async fn get_opts(&self, location: &Path, options: GetOptions) -> Result<GetResult> {
        self.before(Call::Read, location).await?;
        self.inner.get_opts(location, options).await
    }

    async fn get_ranges(
        &self,
        location: &Path,
        ranges: &[std::ops::Range<u64>],
    ) -> Result<Vec<bytes::Bytes>> {
        self.before(Call::Read, location).await?;
        self.inner.get_ranges(location, ranges).await
    }

    fn delete_stream(
        &self,
        locations: BoxStream<'static, Result<Path>>,
    ) -> BoxStream<'static, Result<Path>> {
        self.inner.delete_stream(locations)
    }

    fn list(&self, prefix: Option<&Path>) -> BoxStream<'static, Result<ObjectMeta>> {
        self.inner.list(prefix)
    }

    fn list_with_offset(
        &self,
        prefix: Option<&Path>,
        offset: &Path,
    ) -> BoxStream<'static, Result<ObjectMeta>> {
        self.inner.list_with_offset(prefix, offset)
    }

    async fn list_with_delimiter(&self, prefix: Option<&Path>) -> Result<ListResult> {
        let location = prefix.cloned().unwrap_or_default();
        self.before(Call::Other, &location).await?;
        self.inner.list_with_delimiter(prefix).await
    }

    async fn copy_opts(&self, from: &Path, to: &Path, options: CopyOptions) -> Result<()> {
        self.before(Call::Write, to).await?;
        self.inner.copy_opts(from, to, options).await
    }

    async fn rename_opts(&self, from: &Path, to: &Path, options: RenameOptions) -> Result<()> {
        self.before(Call::Write, to).await?;
        self.inner.rename_opts(from, to, options).await
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plans_parse_and_bad_ones_say_why() {
        let plan = FaultPlan::parse("put=0.1, get=0.2,stall=0.05:250ms,seed=9").unwrap();
        assert_eq!(
            plan,
            FaultPlan {
                put: 0.1,
                get: 0.2,
                stall: 0.05,
                stall_for: Duration::from_millis(250),
                seed: 9
            }
        );
        assert!(FaultPlan::parse("put=2").unwrap_err().contains("[0, 1]"));
        assert!(
            FaultPlan::parse("drop=0.1")
                .unwrap_err()
                .contains("unknown")
        );
        assert!(FaultPlan::parse("put").unwrap_err().contains("name=value"));
        assert_eq!(FaultPlan::parse("").unwrap(), FaultPlan::default());
    }
}
