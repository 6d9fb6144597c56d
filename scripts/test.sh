#!/usr/bin/env bash
# Set up (scripts/setup.sh) and run the whole test suite on the installed package.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh test
# .venv/bin/pytest (not 'python -m pytest'): the checkout is then not on sys.path, so the tests import the
# installed package, kernel files included, as a user would.
exec .venv/bin/pytest -q "$@"
