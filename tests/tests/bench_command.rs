//! `nrgs-bench`, the one command of the speed goals, as a user runs it: an unknown section is
//! refused before anything runs, and the REST lease section measures and prints its row.

use nrgs_tests::binary;
use std::process::Command;

#[test]
fn an_unknown_section_is_refused_naming_the_known_ones() {
    let output = Command::new(binary("nrgs-bench"))
        .args(["--only", "leases,rest"])
        .output()
        .unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("unknown bench section \"rest\""),
        "{stderr}"
    );
    for section in [
        "shards", "render", "mlp", "lift", "chain", "leases", "workers",
    ] {
        assert!(stderr.contains(section), "{section} missing from: {stderr}");
    }
    // refused before measuring: no machine line, no table
    assert!(
        output.stdout.is_empty(),
        "{}",
        String::from_utf8_lossy(&output.stdout)
    );
}

#[test]
fn the_help_names_every_section() {
    let output = Command::new(binary("nrgs-bench"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(output.status.success());
    let help = String::from_utf8_lossy(&output.stdout);
    for section in [
        "shards", "render", "mlp", "lift", "chain", "leases", "workers",
    ] {
        assert!(help.contains(section), "{section} missing from: {help}");
    }
}

#[test]
fn the_lease_section_runs_every_job_through_rest_and_prints_its_row() {
    let output = Command::new(binary("nrgs-bench"))
        .args(["--only", "leases"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(stdout.contains("nrgs-bench (short mode): "), "{stdout}");
    assert!(
        stdout.contains(
            "2000 lease -> heartbeat -> complete cycles (1000 ingest + 1000 lift jobs), 8 clients"
        ),
        "{stdout}"
    );
    let row = stdout
        .lines()
        .find(|line| line.starts_with("| lease → heartbeat → complete through REST"))
        .unwrap_or_else(|| panic!("no lease row in: {stdout}"));
    let rate: f64 = row
        .split('|')
        .nth(2)
        .and_then(|cell| cell.trim().split_once(" cycles/s"))
        .and_then(|(n, _)| n.parse().ok())
        .unwrap_or_else(|| panic!("no rate in {row:?}"));
    assert!(rate > 0.0, "{row}");
    assert!(row.contains("≥ 3,000 cycles/s"), "{row}");
    assert!(row.contains("the floor of three `GET /healthz`: "), "{row}");
    assert!(stdout.contains("requests/s, "), "{stdout}");
    // only the asked section ran
    assert!(!stdout.contains("| garden view 0"), "{stdout}");
}
