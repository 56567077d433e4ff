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
if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c "import pymavlink" 2>/dev/null; then
    echo "test.sh: creating the interop environment in $VENV (pymavlink $PYMAVLINK_VERSION)"
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install --quiet --disable-pip-version-check "pymavlink==$PYMAVLINK_VERSION"
fi
export FORMATIOND_PYTHON="$VENV/bin/python"

# Benchmarks are never run here; only checked to compile.
cargo build --workspace --benches --quiet
cargo test --workspace --quiet -- --test-threads=2
