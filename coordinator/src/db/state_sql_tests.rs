//! The SQL of `jobs.rs` and `runs.rs` names states by their stored text. Rust code compares
//! typed states only; this test holds every state the SQL spells to the enums, so a typo in a
//! statement (`'queud'`) fails here instead of matching no row.

use nrgs_schemas::{JobState, RunState};

/// The quoted words that follow `state = `, `state != `, `THEN `, `ELSE ` or sit in
/// `state IN (…)` in `source`, each with whether it is a run's state (`r.state`, the alias
/// the job statements give `runs`).
fn state_literals(source: &str) -> Vec<(String, bool)> {
    let mut found = Vec::new();
    for marker in ["state = '", "state != '", "THEN '", "ELSE '"] {
        for (at, _) in source.match_indices(marker) {
            let rest = &source[at + marker.len()..];
            let of_run = source[..at].ends_with("r.");
            found.push((rest[..rest.find('\'').unwrap()].to_string(), of_run));
        }
    }
    for (at, _) in source.match_indices("state IN (") {
        let rest = &source[at + "state IN (".len()..];
        let list = &rest[..rest.find(')').unwrap()];
        found.extend(
            list.split(',')
                .map(|w| (w.trim().trim_matches('\'').to_string(), false)),
        );
    }
    found
}

#[test]
fn every_state_the_sql_names_is_a_state_of_the_enums() {
    let check = |file: &str, literals: Vec<(String, bool)>, runs_only: bool| {
        for (literal, of_run) in literals {
            if runs_only || of_run {
                assert!(
                    literal.parse::<RunState>().is_ok(),
                    "db/{file} names the run state {literal:?}"
                );
            } else {
                assert!(
                    literal.parse::<JobState>().is_ok(),
                    "db/{file} names the job state {literal:?}"
                );
            }
        }
    };
    let jobs = state_literals(include_str!("jobs.rs"));
    assert!(jobs.len() > 20, "the scan finds the statements: {jobs:?}");
    check("jobs.rs", jobs, false);
    let runs = state_literals(include_str!("runs.rs"));
    assert!(!runs.is_empty());
    check("runs.rs", runs, true);
    assert_eq!(
        state_literals("WHERE state = 'queud' AND r.state = 'active'"),
        [("queud".to_string(), false), ("active".to_string(), true)]
    );
}
