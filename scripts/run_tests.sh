#!/bin/sh
# The whole suite (`make test`): the real-time tests one at a time, and beside them the rest on every core at idle
# priority (tests/conftest.py says why). Usage: scripts/run_tests.sh PYTHON [pytest args...]; exit status: the
# real-time phase's failure, else the other's.
set -u
python="$1"
shift
# SCHED_IDLE: the CPU-bound tests get only the time the live loops leave, so a loop's 10 ms ticks and the boards'
# 30 ms watchdog keep their cores (a nice level still shares a core by weight). Without chrt, one phase after the other.
idle=""
if command -v chrt >/dev/null 2>&1 && chrt --idle 0 true 2>/dev/null; then
    idle="chrt --idle 0"
fi
other_log=$(mktemp "${TMPDIR:-/tmp}/platformd-tests.XXXXXX")
trap 'rm -f "$other_log"' EXIT
run_others() {
    # the tests already fill the cores: a diagnosis in a test fits its candidates in line (identification/parallel.py)
    PLATFORMD_DIAGNOSE_WORKERS=1 $idle "$python" -m pytest -m "not realtime" -n auto --maxprocesses 4 --dist load "$@"
}
if [ -n "$idle" ]; then
    echo "== the CPU-bound tests start on every core at idle priority (their output follows the real-time tests') =="
    run_others "$@" >"$other_log" 2>&1 &
    others=$!
fi
echo "== tests with a live loop or a wire, one at a time =="
"$python" -m pytest -m realtime "$@"
first=$?
echo "== the other tests, on every core =="
if [ -n "$idle" ]; then
    wait "$others"
    second=$?
    cat "$other_log"
else
    run_others "$@"
    second=$?
fi
[ "$first" -ne 0 ] && exit "$first"
exit "$second"
