#!/bin/sh
# The whole suite (`make test`): the real-time tests alone first, then the rest on every core (tests/conftest.py says why).
# Usage: scripts/run_tests.sh PYTHON [pytest args...]; exit status: the first phase's failure, else the second's.
set -u
python="$1"
shift
echo "== tests with a live loop or a wire, one at a time =="
"$python" -m pytest -m realtime "$@"
first=$?
echo "== the other tests, on every core =="
# the tests already fill the cores: a diagnosis in a test fits its candidates in line (identification/parallel.py)
PLATFORMD_DIAGNOSE_WORKERS=1 "$python" -m pytest -m "not realtime" -n auto --maxprocesses 4 --dist load "$@"
second=$?
[ "$first" -ne 0 ] && exit "$first"
exit "$second"
