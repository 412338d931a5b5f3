//! The manifest key each leased job commits to, remembered when its lease is granted, so that
//! its completion (`POST /api/jobs/{id}/complete`, which checks the key and looks for the
//! manifest in the store before its transaction) does not read the job back. That read was a
//! quarter of the REST lease cycle (docs/benchmarks.md §leases).
//!
//! An entry cannot go stale: a job's spec, and so its output's manifest key, never changes once
//! stored (jobs are inserted once, `ON CONFLICT DO NOTHING`, and never updated in that column or
//! deleted). A job that is not here (leased before a restart, or by another coordinator of the
//! same PostgreSQL database) is read from the database, as before.

use std::collections::HashMap;
use std::sync::Mutex;

/// Entries kept at most: more than the jobs leased at once by any fleet; reaching it (leases
/// given up without an answer, by the thousand) starts the cache afresh.
const MAX_ENTRIES: usize = 65_536;

/// Job id → the manifest key of its output.
#[derive(Debug, Default)]
pub struct ManifestKeys {
    keys: Mutex<HashMap<String, String>>,
}

impl ManifestKeys {
    fn keys(&self) -> std::sync::MutexGuard<'_, HashMap<String, String>> {
        self.keys
            .lock()
            .unwrap_or_else(|poison| poison.into_inner())
    }

    /// Remembers the key of a job just leased.
    pub fn remember(&self, job_id: &str, manifest_key: String) {
        let mut keys = self.keys();
        if keys.len() >= MAX_ENTRIES && !keys.contains_key(job_id) {
            keys.clear();
        }
        keys.insert(job_id.to_owned(), manifest_key);
    }

    /// The key of a job leased here, if remembered.
    pub fn get(&self, job_id: &str) -> Option<String> {
        self.keys().get(job_id).cloned()
    }

    /// Forgets a job whose lease ended (completed, failed, released).
    pub fn forget(&self, job_id: &str) {
        self.keys().remove(job_id);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_remembered_forgotten_and_bounded() {
        let keys = ManifestKeys::default();
        keys.remember("job-a", "a/manifest.json".into());
        assert_eq!(keys.get("job-a").as_deref(), Some("a/manifest.json"));
        assert_eq!(keys.get("job-b"), None);
        keys.forget("job-a");
        assert!(keys.keys().is_empty());
        for index in 0..MAX_ENTRIES {
            keys.remember(&format!("job-{index}"), String::new());
        }
        assert_eq!(keys.keys().len(), MAX_ENTRIES);
        // Again the same job: no reset.
        keys.remember("job-0", "again".into());
        assert_eq!(keys.keys().len(), MAX_ENTRIES);
        // One more: a fresh start with that job only.
        keys.remember("job-new", "new".into());
        assert_eq!(keys.keys().len(), 1);
        assert_eq!(keys.get("job-new").as_deref(), Some("new"));
    }
}
