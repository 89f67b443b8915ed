#!/bin/sh
# The whole suite (`make test`): the real-time tests one at a time at normal priority and, beside them, the rest on
# every core at the lowest priority (nice 19), so the CPU-bound tests take only what the live loops leave (they wait
# on their ticks most of the time: about half a core). tests/conftest.py says why the two kinds are kept apart.
# Usage: scripts/run_tests.sh PYTHON [pytest args...]; exit status: the first phase's failure, else the second's.
set -u
python="$1"
shift
others_log="$(mktemp "${TMPDIR:-/tmp}/platformd-tests.XXXXXX")"
# the tests already fill the cores: a diagnosis in a test fits its candidates in line (identification/parallel.py)
PLATFORMD_DIAGNOSE_WORKERS=1 nice -n 19 "$python" -m pytest -m "not realtime" -n auto --maxprocesses 4 --dist load \
    "$@" >"$others_log" 2>&1 &
others=$!
trap 'kill "$others" 2>/dev/null; rm -f "$others_log"; exit 130' INT TERM
echo "== tests with a live loop or a wire, one at a time (the other tests run beside them at nice 19) =="
"$python" -m pytest -m realtime "$@"
first=$?
wait "$others"
second=$?
echo "== the other tests, on every core at nice 19 (their output, held until the first phase ended) =="
cat "$others_log"
rm -f "$others_log"
[ "$first" -ne 0 ] && exit "$first"
exit "$second"
