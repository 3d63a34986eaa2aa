#!/usr/bin/env bash
# Run the whole test suite (and the linter) in the virtual environment scripts/install.sh made.
#   bash scripts/test.sh              everything (about 8 min on 2 cores)
#   bash scripts/test.sh --fast       -m "not slow and not hil": the behaviour tests, which run on the
#                                     simulation clock (about 2 min); the slow set and the small
#                                     wall-clock hil set (the real-time path, bounds for a loaded
#                                     machine) are left out
# Tests run in two worker processes (pytest-xdist, a file's tests in one worker: module fixtures
# such as a file's twins are started once); TEST_WORKERS=0 runs them in this process instead.
# Extra arguments go to pytest, e.g.  bash scripts/test.sh --fast -k protocol -x
set -uo pipefail
cd "$(dirname "$0")/.."
marks=()
if [ "${1:-}" = "--fast" ]; then
    shift
    marks=(-m "not slow and not hil")
fi
if [ ! -x .venv/bin/python ]; then
    echo "test: no .venv here; run: bash scripts/install.sh" >&2; exit 1
fi
.venv/bin/ruff check . || { echo "test: ruff found lint errors" >&2; exit 1; }
workers=(-n "${TEST_WORKERS:-2}" --dist loadfile)
if [ "${TEST_WORKERS:-2}" = "0" ]; then workers=(); fi
.venv/bin/python -m pytest "${workers[@]}" "${marks[@]}" "$@"
status=$?
if [ "$status" -eq 5 ]; then
    echo "test: pytest collected no tests; that is a failure, not a pass" >&2
    exit 1
fi
exit "$status"
