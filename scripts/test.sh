#!/usr/bin/env bash
# Run the whole test suite (and the linter) in the virtual environment scripts/install.sh made.
# Extra arguments go to pytest, e.g.  bash scripts/test.sh -k protocol -x
set -uo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then
    echo "test: no .venv here; run: bash scripts/install.sh" >&2; exit 1
fi
.venv/bin/ruff check . || { echo "test: ruff found lint errors" >&2; exit 1; }
.venv/bin/python -m pytest "$@"
status=$?
if [ "$status" -eq 5 ]; then
    echo "test: pytest collected no tests; that is a failure, not a pass" >&2
    exit 1
fi
exit "$status"
