#!/usr/bin/env bash
# Runs every fuzz target (or the ones named) for SECONDS each with libFuzzer through cargo-fuzz
# on a nightly toolchain, over the corpora fuzz/seed.sh made, and prints per target the
# executions, the coverage (edges) and the features libFuzzer reached and whether it crashed.
# A crash leaves its input under fuzz/artifacts/<target>/ and makes the script fail.
#
#   bash fuzz/run.sh SECONDS [TARGET ...]
#
# NRGS_FUZZ_BUILD=--dev runs the unoptimized build (quicker to build: CI's smoke runs); the
# default is cargo-fuzz's optimized one.
set -uo pipefail
cd "$(dirname "$0")"
seconds=$1
shift
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
    mapfile -t targets < <(cargo +nightly fuzz list)
fi
mkdir -p logs
# libFuzzer runs one process per target: NRGS_FUZZ_JOBS targets at a time (default: one per
# core), each for SECONDS, so that a machine's cores are all at work; the table comes in order.
jobs=${NRGS_FUZZ_JOBS:-$(nproc)}
if ! [[ "$jobs" =~ ^[1-9][0-9]*$ ]]; then
    echo "NRGS_FUZZ_JOBS must be a positive integer, not '$jobs'" >&2
    exit 2
fi
# An interrupted run stops its fuzzers too (background jobs would outlive the script): each
# job's tree of processes (the subshell, cargo fuzz, the fuzzer), leaves first.
kill_tree() {
    local child
    for child in $(pgrep -P "$1"); do kill_tree "$child"; done
    kill "$1" 2>/dev/null || true
}
trap 'for pid in $(jobs -p); do kill_tree "$pid"; done; exit 130' INT TERM

run_one() {
    local target=$1
    mkdir -p "corpus/$target"
    local log="logs/$target.log"
    cargo +nightly fuzz run "${NRGS_FUZZ_BUILD:--O}" "$target" "corpus/$target" -- \
        -max_total_time="$seconds" -rss_limit_mb=2048 -timeout=10 -print_final_stats=1 \
        >"$log" 2>&1
    echo $? >"logs/$target.rc"
}

for target in "${targets[@]}"; do
    rm -f "logs/$target.rc"
    while [ "$(jobs -rp | wc -l)" -ge "$jobs" ]; do
        wait -n || true
    done
    run_one "$target" &
done
wait

status=0
printf '%-18s %12s %9s %9s %8s  %s\n' target executions exec/s coverage features result
for target in "${targets[@]}"; do
    log="logs/$target.log"
    rc=$(cat "logs/$target.rc" 2>/dev/null || echo 'none: it did not finish')
    runs=$(sed -n 's/^Done \([0-9]*\) runs in.*/\1/p' "$log" | tail -n 1)
    rate=$(sed -n 's/^stat::average_exec_per_sec: *\([0-9]*\)/\1/p' "$log" | tail -n 1)
    last=$(grep -E '^#[0-9]+' "$log" | tail -n 1)
    cov=$(sed -n 's/.* cov: \([0-9]*\).*/\1/p' <<<"$last")
    ft=$(sed -n 's/.* ft: \([0-9]*\).*/\1/p' <<<"$last")
    if [ "$rc" = 0 ]; then
        result=ok
    else
        result="CRASH (exit $rc; see fuzz/$log and fuzz/artifacts/$target/)"
        status=1
    fi
    printf '%-18s %12s %9s %9s %8s  %s\n' "$target" "${runs:-?}" "${rate:-?}" "${cov:-?}" \
        "${ft:-?}" "$result"
done
exit "$status"
