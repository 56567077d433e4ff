#!/usr/bin/env bash
# The README's test command: installs what the tests need, then runs the whole suite.
#
#   ./test.sh            everything (unit, property, scenario, integration, interop)
#
# The Python interop environment (pymavlink, an independent MAVLink
# implementation) is created in .venv from PyPI with pinned versions.
set -euo pipefail
cd "$(dirname "$0")"

PYMAVLINK_VERSION=2.4.50
VENV="$PWD/.venv"
# Reuse .venv only if it holds exactly the pinned pymavlink.
if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c \
    "import importlib.metadata as m, pymavlink; assert m.version('pymavlink') == '$PYMAVLINK_VERSION'" 2>/dev/null; then
    echo "test.sh: creating the interop environment in $VENV (pymavlink $PYMAVLINK_VERSION)"
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install --quiet --disable-pip-version-check "pymavlink==$PYMAVLINK_VERSION"
fi
# tests/sitl_interop.rs runs tests/interop/*.py with this interpreter against
# `formationd sitl`, and fails (never skips) without it.
export FORMATIOND_PYTHON="$VENV/bin/python"

# Benchmarks are never run here; only checked to compile (in the dev
# profile, sharing the test build's dependencies).
cargo build --workspace --benches --profile dev --quiet
cargo test --workspace --quiet -- --test-threads=2
