//! The states of jobs and runs (docs/architecture.md §Coordinator). Stored as text in the
//! coordinator's database and shown as text over REST; with the `sqlx` feature they are
//! `sqlx::Type`s, so a row with a value outside the enum fails to decode instead of being
//! read as something else.

use serde::{Deserialize, Serialize};
use std::fmt;

/// Where a job is in its life: `blocked → queued → leased → succeeded | failed | cancelled`;
/// an expired lease goes back to `queued` until the attempts run out.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    Serialize,
    Deserialize,
    utoipa::ToSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum JobState {
    /// Waits for the jobs it depends on.
    Blocked,
    /// Runnable: the next claim may lease it.
    Queued,
    /// A worker holds its lease.
    Leased,
    /// Its artifact is committed.
    Succeeded,
    /// Failed for good (bad input, internal failure, or out of attempts).
    Failed,
    /// Cancelled with every run that needed it.
    Cancelled,
}

impl JobState {
    pub const ALL: [JobState; 6] = [
        JobState::Blocked,
        JobState::Queued,
        JobState::Leased,
        JobState::Succeeded,
        JobState::Failed,
        JobState::Cancelled,
    ];

    /// The name used in the database and the API.
    pub fn as_str(self) -> &'static str {
        match self {
            JobState::Blocked => "blocked",
            JobState::Queued => "queued",
            JobState::Leased => "leased",
            JobState::Succeeded => "succeeded",
            JobState::Failed => "failed",
            JobState::Cancelled => "cancelled",
        }
    }
}

/// Where a run is: `active` while any of its jobs is open, then `succeeded` (every job
/// succeeded), `failed` (one failed for good) or `cancelled` (by a user).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    Serialize,
    Deserialize,
    utoipa::ToSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum RunState {
    Active,
    Succeeded,
    Failed,
    Cancelled,
}

impl RunState {
    pub const ALL: [RunState; 4] = [
        RunState::Active,
        RunState::Succeeded,
        RunState::Failed,
        RunState::Cancelled,
    ];

    /// The name used in the database and the API.
    pub fn as_str(self) -> &'static str {
        match self {
            RunState::Active => "active",
            RunState::Succeeded => "succeeded",
            RunState::Failed => "failed",
            RunState::Cancelled => "cancelled",
        }
    }
}

/// Parses one of `all` by its name; the error lists the names.
fn parse<T: Copy>(
    text: &str,
    what: &str,
    all: &[T],
    name: impl Fn(T) -> &'static str,
) -> Result<T, String> {
    all.iter()
        .copied()
        .find(|v| name(*v) == text)
        .ok_or_else(|| {
            let names: Vec<&str> = all.iter().map(|v| name(*v)).collect();
            format!(
                "unknown {what} {text:?}: expected one of {}",
                names.join(", ")
            )
        })
}

impl std::str::FromStr for JobState {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, String> {
        parse(text, "state", &JobState::ALL, JobState::as_str)
    }
}

impl std::str::FromStr for RunState {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, String> {
        parse(text, "run state", &RunState::ALL, RunState::as_str)
    }
}

impl fmt::Display for JobState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl fmt::Display for RunState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_through_text_and_json() {
        for state in JobState::ALL {
            assert_eq!(state.as_str().parse::<JobState>(), Ok(state));
            assert_eq!(
                serde_json::to_string(&state).unwrap(),
                format!("\"{}\"", state.as_str())
            );
        }
        for state in RunState::ALL {
            assert_eq!(state.as_str().parse::<RunState>(), Ok(state));
            assert_eq!(
                serde_json::to_string(&state).unwrap(),
                format!("\"{}\"", state.as_str())
            );
        }
        let error = "bogus".parse::<JobState>().unwrap_err();
        assert!(error.contains("blocked, queued, leased"), "{error}");
    }
}
