//! The coordinator's configuration: typed structs with one source of defaults (the constants
//! below, used by clap and by `Default`), overridable by flags and `NRGS_*` variables. Every
//! timing knob can be shortened by tests.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

/// Default lease duration; workers heartbeat every third of it.
pub const DEFAULT_LEASE_MS: u64 = 30_000;
/// Default interval of the expired-lease reaper.
pub const DEFAULT_REAPER_INTERVAL_MS: u64 = 1_000;
/// Default number of attempts of a job before it fails for good.
pub const DEFAULT_MAX_ATTEMPTS: u32 = 3;
/// Default first retry delay; doubles per attempt up to [`DEFAULT_BACKOFF_MAX_MS`].
pub const DEFAULT_BACKOFF_BASE_MS: u64 = 1_000;
/// Default cap of the retry delay.
pub const DEFAULT_BACKOFF_MAX_MS: u64 = 60_000;
/// Default cap of a worker's long poll for a lease.
pub const DEFAULT_MAX_WAIT_MS: u64 = 20_000;
/// Default interval at which a waiting lease request looks for work again.
pub const DEFAULT_POLL_MS: u64 = 250;
/// Default limit of a request body.
pub const DEFAULT_MAX_BODY_BYTES: usize = 4 << 20;
/// Default database path.
pub const DEFAULT_DATABASE: &str = "./nrgs-data/nrgs.db";
/// Default object store.
pub const DEFAULT_STORE: &str = "./nrgs-data/store";
/// Default listen address.
pub const DEFAULT_LISTEN: &str = "127.0.0.1:8080";

/// Lease and scheduling timings.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct Timings {
    /// How long a lease lasts without a heartbeat.
    #[arg(long, env = "NRGS_LEASE_MS", default_value_t = DEFAULT_LEASE_MS)]
    pub lease_ms: u64,
    /// How often the reaper requeues expired leases.
    #[arg(long, env = "NRGS_REAPER_INTERVAL_MS", default_value_t = DEFAULT_REAPER_INTERVAL_MS)]
    pub reaper_interval_ms: u64,
    /// Attempts of a job before it fails for good.
    #[arg(long, env = "NRGS_MAX_ATTEMPTS", default_value_t = DEFAULT_MAX_ATTEMPTS)]
    pub max_attempts: u32,
    /// First retry delay (doubles per attempt).
    #[arg(long, env = "NRGS_BACKOFF_BASE_MS", default_value_t = DEFAULT_BACKOFF_BASE_MS)]
    pub backoff_base_ms: u64,
    /// Longest retry delay.
    #[arg(long, env = "NRGS_BACKOFF_MAX_MS", default_value_t = DEFAULT_BACKOFF_MAX_MS)]
    pub backoff_max_ms: u64,
    /// Longest a lease request waits for work.
    #[arg(long, env = "NRGS_MAX_WAIT_MS", default_value_t = DEFAULT_MAX_WAIT_MS)]
    pub max_wait_ms: u64,
    /// How often a waiting lease request looks again.
    #[arg(long, env = "NRGS_POLL_MS", default_value_t = DEFAULT_POLL_MS)]
    pub poll_ms: u64,
}

impl Default for Timings {
    fn default() -> Self {
        Timings {
            lease_ms: DEFAULT_LEASE_MS,
            reaper_interval_ms: DEFAULT_REAPER_INTERVAL_MS,
            max_attempts: DEFAULT_MAX_ATTEMPTS,
            backoff_base_ms: DEFAULT_BACKOFF_BASE_MS,
            backoff_max_ms: DEFAULT_BACKOFF_MAX_MS,
            max_wait_ms: DEFAULT_MAX_WAIT_MS,
            poll_ms: DEFAULT_POLL_MS,
        }
    }
}

impl Timings {
    /// Short timings for tests: leases of `lease_ms`, no retry delay, fast polls.
    pub fn for_tests(lease_ms: u64) -> Timings {
        Timings {
            lease_ms,
            reaper_interval_ms: (lease_ms / 4).max(10),
            max_attempts: DEFAULT_MAX_ATTEMPTS,
            backoff_base_ms: 0,
            backoff_max_ms: 0,
            max_wait_ms: 2_000,
            poll_ms: 10,
        }
    }

    pub fn lease(&self) -> Duration {
        Duration::from_millis(self.lease_ms)
    }

    pub fn heartbeat_ms(&self) -> u64 {
        (self.lease_ms / 3).max(1)
    }
}

/// Where the bearer token comes from.
#[derive(Debug, Clone, Default, PartialEq, clap::Args)]
pub struct TokenArgs {
    /// The bearer token workers and mutating calls must send.
    #[arg(long, env = "NRGS_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// A file holding the token (trailing whitespace ignored).
    #[arg(long, env = "NRGS_TOKEN_FILE")]
    pub token_file: Option<PathBuf>,
}

impl TokenArgs {
    /// The token, from the flag/env or the file; an error says how to give one.
    pub fn resolve(&self) -> anyhow::Result<String> {
        let token = match (&self.token, &self.token_file) {
            (Some(token), _) => token.clone(),
            (None, Some(path)) => std::fs::read_to_string(path)
                .map_err(|e| anyhow::anyhow!("reading the token file {}: {e}", path.display()))?
                .trim_end()
                .to_string(),
            (None, None) => {
                anyhow::bail!("a bearer token is required: set NRGS_TOKEN, --token or --token-file")
            }
        };
        if token.len() < 8 {
            anyhow::bail!("the bearer token must be at least 8 characters");
        }
        Ok(token)
    }
}

/// Everything `serve` needs.
#[derive(Debug, Clone, clap::Args)]
pub struct ServeConfig {
    /// Address to listen on (port 0 picks a free one).
    #[arg(long, env = "NRGS_LISTEN", default_value = DEFAULT_LISTEN)]
    pub listen: SocketAddr,
    /// The coordinator's database: a SQLite path or `sqlite:` URL (one coordinator), or a
    /// `postgres://user@host/db` URL (any number of coordinators may share it).
    #[arg(long = "db", env = "NRGS_DB", default_value = DEFAULT_DATABASE)]
    pub database: String,
    /// Object store URL the workers share: told to every worker at registration (a local
    /// folder as its absolute path) and shown by the API.
    #[arg(long, env = "NRGS_STORE", default_value = DEFAULT_STORE)]
    pub store: String,
    /// Largest request body accepted.
    #[arg(long, env = "NRGS_MAX_BODY_BYTES", default_value_t = DEFAULT_MAX_BODY_BYTES)]
    pub max_body_bytes: usize,
    #[command(flatten)]
    pub timings: Timings,
    #[command(flatten)]
    pub token: TokenArgs,
}
