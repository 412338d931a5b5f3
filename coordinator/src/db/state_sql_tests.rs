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

/// The statements next to one job never read the jobs by state (every blocked job of every
/// run) but by key, from that job's dependency or run rows (see `PROMOTE_DEPENDENTS_SQL`).
#[tokio::test]
async fn statements_next_to_one_job_read_the_jobs_by_key_not_by_state() {
    use super::jobs::{
        CANCEL_FOR_RUN_SQL, FAIL_DOWNSTREAM_SQL, PROMOTE_DEPENDENTS_SQL, UNBLOCK_DOWNSTREAM_SQL,
    };
    let (_folder, pool) = super::open_temp().await;
    for (name, sql) in [
        ("promote_dependents", PROMOTE_DEPENDENTS_SQL),
        ("fail_downstream", FAIL_DOWNSTREAM_SQL),
        ("unblock_downstream", UNBLOCK_DOWNSTREAM_SQL),
        ("cancel_for_run", CANCEL_FOR_RUN_SQL),
    ] {
        let plan: Vec<(i64, i64, i64, String)> =
            sqlx::query_as(sqlx::AssertSqlSafe(format!("EXPLAIN QUERY PLAN {sql}")))
                .fetch_all(&pool)
                .await
                .unwrap();
        let details: Vec<&str> = plan.iter().map(|row| row.3.as_str()).collect();
        assert!(
            details.iter().any(|d| d.starts_with("SEARCH jobs USING")
                && d.ends_with("INDEX sqlite_autoindex_jobs_1 (id=?)")),
            "{name} updates the jobs by key: {details:#?}"
        );
        assert!(
            !details
                .iter()
                .any(|d| d.contains("(state=?)") || d.starts_with("SCAN j")),
            "{name} reads jobs by state: {details:#?}"
        );
    }
}
