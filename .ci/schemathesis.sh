#!/usr/bin/env bash
# Property-based API tests of the coordinator's OpenAPI document with schemathesis.
#
#   bash .ci/schemathesis.sh PATH_TO_COORDINATOR_BINARY
#
# Starts the coordinator on a free loopback port with a temporary database and store, then runs
# schemathesis twice against GET /api/openapi.json: with the bearer token, and without it (GETs
# are open on loopback, everything else must answer 401). Bounded examples and a fixed seed, so
# that a failure replays. Exits non-zero when either run reports a failure.
#
# Environment (all optional):
#   NRGS_SCHEMATHESIS_VENV      a venv to use (created, and schemathesis installed, if missing)
#   NRGS_SCHEMATHESIS_EXAMPLES  examples per operation (default 100)
#   NRGS_SCHEMATHESIS_SEED      the seed (default 20261217)
#   NRGS_SCHEMATHESIS_REPORTS   a folder for the JUnit reports and the logs (default: a temp one)
#   NRGS_SCHEMATHESIS_KEEP=1    keep the temp folder (database, logs, hooks, config)
#
# To replay a failure: run this script again (same seed, same examples), or start a coordinator
# with `--token schemathesis-ci-token` and run the printed curl line against it.
#
# What the tests assume that the document cannot say (see the hooks and config written below):
#   * On loopback the coordinator serves GETs without a token (src/api/auth.rs); its document
#     then says so (`security: [{}, {bearer: []}]` on every GET, coordinator/src/api/mod.rs).
#   * For OpenAPI 3.1 (JSON Schema 2020-12) `1.0` is a valid `integer`; serde refuses a float for
#     u32/u64 fields. The hook rewrites whole floats in JSON bodies to integers before sending.
#   * Rules the schema cannot express get their 400 allowed in positive_data_acceptance, on the
#     named operations only: a heartbeat's `done <= total`; a run's or sweep's scenes must be
#     registered, trial names unique, and trials x seeds x scenes within the limits.
set -euo pipefail

SCHEMATHESIS_VERSION=4.32.5
TOKEN=schemathesis-ci-token
EXAMPLES=${NRGS_SCHEMATHESIS_EXAMPLES:-100}
SEED=${NRGS_SCHEMATHESIS_SEED:-20261217}
RUN_TIMEOUT_S=150

if [ $# -ne 1 ]; then
    echo "usage: bash $0 PATH_TO_COORDINATOR_BINARY" >&2
    exit 2
fi
coordinator=$(realpath "$1")
if [ ! -x "$coordinator" ]; then
    echo "not an executable: $1" >&2
    exit 2
fi

started=$(date +%s)
step() { echo "== $1 ($(( $(date +%s) - started )) s)"; }

work=$(mktemp -d "${TMPDIR:-/tmp}/nrgs-schemathesis.XXXXXX")
coordinator_pid=""
cleanup() {
    if [ -n "$coordinator_pid" ]; then
        kill "$coordinator_pid" 2>/dev/null || true
        wait "$coordinator_pid" 2>/dev/null || true
    fi
    if [ "${NRGS_SCHEMATHESIS_KEEP:-0}" = 1 ]; then
        echo "kept $work"
    else
        rm -rf "$work"
    fi
}
trap cleanup EXIT
trap 'exit 130' INT TERM

reports=${NRGS_SCHEMATHESIS_REPORTS:-$work/reports}
mkdir -p "$reports"
reports=$(realpath "$reports")

step "schemathesis $SCHEMATHESIS_VERSION"
venv=${NRGS_SCHEMATHESIS_VENV:-$work/venv}
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
fi
if ! "$venv/bin/st" --version 2>/dev/null | grep -qx "st, version $SCHEMATHESIS_VERSION"; then
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
        "schemathesis==$SCHEMATHESIS_VERSION"
fi
"$venv/bin/st" --version

cat >"$work/hooks.py" <<'PY'
"""schemathesis hooks for the NRGS coordinator (written by .ci/schemathesis.sh)."""
import schemathesis


def _whole_floats_to_ints(container):
    items = container.items() if isinstance(container, dict) else enumerate(container)
    for key, value in list(items):
        if isinstance(value, float) and value.is_integer() and abs(value) < 2**63:
            container[key] = int(value)
        elif isinstance(value, (dict, list)):
            _whole_floats_to_ints(value)


@schemathesis.hook
def before_call(context, case, kwargs):
    # `1.0` is an integer to JSON Schema 2020-12 but not to serde; send `1`. In place: schemathesis
    # revalidates the case after this hook, so positive and negative cases stay what they are.
    if isinstance(case.body, (dict, list)):
        _whole_floats_to_ints(case.body)
PY

cat >"$work/schemathesis.toml" <<TOML
hooks = "$work/hooks.py"

# A heartbeat's done may not exceed its total: a rule across two fields.
[[operations]]
include-name = "POST /api/jobs/{id}/heartbeat"
checks.positive_data_acceptance.expected-statuses = ["2xx", "3xx", "400", "401", "403", "404", "409", "429", "5xx"]

# Runs and sweeps: scenes must be registered, trial names unique and not "baseline", and the
# expansion (trials x seeds x scenes) within schemas::limits -- the store's state and rules
# across fields.
[[operations]]
include-name = ["POST /api/runs", "POST /api/sweeps"]
checks.positive_data_acceptance.expected-statuses = ["2xx", "3xx", "400", "401", "403", "404", "409", "429", "5xx"]

# Synthetic datasets: the generator's deciles must increase, and the sizes fit together (a
# mask of at least one pixel, a name not taken by another dataset) -- rules across fields.
[[operations]]
include-name = "POST /api/datasets/synth"
checks.positive_data_acceptance.expected-statuses = ["2xx", "3xx", "400", "401", "403", "404", "409", "429", "5xx"]
TOML

step "coordinator on loopback"
mkdir -p "$work/store"
"$coordinator" serve --listen 127.0.0.1:0 --db "$work/nrgs.db" --store "$work/store" \
    --token "$TOKEN" --max-wait-ms 100 >"$work/coordinator.log" 2>&1 &
coordinator_pid=$!
base=""
for _ in $(seq 1 300); do
    if ! kill -0 "$coordinator_pid" 2>/dev/null; then
        cat "$work/coordinator.log" >&2
        echo "the coordinator exited before it listened" >&2
        exit 1
    fi
    base=$(sed -n 's|^listening on \(http://127\.0\.0\.1:[0-9]*\).*|\1|p' "$work/coordinator.log" | head -n 1)
    if [ -n "$base" ] && curl -fsS "$base/healthz" >/dev/null 2>&1; then
        break
    fi
    base=""
    sleep 0.1
done
if [ -z "$base" ]; then
    cat "$work/coordinator.log" >&2
    echo "the coordinator did not answer /healthz within 30 s" >&2
    exit 1
fi
echo "coordinator at $base (pid $coordinator_pid)"

# One schemathesis run: NAME, then extra options. Its log goes to $reports/NAME.log.
run_schemathesis() {
    local name=$1
    shift
    local rc
    step "schemathesis: $name"
    set +e
    (
        cd "$work"
        timeout "$RUN_TIMEOUT_S" "$venv/bin/st" --config-file "$work/schemathesis.toml" run \
            "$base/api/openapi.json" \
            --checks all \
            --phases examples,coverage,fuzzing,stateful \
            --max-examples "$EXAMPLES" \
            --seed "$SEED" \
            --workers 1 \
            --generation-database none \
            --request-timeout 10 \
            --output-sanitize false \
            --no-color \
            --report junit --report-junit-path "$reports/$name.junit.xml" \
            "$@"
    ) 2>&1 | tee "$reports/$name.log"
    rc=${PIPESTATUS[0]}
    set -e
    if [ "$rc" = 124 ]; then
        echo "schemathesis ($name) ran past ${RUN_TIMEOUT_S} s" | tee -a "$reports/$name.log"
    fi
    echo "$rc" >"$reports/$name.rc"
}

run_schemathesis with-token -H "Authorization: Bearer $TOKEN"
run_schemathesis without-token

if ! kill -0 "$coordinator_pid" 2>/dev/null; then
    echo "the coordinator died during the tests; its log:" >&2
    tail -n 50 "$work/coordinator.log" >&2
    echo 1 >"$reports/with-token.rc"
fi

step "summary"
status=0
for name in with-token without-token; do
    rc=$(cat "$reports/$name.rc")
    verdict=$(grep -E '^=+ .* in [0-9.]+s =+$' "$reports/$name.log" | tail -n 1 | tr -d '=' | sed 's/^ *//; s/ *$//')
    if [ "$rc" = 0 ]; then
        echo "PASS  $name: ${verdict:-no summary line}"
    else
        status=1
        echo "FAIL  $name (exit $rc): ${verdict:-no summary line}"
        # The operations and checks that failed, one line each.
        awk '/^=+ FAILURES =+$/ {on=1; next} /^=+ (WARNINGS|SUMMARY) =+$/ {on=0}
             on && /^_+ .* _+$/ {gsub(/^_+ | _+$/, ""); op=$0}
             on && /^- ST[0-9]+/ {sub(/^- /, ""); print "      " op ": " $0}' "$reports/$name.log" | sort -u
    fi
done
# Errors the coordinator logged (an internal error is logged, the client sees only a 500).
sed 's/\x1b\[[0-9;]*m//g' "$work/coordinator.log" >"$reports/coordinator.log"
if grep -aqE '^[0-9T:.-]+Z +ERROR |panicked' "$reports/coordinator.log"; then
    echo "FAIL  the coordinator logged errors:"
    grep -aE '^[0-9T:.-]+Z +ERROR |panicked' "$reports/coordinator.log" | head -n 20 | cut -c1-300
    status=1
fi
echo "reports: $reports (seed $SEED, $EXAMPLES examples per operation)"
step "done"
exit "$status"
